"""Shared pieces of the torch model backends: device choice, image → tensor, batching."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import cv2
import numpy as np

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def resolve_device(device: str):
    """``torch.device`` for ``device`` ('cpu', 'cuda', 'cuda:1', 'mps'), or a clear error if it is not there."""
    import torch

    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} was asked for but torch sees no CUDA GPU; use --device cpu")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device {device!r} was asked for but MPS is not available; use --device cpu")
    return dev


def resize_to(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``(H, W, 3)`` uint8 to ``size`` (W, H): area when shrinking, bicubic when enlarging."""
    W, H = size
    shrink = image.shape[1] > W or image.shape[0] > H
    return cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)


def resize_shortest_and_centre_crop(image: np.ndarray, shortest: int, crop: int) -> np.ndarray:
    """CLIP/DINOv2-style preprocessing geometry: shortest side to ``shortest``, then a central ``crop`` square."""
    h, w = image.shape[:2]
    s = shortest / min(h, w)
    img = resize_to(image, (max(crop, round(w * s)), max(crop, round(h * s))))
    h, w = img.shape[:2]
    y0, x0 = (h - crop) // 2, (w - crop) // 2
    return img[y0 : y0 + crop, x0 : x0 + crop]


def to_tensor(images: Sequence[np.ndarray], mean: Sequence[float], std: Sequence[float], device, dtype):
    """``(N, 3, H, W)`` normalised tensor from same-sized uint8 RGB images."""
    import torch

    x = np.stack(images).astype(np.float32) / 255.0
    x = (x - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return torch.from_numpy(x).permute(0, 3, 1, 2).to(device=device, dtype=dtype)


def batches(n: int, size: int) -> Iterator[slice]:
    for i in range(0, n, max(1, size)):
        yield slice(i, min(n, i + size))


def whiten_background(image: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """The crop with everything outside the mask set to white (RAM's ``masked_img``)."""
    if mask is None:
        return image
    out = image.copy()
    out[~np.asarray(mask, bool)] = 255
    return out


def unit_rows(x: np.ndarray) -> np.ndarray:
    return (x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def embed_crops(
    backend, images: Sequence[np.ndarray], masks: Sequence[np.ndarray | None] | None, forward
) -> np.ndarray:
    """``(N, D)`` float32 unit embeddings of crops through a ViT image encoder (CLIP, DINOv2).

    ``backend`` supplies the preprocessing (``mask_background``, ``shortest``, ``crop``, ``mean``, ``std``,
    ``device``, ``dtype``, ``batch_size``); ``forward`` maps a ``(B, 3, crop, crop)`` tensor to ``(B, D)``.
    """
    import torch

    masks = list(masks) if masks is not None and backend.mask_background else [None] * len(images)
    prepared = [
        resize_shortest_and_centre_crop(whiten_background(np.asarray(img), m), backend.shortest, backend.crop)
        for img, m in zip(images, masks, strict=True)
    ]
    out = []
    with torch.inference_mode():
        for b in batches(len(prepared), backend.batch_size):
            x = to_tensor(prepared[b], backend.mean, backend.std, backend.device, backend.dtype)
            out.append(forward(x).float().cpu().numpy())
    return unit_rows(np.concatenate(out)) if out else np.zeros((0, 0), np.float32)


def read_json(path) -> dict:
    """A JSON file as a dict, or {} when it does not exist."""
    import json

    return json.loads(path.read_text()) if path.exists() else {}


def load_error(root, exc: Exception):
    """The :class:`WeightsNotFoundError` for a weights directory that exists but could not be loaded."""
    from pipeline.features.base import WeightsNotFoundError

    return WeightsNotFoundError(
        f"could not load model weights from {root}: {exc}. Point --weights at a complete local copy "
        "(config files plus model.safetensors or pytorch_model.bin)."
    )


def load_pretrained(cls, root, subfolder: str | None = None, **kwargs):
    """``cls.from_pretrained`` that refuses partial loads: missing or mis-sized weights are an error.

    transformers and diffusers otherwise re-initialise such weights at random with only a log line, which
    would turn a wrong ``--weights`` directory into silently meaningless features.
    """
    import logging

    where = f"{root}/{subfolder}" if subfolder else str(root)
    names = ("transformers", "diffusers")
    levels = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.ERROR)
    try:
        if subfolder:
            kwargs["subfolder"] = subfolder
        model, info = cls.from_pretrained(root, output_loading_info=True, **kwargs)
    except (OSError, ValueError, RuntimeError) as exc:  # transformers raises RuntimeError on size mismatches
        raise load_error(where, exc) from exc
    finally:
        for n, level in levels.items():
            logging.getLogger(n).setLevel(level)
    bad = list(info.get("missing_keys") or []) + [str(k) for k in info.get("mismatched_keys") or []]
    if bad:
        raise load_error(where, ValueError(f"{len(bad)} weights missing or of the wrong shape, e.g. {bad[:3]}"))
    return model
