"""Sensed gestures: hands rendered into the episode camera's frames, detected in 2-D, lifted by the runtime."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from pipeline.eval import sensing  # noqa: E402
from pipeline.eval.episode import prepare_episode  # noqa: E402
from pipeline.eval.sensing import DetectorNoise, GestureFrame, detect, visible_joints  # noqa: E402
from pipeline.eval.tasks import load_tasks  # noqa: E402


@pytest.fixture(scope="module")
def prep():
    p = prepare_episode(load_tasks()["hammer.handle"], "clutter", 2)
    yield p
    p.close()


def test_gesture_frames_show_the_hands_and_the_scene_frame_does_not(prep):
    K = prep.observation.intrinsics
    for name, g in prep.gestures.items():
        assert g.hand_mask.sum() > 800, name
        uv = np.rint(K.project(g.joints_cam)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < K.width) & (uv[:, 1] >= 0) & (uv[:, 1] < K.height)
        # The rendered hand is where the person's joints are …
        assert g.hand_mask[uv[inside, 1], uv[inside, 0]].mean() > 0.6, name
        # … and it is in the gesture frame only: the frame the runtime crops from has the scene alone.
        changed = np.abs(g.frame.depth - prep.observation.depth) > 1e-6
        assert changed[g.hand_mask].mean() > 0.95 and not changed[~g.hand_mask].any(), name
        assert 0 < g.visible.sum() < 21  # a hand hides some of its own joints


def test_runtime_keypoints_come_from_2d_detections_lifted_with_depth(prep, monkeypatch):
    calls = []
    real = sensing.lift_keypoints

    def spy(keypoints_2d, depth, intrinsics, relative_3d=None, config=None):
        calls.append((keypoints_2d.copy(), depth))
        return real(keypoints_2d, depth, intrinsics, relative_3d=relative_3d, config=config)

    monkeypatch.setattr(sensing, "lift_keypoints", spy)
    g = prep.gestures["pointing"]
    sensed = sensing.sense(g, prep.observation.intrinsics, np.random.default_rng(0))
    assert len(calls) == 1 and calls[0][1] is g.frame.depth
    assert np.array_equal(sensed.pose.keypoints_2d, calls[0][0])
    true_uv = prep.observation.intrinsics.project(g.joints_cam)
    assert 0.5 < np.linalg.norm(sensed.keypoints_2d - true_uv, axis=1).mean() < 40  # detector error, in px
    err = sensed.error_3d(g.joints_cam)
    assert 0.002 < err < 0.08  # lifted, not handed over
    assert prep.pointing.pose is not None and prep.gesture_errors()["pointing"] > 0


def test_the_pointing_hand_is_sensed_with_its_finger_on_the_depth_axis(prep, monkeypatch):
    from membank.hand import INDEX_DIP, INDEX_MCP, INDEX_PIP, INDEX_TIP

    calls = []
    real = sensing.refine_pointing_hand

    def spy(hand, depth, intrinsics, background=None, config=None):
        calls.append((depth, background))
        return real(hand, depth, intrinsics, background, config)

    monkeypatch.setattr(sensing, "refine_pointing_hand", spy)
    g = prep.gestures["pointing"]
    K = prep.observation.intrinsics
    plain = sensing.sense(g, K, np.random.default_rng(0))
    refined = sensing.sense_pointing(g, K, np.random.default_rng(0), prep.observation.depth)
    # The runtime's own refinement, on the gesture frame with the scene frame as its background …
    assert len(calls) == 1 and calls[0][0] is g.frame.depth and calls[0][1] is prep.observation.depth
    # … of the same detection (the draw of the detector's error is not changed by it).
    assert np.array_equal(refined.keypoints_2d, plain.keypoints_2d)
    chain = refined.pose.keypoints_3d[[INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP]]
    centred = chain - chain.mean(0)
    assert np.linalg.svd(centred, compute_uv=False)[1] < 1e-6  # the index joints lie on one line
    assert not np.allclose(chain, plain.pose.keypoints_3d[[INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP]])
    # The episode's own pointing hand is sensed this way.
    episode_chain = prep.pointing.pose.keypoints_3d[[INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP]]
    assert np.linalg.svd(episode_chain - episode_chain.mean(0), compute_uv=False)[1] < 1e-6


def test_detector_noise_is_larger_for_hidden_joints_and_needs_the_hand_in_view(prep):
    g = prep.gestures["grasp"]
    K = prep.observation.intrinsics
    uv = K.project(g.joints_cam)
    box = float((uv.max(0) - uv.min(0)).max())
    errs = {True: [], False: []}
    for seed in range(200):
        kp2d, shape = detect(g, K, np.random.default_rng(seed))
        for vis in (True, False):
            errs[vis].append(np.abs(kp2d - uv)[g.visible == vis].ravel())
    noise = DetectorNoise()
    for vis, sigma in ((True, noise.visible), (False, noise.occluded)):
        e = np.concatenate(errs[vis])
        assert np.sqrt(np.mean(e**2)) == pytest.approx(sigma * box, rel=0.1)
    away = GestureFrame(g.frame, g.hand_mask, g.joints_cam + np.array([5.0, 0.0, 0.0]), g.visible, "right")
    assert detect(away, K, np.random.default_rng(0)) is None
    assert "outside the camera's view" in sensing.sense(away, K, np.random.default_rng(0)).why


def test_visible_joints_reads_the_hand_mask_and_depth():
    depth = np.full((10, 10), 0.5)
    hand = np.zeros((10, 10), bool)
    hand[2:5, 2:5] = True
    uv = np.array([[3, 3], [3, 3], [8, 8], [20, 3]], float)
    z = np.array([0.51, 0.60, 0.51, 0.5])  # on the hand; behind the hand surface; not hand; outside
    assert visible_joints(uv, z, depth, hand).tolist() == [True, False, False, False]
