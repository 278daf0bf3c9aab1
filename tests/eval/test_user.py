"""The simulated person: independent of the runtime, gestures from the world's own hand placement."""

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from membank.hand import INDEX_MCP, INDEX_TIP
from pipeline.eval import user
from pipeline.eval.user import EXACT, Person, Variation, grasp_gesture, grasp_target_for, pointing_gesture
from pipeline.sim.hand_model import HandModel
from pipeline.sim.hand_placement import ranked_placements
from pipeline.sim.objects import build_object

RUNTIME = ("pipeline.decide", "pipeline.rotation", "pipeline.pointing", "pipeline.retrieval", "pipeline.transfer",
           "pipeline.candidates", "pipeline.grasp")


def _person(shoulder=(0.45, 0.55, 0.45)) -> Person:
    s = np.asarray(shoulder, float)
    return Person(HandModel(1.0), "right", s, s + np.array([0.0, -0.05, 0.28]), (0.8, 0.6, 0.5, 1.0))


def test_user_imports_nothing_of_the_runtime():
    tree = ast.parse(Path(user.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any(m and m.startswith(RUNTIME) for m in imported), imported
    # … nor through what it imports.
    code = ("import sys, pipeline.eval.user; "
            f"print([m for m in sys.modules if m.startswith({RUNTIME!r})])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_pointing_finger_aims_at_the_point_from_the_persons_side():
    person, point = _person(), np.array([0.45, 0.05, 0.06])
    kp = pointing_gesture(person, point, np.random.default_rng(0), EXACT)
    finger = (kp[INDEX_TIP] - kp[INDEX_MCP]) / np.linalg.norm(kp[INDEX_TIP] - kp[INDEX_MCP])
    miss = np.linalg.norm(np.cross(point - kp[INDEX_TIP], finger))
    assert miss < 1e-9 and (point - kp[INDEX_TIP]) @ finger > 0  # the finger's own line hits the point
    assert np.linalg.norm(kp[INDEX_TIP] - point) == pytest.approx(EXACT.point_distance[0])
    assert (kp[INDEX_TIP] - point) @ (person.shoulder - point) > 0
    # With the default variation the aim is off by a few degrees: RMS of the cone ≈ √2 · 3°.
    angles = []
    for seed in range(300):
        kp = pointing_gesture(person, point, np.random.default_rng(seed))
        f = (kp[INDEX_TIP] - kp[INDEX_MCP]) / np.linalg.norm(kp[INDEX_TIP] - kp[INDEX_MCP])
        angles.append(np.degrees(np.arccos(np.clip(f @ (point - kp[INDEX_TIP]) / np.linalg.norm(point - kp[INDEX_TIP]),
                                                   -1, 1))))
    assert 3.0 < np.sqrt(np.mean(np.square(angles))) < 6.0


def test_in_view_makes_the_person_try_another_way():
    person, point = _person(), np.array([0.45, 0.05, 0.06])
    first = pointing_gesture(person, point, np.random.default_rng(1))
    seen = []
    kp = pointing_gesture(person, point, np.random.default_rng(1), in_view=lambda k: seen.append(k) or len(seen) == 3)
    assert len(seen) == 3 and np.array_equal(kp, seen[2]) and not np.array_equal(kp, first)
    never = pointing_gesture(person, point, np.random.default_rng(1), in_view=lambda k: False)
    assert np.array_equal(never, first)  # nothing seen: the first try


def test_a_person_not_seen_from_their_side_reaches_round():
    # The camera sees only hands on the far side of the point from the person (−y): no comfortable try is
    # seen, one of the reaching-round ones is.
    person, point = _person(), np.array([0.45, 0.05, 0.06])
    far_side = lambda kp: bool(np.all(kp[:, 1] < point[1] + 0.01))  # noqa: E731
    rng = np.random.default_rng(3)
    assert not any(far_side(pointing_gesture(person, point, rng)) for _ in range(50))
    kp = pointing_gesture(person, point, np.random.default_rng(3), in_view=far_side)
    assert far_side(kp)
    finger = (kp[INDEX_TIP] - kp[INDEX_MCP]) / np.linalg.norm(kp[INDEX_TIP] - kp[INDEX_MCP])
    assert np.degrees(np.arccos(finger @ (point - kp[INDEX_TIP]) / np.linalg.norm(point - kp[INDEX_TIP]))) < 15


def test_grasp_gesture_is_the_clip_hand_placement_held_off_the_part():
    model = build_object("mug", np.random.default_rng(3))
    target = grasp_target_for(model.grasps, "handle", "hook")
    pose = np.eye(4)
    pose[:3, 3] = (0.45, 0.0, 0.002)
    person = _person()
    held = Variation(aim_deg=0.0, hold_off=(0.0, 0.0), wrist_deg=0.0, open_fraction=(0.0, 0.0), finger_deg=0.0)
    kp = grasp_gesture(person, target, pose, np.random.default_rng(4), held)
    placed = ranked_placements(person.hand, target, "right", person.shoulder, person.eye, np.random.default_rng(4),
                               object_pose=pose)[0]
    assert np.allclose(kp, placed.keypoints)  # the bank's clips place their hands the same way
    shown = grasp_gesture(person, target, pose, np.random.default_rng(4), EXACT)
    offset = shown - kp
    assert np.allclose(offset, offset[0]) and np.linalg.norm(offset[0]) == pytest.approx(EXACT.hold_off[0])
    assert offset[0] @ placed.site[:3, 2] < 0  # held back against the approach, off the part


def test_grasp_gesture_ignores_the_runtimes_rotation_mapping(monkeypatch):
    pytest.importorskip("pybullet")
    from pipeline.eval.episode import prepare_episode
    from pipeline.eval.tasks import load_tasks

    task = load_tasks()["mug.handle"]
    before = prepare_episode(task, "single", 4)
    try:
        joints = before.gestures["grasp"].joints_cam.copy()
    finally:
        before.close()
    import pipeline.decide
    import pipeline.rotation

    other = lambda kp, side="right": np.eye(3)  # noqa: E731
    monkeypatch.setattr(pipeline.rotation, "hand_rotation", other)
    monkeypatch.setattr(pipeline.decide, "hand_rotation", other)
    after = prepare_episode(task, "single", 4)
    try:
        assert np.array_equal(after.gestures["grasp"].joints_cam, joints)
    finally:
        after.close()


def test_grasp_target_for_a_part_and_type():
    model = build_object("stapler", np.random.default_rng(0))
    assert grasp_target_for(model.grasps, "base", "pinch_pad").grasp_type == "pinch_pad"
    retyped = grasp_target_for(model.grasps, "base", "power")
    assert retyped.grasp_type == "power" and retyped.part == "base"
    with pytest.raises(ValueError, match="no grasp target on its 'blade'"):
        grasp_target_for(model.grasps, "blade", "power")


def test_people_differ_in_hand_size_and_stand_beside_the_layout():
    people = [user.draw_person(np.random.default_rng(s)) for s in range(200)]
    sizes = np.array([p.hand.size for p in people])
    assert 0.03 < sizes.std() < 0.07 and sizes.min() >= 0.88 and sizes.max() <= 1.12
    assert all(p.shoulder[1] >= user.SHOULDER_Y[0] for p in people)
