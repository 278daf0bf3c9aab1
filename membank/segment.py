"""Object segmentation from depth: the parts in front of the supporting plane, the connected part at a seed.

The runtime's weight-free feature backend (``estimate_mask``), its pointing stage (``segment_objects``: the
objects a pointing ray may select) and ``membank ingest captures`` (the object in a capture's object-alone
frame when no mask is given) segment objects this one way: a plane fitted by RANSAC to inverse depth
(affine in pixels for a plane, so no intrinsics are needed), and what stands more than 1 cm in front of it.
"""

from __future__ import annotations

import cv2
import numpy as np

# A pixel is in front of the plane when it is this much nearer the camera, metres.
FRONT_MARGIN = 0.01
# RANSAC on inverse depth: hypotheses are ranked on this many pixels, the best few on all of them.
_RANKING_SAMPLE = 2048
_FINALISTS = 8


def _within_tolerance(A: np.ndarray, coefs: np.ndarray, inv: np.ndarray, tol: float) -> np.ndarray:
    """``(k,)`` how many of the ``(n, 3)`` rows ``A`` each of the ``(k, 3)`` planes predicts within ``tol`` of
    ``inv`` ``(n,)``: one residual array, updated in place (the temporaries of ``abs(A @ c.T − inv) < tol``
    took four times as long)."""
    residual = A @ coefs.T
    residual -= inv[:, None]
    np.abs(residual, out=residual)
    return np.count_nonzero(residual < tol, axis=0)


def _plane_depth(depth: np.ndarray, valid: np.ndarray, fit: np.ndarray, iterations: int) -> np.ndarray | None:
    """``(H, W)`` depth of the plane RANSAC-fitted to the inverse depth of the ``fit`` pixels, or None."""
    h, w = depth.shape
    v, u = np.nonzero(fit & valid)
    if len(u) < 20:
        return None
    inv = 1.0 / depth[v, u]
    A = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64)
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(u), size=(iterations, 3))
    systems = A[picks]
    # Pixel coordinates are integers, so a determinant is an integer: 0 exactly for collinear picks (a
    # pixel drawn twice included), which have no plane.
    solvable = np.abs(np.linalg.det(systems)) > 0.5
    if not solvable.any():
        return None
    coefs = np.linalg.solve(systems[solvable], inv[picks[solvable]][..., None])[..., 0]  # (k, 3)
    tol = np.median(inv) * 0.004  # ~4 mm at 1 m in inverse depth
    # Ranked on a fixed sample first; the few best are then counted on every pixel.
    sample = rng.choice(len(u), _RANKING_SAMPLE, replace=False) if len(u) > _RANKING_SAMPLE else slice(None)
    support = _within_tolerance(A[sample], coefs, inv[sample], tol)
    finalists = np.sort(np.argsort(-support, kind="stable")[:_FINALISTS])
    inliers = _within_tolerance(A, coefs[finalists], inv, tol)
    best = coefs[finalists[int(np.argmax(inliers))]]
    # By broadcasting a row of u and a column of v: per pixel the same sums, without (H, W) coordinate grids.
    return 1.0 / np.maximum(best[0] * np.arange(w)[None, :] + best[1] * np.arange(h)[:, None] + best[2], 1e-9)


def mask_in_front_of_plane(depth: np.ndarray, seed: np.ndarray | None = None,
                           allowed: np.ndarray | None = None) -> np.ndarray | None:
    """``(H, W)`` bool: the connected part (:func:`pick_component`) of the pixels more than 1 cm in front of
    the plane fitted to the image's border ring, or None where depth cannot say.

    ``depth`` ``(H, W)`` float metres (0 = no reading) of an object-centred view: the ring (1/12 of the
    shorter side) should see mostly the supporting surface. The plane is fitted by RANSAC on inverse depth,
    which is affine in pixels for a plane, so no intrinsics are needed. ``allowed`` ``(H, W)`` bool, if given:
    the only pixels that may be the object (the plane is fitted to every reading). None when under 30 % of the
    pixels have depth, the ring has under 20 readings, or nothing is in front.
    """
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    if valid.mean() < 0.3:
        return None
    ring = np.zeros((h, w), bool)
    b = max(2, min(h, w) // 12)
    ring[:b], ring[-b:], ring[:, :b], ring[:, -b:] = True, True, True, True
    plane = _plane_depth(depth, valid, ring, 100)
    if plane is None:
        return None
    front = valid & (depth < plane - FRONT_MARGIN)
    return pick_component(front if allowed is None else front & allowed, seed)


def segment_objects(depth: np.ndarray, min_area: int = 60, depth_jump: float = 0.015,
                    step: int = 4) -> np.ndarray:
    """``(H, W)`` int32 labels (0 = none) of the objects standing on the scene's dominant plane.

    ``depth`` ``(H, W)`` float metres (0 = no reading) of a tabletop view, in which the table is the largest
    plane. The plane is fitted to every ``step``-th pixel's reading; the pixels more than
    :data:`FRONT_MARGIN` in front of it are split into 4-connected parts wherever neighbouring readings
    differ by more than ``depth_jump`` (one object in front of another), and parts under ``min_area`` pixels
    (flying pixels, slivers) are dropped. All zeros when the depth cannot say.
    """
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    grid = np.zeros((h, w), bool)
    grid[::step, ::step] = True
    plane = _plane_depth(depth, valid, grid, 200)
    if plane is None:
        return np.zeros((h, w), np.int32)
    front = valid & (depth < plane - FRONT_MARGIN)
    cut = np.zeros((h, w), bool)
    cut[:, 1:] |= np.abs(np.diff(depth, axis=1)) > depth_jump
    cut[1:, :] |= np.abs(np.diff(depth, axis=0)) > depth_jump
    n, labels, stats, _ = cv2.connectedComponentsWithStats((front & ~cut).astype(np.uint8), connectivity=4)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    renumber = np.zeros(n, np.int32)
    renumber[keep] = np.arange(1, int(keep.sum()) + 1)
    return renumber[labels]


def pick_component(mask: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray | None:
    """``(H, W)`` bool: of the connected parts of ``mask``, the one under ``seed`` (u, v) px or, failing that,
    the nearest to it; without a seed, the largest central one. None when ``mask`` is empty."""
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    h, w = mask.shape
    if seed is not None:
        u, v = (int(round(c)) for c in np.asarray(seed, dtype=np.float64).reshape(2))
        if 0 <= v < h and 0 <= u < w and labels[v, u] > 0:
            return labels == labels[v, u]
        vs, us = np.nonzero(labels > 0)
        i = int(np.argmin((us - u) ** 2 + (vs - v) ** 2))
        return labels == labels[vs[i], us[i]]
    d = np.linalg.norm(centroids[1:] - [w / 2, h / 2], axis=1) / np.hypot(w, h)
    area = stats[1:, cv2.CC_STAT_AREA] / (h * w)
    return labels == 1 + int(np.argmax(area - d))  # big and central
