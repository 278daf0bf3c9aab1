"""The feature-backend protocols, and dense feature maps with their pixel mapping.

Two jobs, two protocols: an :class:`ImageEmbedder` gives one global vector per image (retrieval stage 2,
the paper's f_CLIP), a :class:`DenseMatcher` gives per-pixel features of a source/target pair for
correspondence (the paper's DIFT). A backend may do either or both.

Pixel convention (as :mod:`membank.camera`): the centre of pixel (col, row) is (u, v) = (col, row). A dense
map of ``w × h`` cells covers its image of ``W × H`` pixels uniformly (every backend resizes, never pads),
so cell centre x sits at pixel u = (x + 0.5)·W/w − 0.5, the mapping ``cv2.resize`` and
``torch.nn.functional.interpolate(align_corners=False)`` use.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import cv2
import numpy as np


@dataclass
class ImageView:
    """An image to match, with what else is known about it.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        mask: ``(H, W)`` bool object mask, or None.
        depth: ``(H, W)`` float32 metres (0 = none), or None.
        category: object category name for backends that take a prompt (DIFT), or None.
    """

    image: np.ndarray
    mask: np.ndarray | None = None
    depth: np.ndarray | None = None
    category: str | None = None

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        for name in ("mask", "depth"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != img.shape[:2]:
                raise ValueError(f"{name} is {np.shape(value)} but the image is {img.shape[:2]}")
        self.image = img
        if self.mask is not None:
            self.mask = np.asarray(self.mask).astype(bool)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return self.image.shape[1], self.image.shape[0]


@dataclass
class DenseFeatures:
    """A dense feature map ``features`` ``(C, h, w)`` float32 covering an image of ``image_size`` (W, H).

    ``mask`` is the ``(H, W)`` bool object mask the backend worked with when it had to estimate one (so the
    transfer can restrict matches to it); ``extras`` holds backend diagnostics.
    """

    features: np.ndarray
    image_size: tuple[int, int]
    mask: np.ndarray | None = None
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.features = np.ascontiguousarray(self.features, dtype=np.float32)
        if self.features.ndim != 3:
            raise ValueError(f"dense features must be (C, h, w), got {self.features.shape}")

    @property
    def grid_size(self) -> tuple[int, int]:
        """``(w, h)`` cells."""
        return self.features.shape[2], self.features.shape[1]

    def _scale(self) -> np.ndarray:
        (w, h), (W, H) = self.grid_size, self.image_size
        return np.array([w / W, h / H])

    def cell_of(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels ``(..., 2)`` (u, v) → continuous cell coordinates ``(..., 2)`` (x, y)."""
        return (np.asarray(pixels, dtype=np.float64) + 0.5) * self._scale() - 0.5

    def pixel_of(self, cells: np.ndarray) -> np.ndarray:
        """Cell coordinates ``(..., 2)`` (x, y) → pixels ``(..., 2)`` (u, v)."""
        return (np.asarray(cells, dtype=np.float64) + 0.5) / self._scale() - 0.5

    def cells(self, index: np.ndarray) -> np.ndarray:
        """Feature vectors ``(..., C)`` float32 of the cells with flat indices ``index`` (``y · w + x``)."""
        return np.moveaxis(self.features.reshape(self.features.shape[0], -1)[:, index], 0, -1)

    def bilinear(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The bilinear stencil of pixels ``(n, 2)`` (u, v) on the cells, borders clamped (as upsampling does).

        Returns:
            ``(4, n)`` int flat indices (``y · w + x``) of the top-left, top-right, bottom-left and
            bottom-right cells, a function of the top-left one; their ``(4, n)`` float64 weights.
        """
        (w, h) = self.grid_size
        xy = self.cell_of(np.asarray(pixels, dtype=np.float64).reshape(-1, 2))
        x = np.clip(xy[:, 0], 0, w - 1)
        y = np.clip(xy[:, 1], 0, h - 1)
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
        ax, ay = x - x0, y - y0
        index = np.stack([y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1])
        weights = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay])
        return index, weights

    def sample(self, pixels: np.ndarray) -> np.ndarray:
        """Bilinear feature vectors ``(n, C)`` at pixels ``(n, 2)``, borders clamped (as upsampling does).

        The value at a pixel equals that of :meth:`upsampled` there (``cv2.resize``'s INTER_LINEAR mapping),
        so a per-pixel quantity of the upsampled map can be computed at just the pixels it is needed at.
        """
        index, weights = self.bilinear(pixels)
        return np.einsum("kn,knc->nc", weights, self.cells(index)).astype(np.float32)

    def upsampled(self, size: tuple[int, int] | None = None) -> np.ndarray:
        """``(H, W, C)`` float32 map resized bilinearly to ``size`` (default: the image size)."""
        W, H = size or self.image_size
        return resize_channels(self.features.transpose(1, 2, 0), (W, H))


class LazyDenseFeatures(DenseFeatures):
    """Dense features computed cell by cell when asked for: a backend whose features are a per-cell function
    of per-cell inputs (:mod:`pipeline.features.offline`) need not describe every cell when only a few are
    sampled (the transfer samples the source at its contact points and the target where the argmax may go).

    ``describe`` maps flat cell indices ``(k,)`` (``y · w + x``, unique) to their ``(k, C)`` float32 vectors;
    :attr:`features` (the whole ``(C, h, w)`` map) is described on first access only.
    """

    def __init__(
        self,
        describe: Callable[[np.ndarray], np.ndarray],
        grid_size: tuple[int, int],
        image_size: tuple[int, int],
        mask: np.ndarray | None = None,
        extras: dict | None = None,
    ) -> None:
        self._describe = describe
        self._grid_size = grid_size
        self.image_size = image_size
        self.mask = mask
        self.extras = {} if extras is None else extras

    @property
    def grid_size(self) -> tuple[int, int]:
        """``(w, h)`` cells."""
        return self._grid_size

    @functools.cached_property
    def features(self) -> np.ndarray:  # type: ignore[override]
        """The whole ``(C, h, w)`` float32 map, every cell described (once, on first access)."""
        w, h = self._grid_size
        return np.ascontiguousarray(self._describe(np.arange(w * h)).T.reshape(-1, h, w))

    def cells(self, index: np.ndarray) -> np.ndarray:
        if "features" in self.__dict__:
            return super().cells(index)
        unique, inverse = np.unique(index, return_inverse=True)
        return self._describe(unique)[inverse.reshape(np.shape(index))]


def resize_channels(maps: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of ``(h, w, C)`` float32 to ``(H, W, C)``, any C (cv2 takes at most 512 at a time)."""
    W, H = size
    maps = np.ascontiguousarray(maps, dtype=np.float32)
    if maps.shape[2] <= 512:
        out = cv2.resize(maps, (W, H), interpolation=cv2.INTER_LINEAR)
        return out.reshape(H, W, maps.shape[2])
    return np.concatenate([resize_channels(maps[:, :, i : i + 512], size) for i in range(0, maps.shape[2], 512)], 2)


@runtime_checkable
class ImageEmbedder(Protocol):
    """A global image embedding: ``embed`` → ``(N, D)`` float32 unit rows."""

    name: str

    def embed(self, images: Sequence[np.ndarray], masks: Sequence[np.ndarray | None] | None = None) -> np.ndarray: ...


@runtime_checkable
class DenseMatcher(Protocol):
    """Dense features of a source/target pair, for nearest-neighbour correspondence.

    A backend may also offer ``dense_pairs(sources, target)``, several sources against one target at once
    (see :func:`dense_pairs`)."""

    name: str

    def dense_pair(self, source: ImageView, target: ImageView) -> tuple[DenseFeatures, DenseFeatures]: ...


def dense_pairs(
    matcher: DenseMatcher, sources: Sequence[ImageView], target: ImageView
) -> list[tuple[DenseFeatures, DenseFeatures]]:
    """``matcher.dense_pair(source, target)`` of each source, through the matcher's own ``dense_pairs`` when
    it has one (a backend that shares the target's work between sources, :mod:`pipeline.features.offline`)."""
    batched = getattr(matcher, "dense_pairs", None)
    if batched is not None:
        return list(batched(sources, target))
    return [matcher.dense_pair(source, target) for source in sources]


class WeightsNotFoundError(FileNotFoundError):
    """A model backend was asked for without usable local weights."""


def check_weights_dir(weights: str | None, backend: str, model_id: str, required: Sequence[str]):
    """The local weights directory of a model backend, or a :class:`WeightsNotFoundError` saying what to get.

    Args:
        weights: the directory the user passed (``--weights``), or None.
        backend: backend name ('clip', 'dift', 'dinov2').
        model_id: the Hugging Face repository whose layout the directory must have.
        required: files that must exist under it (relative paths).
    """
    from pathlib import Path

    hint = (
        f"The {backend!r} backend loads {model_id} from a local directory (no downloads at run time). On a "
        f"machine with internet run `hf download {model_id} --local-dir DIR` (or `huggingface-cli download ...`), "
        f"copy DIR here and pass `--weights DIR`; or use the weight-free `offline` backend."
    )
    if not weights:
        raise WeightsNotFoundError(f"no weights given for the {backend!r} backend. {hint}")
    root = Path(weights).expanduser()
    if not root.is_dir():
        raise WeightsNotFoundError(f"weights directory {root} does not exist. {hint}")
    missing = [r for r in required if not (root / r).exists()]
    if missing:
        raise WeightsNotFoundError(f"{root} is not a {model_id} directory: missing {', '.join(missing)}. {hint}")
    return root
