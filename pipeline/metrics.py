"""How episodes are scored: Distance To Mask (DTM), success rate (SR), and their confidence intervals.

DTM follows Robo-ABC's evaluation (its repository's ``Correspondence/eval.py:
nearest_distance_to_mask_contour``), which the GAT-Grasp paper uses for its Table II:

1. the ground truth is a grayscale heatmap (0–255); a binary part mask is the special case 0/255;
2. binarise with ``mask > threshold``; when that is empty, use ``mask == mask.max()``;
3. contours by ``cv2.findContours(RETR_TREE, CHAIN_APPROX_SIMPLE)``;
4. the point is *inside* when an odd number of contours contain it strictly (``pointPolygonTest == 1``),
   so a point in a hole of the mask is outside; inside gives 0;
5. otherwise the distance is the smallest ``|pointPolygonTest(measureDist=True)|`` over the contours,
   divided by the image diagonal ``√(H² + W²)``.

The point is clamped as Robo-ABC clamps it, ``x ≤ W − 1`` and ``y ≤ H − 1`` (no lower clamp: a negative
coordinate stays outside and is measured from there). The reported DTM is the value at threshold 122
(Robo-ABC's ``mask_threshold`` default); its "success" is DTM == 0.

Intervals: success rates get the Wilson score interval (good coverage at small n and at rates near 0 or
1, where the normal approximation fails); mean DTM and differences between paired methods get a seeded
percentile bootstrap, because DTM is bounded, skewed and has a point mass at 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy.stats import norm

DTM_THRESHOLD = 122
DTM_THRESHOLDS: tuple[int, ...] = tuple(range(0, 241, 30))


def _as_heatmap(mask: np.ndarray) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.size == 0:
        raise ValueError(f"DTM needs a non-empty (H, W) mask or heatmap, got shape {mask.shape}")
    if mask.dtype == bool:
        return mask.astype(np.uint8) * 255
    return mask


def _binarise(heatmap: np.ndarray, threshold: float) -> np.ndarray:
    binary = heatmap > threshold
    if not binary.any():
        binary = heatmap == heatmap.max()
    return binary.astype(np.uint8)


def _clamped(point: Sequence[float], shape: tuple[int, int]) -> tuple[float, float]:
    x, y = (float(c) for c in point)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"DTM needs a finite (u, v) point, got {tuple(point)}")
    h, w = shape
    return min(x, w - 1.0), min(y, h - 1.0)


def distance_to_mask(mask: np.ndarray, point: Sequence[float], threshold: float = DTM_THRESHOLD) -> float:
    """Robo-ABC's DTM of one predicted point against one ground-truth mask.

    Args:
        mask: ``(H, W)`` bool mask, or uint8/float heatmap in 0–255 (values ``> threshold`` are the part).
        point: ``(u, v)`` pixel of the prediction in the same image (x right, y down).
        threshold: binarisation threshold of the heatmap.

    Returns:
        0.0 when the point is inside the part (odd contour parity), else the distance to the nearest contour
        over the image diagonal, in [0, 1].
    """
    heatmap = _as_heatmap(mask)
    binary = _binarise(heatmap, threshold)
    x, y = _clamped(point, binary.shape)
    contours, _ = cv2.findContours(binary, cv2.RETR_TREE, cv2.CHAIN_APPROX_SIMPLE)
    containing = sum(1 for c in contours if cv2.pointPolygonTest(c, (x, y), False) == 1)
    if containing % 2 == 1:
        return 0.0
    nearest = min(abs(cv2.pointPolygonTest(c, (x, y), True)) for c in contours)
    h, w = binary.shape
    return float(nearest / math.hypot(h, w))


def dtm_curve(mask: np.ndarray, point: Sequence[float], thresholds: Sequence[float] = DTM_THRESHOLDS) -> np.ndarray:
    """DTM at each heatmap threshold (Robo-ABC's distance curve): ``(len(thresholds),)`` float64."""
    return np.array([distance_to_mask(mask, point, t) for t in thresholds], dtype=np.float64)


def mask_value(mask: np.ndarray, point: Sequence[float]) -> float:
    """The raw ground-truth value under the (clamped, floored) point: Robo-ABC's NSS value (0–255)."""
    heatmap = _as_heatmap(mask)
    x, y = _clamped(point, heatmap.shape)
    return float(heatmap[max(int(y), 0), max(int(x), 0)])


@dataclass(frozen=True)
class Rate:
    """A success rate with its 95% (or chosen) Wilson interval."""

    successes: int
    n: int
    rate: float
    low: float
    high: float

    def as_dict(self) -> dict:
        return asdict(self)

    def __str__(self) -> str:
        if self.n == 0:
            return "– (n=0)"
        return f"{100 * self.rate:.1f}% [{100 * self.low:.1f}, {100 * self.high:.1f}] (n={self.n})"


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n``; ``(0, 1)`` when n = 0."""
    if not 0 <= successes <= n:
        raise ValueError(f"need 0 ≤ successes ≤ n, got {successes}/{n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n == 0:
        return 0.0, 1.0
    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At k = 0 and k = n the bound is exactly 0 or 1; say so rather than leave rounding residue.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def success_rate(outcomes: Sequence[bool], confidence: float = 0.95) -> Rate:
    """SR of a list of episode outcomes, with its Wilson interval."""
    k, n = int(np.count_nonzero(outcomes)), len(outcomes)
    low, high = wilson_interval(k, n, confidence)
    return Rate(k, n, k / n if n else float("nan"), low, high)


@dataclass(frozen=True)
class Mean:
    """A mean with a percentile-bootstrap interval."""

    n: int
    mean: float
    low: float
    high: float

    def as_dict(self) -> dict:
        return asdict(self)

    def __str__(self) -> str:
        if self.n == 0:
            return "– (n=0)"
        return f"{self.mean:.3f} [{self.low:.3f}, {self.high:.3f}] (n={self.n})"


def bootstrap_mean(
    values: Sequence[float], confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> Mean:
    """Mean of ``values`` (NaNs dropped) with a seeded percentile-bootstrap interval."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Mean(0, float("nan"), float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    alpha = (1 - confidence) / 2
    low, high = np.quantile(means, [alpha, 1 - alpha])
    return Mean(int(x.size), float(x.mean()), float(low), float(high))


def paired_difference(
    a: Sequence[float], b: Sequence[float], confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> Mean:
    """Mean of ``a − b`` over paired episodes (same scene, seed and task) with a bootstrap interval.

    For success outcomes (0/1) this is the SR difference; an interval that excludes 0 says the gap is not
    the noise of which episodes happened to be drawn. Pairs with a NaN on either side are dropped.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired samples must have the same length, got {a.shape} and {b.shape}")
    return bootstrap_mean(a - b, confidence, resamples, seed)
