"""Pointing gesture → target region (paper §III-A).

The index finger's keypoints are fitted with a RANSAC 3D line whose origin is the wrist (projected onto
the line), giving the ray ``r(t) = o + t·d``. The object pointed at is the one the ray passes closest to,
as an angle seen from the fingertip (cone selection: "spotlight" selection, Liang & Green, JDCAD 1994;
aperture selection, Forsberg et al., UIST 1996), among the objects standing on the table
(:func:`membank.segment.segment_objects`) within ``cone_deg`` of the ray; its point nearest the ray is the
target ``p*`` with pixel ``u*``. Where no object is that close, the first depth-map surface within ε of the
ray beyond the fingertip is ``p*`` (the paper's ray–scene intersection). A square region of interest
centred on ``u*`` is the target crop ``I^T`` the rest of the runtime works on.

Why a cone and not the ray's first hit: a sensed pointing ray is off by several degrees (the person's aim,
Mayer et al., CHI 2018, plus the detector's and the lifting's error, about 6° median in the evaluation's
sensed gestures) and it starts where the lifted hand is, a few centimetres off; a handle or a cap is 2–3
cm across, so the exact first hit lands on the table beside the object, or on nothing, in half of the
evaluation's cluttered episodes, where the nearest object in angle is the one meant in 9 of 10.

Why the wrist is the origin but not a point of the fit: in a relaxed pointing hand the wrist lies 1–2 cm
off the index finger's line (the finger flexes a little at its MCP joint), and a line forced through it
tilts the ray by several degrees. The direction is the finger's own; the wrist only fixes where the ray
starts, so a wrist keypoint that is an outlier cannot turn the ray.

Frames: camera frame (OpenCV, metres); pixels (u, v) as in :mod:`membank.camera`.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import numpy as np

from membank.camera import Intrinsics, depth_to_points
from membank.hand import INDEX_DIP, INDEX_MCP, INDEX_PIP, INDEX_TIP, JOINT_NAMES, WRIST
from membank.segment import segment_objects
from pipeline.observation import HandPose, Observation

# Proximal first, tip last: the chain order fixes the ray's sign (towards the tip).
POINTING_JOINTS: tuple[int, ...] = (INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP)


class PointingError(ValueError):
    """The pointing gesture does not define a target: no hand, a degenerate finger, or a ray that hits nothing."""


@dataclass(frozen=True)
class PointingConfig:
    """Knobs of :func:`locate_target` (metres unless said otherwise).

    Attributes:
        joints: keypoints fitted by the line, proximal → distal.
        origin_joint: the ray starts at this keypoint's projection onto the line (None: at the most
            proximal inlier).
        origin_tolerance: the origin joint votes for a line that passes this close to it (it is not
            on the finger's line, but within a few centimetres of it in a pointing hand).
        inlier_threshold: a keypoint further than this from a RANSAC line is an outlier.
        min_inliers: fewer inliers than this means the finger is too bent (or too noisy) to point.
        min_length: the inliers' extent along the ray; shorter means the finger is too short to aim.
            Sensed index joints lie 1–4 cm off the finger's line (detector noise lifted by the depth), so
            two joints spanning 3 cm, with the wrist voting, are enough; a finger turned away from the hand
            is still refused by ``max_bend_deg``. On the evaluation's ``dev`` cluttered episodes (seeds
            0–19) 3 joints and 4 cm refused 17 of 258 sensed gestures; 2 and 3 cm refuse 5, and the other
            12 point at the intended object.
        max_bend_deg: the finger's line may turn at most this far from the hand's own direction (origin
            joint → the finger); more means a curled finger whose distal joints happen to line up.
        epsilon: ε of the paper: depth points closer than this to the ray are hits.
        near_margin: hits closer than this beyond the fingertip are ignored (the finger's own surface).
        distal_bone: length allowed for each distal joint rejected as an outlier when placing the fingertip.
        max_range: hits further than this from the fingertip are ignored (outside the workspace).
        min_hits: a surface needs this many hits within ε along the ray (one flying pixel is not a surface).
        cone_deg: an object (a segment standing on the table) within this angle of the ray, seen from the
            fingertip, can be the one pointed at; 0 turns cone selection off (first hit only).
        cone_tie_deg: objects within this angle of the closest one tie, and the nearest along the ray wins
            (the ray meets it first). Both were chosen on the evaluation's ``dev`` episodes (seeds 0–11).
        roi_size: side of the square ROI in pixels; None = derived from ``roi_extent`` at the target's depth.
        roi_extent: side of the ROI in metres at the target depth, used when ``roi_size`` is None.
    """

    joints: tuple[int, ...] = POINTING_JOINTS
    origin_joint: int | None = WRIST
    origin_tolerance: float = 0.03
    inlier_threshold: float = 0.012
    min_inliers: int = 2
    min_length: float = 0.03
    max_bend_deg: float = 60.0
    epsilon: float = 0.01
    near_margin: float = 0.02
    distal_bone: float = 0.03
    max_range: float = 2.0
    min_hits: int = 3
    cone_deg: float = 25.0
    cone_tie_deg: float = 1.0
    roi_size: int | None = None
    roi_extent: float = 0.30

    def __post_init__(self) -> None:
        if len(self.joints) < 2 or not 2 <= self.min_inliers <= len(self.joints):
            raise ValueError(f"need ≥ 2 joints and 2 ≤ min_inliers ≤ {len(self.joints)}, got {self}")
        if self.roi_size is not None and self.roi_size < 8:
            raise ValueError(f"roi_size must be at least 8 pixels, got {self.roi_size}")


@dataclass
class PointingResult:
    """Where a pointing gesture points.

    Attributes:
        pixel: ``(2,)`` float u* in the observation image.
        point: ``(3,)`` p*, camera frame, metres (a depth-map point).
        origin: ``(3,)`` ray origin (the wrist projected onto the fitted line), camera frame.
        direction: ``(3,)`` unit ray direction, towards the fingertip and beyond.
        inliers: ``(n,)`` bool over ``config.joints``: which keypoints the line kept.
        roi_box: ``(x0, y0, x1, y1)`` int square crop box in image pixels (may extend past the image).
        roi_intrinsics: intrinsics of the crop ``image[y0:y1, x0:x1]`` (padded where it leaves the image).
        distance: ``t`` of p* along the ray from the origin, metres.
        selected_by: 'cone' (the object nearest the ray) or 'ray' (the first surface hit).
        object_mask: ``(H, W)`` bool the selected object in the observation ('cone'), else None.
    """

    pixel: np.ndarray
    point: np.ndarray
    origin: np.ndarray
    direction: np.ndarray
    inliers: np.ndarray
    roi_box: tuple[int, int, int, int]
    roi_intrinsics: Intrinsics
    distance: float
    selected_by: Literal["cone", "ray"] = "ray"
    object_mask: np.ndarray | None = None


def locate_target(
    pointing: HandPose | None, observation: Observation, config: PointingConfig | None = None
) -> PointingResult:
    """Target region of a pointing gesture: ray fit, depth-map intersection, ROI.

    Raises:
        PointingError: no hand; a finger too short or too bent to define a direction; no object within the
            cone and a ray that hits no surface within ``config.max_range`` of the fingertip.
    """
    config = config or PointingConfig()
    if pointing is None:
        raise PointingError("no pointing hand: the detector found no hand in the pointing image")
    origin, direction, inliers = fit_pointing_ray(pointing.keypoints_3d, config)
    # Where the finger ends: its furthest inlier, plus a bone's allowance for each distal joint that was
    # an outlier (the real fingertip is still there in the depth map, even if its keypoint is not).
    t_last = float(((pointing.keypoints_3d[list(config.joints)][inliers] - origin) @ direction).max())
    missing_distal = len(inliers) - 1 - int(np.nonzero(inliers)[0].max())
    t_tip = t_last + missing_distal * config.distal_bone
    selected = select_object(origin + t_tip * direction, direction, observation, config)
    if selected is not None:
        point, t_beyond, object_mask = selected
        distance, selected_by = t_tip + t_beyond, "cone"
    else:
        point, distance = intersect_depth(origin, direction, observation, t_tip, config)
        object_mask, selected_by = None, "ray"
    pixel = observation.intrinsics.project(point)
    roi_box = roi_box_at(pixel, point[2], observation.intrinsics, config)
    return PointingResult(
        pixel=pixel,
        point=point,
        origin=origin,
        direction=direction,
        inliers=inliers,
        roi_box=roi_box,
        roi_intrinsics=observation.intrinsics.crop(*roi_box),
        distance=distance,
        selected_by=selected_by,
        object_mask=object_mask,
    )


def fit_pointing_ray(
    keypoints_3d: np.ndarray, config: PointingConfig | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RANSAC line through the pointing joints.

    Every pair of joints is a hypothesis (with four joints that is all six, so the search is exhaustive).
    A hypothesis scores one vote per joint within ``inlier_threshold`` of it, plus one when the origin
    joint (the wrist) lies within ``origin_tolerance``: three of the four index joints sit within 4–5 cm
    of the tip, so a wild MCP keypoint can line up with them, but such a line then misses the wrist by
    several centimetres. Ties go to the smaller sum of squared residuals (each over its tolerance), as in
    MSAC. The winning inliers are refitted by least squares (principal axis); the wrist only votes.

    Args:
        keypoints_3d: ``(21, 3)`` camera frame, metres.

    Returns:
        origin ``(3,)`` (``config.origin_joint`` projected onto the line), direction ``(3,)`` unit,
        pointing from the proximal towards the distal joints, and inliers ``(n,)`` bool over ``config.joints``.

    Raises:
        PointingError: too few joints on one line or a line turned away from the hand (finger bent),
            or inliers spanning less than ``config.min_length`` (finger too short or folded).
    """
    config = config or PointingConfig()
    keypoints_3d = np.asarray(keypoints_3d, dtype=np.float64)
    pts = keypoints_3d[list(config.joints)]
    if not np.isfinite(pts).all():
        raise PointingError("pointing keypoints are not finite")
    anchor = None if config.origin_joint is None else keypoints_3d[config.origin_joint]
    best: tuple[tuple[int, float], np.ndarray] | None = None
    for i, j in combinations(range(len(pts)), 2):
        axis = pts[j] - pts[i]
        norm = np.linalg.norm(axis)
        if norm < 1e-6:
            continue
        dist = _line_distance(pts, pts[i], axis / norm)
        mask = dist < config.inlier_threshold
        votes, cost = int(mask.sum()), float(np.sum((dist[mask] / config.inlier_threshold) ** 2))
        if anchor is not None:
            d_anchor = float(_line_distance(anchor[None], pts[i], axis / norm)[0])
            if d_anchor < config.origin_tolerance:
                votes, cost = votes + 1, cost + (d_anchor / config.origin_tolerance) ** 2
        key = (votes, -cost)
        if best is None or key > best[0]:
            best = (key, mask)
    if best is None or int(best[1].sum()) < config.min_inliers:
        found = 0 if best is None else int(best[1].sum())
        raise PointingError(
            f"finger too bent to point: only {found} of {len(pts)} pointing keypoints lie on one line "
            f"(within {config.inlier_threshold * 100:.1f} cm; need {config.min_inliers})"
        )
    inliers = best[1]
    on_line = pts[inliers]
    centre = on_line.mean(axis=0)
    direction = np.linalg.svd(on_line - centre)[2][0]
    order = np.nonzero(inliers)[0]
    # Chain order fixes the sign: the distal inlier lies further along the ray than the proximal one.
    if (on_line[-1] - on_line[0]) @ direction < 0:
        direction = -direction
    t = (on_line - centre) @ direction
    length = float(t.max() - t.min())
    if length < config.min_length:
        names = ", ".join(JOINT_NAMES[config.joints[k]] for k in order)
        raise PointingError(
            f"finger too short to point: inliers ({names}) span {length * 100:.1f} cm "
            f"< {config.min_length * 100:.1f} cm"
        )
    if anchor is None:
        return centre + t[0] * direction, direction, inliers
    reach = centre - anchor
    bend = np.degrees(np.arccos(np.clip(reach @ direction / max(np.linalg.norm(reach), 1e-9), -1.0, 1.0)))
    if bend > config.max_bend_deg:
        raise PointingError(
            f"finger too bent to point: its line turns {bend:.0f}° away from the hand's direction "
            f"({JOINT_NAMES[config.origin_joint]} → finger; at most {config.max_bend_deg:.0f}°)"
        )
    return centre + ((anchor - centre) @ direction) * direction, direction, inliers


def select_object(
    tip: np.ndarray, direction: np.ndarray, observation: Observation, config: PointingConfig | None = None
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """The object the ray from ``tip`` ``(3,)`` along ``direction`` ``(3,)`` passes closest to, by angle.

    Every object standing on the table (:func:`membank.segment.segment_objects`) is scored by its smallest
    angle to the ray as seen from the fingertip, over its points between ``near_margin`` and ``max_range``
    ahead. Of those within ``cone_deg``, the closest wins; objects within ``cone_tie_deg`` of it tie and the
    nearest along the ray wins.

    Returns:
        p* ``(3,)`` (the object's point nearest the ray, camera frame, metres), its ``t`` beyond the
        fingertip, and the object's ``(H, W)`` bool mask; None when no object is within the cone.
    """
    config = config or PointingConfig()
    if config.cone_deg <= 0:
        return None
    labels = segment_objects(observation.depth)
    if not labels.any():
        return None
    # Only the objects' pixels can be selected: the rays' geometry is computed for those alone.
    vs, us = np.nonzero(labels)
    lab = labels[vs, us]
    z = observation.depth[vs, us].astype(np.float64)
    points = observation.intrinsics.deproject(np.stack([us, vs], axis=1).astype(np.float64), z)
    rel = points - tip
    t = rel @ direction
    perp = np.linalg.norm(rel - t[:, None] * direction, axis=-1)
    ahead = (t > config.near_margin) & (t < config.max_range)
    angle = np.where(ahead, np.degrees(np.arctan2(perp, np.maximum(t, 1e-9))), np.inf)
    ids = np.arange(1, int(labels.max()) + 1)
    # Per object, its smallest angle and the first pixel (raster order) that has it.
    order = np.lexsort((np.arange(len(angle)), angle, lab))
    first = np.searchsorted(lab[order], ids)
    at = order[np.minimum(first, len(order) - 1)]
    best = np.where((first < len(order)) & (lab[at] == ids), angle[at], np.inf)
    if not np.isfinite(best).any() or best.min() > config.cone_deg:
        return None
    tied = [k for k in range(len(ids)) if best[k] <= min(best.min() + config.cone_tie_deg, config.cone_deg)]
    k = min(tied, key=lambda i: t[at[i]])
    return points[at[k]].astype(np.float64), float(t[at[k]]), labels == ids[k]


def intersect_depth(
    origin: np.ndarray, direction: np.ndarray, observation: Observation, t_start: float,
    config: PointingConfig | None = None,
) -> tuple[np.ndarray, float]:
    """First depth-map surface the ray meets beyond ``t_start`` (the fingertip's ``t``).

    Hits are depth points within ε of the ray with ``t`` in ``[t_start + near_margin, t_start + max_range]``.
    Sorted along the ray, hits split into surfaces wherever consecutive ``t`` differ by more than ε; the
    first surface with ``config.min_hits`` hits is the one pointed at, and its hit nearest the ray is p*
    (on a dense depth map that is within about a pixel's footprint of the exact ray–surface crossing).

    Returns:
        p* ``(3,)`` camera frame metres, and its ``t`` along the ray.

    Raises:
        PointingError: when no surface is hit.
    """
    config = config or PointingConfig()
    points = depth_to_points(observation.depth, observation.intrinsics, organised=False)
    rel = points - origin
    t = rel @ direction
    lo, hi = t_start + config.near_margin, t_start + config.max_range
    window = (t > lo) & (t < hi)
    dist = np.linalg.norm(rel[window] - np.outer(t[window], direction), axis=1)
    near = dist < config.epsilon
    hits, hit_t, hit_d = points[window][near], t[window][near], dist[near]
    if len(hits) >= config.min_hits:
        order = np.argsort(hit_t, kind="stable")
        hits, hit_t, hit_d = hits[order], hit_t[order], hit_d[order]
        breaks = np.nonzero(np.diff(hit_t) > config.epsilon)[0] + 1
        for group in np.split(np.arange(len(hits)), breaks):
            if len(group) >= config.min_hits:
                k = group[np.argmin(hit_d[group])]
                return hits[k], float(hit_t[k])
    raise PointingError(
        f"the pointing ray hits nothing: no surface within ε = {config.epsilon * 100:.1f} cm of the ray "
        f"between {config.near_margin:.2f} m and {config.max_range:.2f} m beyond the fingertip "
        f"({len(points)} depth points checked, {len(hits)} near the ray)"
    )


def roi_box_at(
    pixel: np.ndarray, depth: float, intrinsics: Intrinsics, config: PointingConfig | None = None
) -> tuple[int, int, int, int]:
    """Square crop box ``(x0, y0, x1, y1)`` centred on ``pixel``; may extend past the image."""
    config = config or PointingConfig()
    if config.roi_size is not None:
        side = config.roi_size
    else:
        side = max(8, round(config.roi_extent * 0.5 * (intrinsics.fx + intrinsics.fy) / max(depth, 1e-3)))
    x0 = round(float(pixel[0]) - side / 2)
    y0 = round(float(pixel[1]) - side / 2)
    return x0, y0, x0 + side, y0 + side


def crop_with_padding(image: np.ndarray, box: tuple[int, int, int, int], fill: int | float = 0) -> np.ndarray:
    """``image[y0:y1, x0:x1]`` for a box that may leave the image; the outside is ``fill``.

    Args:
        image: ``(H, W)`` or ``(H, W, C)``.
    """
    x0, y0, x1, y1 = box
    h, w = image.shape[:2]
    out = np.full((y1 - y0, x1 - x0, *image.shape[2:]), fill, dtype=image.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def _line_distance(points: np.ndarray, anchor: np.ndarray, unit: np.ndarray) -> np.ndarray:
    rel = points - anchor
    return np.linalg.norm(rel - np.outer(rel @ unit, unit), axis=1)
