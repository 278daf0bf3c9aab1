"""MANO forward kinematics on a random MANO-shaped model (the real model is licensed and not available)."""

import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse
from ingest_clips import CLIP, write_drawn
from scipy.spatial.transform import Rotation

from membank.ingest import mano
from membank.ingest.contact import MiningOptions, mine_clip
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots

PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]


def _random_model(seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 0.05, (778, 3))
    jreg = rng.random((16, 778)) * (rng.random((16, 778)) < 0.02)
    jreg /= jreg.sum(axis=1, keepdims=True)
    w = rng.random((778, 16)) ** 4
    w /= w.sum(axis=1, keepdims=True)
    return {"v_template": v, "shapedirs": rng.normal(0, 1e-3, (778, 3, 10)),
            "posedirs": rng.normal(0, 1e-3, (778, 3, 135)), "J_regressor": jreg, "weights": w,
            "kintree_table": np.array([[2**32 - 1, *PARENTS[1:]], list(range(16))])}


@pytest.fixture
def model_dir(tmp_path):
    for side in ("RIGHT", "LEFT"):
        np.savez(tmp_path / f"MANO_{side}.npz", **_random_model())
    mano.load_mano.cache_clear()
    return tmp_path


def test_rest_pose_and_reordering(model_dir):
    raw = _random_model()
    joints = mano.mano_forward(mano.load_mano(str(model_dir), "right"), np.zeros(48), np.zeros(10), "right")
    assert joints.shape == (21, 3)
    rest = np.concatenate([raw["J_regressor"] @ raw["v_template"], raw["v_template"][[745, 317, 444, 556, 673]]])
    assert np.allclose(joints, rest[list(mano.REORDER)])
    assert np.allclose(joints[4], raw["v_template"][745]) and np.allclose(joints[8], raw["v_template"][317])


def test_global_rotation_is_rigid_about_the_wrist(model_dir):
    m = mano.load_mano(str(model_dir), "left")
    rest = mano.mano_forward(m, np.zeros(48), np.zeros(10), "left")
    rotvec = np.array([0.3, -1.1, 0.7])
    pose = np.zeros(48)
    pose[:3] = rotvec
    moved = mano.mano_forward(m, pose, np.zeros(10), "left")
    R = Rotation.from_rotvec(rotvec).as_matrix()
    assert np.allclose(moved, (rest - rest[0]) @ R.T + rest[0], atol=1e-9)
    trans = np.array([0.1, -0.02, 0.5])
    assert np.allclose(mano.mano_joints(model_dir, pose, np.zeros(10), trans, "left"), moved + trans)


def test_official_pickle_with_chumpy_and_sparse_arrays(tmp_path, monkeypatch):
    fake = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x

        def __getstate__(self):
            return {"x": self.x}

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    fake.Ch = Ch
    monkeypatch.setitem(sys.modules, "chumpy", types.ModuleType("chumpy"))
    monkeypatch.setitem(sys.modules, "chumpy.ch", fake)
    raw = _random_model(1)
    doc = {**raw, "shapedirs": Ch(raw["shapedirs"]), "J_regressor": scipy.sparse.csc_matrix(raw["J_regressor"])}
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(pickle.dumps(doc, protocol=2))
    monkeypatch.delitem(sys.modules, "chumpy.ch")  # loading must not need chumpy
    mano.load_mano.cache_clear()
    m = mano.load_mano(str(tmp_path), "right")
    assert np.allclose(m.shapedirs, raw["shapedirs"]) and np.allclose(m.J_regressor, raw["J_regressor"])
    (tmp_path / "MANO_LEFT.pkl").write_bytes(b"cos\nsystem\n(S'true'\ntR.")
    with pytest.raises(ValueError, match="refusing"):
        mano.load_mano(str(tmp_path), "left")
    with pytest.raises(FileNotFoundError, match="MANO_RIGHT"):
        mano.load_mano(str(tmp_path / "nowhere"), "right")


def test_ingest_uses_mano_when_given(tmp_path, model_dir):
    write_drawn(tmp_path / "ds")
    rows = mine_clip(Hoi4dClip(Hoi4dRoots.discover(tmp_path / "ds"), CLIP), MiningOptions(mano_dir=model_dir)).rows
    assert [r["keypoints_3d_source"] for r in rows] == ["mano"]
    hp = Hoi4dClip(Hoi4dRoots.discover(tmp_path / "ds"), CLIP).hand("right", rows[0]["contact_frame"])
    expect = mano.mano_joints(model_dir, hp.pose_coeff, hp.beta, hp.trans, "right")
    assert np.allclose(rows[0]["keypoints_3d"], expect, atol=1e-6)
