"""Object segmentation from depth: the part in front of the supporting plane, the connected part at a seed.

The runtime's weight-free feature backend (``estimate_mask``) and ``membank ingest captures`` (the object
in a capture's object-alone frame when no mask is given) segment objects this one way.
"""

from __future__ import annotations

import cv2
import numpy as np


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
    v, u = np.nonzero(ring & valid)
    if len(u) < 20:
        return None
    inv = 1.0 / depth[v, u]
    A = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64)
    rng = np.random.default_rng(0)
    best, best_in = None, -1
    tol = np.median(inv) * 0.004  # ~4 mm at 1 m in inverse depth
    for _ in range(100):
        pick = rng.choice(len(u), 3, replace=False)
        try:
            coef = np.linalg.solve(A[pick], inv[pick])
        except np.linalg.LinAlgError:
            continue
        n_in = int((np.abs(A @ coef - inv) < tol).sum())
        if n_in > best_in:
            best, best_in = coef, n_in
    if best is None:
        return None
    vv, uu = np.mgrid[0:h, 0:w]
    plane_depth = 1.0 / np.maximum(best[0] * uu + best[1] * vv + best[2], 1e-9)
    front = valid & (depth < plane_depth - 0.01)
    return pick_component(front if allowed is None else front & allowed, seed)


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
