"""3-D hand joints from HOI4D's 2-D joints and the depth map, by robust least squares over the ray depths.

HOI4D stores ``kps2D`` (21×2 px, the projection of the fitted hand), not the 3-D joints (hoi4d-format.md
§3). Each joint therefore lies exactly on its pixel ray ``X_j = z_j · K⁻¹[u_j, v_j, 1]``, and one number per
joint, its depth ``z_j``, is unknown. :func:`lift_keypoints` solves the 21 depths plus one hand-size scale
``s`` with :func:`scipy.optimize.least_squares`, every residual in units of its own tolerance:

**(a) Depth.** A joint whose window (radius ≈ 6 % of the hand's 2-D box) holds hand-mask pixels with depth
reads their median ``d_j`` and wants ``z_j = d_j + o_j``, σ = ``depth_sigma``: the joint centre is behind the
visible skin by about half the hand's thickness there, ``o_j`` = ``palm_depth_offset`` at the wrist, CMC and
MCPs (an adult palm is ≈ 3 cm thick), ``joint_depth_offset`` at the PIP/DIP/IP (a finger's radius),
``tip_depth_offset`` at the tips (the tip point is near the end of the finger's skin). Such a reading is often
*another* part of the hand: a curled finger in front of a knuckle, the back of the palm in front of fingers
curled behind it. So (1) a joint whose pixel lies within ``finger_radius`` (in the image) of a phalanx that
does not end at it, or, for a finger joint, on the palm (the hull of wrist, CMC and MCPs, grown by that
radius), reads with the wider ``covered_sigma``, and wider still (``covered_behind_sigma``) for the joint
behind its reading, since the part its pixel may show lies in front of it (a hook seen from the side: the
pinky behind the ring and middle fingers); dropping such readings did better on clean synthetic depth but
worse with 3 mm depth and 2 px keypoint noise, and the one-sided widening did better on both (mean joint error
over 180 synthetic hands 16.6 → 15.3 mm clean, 20.6 → 19.8 mm noisy); (2) readings use a Cauchy loss, which
stops listening to a reading that the skeleton (b, c) contradicts instead of bending the skeleton to it; (3)
readings farther than ``depth_jump`` from the hand's median depth are dropped. When the joint's own pixel
shows a non-hand surface in front of the nearby hand skin (the object the finger wraps behind), the joint is
*hidden*: no reading, and a one-sided residual keeps it at least ``o_j`` behind that surface; a joint on a
hand pixel is likewise never in front of what its pixel shows (one-sided, soft-L1). A non-hand surface
*behind* the nearby skin is ambiguous: the object under a finger whose 2-D joint is a little off the mask, or
the object the finger is hidden behind while the nearby skin is another finger in front (a thumb across a
pinky wrapped round a mug). Given ``object_mask``, such a joint on the grasped object is kept at most
``finger_radius`` in front of it (the centre of a finger touching it); background bounds nothing (a 2-D joint
off the finger's edge over the table would otherwise be pulled onto the table). Joints hidden behind the
object thus land behind it at anatomical distances from their visible neighbours instead of on the occluder's
face.

**(b) Bone lengths.** Each of the 20 :data:`membank.hand.BONES` and four palm links between knuckles
(which fix the palm, i.e. the frame of the canonical gesture) should measure ``s ×`` an adult template
(:data:`TEMPLATE_BONE_LENGTHS`, :data:`PALM_LENGTHS`; metres, wrist to middle fingertip ≈ 0.19 m; the
phalanges follow Buchholz et al. 1992's proportions), with a relative tolerance ``bone_sigma``
(individual proportions differ from the template by about that), soft-L1. ``log s`` has a prior of
``scale_sigma`` around 1 (adult hands vary by about ±15 % in length).

**(c) Plausibility.** The PIP and DIP joints of the long fingers (and the thumb's MCP and IP) are hinges:
(1) each finger's three phalanges lie in one plane (their unit directions' triple product ≈ 0, σ =
``planarity_sigma``), (2) consecutive bends of a finger curl the same way (no zig-zag), (3) no joint bends
back on itself past ``max_bend_deg``, and (4) the long fingers flex towards the palm: each bend turns
about (the finger's wrist→MCP direction × the palmar normal), with at most 30° of hyperextension at the
MCP and 10° at the PIP and DIP (``flexion_sigma``). The palmar normal is (index MCP − wrist) × (pinky MCP
− wrist) for a right hand and its opposite for a left one, so ``side`` matters. These cost nothing for
a plausible hand; they choose between the two depths a bone length alone leaves for a joint without a
reading (nearer or farther than its parent), which is what decides a hidden finger.

The start points: trusted readings as read, hidden joints just behind their occluder, the rest at the
hand's median depth, the scale from the links between trusted joints; every joint lacking a trusted
reading moved −2, 0, +2, +4 cm along its ray; and each of these four again with the finger joints
re-placed along their chains at template length from their parents, picking of the two points on the
ray the one that is behind its occluder and bends the finger towards the palm least. The Cauchy loss and
the flip ambiguity give local minima (a finger flipped towards the camera), so all eight are solved and
the lowest final cost wins (≈ 0.3–0.5 s per hand on one core).
Every output joint projects exactly onto ``kps2D``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from membank import hand
from membank.camera import Intrinsics

# Typical adult lengths (m) per BONES entry: wrist→thumb CMC / finger MCP, then the phalanges (thumb:
# metacarpal, proximal, distal to the tip) after Buchholz et al. (1992) at a 0.19 m hand length.
_TEMPLATE_BONES = {
    "thumb": (0.035, 0.046, 0.035, 0.029),
    "index": (0.090, 0.044, 0.026, 0.021),
    "middle": (0.088, 0.049, 0.031, 0.022),
    "ring": (0.082, 0.045, 0.030, 0.021),
    "pinky": (0.075, 0.037, 0.022, 0.019),
}
TEMPLATE_BONE_LENGTHS = np.array([length for name in hand.FINGERS for length in _TEMPLATE_BONES[name]])
# Joint-centre distances across the palm (m): neighbouring knuckles, and the thumb's CMC to the index MCP.
PALM_LENGTHS: dict[tuple[int, int], float] = {
    (hand.INDEX_MCP, hand.MIDDLE_MCP): 0.022,
    (hand.MIDDLE_MCP, hand.RING_MCP): 0.020,
    (hand.RING_MCP, hand.PINKY_MCP): 0.019,
    (hand.THUMB_CMC, hand.INDEX_MCP): 0.065,
}
_LINKS = np.array([*hand.BONES, *PALM_LENGTHS])
_LINK_LENGTHS = np.concatenate([TEMPLATE_BONE_LENGTHS, list(PALM_LENGTHS.values())])
_PARENT = {c: p for p, c in hand.BONES}


@dataclass(frozen=True)
class LiftOptions:
    """Tolerances of :func:`lift_keypoints` (metres, or relative where said)."""

    palm_depth_offset: float = 0.014  # wrist, CMC and MCP centres behind the visible skin
    joint_depth_offset: float = 0.010  # PIP, DIP and IP centres behind the visible skin (a finger radius)
    tip_depth_offset: float = 0.006  # fingertip points behind the visible skin
    finger_radius: float = 0.009  # a joint this close (in the image) to another part of the hand may be hidden by it
    depth_jump: float = 0.12  # a reading farther than this from the hand's median depth is dropped
    depth_sigma: float = 0.004  # tolerance of a depth reading
    covered_sigma: float = 0.02  # tolerance of a reading whose pixel may show another part of the hand
    covered_behind_sigma: float = 0.04  # the same, for the joint behind the reading (that part is in front)
    bone_sigma: float = 0.08  # relative tolerance of a bone length against s × template
    scale_sigma: float = 0.15  # tolerance of log(hand size / template)
    planarity_sigma: float = 0.15  # triple product of a finger's unit phalanx directions
    bend_sigma: float = 0.05  # a finger's consecutive bends curling opposite ways
    flexion_sigma: float = 0.05  # a long finger's bend backwards past its hyperextension limit (sine)
    max_bend_deg: float = 120.0  # largest angle between consecutive bones of a finger


@dataclass(frozen=True)
class _Observations:
    rays: np.ndarray  # (21, 3) rays with z = 1
    read: np.ndarray  # (21,) bool, joint has an accepted reading
    reading: np.ndarray  # (21,) m, joint-centre depth wanted by the reading (valid where ``read``)
    offset: np.ndarray  # (21,) m, joint centre behind the visible skin
    sigma: np.ndarray  # (21,) m, tolerance of each reading (wider where another part of the hand may show)
    sigma_behind: np.ndarray  # (21,) m, the same for the joint lying behind its reading
    hidden: np.ndarray  # (21,) bool, own pixel shows a surface in front of the hand
    front: np.ndarray  # (21,) m, what bounds the joint from the front: its pixel's surface (0 = nothing)
    median: float  # m, the hand's median depth
    chirality: float  # +1 right hand, -1 left: (index MCP − wrist) × (pinky MCP − wrist) × this = palmar


def lift_keypoints(kps2d: np.ndarray, depth: np.ndarray, hand_mask: np.ndarray, K: Intrinsics,
                   options: LiftOptions | None = None, side: hand.HandSide = "right",
                   object_mask: np.ndarray | None = None) -> np.ndarray:
    """Lift ``(21, 2)`` px joints to ``(21, 3)`` m camera-frame joints (see the module docstring).

    Args:
        kps2d: ``(21, 2)`` joint pixels (u, v), full frame.
        depth: ``(H, W)`` float metres, 0 = no reading.
        hand_mask: ``(H, W)`` bool, this hand's pixels.
        K: intrinsics of the frame.
        side: which hand (fixes which side of the palm the fingers flex towards).
        object_mask: ``(H, W)`` bool, the grasped object's pixels, if known (bounds joints hidden behind it).

    Raises ``ValueError`` when the hand mask has no depth readings at all.
    """
    from scipy.optimize import least_squares

    opt = options or LiftOptions()
    if object_mask is not None and np.shape(object_mask) != np.shape(depth):
        raise ValueError(f"object_mask is {np.shape(object_mask)}, the depth map is {np.shape(depth)}")
    obs = _observe(np.asarray(kps2d, float), depth, hand_mask, K, opt, side, object_mask)
    best = None
    starts = [_start(obs, opt, push) for push in _PUSHES]
    for x0 in [*starts, *(_chain_start(obs, opt, x) for x in starts)]:
        fit = least_squares(_residuals, x0, jac=_jacobian, args=(obs, opt), method="trf", x_scale="jac", max_nfev=200)
        if best is None or fit.cost < best.cost:
            best = fit
    return obs.rays * best.x[: hand.NUM_JOINTS, None]


def _observe(kps: np.ndarray, depth: np.ndarray, hand_mask: np.ndarray, K: Intrinsics,
             opt: LiftOptions, side: str, object_mask: np.ndarray | None) -> _Observations:
    h, w = depth.shape
    valid = hand_mask & (depth > 0)
    if not valid.any():
        raise ValueError("cannot lift hand keypoints: no depth readings on the hand mask")
    median = float(np.median(depth[valid]))
    extent = float((kps.max(axis=0) - kps.min(axis=0)).max())
    r = max(2, int(round(0.06 * extent)))
    n = hand.NUM_JOINTS
    offset = np.full(n, opt.joint_depth_offset)
    offset[list(_PALM)] = opt.palm_depth_offset
    offset[list(hand.FINGERTIPS)] = opt.tip_depth_offset
    read, hidden = np.zeros(n, bool), np.zeros(n, bool)
    reading, front = np.zeros(n), np.zeros(n)
    for j, (u, v) in enumerate(kps):
        iu, iv = int(round(u)), int(round(v))
        if not (0 <= iu < w and 0 <= iv < h):
            continue
        ys, xs = slice(max(iv - r, 0), min(iv + r + 1, h)), slice(max(iu - r, 0), min(iu + r + 1, w))
        win = depth[ys, xs][valid[ys, xs]]
        skin = float(np.median(win)) if win.size >= 3 else None
        if skin is not None and abs(skin - median) > opt.depth_jump:
            skin = None
        seen = float(depth[iv, iu])
        if valid[iv, iu]:
            front[j] = seen if abs(seen - median) <= opt.depth_jump else 0.0  # a gross outlier bounds nothing
        elif seen > 0:
            # not this hand: hidden when in front of the hand skin nearby; the object behind that skin
            # bounds the joint loosely (it may be just off its own finger), anything else behind not at all
            hidden[j] = seen < (skin if skin is not None else median)
            if hidden[j]:
                front[j] = seen
            elif object_mask is not None and object_mask[iv, iu]:
                front[j] = seen - opt.finger_radius
        if skin is not None and not hidden[j]:
            read[j], reading[j] = True, skin + offset[j]
    covered = _covered(kps, opt.finger_radius * K.fx / median)
    sigma = np.where(covered, opt.covered_sigma, opt.depth_sigma)
    sigma_behind = np.where(covered, opt.covered_behind_sigma, opt.depth_sigma)
    rays = K.deproject(kps, np.ones(n))
    chirality = {"right": 1.0, "left": -1.0}[side]
    return _Observations(rays, read, reading, offset, sigma, sigma_behind, hidden, front, median, chirality)


_PHALANGES = np.array([(p, c) for p, c in hand.BONES if p != hand.WRIST])
_PALM = np.array([hand.WRIST, hand.THUMB_CMC, hand.INDEX_MCP, hand.MIDDLE_MCP, hand.RING_MCP, hand.PINKY_MCP])


def _covered(kps: np.ndarray, radius_px: float) -> np.ndarray:
    """``(21,)`` bool: the joint's pixel may show another part of the hand (a phalanx that does not end at
    this joint passes within a finger radius of it, or, for a finger joint, the palm lies over it), so its
    depth reading may belong to that part."""
    a, b = kps[_PHALANGES[:, 0]], kps[_PHALANGES[:, 1]]
    ab = b - a
    t = np.clip(np.einsum("jbi,bi->jb", kps[:, None] - a[None], ab) / np.maximum((ab * ab).sum(axis=1), 1e-9), 0, 1)
    dist = np.linalg.norm(kps[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1)  # (21, 15)
    own = (_PHALANGES[None, :, 0] == np.arange(hand.NUM_JOINTS)[:, None]) | (
        _PHALANGES[None, :, 1] == np.arange(hand.NUM_JOINTS)[:, None])
    covered = ((dist < radius_px) & ~own).any(axis=1)
    import cv2

    palm = cv2.convexHull(kps[_PALM].astype(np.float32))
    for j in range(hand.NUM_JOINTS):
        if j not in _PALM and cv2.pointPolygonTest(palm, (float(kps[j, 0]), float(kps[j, 1])), True) > -radius_px:
            covered[j] = True
    return covered


def _start(obs: _Observations, opt: LiftOptions, push: float) -> np.ndarray:
    """Initial depths: trusted readings as read; everything else ``push`` farther than its first guess."""
    trusted = obs.read & (obs.sigma <= opt.depth_sigma)
    z = obs.median + obs.offset
    z[obs.read] = obs.reading[obs.read]
    z[obs.hidden] = obs.front[obs.hidden] + 2 * obs.offset[obs.hidden]
    z[~trusted] += push
    pts = obs.rays * z[:, None]
    both = trusted[_LINKS[:, 0]] & trusted[_LINKS[:, 1]]
    scale = 1.0
    if both.sum() >= 2:
        observed = np.linalg.norm(pts[_LINKS[both, 1]] - pts[_LINKS[both, 0]], axis=1)
        scale = float(np.clip(np.median(observed / _LINK_LENGTHS[both]), 0.7, 1.4))
    return np.append(z, np.log(scale))


def _chain_start(obs: _Observations, opt: LiftOptions, x: np.ndarray) -> np.ndarray:
    """``x`` with every finger joint lacking a trusted reading re-placed along its chain: on its ray at
    s × template from its parent, taking of the two such points the one behind its occluder (if hidden)
    that bends the finger towards the palm the least (the flip a bone length alone cannot decide)."""
    trusted = obs.read & (obs.sigma <= opt.depth_sigma)
    pts = obs.rays * x[: hand.NUM_JOINTS, None]
    s = float(np.exp(x[-1]))
    palmar = obs.chirality * _unit(np.cross(pts[hand.INDEX_MCP] - pts[hand.WRIST],
                                            pts[hand.PINKY_MCP] - pts[hand.WRIST]))
    lengths = dict(zip(hand.BONES, TEMPLATE_BONE_LENGTHS, strict=True))
    for chain in _CHAINS:
        axis = np.cross(_unit(pts[chain[1]] - pts[chain[0]]), palmar)
        for k in range(2, len(chain)):
            j, parent = chain[k], chain[k - 1]
            if trusted[j]:
                continue
            d = obs.rays[j] / np.linalg.norm(obs.rays[j])
            b = float(d @ pts[parent])
            disc = b * b - float(pts[parent] @ pts[parent]) + (s * lengths[(parent, j)]) ** 2
            roots = [lam for lam in ([b - np.sqrt(disc), b + np.sqrt(disc)] if disc > 0 else [b]) if lam > 0]
            prev = _unit(pts[parent] - pts[chain[k - 2]])
            badness = [_placement_badness(obs, j, d * lam, pts[parent], prev, axis) for lam in roots]
            pts[j] = d * (roots[int(np.argmin(badness))] if roots else b)
    return np.append(pts[:, 2] / obs.rays[:, 2], x[-1])


def _placement_badness(obs: _Observations, j: int, point: np.ndarray, parent: np.ndarray, prev: np.ndarray,
                       axis: np.ndarray) -> float:
    """How implausible joint ``j`` at ``point`` is: in front of its occluder (if hidden) ≫ bent backwards >
    bent at all."""
    new = _unit(point - parent)
    in_front = max(obs.front[j] + obs.offset[j] - point[2], 0.0) if obs.hidden[j] else 0.0
    return 100.0 * in_front + max(-float(np.cross(prev, new) @ axis), 0.0) + 1.0 - float(prev @ new)


def _robust(r: np.ndarray, kind: str) -> np.ndarray:
    """Residuals whose squares are the soft-L1 or Cauchy cost of ``r`` (sign kept, ≈ r near 0), so that one
    linear-loss solve can give each group its own loss."""
    cost = 2.0 * (np.sqrt(1.0 + r * r) - 1.0) if kind == "soft_l1" else np.log1p(r * r)
    return np.sign(r) * np.sqrt(cost)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


# Starts of the solve: every joint without a trusted reading moved this far back (m) from its first guess.
_PUSHES = (-0.02, 0.0, 0.02, 0.04)
# Most backward bend (sine) allowed at a long finger's MCP, PIP, DIP.
_HYPEREXTENSION = -np.sin(np.radians([30.0, 10.0, 10.0]))
_CHAINS = np.array([(_PARENT[f[0]], *f) for f in hand.FINGERS.values()])  # (5, 5): wrist/CMC root, 4 joints


def _residuals(x: np.ndarray, obs: _Observations, opt: LiftOptions) -> np.ndarray:
    """Weighted residuals at ``x`` ``(..., 22)`` (21 depths, log scale) → ``(..., M)``; batched for the Jacobian."""
    z, log_s = x[..., : hand.NUM_JOINTS], x[..., -1:]
    pts = obs.rays * z[..., None]
    # (a) depth: readings (Cauchy), hidden joints behind their occluder, nothing in front of a joint's pixel
    gap = z[..., obs.read] - obs.reading[obs.read]
    reads = _robust(gap / np.where(gap > 0, obs.sigma_behind[obs.read], obs.sigma[obs.read]), "cauchy")
    seen = obs.front > 0
    wall = np.where(obs.hidden, obs.front + obs.offset, obs.front)
    behind = np.maximum(wall[seen] - z[..., seen], 0.0) / opt.depth_sigma
    # (b) bones and palm links at s × template, and the size prior
    length = np.linalg.norm(pts[..., _LINKS[:, 1], :] - pts[..., _LINKS[:, 0], :], axis=-1)
    bones = _robust((length / (np.exp(log_s) * _LINK_LENGTHS) - 1.0) / opt.bone_sigma, "soft_l1")
    size = log_s / opt.scale_sigma
    # (c) hinge fingers: planar phalanges, bends curling one way, no fold-back
    d = _unit(pts[..., _CHAINS[:, 1:], :] - pts[..., _CHAINS[:, :-1], :])  # (..., 5, 4, 3): root→knuckle, phalanges
    planar = np.einsum("...i,...i->...", np.cross(d[..., 1, :], d[..., 2, :]), d[..., 3, :]) / opt.planarity_sigma
    bend = np.einsum("...i,...i->...", np.cross(d[..., 1, :], d[..., 2, :]), np.cross(d[..., 2, :], d[..., 3, :]))
    zigzag = np.maximum(-bend, 0.0) / opt.bend_sigma
    cos = np.einsum("...i,...i->...", d[..., 1:, :], d[..., :-1, :])
    fold = np.maximum(np.cos(np.radians(opt.max_bend_deg)) - cos, 0.0) / opt.bend_sigma
    fold = fold.reshape(*fold.shape[:-2], -1)
    # long fingers flex towards the palm: each bend turns about (finger's palm direction × palmar normal)
    palmar = obs.chirality * _unit(np.cross(pts[..., hand.INDEX_MCP, :] - pts[..., hand.WRIST, :],
                                            pts[..., hand.PINKY_MCP, :] - pts[..., hand.WRIST, :]))
    axis = np.cross(d[..., 1:, 0, :], palmar[..., None, :])  # (..., 4, 3) per long finger
    turn = np.einsum("...ki,...i->...k", np.cross(d[..., 1:, :-1, :], d[..., 1:, 1:, :]), axis)  # (..., 4, 3)
    extend = np.maximum(_HYPEREXTENSION - turn, 0.0) / opt.flexion_sigma
    extend = extend.reshape(*extend.shape[:-2], -1)
    priors = _robust(np.concatenate([planar, zigzag, fold, extend], axis=-1), "soft_l1")
    return np.concatenate([reads, _robust(behind, "soft_l1"), bones, size, priors], axis=-1)


def _jacobian(x: np.ndarray, obs: _Observations, opt: LiftOptions) -> np.ndarray:
    """Forward differences of :func:`_residuals`, all 22 steps in one batched evaluation."""
    step = 1e-7 * np.maximum(np.abs(x), 1.0)
    batch = x + np.diag(step)
    return ((_residuals(batch, obs, opt) - _residuals(x, obs, opt)) / step[:, None]).T
