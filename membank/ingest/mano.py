"""Optional MANO forward kinematics for HOI4D hand pickles (``membank ingest hoi4d --mano DIR``).

MANO is licensed and never shipped: the user points ``--mano`` at a folder holding ``MANO_RIGHT`` and
``MANO_LEFT`` as ``.pkl`` (the official files; chumpy arrays inside are read as plain arrays, chumpy is
not needed) or ``.npz`` (keys ``v_template``, ``shapedirs``, ``posedirs``, ``J_regressor``, ``weights``,
``kintree_table``).

What this computes is what HOI4D's README recipe does with manopth
(``ManoLayer(use_pca=False, flat_hand_mean=True, side=…)``, ``joints / 1000 + trans``): shape blend,
joint regression, pose blend, rotations about the rest-pose joints along the kinematic tree, linear
blend skinning for the five fingertip vertices (right ``745, 317, 444, 556, 673``; left ``…, 445, …``),
and manopth's reordering into the 21-joint order of :mod:`membank.hand`. Output is metres, camera frame.

Honesty note: this was tested only against a random MANO-shaped model (consistency, rest pose, rigid
global rotation), not against the real MANO files, which cannot be used here.
"""

from __future__ import annotations

import functools
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

TIP_VERTICES = {"right": (745, 317, 444, 556, 673), "left": (745, 317, 445, 556, 673)}
# manopth's order of [16 kinematic joints, 5 tips] → wrist, thumb 1-4, index 1-4, middle, ring, pinky
REORDER = (0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20)
NUM_KINEMATIC = 16


@dataclass(frozen=True)
class ManoModel:
    v_template: np.ndarray  # (V, 3) m
    shapedirs: np.ndarray  # (V, 3, 10)
    posedirs: np.ndarray  # (V, 3, 135)
    J_regressor: np.ndarray  # (16, V) dense
    weights: np.ndarray  # (V, 16)
    parents: np.ndarray  # (16,) parent index, -1 for the root


class _ChumpyArray:
    """Stands in for chumpy's ``Ch`` while unpickling: keeps the array it wraps."""

    def __setstate__(self, state):
        self.array = np.asarray(state.get("x", state.get("a")) if isinstance(state, dict) else state)


class _ModelUnpickler(pickle.Unpickler):
    """Reads MANO's pickle: numpy, scipy.sparse matrices, and chumpy arrays as plain arrays; nothing else."""

    def find_class(self, module: str, name: str):
        if module.startswith("chumpy"):
            return _ChumpyArray
        if (module, name) == ("_codecs", "encode"):
            from membank.ingest.hoi4d.pickles import latin1_encode

            return latin1_encode
        if module.split(".")[0] in ("numpy", "scipy") and (
            module.startswith(("numpy.core", "numpy._core", "scipy.sparse")) or module == "numpy"
        ):
            import importlib

            return getattr(importlib.import_module(module), name)
        raise pickle.UnpicklingError(f"MANO model file refers to {module}.{name}; refusing to load it")


def _dense(value) -> np.ndarray:
    if isinstance(value, _ChumpyArray):
        return np.asarray(value.array, dtype=np.float64)
    if hasattr(value, "toarray"):
        return np.asarray(value.toarray(), dtype=np.float64)
    return np.asarray(value, dtype=np.float64)


@functools.cache
def load_mano(folder: str | Path, side: str) -> ManoModel:
    """``MANO_RIGHT`` / ``MANO_LEFT`` from ``folder`` (.npz or .pkl); a clear error when missing or malformed."""
    base = Path(folder)
    stem = f"MANO_{side.upper()}"
    path = next((base / f"{stem}{ext}" for ext in (".npz", ".pkl") if (base / f"{stem}{ext}").is_file()), None)
    if path is None:
        raise FileNotFoundError(f"--mano {base}: no {stem}.pkl or {stem}.npz (download MANO from mano.is.tue.mpg.de)")
    try:
        if path.suffix == ".npz":
            raw = dict(np.load(path, allow_pickle=False))
        else:
            with open(path, "rb") as fh:
                raw = _ModelUnpickler(fh, encoding="latin1").load()
    except (OSError, ValueError, pickle.UnpicklingError, EOFError) as exc:
        raise ValueError(f"{path}: not a readable MANO model ({exc})") from exc
    try:
        v = _dense(raw["v_template"])
        model = ManoModel(
            v_template=v,
            shapedirs=_dense(raw["shapedirs"]).reshape(len(v), 3, -1),
            posedirs=_dense(raw["posedirs"]).reshape(len(v), 3, -1),
            J_regressor=_dense(raw["J_regressor"]),
            weights=_dense(raw["weights"]),
            parents=np.asarray(_dense(raw["kintree_table"])[0], dtype=np.int64),
        )
    except KeyError as exc:
        raise ValueError(f"{path}: MANO model lacks {exc}") from None
    p = model.parents.copy()
    p[0] = -1
    if model.J_regressor.shape[0] != NUM_KINEMATIC or model.weights.shape[1] != NUM_KINEMATIC:
        raise ValueError(f"{path}: expected 16 joints, got J_regressor {model.J_regressor.shape}")
    return ManoModel(model.v_template, model.shapedirs, model.posedirs, model.J_regressor, model.weights, p)


def mano_forward(model: ManoModel, pose: np.ndarray, beta: np.ndarray, side: str) -> np.ndarray:
    """``(21, 3)`` joints in metres relative to MANO's origin (add ``trans`` for the camera frame).

    Args:
        pose: ``(48,)`` axis-angle, 3 global + 45 joints (full pose, flat-hand mean).
        beta: ``(10,)`` shape.
    """
    pose = np.asarray(pose, float).reshape(NUM_KINEMATIC, 3)
    beta = np.asarray(beta, float).reshape(-1)
    n_beta = min(len(beta), model.shapedirs.shape[2])
    v_shaped = model.v_template + model.shapedirs[:, :, :n_beta] @ beta[:n_beta]
    J = model.J_regressor @ v_shaped
    R = Rotation.from_rotvec(pose).as_matrix()
    pose_feature = (R[1:] - np.eye(3)).reshape(-1)
    v_posed = v_shaped + model.posedirs @ pose_feature
    G = np.zeros((NUM_KINEMATIC, 4, 4))
    for i in range(NUM_KINEMATIC):
        local = np.eye(4)
        local[:3, :3] = R[i]
        parent = model.parents[i]
        local[:3, 3] = J[i] - (J[parent] if parent >= 0 else 0.0)
        G[i] = local if parent < 0 else G[parent] @ local
    joints = G[:, :3, 3]
    # skinning transforms: move each joint's rest position to the origin first
    A = G.copy()
    A[:, :3, 3] -= np.einsum("nij,nj->ni", G[:, :3, :3], J)
    tips = list(TIP_VERTICES[side])
    T = np.einsum("vk,kij->vij", model.weights[tips], A)
    tip_pos = np.einsum("vij,vj->vi", T[:, :3, :3], v_posed[tips]) + T[:, :3, 3]
    return np.concatenate([joints, tip_pos])[list(REORDER)]


def mano_joints(folder: str | Path, pose: np.ndarray, beta: np.ndarray, trans: np.ndarray, side: str) -> np.ndarray:
    """Camera-frame ``(21, 3)`` joints of a HOI4D hand pickle (metres): MANO joints + ``trans``."""
    return mano_forward(load_mano(str(folder), side), pose, beta, side) + np.asarray(trans, float).reshape(1, 3)
