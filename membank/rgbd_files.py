"""Reading the files an RGB-D camera saves: colour, depth and intrinsics (one convention for every reader).

Accepted formats:
    colour      .png / .jpg / .jpeg / .bmp / .tif (8-bit; gray and RGBA are converted to RGB)
    depth       16-bit .png in sensor units (millimetres unless ``depth_scale`` says otherwise), or .npy:
                float metres, or an integer array in sensor units
    intrinsics  .json with fx, fy, cx, cy (optionally width, height; or "K" / "camera_matrix" 3×3),
                or a 3×3 .npy / .txt camera matrix (HOI4D's intrin.npy)

Used by ``membank ingest captures`` (:mod:`membank.ingest.captures`) and the runtime's ``membank grasp``.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from membank.camera import Intrinsics, depth_from_millimetres

COLOR_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
DEFAULT_DEPTH_SCALE = 1000.0  # sensor units per metre of a 16-bit depth PNG: millimetres


class CaptureError(ValueError):
    """A capture file is missing or not in a format we read; the message names the file."""


def load_color(path: str | Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB from an image file."""
    path = _existing(path, "colour image")
    if path.suffix.lower() not in COLOR_SUFFIXES:
        raise CaptureError(f"{path}: colour image must be one of {', '.join(COLOR_SUFFIXES)}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CaptureError(f"{path}: cannot decode the colour image")
    if img.dtype != np.uint8:
        raise CaptureError(f"{path}: colour image must be 8-bit, got {img.dtype} (is this the depth image?)")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    code = {3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}.get(img.shape[2])
    if code is None:
        raise CaptureError(f"{path}: colour image has {img.shape[2]} channels")
    return cv2.cvtColor(img, code)


def load_depth(path: str | Path, depth_scale: float | None = None) -> np.ndarray:
    """``(H, W)`` float32 metres (0 = no reading) from a 16-bit PNG or a .npy.

    Args:
        depth_scale: sensor units per metre (1000 for millimetres, RealSense's default; 4000 for a
            D400 at 0.25 mm/unit). Default: 1000 for integer depth, 1 for float .npy (already metres).
    """
    path = _existing(path, "depth image")
    if depth_scale is not None and not depth_scale >= 1:
        hint = f"; did you mean {1 / depth_scale:g}?" if depth_scale and depth_scale > 0 else ""
        raise CaptureError(f"{path}: depth scale is sensor units per metre (1000 for mm), got {depth_scale}{hint}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise CaptureError(f"{path}: not a numpy depth array ({e})") from None
    elif suffix == ".png":
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise CaptureError(f"{path}: cannot decode the depth PNG")
        if raw.dtype != np.uint16:
            raise CaptureError(f"{path}: depth PNG must be 16-bit (sensor units), got {raw.dtype} {raw.shape}")
    else:
        raise CaptureError(f"{path}: depth must be a 16-bit .png or a .npy, got {suffix or 'no suffix'}")
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[..., 0]
    if raw.ndim != 2:
        raise CaptureError(f"{path}: depth must be a single-channel (H, W) image, got shape {raw.shape}")
    if np.issubdtype(raw.dtype, np.floating):
        depth = raw.astype(np.float32) / np.float32(depth_scale or 1.0)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        return depth
    if not np.issubdtype(raw.dtype, np.integer):
        raise CaptureError(f"{path}: depth array must be numeric, got {raw.dtype}")
    return depth_from_millimetres(raw, depth_scale or DEFAULT_DEPTH_SCALE)


def load_intrinsics(path: str | Path, width: int | None = None, height: int | None = None) -> Intrinsics:
    """Intrinsics from a JSON (fx, fy, cx, cy [, width, height] or a 3×3 "K") or a 3×3 .npy / .txt.

    ``width`` and ``height`` (the image's) are required when the file does not carry them, and must
    agree with it when it does.
    """
    path = _existing(path, "intrinsics")
    suffix = path.suffix.lower()
    file_size: tuple[int, int] | None = None
    try:
        if suffix == ".json":
            data = json.loads(path.read_text())
            if not isinstance(data, dict):
                raise CaptureError(f"{path}: intrinsics JSON must be an object")
            K = next((np.asarray(data[k], dtype=np.float64) for k in ("K", "camera_matrix", "intrinsic_matrix")
                      if k in data), None)
            if K is None:
                missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
                if missing:
                    raise CaptureError(f"{path}: intrinsics JSON lacks {', '.join(missing)} (or a 3×3 'K')")
                K = np.array([[data["fx"], 0.0, data["cx"]], [0.0, data["fy"], data["cy"]], [0.0, 0.0, 1.0]], float)
            if "width" in data and "height" in data:
                file_size = (int(data["width"]), int(data["height"]))
        elif suffix == ".npy":
            K = np.load(path, allow_pickle=False).astype(np.float64)
        elif suffix == ".txt":
            K = np.loadtxt(path, dtype=np.float64)
        else:
            raise CaptureError(f"{path}: intrinsics must be .json, .npy or .txt, got {suffix or 'no suffix'}")
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError, OSError, TypeError) as e:
        if isinstance(e, CaptureError):
            raise
        raise CaptureError(f"{path}: cannot read intrinsics ({e})") from None
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise CaptureError(f"{path}: camera matrix must be 3×3, got shape {K.shape}")
    if file_size is not None and width is not None and (width, height) != file_size:
        raise CaptureError(
            f"{path}: intrinsics are for {file_size[0]}×{file_size[1]} but the image is {width}×{height}"
        )
    w, h = file_size or (width, height)
    if w is None or h is None:
        raise CaptureError(f"{path}: intrinsics carry no image size; give the image's width and height")
    try:
        return Intrinsics.from_matrix(K, w, h)
    except ValueError as e:
        raise CaptureError(f"{path}: {e}") from None


def _existing(path: str | Path, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise CaptureError(f"{path}: {what} file not found")
    return path
