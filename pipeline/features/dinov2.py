"""DINOv2 features via transformers, from a local ``facebook/dinov2-base``-layout directory.

Embedding: the pooled CLS token (``pooler_output``, after the final layer norm) of the image resized
(shortest side) and centre-cropped as in ``preprocessor_config.json`` (defaults 256 → 224, ImageNet
mean/std), L2-normalised. Dense features: the last layer's patch tokens of the whole image resized (not
cropped) to ``dense_size`` × ``dense_size`` (a multiple of the patch size; DINOv2 interpolates its position
embeddings), so the patch grid covers the image uniformly.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline.features._torch import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    embed_crops,
    load_pretrained,
    read_json,
    resize_to,
    resolve_device,
    to_tensor,
)
from pipeline.features.base import DenseFeatures, ImageView, check_weights_dir

MODEL_ID = "facebook/dinov2-base"


class Dinov2Backend:
    """DINOv2 image embedder and dense matcher."""

    name = "dinov2"

    def __init__(
        self,
        weights: str | None,
        device: str = "cpu",
        batch_size: int = 16,
        dense_size: int = 448,
        mask_background: bool = False,
    ):
        root = check_weights_dir(weights, self.name, MODEL_ID, ["config.json"])
        import torch
        from transformers import Dinov2Model

        self.device = resolve_device(device)
        self.model = load_pretrained(Dinov2Model, root).to(self.device).eval()
        self.patch = int(self.model.config.patch_size)
        if dense_size % self.patch:
            raise ValueError(f"dense_size {dense_size} must be a multiple of the patch size {self.patch}")
        pre = read_json(root / "preprocessor_config.json")
        crop = pre.get("crop_size", 224)
        self.crop = int(crop["height"] if isinstance(crop, dict) else crop)
        short = pre.get("size", 256)
        self.shortest = int(short.get("shortest_edge", 256) if isinstance(short, dict) else short)
        self.mean = tuple(pre.get("image_mean", IMAGENET_MEAN))
        self.std = tuple(pre.get("image_std", IMAGENET_STD))
        self.dense_size = dense_size
        self.batch_size = batch_size
        self.mask_background = mask_background
        self.dtype = torch.float32

    def embed(self, images: Sequence[np.ndarray], masks: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
        """``(N, D)`` float32 unit CLS embeddings."""
        return embed_crops(self, images, masks, lambda x: self.model(pixel_values=x).pooler_output)

    def dense(self, view: ImageView) -> DenseFeatures:
        """Patch tokens ``(C, g, g)``, g = dense_size / patch size."""
        import torch

        x = to_tensor([resize_to(view.image, (self.dense_size, self.dense_size))], self.mean, self.std,
                      self.device, self.dtype)
        with torch.inference_mode():
            tokens = self.model(pixel_values=x).last_hidden_state[0, 1:].float().cpu().numpy()
        g = self.dense_size // self.patch
        return DenseFeatures(tokens.T.reshape(-1, g, g), view.size)

    def dense_pair(self, source: ImageView, target: ImageView) -> tuple[DenseFeatures, DenseFeatures]:
        return self.dense(source), self.dense(target)
