import numpy as np
import pytest

from membank.camera import Intrinsics
from pipeline.observation import HandPose, Observation

K = Intrinsics(500.0, 500.0, 32.0, 24.0, 64, 48)


def test_observation_checks_shapes():
    obs = Observation(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64)), K)
    assert obs.depth.dtype == np.float32 and obs.size == (64, 48)
    with pytest.raises(ValueError, match="colour"):
        Observation(np.zeros((48, 63, 3), np.uint8), np.zeros((48, 64)), K)
    with pytest.raises(ValueError, match="depth"):
        Observation(np.zeros((48, 64, 3), np.uint8), np.zeros((47, 64)), K)
    with pytest.raises(ValueError, match="part mask 'mug/handle'"):
        Observation(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64)), K, part_masks={"mug/handle": np.zeros(3)})


def test_handpose_validates():
    rng = np.random.default_rng(0)
    h = HandPose(rng.normal(size=(21, 2)), rng.normal(size=(21, 3)), "left", 0.5)
    assert h.keypoints_3d.shape == (21, 3)
    with pytest.raises(ValueError, match="side"):
        HandPose(rng.normal(size=(21, 2)), rng.normal(size=(21, 3)), "both")
    with pytest.raises(ValueError, match="keypoints_3d"):
        HandPose(rng.normal(size=(21, 2)), rng.normal(size=(21, 2)), "right")
