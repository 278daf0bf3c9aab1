"""Pinhole intrinsics and the pixel ↔ camera-frame maps.

Frame convention (the one used everywhere in membank and pipeline): OpenCV camera frame, x right, y down,
z forward, metres. Pixel coordinates (u, v) put the centre of pixel (col, row) at (col, row), as OpenCV
does. Depth images are float metres in memory (0 or non-finite = no reading); uint16 millimetres on disk
are converted with :func:`depth_from_millimetres` at the edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an image of ``width`` × ``height`` pixels (no distortion)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> Intrinsics:
        """From a 3×3 camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (skew must be 0)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"camera matrix must be 3x3, got {K.shape}")
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]) or not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
            raise ValueError(f"not a zero-skew pinhole camera matrix:\n{K}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @property
    def matrix(self) -> np.ndarray:
        """``(3, 3)`` float64 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return self.width, self.height

    def project(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame points ``(..., 3)`` metres → pixels ``(..., 2)``. Points need z > 0."""
        p = np.asarray(points, dtype=np.float64)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)

    def deproject(self, pixels: np.ndarray, depth: np.ndarray | float) -> np.ndarray:
        """Pixels ``(..., 2)`` with depth ``(...)`` metres (z, not ray length) → camera-frame points ``(..., 3)``."""
        uv = np.asarray(pixels, dtype=np.float64)
        z = np.broadcast_to(np.asarray(depth, dtype=np.float64), uv.shape[:-1])
        x = (uv[..., 0] - self.cx) / self.fx * z
        y = (uv[..., 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=-1)

    def crop(self, x0: int, y0: int, x1: int, y1: int) -> Intrinsics:
        """Intrinsics of the sub-image ``[y0:y1, x0:x1]`` (bounds may lie outside the image: padded crops)."""
        if x1 <= x0 or y1 <= y0:
            raise ValueError(f"empty crop box ({x0}, {y0}, {x1}, {y1})")
        return Intrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0, int(x1 - x0), int(y1 - y0))

    def resize(self, width: int, height: int) -> Intrinsics:
        """Intrinsics after resampling the image to ``width`` × ``height`` (as ``cv2.resize`` does).

        cv2 maps pixel edges to pixel edges, so a pixel centre u goes to (u + 0.5)·s − 0.5.
        """
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height
        )

    def pixel_grid(self) -> np.ndarray:
        """``(H, W, 2)`` float64 pixel coordinates (u, v) of every pixel centre."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return np.stack([u, v], axis=-1)


def depth_to_points(depth: np.ndarray, intrinsics: Intrinsics, organised: bool = True) -> np.ndarray:
    """Back-project a depth image.

    Args:
        depth: ``(H, W)`` float metres; 0 or non-finite means no reading.
        organised: keep the image layout.

    Returns:
        organised: ``(H, W, 3)`` float64 camera-frame points, NaN where there is no reading.
        flat: ``(M, 3)`` float64 of the valid pixels only, in row-major pixel order
        (see :func:`valid_depth_mask` for which pixels those are).
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth is {d.shape[::-1]} (W, H) but intrinsics are for {intrinsics.size}")
    valid = valid_depth_mask(d)
    z = np.where(valid, d, np.nan)
    # Intrinsics.deproject's arithmetic, with (u − cx) / fx once per column and (v − cy) / fy once per row
    # instead of per pixel, written in place: the same numbers, without the image's pixel grid or
    # image-sized temporaries.
    points = np.empty(d.shape + (3,))
    np.multiply((np.arange(d.shape[1], dtype=np.float64) - intrinsics.cx) / intrinsics.fx, z, out=points[..., 0])
    np.multiply(((np.arange(d.shape[0], dtype=np.float64) - intrinsics.cy) / intrinsics.fy)[:, None], z,
                out=points[..., 1])
    points[..., 2] = z
    return points if organised else points[valid]


def valid_depth_mask(depth: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: pixels with a finite, positive depth."""
    d = np.asarray(depth, dtype=np.float64)
    return np.isfinite(d) & (d > 0)


def depth_from_millimetres(depth_mm: np.ndarray, scale: float = 1000.0) -> np.ndarray:
    """uint16 depth image in sensor units (mm when ``scale`` = 1000) → float32 metres, 0 = no reading."""
    return (np.asarray(depth_mm).astype(np.float32) / np.float32(scale)).astype(np.float32)


def depth_to_millimetres(depth_m: np.ndarray, scale: float = 1000.0) -> np.ndarray:
    """float metres → uint16 sensor units, rounded; no reading and out-of-range values become 0."""
    d = np.asarray(depth_m, dtype=np.float64) * scale
    ok = np.isfinite(d) & (d > 0) & (d < 65535.5)
    return np.where(ok, np.rint(np.where(ok, d, 0)), 0).astype(np.uint16)
