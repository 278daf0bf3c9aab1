"""The 21-joint hand: joint order, validation, canonical alignment (paper Alg. 1) and mirroring.

Joint order is OpenPose/MediaPipe/WiLoR's, which HOI4D's ``kps2D`` and MANO (manopth order) share::

    0 wrist
    thumb  1 CMC  2 MCP  3 IP   4 tip
    index  5 MCP  6 PIP  7 DIP  8 tip
    middle 9 MCP 10 PIP 11 DIP 12 tip
    ring  13 MCP 14 PIP 15 DIP 16 tip
    pinky 17 MCP 18 PIP 19 DIP 20 tip

Every function here takes keypoints in any right-handed metric frame (usually the OpenCV camera frame,
metres) and works on one hand ``(21, 3)`` or a batch ``(N, 21, 3)``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

HandSide = Literal["right", "left"]
HAND_SIDES: tuple[HandSide, HandSide] = ("right", "left")

NUM_JOINTS = 21

WRIST = 0
THUMB_CMC, THUMB_MCP, THUMB_IP, THUMB_TIP = 1, 2, 3, 4
INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP = 5, 6, 7, 8
MIDDLE_MCP, MIDDLE_PIP, MIDDLE_DIP, MIDDLE_TIP = 9, 10, 11, 12
RING_MCP, RING_PIP, RING_DIP, RING_TIP = 13, 14, 15, 16
PINKY_MCP, PINKY_PIP, PINKY_DIP, PINKY_TIP = 17, 18, 19, 20

JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)

FINGERS: dict[str, tuple[int, int, int, int]] = {
    "thumb": (THUMB_CMC, THUMB_MCP, THUMB_IP, THUMB_TIP),
    "index": (INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP),
    "middle": (MIDDLE_MCP, MIDDLE_PIP, MIDDLE_DIP, MIDDLE_TIP),
    "ring": (RING_MCP, RING_PIP, RING_DIP, RING_TIP),
    "pinky": (PINKY_MCP, PINKY_PIP, PINKY_DIP, PINKY_TIP),
}
FINGERTIPS: tuple[int, ...] = (THUMB_TIP, INDEX_TIP, MIDDLE_TIP, RING_TIP, PINKY_TIP)

# (parent, child) pairs of the kinematic tree: each finger is a chain hanging off the wrist.
BONES: tuple[tuple[int, int], ...] = tuple(
    pair for chain in FINGERS.values() for pair in zip((WRIST, *chain[:-1]), chain, strict=True)
)

# Below this, a reference length or cross product counts as zero (metres, or any unit: the
# check is relative to the hand's own size).
_DEGENERATE_REL_EPS = 1e-6
# Below this length of the summed bend vector (≈ 2 sin(θ/2) for a bend θ) a finger counts as straight.
_STRAIGHT_CURL = 0.05


def validate(keypoints: np.ndarray) -> np.ndarray:
    """Return ``keypoints`` as float64 ``(21, D)`` or ``(N, 21, D)`` (D = 2 or 3), or raise ``ValueError``.

    Rejects wrong shapes and non-finite values, naming the offending joints.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim not in (2, 3) or kp.shape[-2] != NUM_JOINTS or kp.shape[-1] not in (2, 3):
        raise ValueError(f"hand keypoints must have shape (21, 2|3) or (N, 21, 2|3), got {kp.shape}")
    bad = ~np.isfinite(kp).all(axis=-1)
    if bad.any():
        joints = sorted({JOINT_NAMES[j] for j in np.nonzero(bad)[-1]})
        raise ValueError(f"hand keypoints are not finite at joints: {', '.join(joints)}")
    return kp


def canonical_frames(keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Alg. 1's alignment frame of each hand.

    Args:
        keypoints: ``(N, 21, 3)`` joints in any right-handed metric frame.

    Returns:
        ``R`` ``(N, 3, 3)`` whose rows are the canonical x, y, z axes expressed in the input frame
        (x = unit(index MCP − wrist), z = unit(x × (pinky MCP − wrist)), y = z × x), and
        ``scale`` ``(N,)`` = ‖index MCP − wrist‖.

    Raises:
        ValueError: when wrist, index MCP and pinky MCP are coincident or collinear.
    """
    kp = validate(keypoints)
    if kp.ndim != 3 or kp.shape[-1] != 3:
        raise ValueError(f"canonical_frames needs (N, 21, 3) keypoints, got {kp.shape}")
    wrist = kp[:, WRIST]
    lx = kp[:, INDEX_MCP] - wrist
    lp = kp[:, PINKY_MCP] - wrist
    scale = np.linalg.norm(lx, axis=-1)
    extent = np.linalg.norm(kp - wrist[:, None], axis=-1).max(axis=-1)
    vz = np.cross(lx, lp)
    vz_norm = np.linalg.norm(vz, axis=-1)
    # Cross-product size relative to the reference bones' product: the sine of their angle.
    sine = vz_norm / np.maximum(scale * np.linalg.norm(lp, axis=-1), np.finfo(float).tiny)
    short = scale <= _DEGENERATE_REL_EPS * np.maximum(extent, np.finfo(float).tiny)
    collinear = ~short & (sine <= _DEGENERATE_REL_EPS)
    if short.any() or collinear.any():
        i = int(np.nonzero(short | collinear)[0][0])
        what = (
            "wrist and index_mcp coincide"
            if short[i]
            else "wrist, index_mcp and pinky_mcp are collinear"
        )
        raise ValueError(f"degenerate hand (batch index {i}): {what}; cannot define the canonical frame")
    x = lx / scale[:, None]
    z = vz / vz_norm[:, None]
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1), scale


def canonicalize_batch(keypoints: np.ndarray, sides: HandSide | np.ndarray | list[str]) -> np.ndarray:
    """Canonical gestures of a batch of hands (paper Alg. 1, step 1, with the wrist subtracted).

    Args:
        keypoints: ``(N, 21, 3)`` joints, any right-handed metric frame.
        sides: one side for all hands, or ``(N,)`` of 'right' | 'left'.

    Returns:
        ``(N, 21, 3)`` float32 in the hand's canonical frame, in units of ‖index MCP − wrist‖.
        A left hand comes out as its mirror image (canonical z negated; see :func:`mirror`), so left
        and right gestures of the same shape are equal.
    """
    kp = validate(keypoints)
    R, scale = canonical_frames(kp)
    centred = kp - kp[:, WRIST : WRIST + 1]
    canon = np.einsum("nij,nkj->nki", R, centred) / scale[:, None, None]
    left = _left_mask(sides, len(kp))
    canon[left, :, 2] *= -1.0
    return canon.astype(np.float32)


def canonicalize(keypoints: np.ndarray, side: HandSide) -> np.ndarray:
    """Canonical gesture of one hand: ``(21, 3)`` joints → ``(21, 3)`` float32. See :func:`canonicalize_batch`."""
    kp = validate(keypoints)
    if kp.ndim != 2:
        raise ValueError(f"canonicalize takes one hand (21, 3); use canonicalize_batch for {kp.shape}")
    return canonicalize_batch(kp[None], side)[0]


def mirror(keypoints: np.ndarray) -> np.ndarray:
    """Mirror image of one hand or a batch: the x coordinate negated (reflection in the frame's y–z plane).

    This is the one way we turn a left hand into a right one. Any reflection would do: the canonical
    frame is rotation-invariant, so every mirror plane gives the same canonical gesture. Consequently
    ``canonicalize(mirror(k), 'left') == canonicalize(k, 'right')``.
    """
    kp = validate(keypoints).copy()
    kp[..., 0] *= -1.0
    return kp


def bone_lengths(keypoints: np.ndarray) -> np.ndarray:
    """Lengths of the 20 :data:`BONES`: ``(21, 3)`` → ``(20,)`` or ``(N, 21, 3)`` → ``(N, 20)``, input units."""
    kp = validate(keypoints)
    parents, children = np.array(BONES).T
    return np.linalg.norm(kp[..., children, :] - kp[..., parents, :], axis=-1)


def palmar_directions(keypoints: np.ndarray) -> np.ndarray:
    """``(20, 3)`` unit vectors, one per bone of :data:`BONES` (same order and frame as ``keypoints``
    ``(21, 3)``): perpendicular to the bone, towards the side its finger curls to, the palmar side.

    From the finger's own bends at its two distal joints (PIP and DIP; the thumb's MCP and IP), so no
    chirality or palm normal is needed: a finger flexes towards its palm. Zero for the bones of a
    finger held straight (less than about 3° of bend), which has no curl to tell its sides by."""
    kp = validate(keypoints)
    if kp.shape != (NUM_JOINTS, 3):
        raise ValueError(f"palmar_directions takes one hand (21, 3), got {kp.shape}")
    out = np.zeros((len(BONES), 3))
    for b, chain in enumerate(FINGERS.values()):
        points = kp[[WRIST, *chain]]
        steps = np.diff(points, axis=0)
        units = steps / np.maximum(np.linalg.norm(steps, axis=1, keepdims=True), np.finfo(float).tiny)
        curl = units[3] - units[1]  # the sum of the bends at the two distal joints
        across = curl - (units @ curl)[:, None] * units
        norms = np.linalg.norm(across, axis=1)
        straight = np.linalg.norm(curl) < _STRAIGHT_CURL
        out[4 * b: 4 * b + 4] = 0.0 if straight else across / np.maximum(norms, np.finfo(float).tiny)[:, None]
    return out


def _left_mask(sides: HandSide | np.ndarray | list[str], n: int) -> np.ndarray:
    side_arr = np.broadcast_to(np.asarray(sides, dtype=object), (n,))
    unknown = {str(s) for s in side_arr} - set(HAND_SIDES)
    if unknown:
        raise ValueError(f"hand side must be 'right' or 'left', got {sorted(unknown)}")
    return side_arr == "left"
