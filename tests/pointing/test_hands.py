import json
import socket
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from membank.camera import Intrinsics
from membank.hand import (
    BONES,
    FINGERS,
    INDEX_DIP,
    INDEX_TIP,
    MIDDLE_DIP,
    MIDDLE_TIP,
    PINKY_DIP,
    PINKY_TIP,
    RING_DIP,
    RING_TIP,
    THUMB_IP,
    THUMB_TIP,
    WRIST,
)
from pipeline.hands import KeypointsFileDetector, LiftConfig, hand_from_wilor, lift_keypoints, write_keypoints_file
from pipeline.hands.lifting import read_keypoint_depths
from pipeline.hands.wilor import wilor_keypoints_2d
from pipeline.observation import HandPose, Observation
from pipeline.testing.pointing_scenes import INTRINSICS, Scene, finger_spheres, pointing_hand, render_depth

RADIUS = 0.008


def _hand():
    d = np.array([1.0, 0.3, 0.2])
    return pointing_hand(np.array([-0.08, -0.04, 0.40]), d / np.linalg.norm(d), up=np.array([0.0, 0.0, -1.0]))


def _all_bones_spheres(kp):
    return np.concatenate([finger_spheres(kp, (WRIST, *chain)) for chain in FINGERS.values()])


def _depth(kp, occluder=None):
    scene = Scene(point=np.array([0.0, 0.0, 0.9]), normal=np.array([0.0, 0.0, -1.0]),
                  boxes=[occluder] if occluder else [])
    return render_depth(scene, _all_bones_spheres(kp), radius=RADIUS)


def _obs(depth):
    return Observation(np.zeros((*depth.shape, 3), np.uint8), depth, INTRINSICS)


@pytest.fixture(scope="module")
def hand_depth():
    kp = _hand()
    return kp, _depth(kp)


# The curled fingers' distal joints hide behind the palm in this view.
SELF_OCCLUDED = [THUMB_IP, THUMB_TIP, MIDDLE_DIP, MIDDLE_TIP, RING_DIP, RING_TIP, PINKY_DIP, PINKY_TIP]


def test_lift_without_shape_reads_the_depth(hand_depth):
    kp, depth = hand_depth
    uv = INTRINSICS.project(kp)
    lifted = lift_keypoints(uv, depth, INTRINSICS, config=LiftConfig(surface_offset=RADIUS))
    err = np.linalg.norm(lifted.keypoints_3d - kp, axis=1)
    visible = np.setdiff1d(np.arange(21), SELF_OCCLUDED)
    assert err[visible].max() < 0.004
    assert err[SELF_OCCLUDED].min() > 0.02  # they read the palm in front of them


def test_shape_fusion_repairs_self_occlusion(hand_depth):
    kp, depth = hand_depth
    rng = np.random.default_rng(1)
    # The detector's relative shape: arbitrary frame and origin, 2 mm noise.
    shape = (kp - kp.mean(0)) @ Rotation.random(random_state=2).as_matrix().T + rng.normal(0, 0.002, kp.shape)
    fused = lift_keypoints(INTRINSICS.project(kp), depth, INTRINSICS, shape, LiftConfig(surface_offset=RADIUS))
    err = np.linalg.norm(fused.keypoints_3d - kp, axis=1)
    assert not fused.measured[SELF_OCCLUDED].any()
    assert fused.measured.sum() == 21 - len(SELF_OCCLUDED)
    assert err.max() < 0.008


def test_foreground_band_keeps_a_thin_finger_off_the_background(hand_depth):
    kp, depth = hand_depth
    d = read_keypoint_depths(INTRINSICS.project(kp)[None, INDEX_TIP].repeat(21, 0), depth, LiftConfig(window=4))
    assert abs(d[0] - (kp[INDEX_TIP, 2] - RADIUS)) < 0.006


def test_occluder_in_front_of_the_fingertip(hand_depth):
    kp, _ = hand_depth
    uv = INTRINSICS.project(kp)
    # A card 6 cm in front of the index DIP and tip hides them from the camera.
    z = kp[[INDEX_DIP, INDEX_TIP], 2].min() - 0.06
    hidden = uv[[INDEX_DIP, INDEX_TIP]]
    corners = INTRINSICS.deproject(np.array([hidden.min(0) - 6, hidden.max(0) + 6]), z)
    depth = _depth(kp, (corners[0], corners[1] + [0.0, 0.0, 0.003]))
    cfg = LiftConfig(surface_offset=RADIUS)
    plain = lift_keypoints(uv, depth, INTRINSICS, config=cfg)
    assert np.linalg.norm(plain.keypoints_3d[INDEX_TIP] - kp[INDEX_TIP]) > 0.04  # reads the card
    shape = kp - kp[WRIST] + np.random.default_rng(3).normal(0, 0.002, kp.shape)
    fused = lift_keypoints(uv, depth, INTRINSICS, shape, cfg)
    assert not fused.measured[[INDEX_DIP, INDEX_TIP]].any()
    err = np.linalg.norm(fused.keypoints_3d - kp, axis=1)
    assert err[[INDEX_DIP, INDEX_TIP]].max() < 0.01
    assert err.max() < 0.01


def test_shape_alone_places_the_hand_when_there_is_no_depth():
    kp = _hand()
    uv = INTRINSICS.project(kp)
    lifted = lift_keypoints(uv, np.zeros((240, 320), np.float32), INTRINSICS, kp - kp[WRIST])
    assert not lifted.measured.any()
    assert np.abs(lifted.keypoints_3d - kp).max() < 1e-6


def test_depth_without_the_hand_keeps_the_posed_shape():
    # The depth image shows only the table 0.9 m away (captured without the hand).
    kp = _hand()
    table = np.full((240, 320), 0.9, np.float32)
    lifted = lift_keypoints(INTRINSICS.project(kp), table, INTRINSICS, kp - kp.mean(0))
    assert not lifted.measured.any()
    assert np.abs(lifted.keypoints_3d - kp).max() < 1e-6


def test_no_depth_and_no_shape_is_an_error():
    uv = INTRINSICS.project(_hand())
    with pytest.raises(ValueError, match="depth reading"):
        lift_keypoints(uv, np.zeros((240, 320), np.float32), INTRINSICS)


def test_wilor_translation_is_resolved_against_depth(hand_depth):
    kp, depth = hand_depth
    w, h = INTRINSICS.size
    f_fake = 5000 / 256 * max(w, h)
    centre = kp.mean(0)
    joints = kp - centre  # MANO joints: metric shape, orientation, no translation
    tz = f_fake / INTRINSICS.fx * centre[2]
    uv_c = INTRINSICS.project(centre)
    cam_t = np.array([(uv_c[0] - w / 2) * tz / f_fake, (uv_c[1] - h / 2) * tz / f_fake, tz])
    hand = hand_from_wilor(joints, True, _obs(depth), cam_t_full=cam_t, focal_length=f_fake,
                           lift=LiftConfig(surface_offset=RADIUS))
    assert hand.side == "right"
    assert np.linalg.norm(hand.keypoints_3d - kp, axis=1).max() < 0.015
    # The virtual camera's depth is off by more than ten times; the adapter's is metric.
    assert tz > 10 * centre[2]
    assert abs(hand.keypoints_3d[:, 2].mean() - kp[:, 2].mean()) < 0.01


def test_wilor_projection():
    joints = np.zeros((21, 3))
    joints[:, 0] = np.linspace(-0.05, 0.05, 21)
    uv = wilor_keypoints_2d(joints, np.array([0.1, 0.0, 100.0]), 6000.0, (320, 240))
    assert np.allclose(uv[:, 1], 120.0)
    assert np.allclose(uv[:, 0], 160.0 + 6000.0 * (joints[:, 0] + 0.1) / 100.0)


def test_keypoints_file_2d_3d_and_roundtrip(tmp_path, hand_depth):
    kp, depth = hand_depth
    uv = INTRINSICS.project(kp)
    path = tmp_path / "hands.json"
    path.write_text(json.dumps({"hands": [
        {"side": "left", "score": 0.5, "keypoints": uv.tolist()},
        {"side": "right", "score": 0.9, "keypoints": kp.tolist()},
    ]}))
    hands = KeypointsFileDetector(path).detect(_obs(depth))
    assert [h.side for h in hands] == ["right", "left"]  # best score first
    assert np.allclose(hands[0].keypoints_2d, uv) and np.allclose(hands[0].keypoints_3d, kp)
    visible = np.setdiff1d(np.arange(21), SELF_OCCLUDED)
    assert np.linalg.norm(hands[1].keypoints_3d - kp, axis=1)[visible].max() < 0.012  # lifted from depth
    out = write_keypoints_file(tmp_path / "again.json", hands)
    again = KeypointsFileDetector(out).detect(_obs(depth))
    assert all(np.allclose(a.keypoints_3d, b.keypoints_3d) for a, b in zip(hands, again, strict=True))


@pytest.mark.parametrize(
    ("content", "message"),
    [("{not json", "not a JSON keypoints file"),
     ('{"side": "up", "keypoints": []}', "'side' must be"),
     ('{"side": "right", "keypoints_2d": [[1, 2]]}', r"must be 21 × 2"),
     ('{"side": "right"}', "neither"),
     ('{"side": "right", "keypoints_3d": [["a", 1, 2]]}', "not a numeric array")],
)
def test_keypoints_file_errors_name_the_file(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=message) as info:
        KeypointsFileDetector(path)
    assert "bad.json" in str(info.value)


def test_missing_keypoints_file(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        KeypointsFileDetector(tmp_path / "nope.json")


def test_keypoints_file_wilor_record(tmp_path, hand_depth):
    kp, depth = hand_depth
    path = tmp_path / "wilor.json"
    path.write_text(json.dumps({"format": "wilor", "is_right": 0, "pred_keypoints_3d": (kp - kp.mean(0)).tolist(),
                                "keypoints_2d": INTRINSICS.project(kp).tolist(), "score": 0.7}))
    (hand,) = KeypointsFileDetector(path).detect(_obs(depth))
    assert hand.side == "left" and hand.score == pytest.approx(0.7)
    assert np.linalg.norm(hand.keypoints_3d - kp, axis=1).max() < 0.015


def test_mediapipe_loads_offline_and_runs(monkeypatch):
    def no_network(*args, **kwargs):
        raise OSError("network disabled in this test")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    from pipeline.hands import make_detector

    with make_detector("mediapipe", model_complexity=0) as det:
        rng = np.random.default_rng(0)
        color = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
        assert det.detect(Observation(color, np.zeros((240, 320), np.float32), INTRINSICS)) == []


def test_mediapipe_results_are_converted_and_lifted(hand_depth, monkeypatch):
    """The conversion path with a stand-in for the model's output (no image of a hand is available here)."""
    from pipeline.hands.mediapipe_backend import MediapipeHandDetector

    kp, depth = hand_depth
    w, h = INTRINSICS.size
    norm = (INTRINSICS.project(kp) + 0.5) / [w, h]
    world = kp - kp[BONES[0][0]] - [0.0, 0.0, 0.01]

    def lm(arr):
        return SimpleNamespace(landmark=[SimpleNamespace(x=a[0], y=a[1], z=a[2] if len(a) > 2 else 0.0) for a in arr])

    result = SimpleNamespace(
        multi_hand_landmarks=[lm(norm)], multi_hand_world_landmarks=[lm(world)],
        multi_handedness=[SimpleNamespace(classification=[SimpleNamespace(label="Left", score=0.8)])],
    )
    det = MediapipeHandDetector(lift=LiftConfig(surface_offset=RADIUS))
    monkeypatch.setattr(det, "_hands", SimpleNamespace(process=lambda image: result, close=lambda: None))
    (hand,) = det.detect(_obs(depth))
    assert hand.side == "right"  # MediaPipe's "Left" in an unmirrored image
    assert np.allclose(hand.keypoints_2d, INTRINSICS.project(kp))
    assert np.linalg.norm(hand.keypoints_3d - kp, axis=1).max() < 0.01
    assert hand.keypoints_3d[MIDDLE_TIP, 2] > 0.3


def test_unknown_detector():
    from pipeline.hands import make_detector

    with pytest.raises(ValueError, match="unknown hand detector"):
        make_detector("yolo")


def test_handpose_contract(hand_depth):
    kp, _ = hand_depth
    assert isinstance(HandPose(INTRINSICS.project(kp), kp, "right"), HandPose)


def test_mediapipe_finds_the_synthetic_worlds_rendered_hand():
    """MediaPipe's real landmark stage on the parametric hand rendered in PyBullet (skin-coloured capsules).

    Capsules are not skin, so this bounds the plumbing (detection → pixels → lifting against the rendered
    depth), not MediaPipe's accuracy on real hands. Handedness is not checked: capsules carry no palm/back
    cue, which is what tells a right palm from a left back.
    """
    pytest.importorskip("pybullet")
    import pybullet as p

    from pipeline.hands import make_detector
    from pipeline.sim.hand_model import HandModel
    from pipeline.sim.hand_rig import HandRig
    from pipeline.sim.render import Camera, render

    K = Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)
    client = p.connect(p.DIRECT)
    try:
        camera = Camera.look_at(K, (0.0, -0.45, 0.0), (0.0, 0.0, 0.0))
        model = HandModel()
        rig = HandRig(client, model, "right")
        wrist = np.eye(4)
        wrist[:3, :3] = Rotation.from_euler("xyz", [90, 0, 180], degrees=True).as_matrix()
        wrist[:3, 3] = [0.0, 0.0, -0.05]
        kp = model.keypoints("open_palm", wrist, "right")
        rig.set_keypoints(kp)
        frame = render(client, camera)
    finally:
        p.disconnect(client)
    color = frame.rgb.copy()
    color[frame.body < 0] = (40, 60, 90)
    with make_detector("mediapipe") as det:
        hands = det.detect(Observation(color, frame.depth, K))
    assert len(hands) == 1 and hands[0].score > 0.5
    truth = camera.to_camera(kp)
    assert np.linalg.norm(hands[0].keypoints_2d - K.project(truth), axis=1).mean() < 25
    assert np.linalg.norm(hands[0].keypoints_3d - truth, axis=1).mean() < 0.06
