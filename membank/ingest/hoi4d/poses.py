"""Camera intrinsics (``intrin.npy``), camera trajectories (``3Dseg/output.log``) and object poses (``objpose``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from membank.camera import Intrinsics


class PoseFileError(ValueError):
    """An intrinsics, trajectory or object-pose file that cannot be used (names the file)."""


def read_intrinsics(path: Path, width: int, height: int) -> Intrinsics:
    """``camera_params/<camera>/intrin.npy`` (3×3 K for the full frame) → :class:`Intrinsics`."""
    try:
        K = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise PoseFileError(f"{path}: not a readable .npy array ({exc})") from exc
    if K.shape != (3, 3):
        raise PoseFileError(f"{path}: intrinsics must be 3x3, got {K.shape}")
    try:
        return Intrinsics.from_matrix(K, width, height)
    except ValueError as exc:
        raise PoseFileError(f"{path}: {exc}") from exc


def read_camera_log(path: Path) -> np.ndarray:
    """Open3D ``.log`` trajectory → ``(N, 4, 4)`` camera-to-world matrices (frame 0 is usually identity).

    Each block is a header line of three ints then four rows of the matrix. These are camera-to-world
    (Open3D's ``.extrinsic`` is their inverse); no intrinsics are taken from this file.
    """
    try:
        lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as exc:
        raise PoseFileError(f"{path}: cannot read ({exc})") from exc
    if len(lines) % 5:
        raise PoseFileError(f"{path}: {len(lines)} non-empty lines is not a whole number of 5-line pose blocks")
    poses = []
    for b in range(0, len(lines), 5):
        try:
            mat = np.array([[float(v) for v in row] for row in lines[b + 1 : b + 5]])
        except ValueError as exc:
            raise PoseFileError(f"{path}: pose block {b // 5} is not numeric ({exc})") from None
        if mat.shape != (4, 4) or not np.isfinite(mat).all():
            raise PoseFileError(f"{path}: pose block {b // 5} is not a finite 4x4 matrix")
        poses.append(mat)
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


@dataclass(frozen=True)
class ObjectPose:
    """One ``dataList`` entry of an objpose file: object → camera of that frame, ``p_cam = R p_obj + t``."""

    label: str
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) m
    dimensions: np.ndarray  # (3,) length, width, height, m

    @property
    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T


def read_objpose(path: Path) -> list[ObjectPose]:
    """An objpose json (``dataList`` or the older ``objects`` key). Keyed by file name, not ``frameId``,
    which can disagree with it. Rotation is intrinsic X-Y-Z Euler angles in radians."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PoseFileError(f"{path}: not readable JSON ({exc})") from exc
    items = doc.get("dataList", doc.get("objects")) if isinstance(doc, dict) else None
    if not isinstance(items, list):
        raise PoseFileError(f"{path}: no 'dataList' or 'objects' list")
    out = []
    for i, obj in enumerate(items):
        try:
            c, r, d = obj["center"], obj["rotation"], obj["dimensions"]
            t = np.array([c["x"], c["y"], c["z"]], float)
            R = Rotation.from_euler("XYZ", [r["x"], r["y"], r["z"]]).as_matrix()
            dims = np.array([d["length"], d["width"], d["height"]], float)
        except (KeyError, TypeError, ValueError) as exc:
            raise PoseFileError(f"{path}: object {i} lacks center/rotation/dimensions ({exc})") from None
        out.append(ObjectPose(str(obj.get("label", "")), R, t, dims))
    return out
