"""The pointing finger's axis from the depth image, not from four keypoints.

A pointing ray through the index finger's lifted keypoints carries each keypoint's error: a 2-D
keypoint a few pixels off a thin finger reads the depth of whatever lies behind it, and the lifted
line then dives into the scene at the wrong angle, which moves where it lands by centimetres. The
finger itself is hundreds of depth pixels (detecting pointing gestures in dense disparity maps: Jojic
et al., FG 2000). :func:`index_axis` takes the depth pixels in a corridor along the detected index
finger (MCP → tip, widened by the finger's width and the detector's error), keeps the hand's (in front
of the scene's own depth where a frame without the hand is given, else the nearest layer across the
corridor), and fits a 3-D line to them (RANSAC, then the inliers' principal axis).
:func:`refine_pointing_hand` places the index joints on that line, so the pointing stage's own ray fit
(:func:`pipeline.pointing.fit_pointing_ray`) follows the finger's axis.

Frames: camera frame (OpenCV, metres); pixels (u, v) as in :mod:`membank.camera`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from membank.camera import Intrinsics, valid_depth_mask
from membank.hand import INDEX_DIP, INDEX_MCP, INDEX_PIP, INDEX_TIP
from pipeline.observation import HandPose

INDEX_CHAIN = (INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP)


@dataclass(frozen=True)
class FingerAxisConfig:
    """Knobs of :func:`index_axis` (metres unless said otherwise).

    Attributes:
        half_width: half the corridor's width around the detected MCP → tip segment, at the finger's
            depth: a finger's radius (≈ 8 mm) plus the detector's error.
        beyond_tip: the corridor runs this far past the detected tip (the tip keypoint may fall short).
        background_margin: with a frame without the hand, a pixel this much in front of it is the hand's.
        foreground_band: without one, a pixel within this of the nearest reading across the corridor
            at its place along the finger is the hand's.
        slice_px: the corridor's slices along the finger for the nearest layer, pixels.
        inlier: a depth point this close to a RANSAC line is on it (a finger's visible surface lies within
            its radius of a line along it).
        hypotheses: RANSAC line hypotheses (pairs of points, drawn with a fixed seed: the same hand gives
            the same axis).
        min_points: fewer inliers than this is no finger to fit (the hand's keypoint line is kept).
        max_turn_deg: an axis turned further than this from the keypoints' own MCP → tip direction is
            something else in the corridor (the keypoint line is kept).
        max_offset: the axis must pass this close to the lifted index keypoints (their median distance);
            further, the corridor's pixels are not this hand's (a depth frame taken without the hand in it,
            whose corridor holds the scene behind the finger) and the keypoint line is kept. Lifted keypoints
            themselves are centimetres off at times: on the evaluation's dev episodes 3 cm refused 3 axes of
            132 that put p* on the part, 6 cm none.
    """

    half_width: float = 0.012
    beyond_tip: float = 0.02
    background_margin: float = 0.01
    foreground_band: float = 0.015
    slice_px: float = 4.0
    inlier: float = 0.005
    hypotheses: int = 128
    min_points: int = 30
    max_turn_deg: float = 45.0
    max_offset: float = 0.06


def index_axis(
    hand: HandPose,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    background: np.ndarray | None = None,
    config: FingerAxisConfig | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The index finger's 3-D axis from the depth pixels along it.

    Args:
        hand: the detected hand (``keypoints_2d`` place the corridor, ``keypoints_3d`` give its depth and
            the direction the axis must roughly agree with).
        depth: ``(H, W)`` float metres (0 = no reading) of the frame the hand was detected in.
        intrinsics: that frame's camera.
        background: ``(H, W)`` float metres, the same static camera without the hand (the scene frame),
            or None.

    Returns:
        a point on the axis ``(3,)`` (its inlier furthest towards the tip) and the unit direction ``(3,)``
        MCP → tip, camera frame; None when the corridor holds too few of the hand's readings, no line
        along the finger, or a line away from the hand's keypoints.
    """
    config = config or FingerAxisConfig()
    depth = np.asarray(depth)
    uv = hand.keypoints_2d
    kp = hand.keypoints_3d
    reference = kp[INDEX_TIP] - kp[INDEX_MCP]
    if np.linalg.norm(reference) < 1e-6:
        return None
    reference = reference / np.linalg.norm(reference)
    z = float(np.median(kp[list(INDEX_CHAIN), 2]))
    if not np.isfinite(z) or z <= 0:
        return None
    px_per_m = 0.5 * (intrinsics.fx + intrinsics.fy) / z
    half, beyond = config.half_width * px_per_m, config.beyond_tip * px_per_m
    a, b = uv[INDEX_MCP], uv[INDEX_TIP]
    length = float(np.linalg.norm(b - a))
    if length < 1.0:
        return None
    along = (b - a) / length
    across = np.array([-along[1], along[0]])

    h, w = depth.shape
    lo = np.floor(np.minimum(a, b) - half - beyond).astype(int)
    hi = np.ceil(np.maximum(a, b) + half + beyond).astype(int) + 1
    x0, y0, x1, y1 = max(lo[0], 0), max(lo[1], 0), min(hi[0], w), min(hi[1], h)
    if x1 <= x0 or y1 <= y0:
        return None
    vs, us = np.mgrid[y0:y1, x0:x1]
    rel = np.stack([us.ravel(), vs.ravel()], axis=1) - a
    s, d = rel @ along, np.abs(rel @ across)
    inside = (s >= 0) & (s <= length + beyond) & (d <= half)
    us, vs, s = us.ravel()[inside], vs.ravel()[inside], s[inside]
    # Only the corridor's readings are looked at, not the whole frame's.
    zs = depth[vs, us].astype(np.float64)
    ok = valid_depth_mask(zs)
    if background is not None:
        bg = np.asarray(background)[vs, us].astype(np.float64)
        ok &= ~(valid_depth_mask(bg) & (zs > bg - config.background_margin))
    else:
        bins = np.floor(s / config.slice_px).astype(int)
        nearest = np.full(int(bins.max()) + 1 if len(bins) else 1, np.inf)
        np.minimum.at(nearest, bins[ok], zs[ok])
        ok &= zs <= nearest[bins] + config.foreground_band
    if int(ok.sum()) < config.min_points:
        return None
    points = intrinsics.deproject(np.stack([us[ok], vs[ok]], axis=1).astype(np.float64), zs[ok])
    inliers = _ransac_line(points, config)
    if inliers is None or int(inliers.sum()) < config.min_points:
        return None
    on_line = points[inliers]
    centre = on_line.mean(axis=0)
    direction = np.linalg.svd(on_line - centre)[2][0]
    if direction @ reference < 0:
        direction = -direction
    if np.degrees(np.arccos(np.clip(direction @ reference, -1.0, 1.0))) > config.max_turn_deg:
        return None
    chain = kp[list(INDEX_CHAIN)] - centre
    offset = np.linalg.norm(chain - np.outer(chain @ direction, direction), axis=1)
    if float(np.median(offset)) > config.max_offset:
        return None
    tip = centre + float(((on_line - centre) @ direction).max()) * direction
    return tip, direction


def refine_pointing_hand(
    hand: HandPose,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    background: np.ndarray | None = None,
    config: FingerAxisConfig | None = None,
) -> HandPose:
    """``hand`` with its index joints on the finger's axis (:func:`index_axis`): each joint at the axis
    point nearest its pixel's viewing ray, the tip at the axis's furthest inlier. The hand as it was when
    there is no axis to fit. Arguments as for :func:`index_axis`."""
    axis = index_axis(hand, depth, intrinsics, background, config)
    if axis is None:
        return hand
    tip, direction = axis
    keypoints = hand.keypoints_3d.copy()
    for joint in INDEX_CHAIN[:-1]:
        ray = intrinsics.deproject(hand.keypoints_2d[joint], 1.0)
        keypoints[joint] = _nearest_on_axis(tip, direction, ray / np.linalg.norm(ray))
    keypoints[INDEX_TIP] = tip
    return replace(hand, keypoints_3d=keypoints)


def _nearest_on_axis(point: np.ndarray, direction: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """The point of the line ``point + t·direction`` nearest the viewing ray through the origin along the
    unit ``ray`` (closest points of two lines)."""
    b = float(direction @ ray)
    denom = 1.0 - b * b
    if denom < 1e-9:  # the axis runs along the viewing ray: any of its points projects to the same pixel
        return point
    t = (b * float(ray @ point) - float(direction @ point)) / denom
    return point + t * direction


def _ransac_line(points: np.ndarray, config: FingerAxisConfig) -> np.ndarray | None:
    """``(n,)`` bool inliers of the 3-D line through two of ``points`` ``(n, 3)`` that has the most."""
    rng = np.random.default_rng(0)
    n = len(points)
    if n < 2:
        return None
    i, j = rng.integers(n, size=(2, config.hypotheses))
    axes = points[j] - points[i]
    norms = np.linalg.norm(axes, axis=1)
    keep = norms > 2 * config.inlier
    if not keep.any():
        return None
    i, axes = i[keep], axes[keep] / norms[keep, None]
    rel = points[None, :, :] - points[i][:, None, :]
    along = np.einsum("hnc,hc->hn", rel, axes)
    dist = np.linalg.norm(rel - along[..., None] * axes[:, None, :], axis=-1)
    votes = (dist < config.inlier).sum(axis=1)
    return dist[int(np.argmax(votes))] < config.inlier
