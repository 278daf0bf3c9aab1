"""HOI4D 2Dseg masks: Pascal-VOC palette colours ↔ label indices (exact per-pixel match, as the official parser)."""

from __future__ import annotations

import functools

import numpy as np

NUM_COLORS = 10  # the official parser matches indices 0..9


@functools.cache
def voc_colormap(n: int = 256) -> np.ndarray:
    """``(n, 3)`` uint8 Pascal-VOC colormap: index bits interleaved into the high bits of R, G, B."""
    cmap = np.zeros((n, 3), np.uint8)
    for i in range(n):
        c, r, g, b = i, 0, 0, 0
        for k in range(8):
            r |= ((c >> 0) & 1) << (7 - k)
            g |= ((c >> 1) & 1) << (7 - k)
            b |= ((c >> 2) & 1) << (7 - k)
            c >>= 3
        cmap[i] = (r, g, b)
    return cmap


def colorize(indices: np.ndarray) -> np.ndarray:
    """``(H, W)`` uint8 label indices → ``(H, W, 3)`` uint8 RGB palette image."""
    return voc_colormap()[np.asarray(indices, dtype=np.uint8)]


@functools.cache
def _channel_lut() -> np.ndarray:
    """``(1, 256, 3)`` uint8 per-channel table (R, G, B): a value's bits of the palette index, or 64 = off palette.

    The VOC colormap puts index bit 3k (+1, +2) in bit 7 − k of R (G, B); indices < 16 use only bits 7 and 6,
    so any other set bit means the colour is not a palette colour.
    """
    lut = np.zeros((1, 256, 3), np.uint8)
    for ch in range(3):
        for v in range(256):
            lut[0, v, ch] = _OFF if v & 0x3F else (((v >> 7) & 1) << ch) | (((v >> 6) & 1) << (ch + 3))
    return lut


_OFF = 64


def index_map(rgb: np.ndarray, bgr: bool = False) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB (or ``bgr=True``: as cv2 reads it) palette image → ``(H, W)`` uint8 indices;
    colours off the palette become 0."""
    import cv2

    img = np.ascontiguousarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"a 2Dseg mask must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
    lut = _channel_lut()
    bits = cv2.LUT(img, lut[:, :, ::-1].copy() if bgr else lut)
    idx = bits[..., 0] | bits[..., 1] | bits[..., 2]
    idx[idx >= NUM_COLORS] = 0
    return idx
