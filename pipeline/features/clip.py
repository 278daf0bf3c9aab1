"""CLIP image features via transformers, from a local ``openai/clip-vit-base-patch32``-layout directory.

The directory may hold a full ``CLIPModel`` (the hub layout: ``config.json`` with model_type 'clip') or a
vision tower alone (``CLIPVisionModelWithProjection`` / ``CLIPVisionModel``). The embedding is the paper's
f_CLIP: the projected pooled output (``get_image_features``), L2-normalised; a bare ``CLIPVisionModel`` has
no projection and gives its pooled output. Preprocessing follows the model's ``preprocessor_config.json``
when present (shortest side → crop size, central crop, CLIP mean/std), else CLIP's defaults.

Dense features (for the "SD → CLIP" ablation) are the last layer's patch tokens of the whole image resized
(not cropped) to the model's input size, so the patch grid covers the image uniformly.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np

from pipeline.features._torch import (
    embed_crops,
    load_pretrained,
    read_json,
    resize_to,
    resolve_device,
    to_tensor,
)
from pipeline.features.base import DenseFeatures, ImageView, check_weights_dir

MODEL_ID = "openai/clip-vit-base-patch32"
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


class ClipBackend:
    """CLIP image embedder (and patch-token dense features)."""

    name = "clip"

    def __init__(self, weights: str | None, device: str = "cpu", batch_size: int = 16, mask_background: bool = False):
        root = check_weights_dir(weights, self.name, MODEL_ID, ["config.json"])
        import torch
        from transformers import CLIPVisionConfig, CLIPVisionModel, CLIPVisionModelWithProjection

        config = json.loads((root / "config.json").read_text())
        archs = config.get("architectures") or []
        self.device = resolve_device(device)
        if config.get("model_type") == "clip":
            # A full CLIPModel: load only its vision tower and projection, with the projection size of the
            # top-level config (the vision sub-config's own default would not match the checkpoint).
            vision = CLIPVisionConfig(**{**config["vision_config"], "projection_dim": config["projection_dim"]})
            model, projected = load_pretrained(CLIPVisionModelWithProjection, root, config=vision), True
        elif "CLIPVisionModelWithProjection" in archs:
            model, projected = load_pretrained(CLIPVisionModelWithProjection, root), True
        else:
            model, projected = load_pretrained(CLIPVisionModel, root), False
        self.model = model.to(self.device).eval()
        self.projected = projected
        self.batch_size = batch_size
        self.mask_background = mask_background
        vision = self.model.config
        size = int(vision.image_size)
        pre = read_json(root / "preprocessor_config.json")
        self.mean = tuple(pre.get("image_mean", CLIP_MEAN))
        self.std = tuple(pre.get("image_std", CLIP_STD))
        crop = pre.get("crop_size", size)
        self.crop = int(crop["height"] if isinstance(crop, dict) else crop)
        short = pre.get("size", size)
        self.shortest = int(short.get("shortest_edge", size) if isinstance(short, dict) else short)
        self.patch = int(vision.patch_size)
        self.input_size = size
        self.dtype = torch.float32

    def embed(self, images: Sequence[np.ndarray], masks: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
        """``(N, D)`` float32 unit CLIP image embeddings."""

        def forward(x):
            o = self.model(pixel_values=x)
            return o.image_embeds if self.projected else o.pooler_output

        return embed_crops(self, images, masks, forward)

    def dense(self, view: ImageView) -> DenseFeatures:
        """Patch tokens ``(C, g, g)`` of the image resized to the model's input size."""
        import torch

        x = to_tensor([resize_to(view.image, (self.input_size, self.input_size))], self.mean, self.std,
                      self.device, self.dtype)
        with torch.inference_mode():
            tokens = self.model(pixel_values=x).last_hidden_state[0, 1:].float().cpu().numpy()
        g = self.input_size // self.patch
        return DenseFeatures(tokens.T.reshape(-1, g, g), view.size)

    def dense_pair(self, source: ImageView, target: ImageView) -> tuple[DenseFeatures, DenseFeatures]:
        return self.dense(source), self.dense(target)

