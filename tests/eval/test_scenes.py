"""Scenes: seeded layouts, the intended part in view, clutter sizes, T_base_cam consistent with rendering."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from pipeline.eval.scenes import SceneConfig, build_scene, rebuild_scene  # noqa: E402
from pipeline.eval.tasks import load_tasks  # noqa: E402

NO_ROBOT = SceneConfig(with_robot=False)


def poses(scene):
    return np.stack([o.pose() for o in scene.objects])


def test_same_seed_same_scene_and_part_visible():
    task = load_tasks()["mug.handle"]
    a = build_scene(task, "clutter", np.random.default_rng(5), NO_ROBOT)
    b = build_scene(task, "clutter", np.random.default_rng(5), NO_ROBOT)
    try:
        assert [o.model.category for o in a.objects] == [o.model.category for o in b.objects]
        assert np.array_equal(poses(a), poses(b))
        assert 3 <= len(a.objects) <= 6 and a.objects[0].model.category == "mug"
        assert len({o.model.category for o in a.objects}) == len(a.objects)
        obs, frame = a.observe()
        assert obs.part_masks["mug/handle"].sum() >= 80
        assert np.array_equal(obs.color, b.observe()[0].color)
        # The target's centre projects inside its own mask's bounding box (T_base_cam = render camera).
        uv = obs.intrinsics.project(np.linalg.inv(obs.T_base_cam)[:3, :3] @ a.part_points().mean(0)
                                    + np.linalg.inv(obs.T_base_cam)[:3, 3])
        vs, us = np.nonzero(obs.object_masks["mug"])
        assert us.min() - 5 <= uv[0] <= us.max() + 5 and vs.min() - 5 <= uv[1] <= vs.max() + 5
    finally:
        a.close()
        b.close()


def test_single_scene_and_bad_kind():
    task = load_tasks()["hammer.handle"]
    s = build_scene(task, "single", np.random.default_rng(1), NO_ROBOT)
    try:
        assert len(s.objects) == 1 and s.target.model.category == "hammer"
    finally:
        s.close()
    with pytest.raises(ValueError, match="scene kind"):
        build_scene(task, "kitchen", np.random.default_rng(1), NO_ROBOT)


def test_rebuild_scene_gives_a_new_client_with_the_same_world_or_refuses():
    task = load_tasks()["knife.handle"]
    # A seed whose build rejected layouts before it took one: the rebuild drops only the one taken.
    a = build_scene(task, "clutter", np.random.default_rng(2), NO_ROBOT)
    try:
        assert a.tries > 1
        b = rebuild_scene(a)
        try:
            assert b.client != a.client and np.array_equal(poses(a), poses(b))
            assert [o.model for o in b.objects] == [o.model for o in a.objects] and b.tries == a.tries
            b.objects[0].set_pose(np.eye(4))  # a world an execution has used up
            c = rebuild_scene(a, reuse=b)
            assert c.client == b.client and np.array_equal(poses(a), poses(c))
        finally:
            b.close()
        moved = a.objects[1].pose()
        moved[0, 3] += 0.01
        a.objects[1].set_pose(moved)
        with pytest.raises(RuntimeError, match="differs from the original"):
            rebuild_scene(a)
    finally:
        a.close()


def test_rebuild_replays_the_build_where_rejected_layouts_changed_the_settling():
    # The evaluation's mug.handle clutter episode 1027 (default config): 3 layouts drawn, and its objects
    # settle elsewhere when the 2 rejected ones were never spawned.
    from pipeline.eval.episode import episode_rng

    task = load_tasks()["mug.handle"]
    a = build_scene(task, "clutter", episode_rng(task.name, "clutter", 1027))
    try:
        assert a.tries == 3
        with pytest.raises(RuntimeError, match="differs from the original"):
            rebuild_scene(a)
        b = rebuild_scene(a, rng=episode_rng(task.name, "clutter", 1027))
        try:
            assert b.client != a.client and np.array_equal(poses(a), poses(b))
        finally:
            b.close()
    finally:
        a.close()


def test_the_target_stands_like_any_distractor():
    from pipeline.eval.scenes import _place
    from pipeline.sim.objects import build_object

    rng = np.random.default_rng(0)
    models = [build_object(name, np.random.default_rng(i)) for i, name in enumerate(["mug", "knife", "bowl", "hammer"])]
    # Index 0 is the target: where it stands must not differ from where the others stand.
    spots = {i: [] for i in range(len(models))}
    for _ in range(400):
        poses = _place(models, rng)
        if poses is None:  # did not fit: build_scene draws again
            continue
        for i, (x, y, _) in enumerate(poses):
            spots[i].append((x, y))
    assert len(spots[0]) > 300
    centres = np.array([np.mean(spots[i], axis=0) for i in spots])
    spread = np.array([np.std(spots[i], axis=0) for i in spots])
    assert np.abs(centres - centres.mean(0)).max() < 0.02 and np.abs(spread - spread.mean(0)).max() < 0.02
