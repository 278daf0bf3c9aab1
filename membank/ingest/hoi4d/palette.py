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


def index_map(rgb: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB palette image → ``(H, W)`` uint8 indices; colours off the palette become 0."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"a 2Dseg mask must be (H, W, 3) RGB, got {rgb.shape}")
    code = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    cmap = voc_colormap()[:NUM_COLORS].astype(np.int32)
    palette_codes = (cmap[:, 0] << 16) | (cmap[:, 1] << 8) | cmap[:, 2]
    order = np.argsort(palette_codes)
    sorted_codes = palette_codes[order]
    pos = np.clip(np.searchsorted(sorted_codes, code), 0, NUM_COLORS - 1)
    hit = sorted_codes[pos] == code
    return np.where(hit, order[pos], 0).astype(np.uint8)
