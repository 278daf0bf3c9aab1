"""Affordance transfer: contact points C^S of a source crop onto the target crop (paper §III-B, DIFT's rule).

For each source point, its feature vector (bilinear, sub-pixel) is compared by cosine similarity with every
pixel of the target's feature map upsampled bilinearly to the target image size; the argmax is the target
point and the maximum cosine its confidence (Tang et al. 2023; Robo-ABC). Upsampling is done without ever
holding the ``C × H × W`` upsampled map: bilinear upsampling is per pixel, so the upsampled vector at a pixel
is the bilinear sample of its neighbouring cells, and only the pixels the argmax may take (the restriction
region, when there is one) are evaluated. The result equals "upsample, normalise, argmax" up to float
rounding.

Options: restriction of the argmax to the target object mask (given, or the one the backend estimated), and
Robo-ABC's test-time augmentation over 8 rotations/flips of the source image, keeping the variant with the
highest mean confidence (the variants' pairs are asked for at once, :func:`pipeline.features.base.dense_pairs`,
so a backend can share the target's work between them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pipeline.features.base import DenseFeatures, DenseMatcher, ImageView, dense_pairs

Fuse = Literal["median", "mean", "best"]

# Pixels evaluated at a time: bounds the stencil arrays of a whole-image map (at most 4 × chunk × C floats).
_PIXEL_CHUNK = 16384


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


def cosine_at(vectors: np.ndarray, target: DenseFeatures, pixels: np.ndarray) -> np.ndarray:
    """Cosine similarity of each vector with the bilinearly upsampled target map at some of its pixels.

    Upsampling is linear and per pixel: the upsampled vector at a pixel is ``f = Σ_i w_i f_i`` over the 4
    cells of its stencil (:meth:`DenseFeatures.bilinear`, ``cv2.resize``'s mapping), so ``v · f = Σ_i w_i
    (v · f_i)`` and ``‖f‖² = Σ_ij w_i w_j (f_i · f_j)``. Only the cell dot products of the stencils the
    pixels use are computed (float32, as the features): the result equals "upsample the whole map,
    normalise, read the pixels" up to float rounding without the ``C × H × W`` upsampled map, and a
    :class:`~pipeline.features.base.LazyDenseFeatures` backend describes only the cells it touches.

    Args:
        vectors: ``(n, C)`` source feature vectors.
        target: the target's dense features.
        pixels: ``(P, 2)`` (u, v) target-image pixels.

    Returns:
        ``(n, P)`` float32 in [−1, 1].
    """
    v = np.asarray(vectors, dtype=np.float32)
    v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    out = np.empty((len(v), len(pixels)), np.float32)
    for i in range(0, len(pixels), _PIXEL_CHUNK):
        index, w = target.bilinear(pixels[i : i + _PIXEL_CHUNK])
        # Neighbouring pixels share stencils; a stencil is fixed by its top-left cell.
        _, first, stencil = np.unique(index[0], return_index=True, return_inverse=True)
        f = target.cells(index[:, first])  # (4, S, C) float32
        num = np.einsum("ip,ipn->np", w, (f @ v.T)[:, stencil])  # (n, p)
        sq = np.zeros(len(stencil))  # ‖f‖² per pixel from the 10 distinct corner products
        for a in range(4):
            for b in range(a, 4):
                g = np.einsum("sc,sc->s", f[a], f[b])[stencil]
                sq += (1 if a == b else 2) * w[a] * w[b] * g
        out[:, i : i + _PIXEL_CHUNK] = num / np.maximum(np.sqrt(np.maximum(sq, 0.0)), 1e-12)
    return out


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
    iw, ih = target.image_size
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    # output pixel → target-image pixel, so that sampling maps it to cells as resizing to (W, H) would
    pixels = np.stack([(uu.ravel() + 0.5) * iw / W - 0.5, (vv.ravel() + 0.5) * ih / H - 0.5], axis=1)
    return cosine_at(vectors, target, pixels).reshape(-1, H, W)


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
    augmented = [augment(source, pts, flip, k) for _, flip, k in variants]
    pairs = dense_pairs(matcher, [view for view, _ in augmented], target)
    best: TransferResult | None = None
    for (name, _, _), (_, vpts), (src_f, tgt_f) in zip(variants, augmented, pairs, strict=True):
        region = allowed if allowed is not None and allowed.any() else None
        if region is None and restrict_to_mask:
            mask = target.mask if target.mask is not None else tgt_f.mask
            if mask is not None and mask.any():
                region = mask
        # Only the pixels the argmax may take are evaluated, in row-major order so ties go as on the full map.
        v, u = np.nonzero(region) if region is not None else np.indices(target.image.shape[:2]).reshape(2, -1)
        candidates = np.stack([u, v], axis=1).astype(np.float64)
        cos = cosine_at(src_f.sample(vpts), tgt_f, candidates)
        best_at = np.argmax(cos, axis=1)
        found, conf = candidates[best_at], cos[np.arange(len(cos)), best_at]
        result = TransferResult(found, conf, name, region is not None, dict(tgt_f.extras))
        if best is None or result.confidence.mean() > best.confidence.mean():
            best = result
    return best
