"""RGB-D captures from files: colour, depth, intrinsics and camera pose, as any RGB-D camera saves them.

Colour, depth and intrinsics files are read by :mod:`membank.rgbd_files` (formats listed there; the
bank's capture ingest reads them too); the camera pose ``T_base_cam`` is a .json written by
``membank calibrate hand-eye`` ({"T_base_cam": 4×4, ...}), or a 4×4 .npy.
"""

from __future__ import annotations

from pathlib import Path

from membank.rgbd_files import CaptureError, load_color, load_depth, load_intrinsics
from pipeline.hand_eye import load_T_base_cam
from pipeline.observation import Observation

__all__ = ["CaptureError", "load_color", "load_depth", "load_intrinsics", "load_observation"]


def load_observation(
    color: str | Path,
    depth: str | Path,
    intrinsics: str | Path,
    depth_scale: float | None = None,
    T_base_cam: str | Path | None = None,
) -> Observation:
    """An :class:`Observation` from capture files (colour and depth registered, same size)."""
    rgb = load_color(color)
    d = load_depth(depth, depth_scale)
    if d.shape != rgb.shape[:2]:
        raise CaptureError(
            f"{depth}: depth is {d.shape[1]}×{d.shape[0]} but the colour image {color} is "
            f"{rgb.shape[1]}×{rgb.shape[0]}; depth must be registered to colour"
        )
    K = load_intrinsics(intrinsics, rgb.shape[1], rgb.shape[0])
    try:
        T = load_T_base_cam(T_base_cam) if T_base_cam is not None else None
    except ValueError as e:
        raise CaptureError(str(e)) from None
    return Observation(color=rgb, depth=d, intrinsics=K, T_base_cam=T)
