"""Affordance transfer: contact points C^S of a source crop onto the target crop (paper §III-B, DIFT's rule).

For each source point, its feature vector (bilinear, sub-pixel) is compared by cosine similarity with every
pixel of the target's feature map upsampled bilinearly to the target image size; the argmax is the target
point and the maximum cosine its confidence (Tang et al. 2023; Robo-ABC). Upsampling is done without ever
holding the ``C × H × W`` upsampled map: bilinear interpolation is linear, so the numerator is the upsampled
low-resolution dot-product map, and the per-pixel norm is accumulated over channel chunks. The result equals
"upsample, normalise, argmax" exactly.

Options: restriction of the argmax to the target object mask (given, or the one the backend estimated), and
Robo-ABC's test-time augmentation over 8 rotations/flips of the source image, keeping the variant with the
highest mean confidence.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pipeline.features.base import DenseFeatures, DenseMatcher, ImageView, resize_channels

Fuse = Literal["median", "mean", "best"]

# Channel chunk for the norm of the upsampled target map: bounds memory to H·W·chunk floats.
_NORM_CHUNK = 128


@dataclass
class TransferResult:
    """Transferred points.

    Attributes:
        points: ``(n, 2)`` float64 (u, v) in target-image pixels.
        confidence: ``(n,)`` float32 max cosine similarity of each point.
        variant: the source augmentation that won (``'identity'`` without TTA).
        restricted: whether the argmax was restricted to a target mask.
    """

    points: np.ndarray
    confidence: np.ndarray
    variant: str = "identity"
    restricted: bool = False
    extras: dict = field(default_factory=dict)

    def fused(self, how: Fuse = "median") -> np.ndarray:
        """One ``(2,)`` contact point from the n transferred ones: coordinate-wise median, mean, or most confident."""
        if how == "median":
            return np.median(self.points, axis=0)
        if how == "mean":
            return self.points.mean(axis=0)
        if how == "best":
            return self.points[int(np.argmax(self.confidence))]
        raise ValueError(f"fuse must be 'median', 'mean' or 'best', got {how!r}")


def cosine_maps(vectors: np.ndarray, target: DenseFeatures, size: tuple[int, int] | None = None) -> np.ndarray:
    """Cosine similarity of each vector with every pixel of the bilinearly upsampled target map.

    Args:
        vectors: ``(n, C)`` source feature vectors.
        target: the target's dense features.
        size: ``(W, H)`` output size, default the target image size.

    Returns:
        ``(n, H, W)`` float32 in [−1, 1].
    """
    W, H = size or target.image_size
    F = target.features
    v = np.asarray(vectors, dtype=np.float32)
    v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    dots = np.einsum("nc,chw->hwn", v, F, optimize=True)
    num = resize_channels(dots, (W, H))
    sq = np.zeros((H, W), np.float32)
    for i in range(0, F.shape[0], _NORM_CHUNK):
        up = resize_channels(F[i : i + _NORM_CHUNK].transpose(1, 2, 0), (W, H))
        sq += np.einsum("hwc,hwc->hw", up, up)
    return (num / np.maximum(np.sqrt(sq), 1e-12)[..., None]).transpose(2, 0, 1)


def _argmax_points(maps: np.ndarray, allowed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if allowed is not None:
        maps = np.where(allowed[None], maps, -np.inf)
    flat = maps.reshape(len(maps), -1)
    idx = np.argmax(flat, axis=1)
    W = maps.shape[2]
    points = np.stack([idx % W, idx // W], axis=1).astype(np.float64)
    return points, flat[np.arange(len(flat)), idx].astype(np.float32)


# The 8 source variants of Robo-ABC's test-time augmentation: (name, flip left-right first, quarter turns CCW).
TTA_VARIANTS: tuple[tuple[str, bool, int], ...] = tuple(
    (("flip+" if flip else "") + ("identity" if k == 0 else f"rot{90 * k}"), flip, k)
    for flip in (False, True)
    for k in range(4)
)


def augment(view: ImageView, points: np.ndarray, flip: bool, quarter_turns: int) -> tuple[ImageView, np.ndarray]:
    """The source view and its points under a left-right flip then ``quarter_turns`` × 90° CCW (np.rot90)."""
    arrays = {"image": view.image, "mask": view.mask, "depth": view.depth}
    pts = np.asarray(points, dtype=np.float64).copy()
    W, H = view.size
    if flip:
        arrays = {k: (None if a is None else a[:, ::-1]) for k, a in arrays.items()}
        pts[:, 0] = W - 1 - pts[:, 0]
    for _ in range(quarter_turns % 4):
        arrays = {k: (None if a is None else np.rot90(a)) for k, a in arrays.items()}
        pts = np.stack([pts[:, 1], W - 1 - pts[:, 0]], axis=1)
        W, H = H, W
    out = {k: (None if a is None else np.ascontiguousarray(a)) for k, a in arrays.items()}
    return ImageView(out["image"], out["mask"], out["depth"], view.category), pts


def transfer_points(
    source: ImageView,
    points: np.ndarray,
    target: ImageView,
    matcher: DenseMatcher,
    restrict_to_mask: bool = True,
    tta: bool = False,
    allowed: np.ndarray | None = None,
) -> TransferResult:
    """Transfer source contact points onto the target image.

    Args:
        source: the retrieved source crop I^S (with its object mask).
        points: ``(n, 2)`` source contact points C^S, (u, v) source-crop pixels.
        target: the target ROI crop I^T (mask optional: the backend may estimate one).
        matcher: a dense backend (:mod:`pipeline.features`).
        restrict_to_mask: take the argmax only inside the target object mask (if any is known).
        tta: try Robo-ABC's 8 source rotations/flips and keep the most confident.
        allowed: ``(H, W)`` bool target pixels the argmax is restricted to instead of the object mask (e.g.
            the part of it near the pointed point); the mask still drives the matcher's registration.

    Returns:
        :class:`TransferResult` in target-crop pixels.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("no source contact points to transfer")
    W, H = source.size
    outside = (pts[:, 0] < -0.5) | (pts[:, 0] > W - 0.5) | (pts[:, 1] < -0.5) | (pts[:, 1] > H - 0.5)
    if outside.any():
        raise ValueError(f"source contact points {pts[outside].tolist()} lie outside the {W}x{H} source crop")
    variants = TTA_VARIANTS if tta else TTA_VARIANTS[:1]
    best: TransferResult | None = None
    for name, flip, k in variants:
        view, vpts = augment(source, pts, flip, k)
        src_f, tgt_f = matcher.dense_pair(view, target)
        region = allowed if allowed is not None and allowed.any() else None
        if region is None and restrict_to_mask:
            mask = target.mask if target.mask is not None else tgt_f.mask
            if mask is not None and mask.any():
                region = mask
        maps = cosine_maps(src_f.sample(vpts), tgt_f)
        found, conf = _argmax_points(maps, region)
        result = TransferResult(found, conf, name, region is not None, dict(tgt_f.extras))
        if best is None or result.confidence.mean() > best.confidence.mean():
            best = result
    return best
