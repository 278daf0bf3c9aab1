"""`membank grasp` end to end: synthetic clips → `membank ingest hoi4d` → bank; a rendered scene with
keypoint-file gestures → grasp.json and a rerun recording."""

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from membank.camera import depth_to_millimetres

TASK = "mug.handle"


@pytest.fixture(scope="module")
def invoke(membank_app):
    def run(*args):
        return CliRunner().invoke(membank_app, [str(a) for a in args])

    return run


@pytest.fixture(scope="module")
def bank(tmp_path_factory, invoke):
    from pipeline.sim.clips import synth_hoi4d

    root = tmp_path_factory.mktemp("grasp_bank")
    synth_hoi4d(root / "clips", clips=4, seed=11, size=(320, 180), frames=16, categories=["mug"])
    res = invoke("ingest", "hoi4d", root / "clips", "--out", root / "bank", "--workers", "1")
    assert res.exit_code == 0, res.output
    return root / "bank"


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A rendered cluttered scene (no hands in it), its intended part, and the two gestures as keypoint files."""
    from pipeline.eval.scenes import SceneConfig, build_scene
    from pipeline.eval.tasks import intended_rotation, load_tasks
    from pipeline.eval.user import EXACT, draw_person, grasp_gesture, grasp_target_for, pointing_gesture
    from pipeline.hands import write_keypoints_file
    from pipeline.observation import HandPose

    d = tmp_path_factory.mktemp("grasp_capture")
    task = load_tasks()[TASK]
    rng = np.random.default_rng(3)
    scene = build_scene(task, "clutter", rng, SceneConfig(with_robot=False))
    try:
        obs, frame = scene.observe()
        part = scene.part_mask(frame)
        obj = obs.object_masks[task.category]
        part_points = scene.part_points()
        vs, us = np.nonzero(part)
        i = len(us) // 2
        p_cam = obs.intrinsics.deproject(np.array([us[i], vs[i]], float), obs.depth[vs[i], us[i]])
        T = obs.T_base_cam
        target = T[:3, :3] @ p_cam + T[:3, 3]
        # The person's own gestures, without variation (sensing and its errors are tested in tests/eval).
        person = draw_person(rng, variation=EXACT)
        pointing_world = pointing_gesture(person, target, rng, EXACT)
        grasp_world = grasp_gesture(person, grasp_target_for(scene.target.model.grasps, task.part, task.grasp_type),
                                    scene.target.pose(), rng, EXACT)
    finally:
        scene.close()
    R = intended_rotation(task, part_points, target)
    T_cam_base = np.linalg.inv(T)

    def as_seen(joints_world):
        cam = joints_world @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
        return HandPose(obs.intrinsics.project(cam), cam, "right")

    pointing, gesture = as_seen(pointing_world), as_seen(grasp_world)
    cv2.imwrite(str(d / "color.png"), cv2.cvtColor(obs.color, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "depth.png"), depth_to_millimetres(obs.depth))
    K = obs.intrinsics
    (d / "K.json").write_text(json.dumps({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy}))
    (d / "cam.json").write_text(json.dumps({"T_base_cam": T.tolist()}))
    write_keypoints_file(d / "pointing.json", [pointing])
    write_keypoints_file(d / "gesture.json", [gesture])
    return {"dir": d, "obs": obs, "part": part, "object": obj, "target": p_cam, "R": T[:3, :3].T @ R,
            "others": [m for name, m in obs.object_masks.items() if name != task.category]}


def test_grasp_end_to_end(bank, capture, tmp_path, invoke):
    from rerun.chunk import RrdReader

    d = capture["dir"]
    out, rrd = tmp_path / "grasp.json", tmp_path / "run.rrd"
    res = invoke("grasp", "--bank", bank, "--color", d / "color.png", "--depth", d / "depth.png",
                  "--intrinsics", d / "K.json", "--pointing", d / "pointing.json", "--gesture", d / "gesture.json",
                  "--T-base-cam", d / "cam.json", "--out", out, "--rrd", rrd)
    assert res.exit_code == 0, res.output
    report = json.loads(out.read_text())
    # The pointing ray (the runtime's line through wrist and index joints, not the person's finger line)
    # lands on the intended object, near the point the person meant.
    u, v = np.rint(report["pointing"]["pixel"]).astype(int)
    assert capture["object"][v, u]
    assert np.linalg.norm(np.array(report["pointing"]["point"]) - capture["target"]) < 0.06
    # The grasp is on the pointed object: its centre lies within 3 cm of that object's surface points and
    # nearer to them than to any of the 2–5 other objects on the table.
    obs = capture["obs"]
    from membank.camera import depth_to_points

    cloud = depth_to_points(obs.depth, obs.intrinsics)
    t = np.array(report["grasp"]["t"])
    near = np.linalg.norm(cloud[capture["object"]] - t, axis=1).min()
    assert near < 0.03
    assert capture["others"]
    for other in capture["others"]:
        assert np.linalg.norm(cloud[other] - t, axis=1).min() > near
    assert report["retrieved"] and report["retrieved"][0]["triplet_id"]
    assert len(report["transferred_points"]) >= 1
    assert set(report["timings"]) >= {"load", "hands"}
    tool = np.array(report["grasp"]["tool_pose"])
    assert np.allclose(tool[:3, 2], np.array(report["grasp"]["R"])[:, 0])  # tool z = approach
    assert "tool_pose_base" in report["grasp"]
    # The other candidates, best first, for the executor to fall back on.
    assert len(report["alternatives"]) == report["candidates"] - 1
    assert report["grasp"]["graspnet_array"] not in report["alternatives"]
    entities = {chunk.entity_path for chunk in RrdReader(str(rrd)).stream()}
    assert {"/scene/camera/image", "/scene/pointing/ray", "/scene/camera/image/roi", "/retrieval/0/image",
            "/scene/camera/image/transferred", "/scene/grasp/R_h", "/scene/grasp/chosen"} <= entities


def test_grasp_errors_are_clear(bank, capture, tmp_path, invoke):
    d = capture["dir"]
    base = ["grasp", "--bank", bank, "--color", d / "color.png", "--depth", d / "depth.png",
            "--intrinsics", d / "K.json", "--gesture", d / "gesture.json", "--out", tmp_path / "g.json"]
    # A pointing hand aimed at the sky.
    hand = json.loads((d / "pointing.json").read_text())
    kp = np.array(hand["hands"][0]["keypoints_3d"])
    wrist = kp[0]
    kp = (kp - wrist) * np.array([1.0, -1.0, -1.0]) + wrist  # turn the hand 180° about x: points up, back
    hand["hands"][0]["keypoints_3d"] = kp.tolist()
    del hand["hands"][0]["keypoints_2d"]
    (tmp_path / "sky.json").write_text(json.dumps(hand))
    res = invoke(*base, "--pointing", tmp_path / "sky.json")
    assert res.exit_code == 2
    assert "hits nothing" in res.output
    assert not (tmp_path / "g.json").exists()
    res = invoke(*base, "--pointing", d / "pointing.json", "--hand-side", "left")
    assert res.exit_code == 2 and "no left hand found for the pointing gesture" in res.output
    res = invoke(*[a if a != d / "depth.png" else d / "missing.png" for a in base], "--pointing", d / "pointing.json")
    assert res.exit_code == 2 and "missing.png: depth image file not found" in res.output


def test_gesture_images_go_through_the_detector(tmp_path, monkeypatch):
    """An image argument runs the image detector on it with the scene's depth and intrinsics."""
    import pipeline.hands
    from membank.camera import Intrinsics
    from pipeline.grasp_run import GestureInputs
    from pipeline.observation import HandPose, Observation

    K = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
    scene = Observation(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 0.5, np.float32), K)
    kp = np.random.default_rng(0).normal(0, 0.03, (21, 3)) + [0, 0, 0.5]
    seen = []

    class Fake:
        name = "fake"

        def detect(self, obs):
            seen.append(obs)
            return [HandPose(K.project(kp), kp, "left", 0.4), HandPose(K.project(kp), kp, "right", 0.9)]

    monkeypatch.setattr(pipeline.hands, "make_detector", lambda name: Fake())
    image = np.full((48, 64, 3), 200, np.uint8)
    cv2.imwrite(str(tmp_path / "hand.png"), image)
    np.save(tmp_path / "hand_depth.npy", np.full((48, 64), 0.7, np.float32))
    inputs = GestureInputs(scene, "fake", None, None)
    assert inputs.hand(tmp_path / "hand.png", None, "grasp").side == "right"  # best score
    assert (seen[0].color == 200).all() and (seen[0].depth == 0.5).all()  # the image, the scene's depth
    assert inputs.hand(tmp_path / "hand.png", tmp_path / "hand_depth.npy", "grasp").score == pytest.approx(0.9)
    assert np.allclose(seen[1].depth, 0.7)
    assert GestureInputs(scene, "fake", None, "left").hand(tmp_path / "hand.png", None, "grasp").side == "left"
    cv2.imwrite(str(tmp_path / "small.png"), image[:10])
    with pytest.raises(ValueError, match="scene camera's size"):
        inputs.hand(tmp_path / "small.png", None, "pointing")


def test_grasp_direct_pose_and_options(bank, capture, tmp_path, invoke):
    d = capture["dir"]
    out = tmp_path / "direct.json"
    res = invoke("grasp", "--bank", bank, "--color", d / "color.png", "--depth", d / "depth.png",
                  "--intrinsics", d / "K.json", "--pointing", d / "pointing.json", "--gesture", d / "gesture.json",
                  "--direct", "--roi-size", "160", "--top-k", "2", "--out", out)
    assert res.exit_code == 0, res.output
    report = json.loads(out.read_text())
    assert report["candidates"] == 0
    x0, y0, x1, y1 = report["roi_box"]
    assert x1 - x0 == y1 - y0 == 160
    assert len(report["retrieved"]) == 2
    # The direct pose takes the gesture's rotation as it is; no base frame without --T-base-cam.
    assert np.allclose(np.array(report["grasp"]["R"]), np.array(report["R_h"]), atol=1e-6)
    assert "tool_pose_base" not in report["grasp"] and report["T_base_cam"] is None
    # The hands used come back in the keypoints-file format.
    from pipeline.hands import KeypointsFileDetector

    (tmp_path / "again.json").write_text(json.dumps({"hands": [report["hands"]["pointing"]]}))
    (again,) = KeypointsFileDetector(tmp_path / "again.json").detect(capture["obs"])
    assert np.allclose(again.keypoints_3d, report["hands"]["pointing"]["keypoints_3d"])


def test_transfer_radius_keeps_the_contact_near_the_pointed_point(bank, capture, tmp_path, invoke):
    from membank.camera import depth_to_points

    d = capture["dir"]
    base = ["grasp", "--bank", bank, "--color", d / "color.png", "--depth", d / "depth.png",
            "--intrinsics", d / "K.json", "--pointing", d / "pointing.json", "--gesture", d / "gesture.json",
            "--direct"]
    obs = capture["obs"]
    cloud = depth_to_points(obs.depth, obs.intrinsics, organised=True)
    for radius in ("0.006", "none"):
        out = tmp_path / f"r{radius}.json"
        res = invoke(*base, "--transfer-radius", radius, "--out", out)
        assert res.exit_code == 0, res.output
        report = json.loads(out.read_text())
        p_star = np.array(report["pointing"]["point"])
        pts = np.rint(np.array(report["transferred_points"])).astype(int)
        far = np.linalg.norm(cloud[pts[:, 1], pts[:, 0]] - p_star, axis=1).max()
        if radius == "none":
            assert report["transfer_radius"] is None
        else:
            assert report["transfer_radius"] == 0.006 and far <= 0.006 + 1e-4
    res = invoke(*base, "--transfer-radius", "wide", "--out", tmp_path / "bad.json")
    assert res.exit_code == 2 and "expected a positive radius" in " ".join(res.output.replace("│", " ").split())
    assert not (tmp_path / "bad.json").exists()
