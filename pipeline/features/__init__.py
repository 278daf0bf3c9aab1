"""Image embeddings and dense correspondence features, behind two protocols (see :mod:`.base`).

Backends (``name`` → what it gives):

- ``offline``: no weights; embedding + dense (:mod:`.offline`). The default.
- ``clip``: transformers CLIP vision tower, ``openai/clip-vit-base-patch32`` layout; embedding (the paper's
  f_CLIP) + dense patch tokens (:mod:`.clip`).
- ``dift``: diffusers Stable Diffusion 2.1 layout, DIFT features (t = 261, up-block 1, ensemble, 768 px);
  dense only (:mod:`.dift`).
- ``dinov2``: transformers DINOv2, ``facebook/dinov2-base`` layout; embedding (CLS) + dense patch tokens
  (:mod:`.dinov2`).

Model backends load from a local directory (``weights``) and import torch/transformers/diffusers only
when built.
"""

from __future__ import annotations

from pipeline.features.base import (
    DenseFeatures,
    DenseMatcher,
    ImageEmbedder,
    ImageView,
    WeightsNotFoundError,
    check_weights_dir,
)

EMBEDDERS = ("offline", "clip", "dinov2")
MATCHERS = ("offline", "clip", "dift", "dinov2")

__all__ = [
    "EMBEDDERS",
    "MATCHERS",
    "DenseFeatures",
    "DenseMatcher",
    "ImageEmbedder",
    "ImageView",
    "WeightsNotFoundError",
    "check_weights_dir",
    "load_backend",
    "load_embedder",
    "load_matcher",
]


def load_backend(name: str, weights: str | None = None, device: str = "cpu", **options):
    """Build the backend called ``name`` (see the module docs); ``options`` go to its constructor."""
    if name == "offline":
        from pipeline.features.offline import OfflineBackend

        return OfflineBackend(**options)
    if name == "clip":
        from pipeline.features.clip import ClipBackend

        return ClipBackend(weights, device=device, **options)
    if name == "dift":
        from pipeline.features.dift import DiftBackend

        return DiftBackend(weights, device=device, **options)
    if name == "dinov2":
        from pipeline.features.dinov2 import Dinov2Backend

        return Dinov2Backend(weights, device=device, **options)
    raise ValueError(f"unknown feature backend {name!r}; choose from {', '.join(MATCHERS)}")


def load_embedder(name: str, weights: str | None = None, device: str = "cpu", **options) -> ImageEmbedder:
    """A global image embedder (retrieval stage 2)."""
    if name not in EMBEDDERS:
        raise ValueError(f"{name!r} gives no global image embedding; choose from {', '.join(EMBEDDERS)}")
    return load_backend(name, weights, device, **options)


def load_matcher(name: str, weights: str | None = None, device: str = "cpu", **options) -> DenseMatcher:
    """A dense correspondence backend (affordance transfer)."""
    if name not in MATCHERS:
        raise ValueError(f"{name!r} gives no dense features; choose from {', '.join(MATCHERS)}")
    return load_backend(name, weights, device, **options)
