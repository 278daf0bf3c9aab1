from dataclasses import replace

import numpy as np
import pytest

from pipeline.candidates import CandidateConfig, candidates_from_graspnet, generate_candidates, nms
from pipeline.grasp import Grasp, grasps_to_array, orientation_distance
from pipeline.observation import Observation
from pipeline.robot.execute import execute_grasp
from pipeline.robot.sim import SimSR3

from .conftest import CAMERA, T_WORLD_CAM, render

# Small enough for a shared 2-core machine; the defaults sample 4–8× more.
FAST = CandidateConfig(num_seeds=16, num_angles=6, approach_tilts=(0.0, 30.0), approach_azimuths=4,
                       depths=(0.02, 0.035), max_candidates=20)


def observe(scene, body=None):
    rgb, depth, seg = render(scene.client, CAMERA, T_WORLD_CAM)
    return Observation(rgb, depth, CAMERA, T_base_cam=T_WORLD_CAM), (seg == body if body is not None else None)


def to_base(points_cam):
    return np.asarray(points_cam) @ T_WORLD_CAM[:3, :3].T + T_WORLD_CAM[:3, 3]


@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_candidates_on_a_primitive_include_one_that_lifts_it(scene, shape):
    if shape == "box":
        body = scene.box([0.45, 0.02, 0.04], [0.025, 0.035, 0.04], yaw=0.4)
    else:
        body = scene.cylinder([0.45, 0.0, 0.05], 0.03, 0.10)
    scene.settle(60)
    obs, mask = observe(scene, body)
    grasps = generate_candidates(obs, FAST, object_mask=mask)
    assert grasps
    scores = [g.score for g in grasps]
    assert scores == sorted(scores, reverse=True)
    assert all(0 < g.width <= 0.12 for g in grasps)
    centre = np.asarray(scene.p.getBasePositionAndOrientation(body, physicsClientId=scene.client)[0])
    assert np.all(np.linalg.norm(to_base([g.t for g in grasps]) - centre, axis=1) < 0.1)
    robot = SimSR3(scene.client)
    state = scene.p.saveState(physicsClientId=scene.client)
    outcomes = []
    for g in grasps[:3]:
        robot.restore(state)
        outcomes.append(execute_grasp(robot, robot.gripper, g, T_WORLD_CAM,
                                      object_height=lambda: scene.height(body)).outcome)
        if outcomes[-1] == "success":
            break
    assert "success" in outcomes, outcomes


def test_the_object_mask_keeps_seeds_on_the_target_and_the_rest_as_obstacles(scene):
    a = scene.box([0.45, -0.08, 0.04], [0.02, 0.03, 0.04])
    b = scene.cylinder([0.45, 0.08, 0.05], 0.03, 0.10)
    scene.settle(30)
    obs, mask = observe(scene, b)
    grasps = generate_candidates(obs, FAST, object_mask=mask)
    assert grasps
    centres = to_base([g.t for g in grasps])
    assert np.all(np.linalg.norm(centres[:, :2] - [0.45, 0.08], axis=1) < 0.06)
    box_y = scene.p.getBasePositionAndOrientation(a, physicsClientId=scene.client)[0][1]
    assert np.all(np.abs(centres[:, 1] - box_y) > 0.08)


def test_gaussian_attention_pulls_candidates_to_the_contact_point(scene):
    scene.box([0.45, 0.0, 0.03], [0.02, 0.10, 0.03])  # a long bar along base y
    scene.settle(30)
    obs, _ = observe(scene)
    end = np.linalg.inv(T_WORLD_CAM) @ [0.45, 0.08, 0.06, 1.0]
    grasps = generate_candidates(obs, FAST, attention_center=end[:3], attention_sigma=0.02)
    assert grasps
    assert np.linalg.norm(to_base(grasps[0].t) - [0.45, 0.08, 0.06]) < 0.04
    assert grasps[0].extras["terms"]["attention"] > 0.1


def test_the_point_nearest_the_attention_centre_is_always_a_seed(scene, monkeypatch):
    import pipeline.candidates as candidates

    scene.box([0.45, 0.0, 0.03], [0.02, 0.10, 0.03])
    scene.settle(30)
    obs, _ = observe(scene)
    seeds = []
    evaluate = candidates._evaluate_seed
    monkeypatch.setattr(candidates, "_evaluate_seed", lambda *a: seeds.append(a[5]) or evaluate(*a))
    end = (np.linalg.inv(T_WORLD_CAM) @ [0.45, 0.08, 0.06, 1.0])[:3]
    for n in (1, 4):
        seeds.clear()
        generate_candidates(obs, replace(FAST, num_seeds=n), attention_center=end, attention_sigma=0.02)
        assert len(seeds) == n
        cloud = candidates.build_scene_cloud(candidates.depth_to_points(obs.depth, obs.intrinsics).reshape(-1, 3),
                                             FAST, obs.T_base_cam)
        on_target = cloud.points[cloud.target]
        np.testing.assert_array_equal(seeds[0], on_target[np.argmin(np.linalg.norm(on_target - end, axis=1))])
    # A single point to seed from is that seed, whatever the budget.
    one = np.zeros(len(cloud.points), bool)
    one[np.flatnonzero(cloud.target)[0]] = True
    seeds.clear()
    candidates.candidates_from_cloud(replace(cloud, target=one), FAST, attention_center=end, attention_sigma=0.02)
    assert len(seeds) == 1 and np.array_equal(seeds[0], cloud.points[one][0])


@pytest.mark.parametrize("rejected", [(), (1, 3)])
def test_the_reach_screen_keeps_the_best_reachable_and_screens_the_rest_only_when_needed(scene, monkeypatch,
                                                                                          rejected):
    import pipeline.candidates as candidates

    body = scene.box([0.45, 0.0, 0.03], [0.02, 0.10, 0.03])
    scene.settle(30)
    obs, mask = observe(scene, body)
    pool = generate_candidates(obs, replace(FAST, check_reach=False, max_candidates=10), object_mask=mask)
    assert len(pool) == 10
    out_of_reach = {tuple(pool[i].t) for i in rejected}
    screened = []

    def reachable(t, R, depth, T_base_cam, back, lift):
        screened.append(len(t))
        return np.array([tuple(ti) not in out_of_reach for ti in t])

    monkeypatch.setattr(candidates, "_reachable", reachable)
    got = generate_candidates(obs, replace(FAST, max_candidates=5, reach_pool=2), object_mask=mask)
    want = [g for g in pool if tuple(g.t) not in out_of_reach][:5]
    assert [tuple(g.t) for g in got] == [tuple(g.t) for g in want]
    assert screened == ([5, 5] if rejected else [5])


def test_an_empty_table_gives_no_candidates(scene):
    obs, _ = observe(scene)
    assert generate_candidates(obs, FAST) == []


def test_a_depth_image_without_readings_is_a_clear_error():
    obs = Observation(np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8),
                      np.zeros((CAMERA.height, CAMERA.width), np.float32), CAMERA)
    with pytest.raises(ValueError, match="no depth points"):
        generate_candidates(obs, FAST)


def _grasp(t, yaw, score, width=0.05):
    """Approach along camera +z, closing axis turned by ``yaw`` about it."""
    a = np.array([0.0, 0.0, 1.0])
    y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return Grasp(t=t, R=np.column_stack([a, y, np.cross(a, y)]), width=width, score=score)


def test_nms_keeps_the_best_and_drops_near_duplicates():
    g = [
        _grasp([0, 0, 0.5], 0.0, 0.9),
        _grasp([0.01, 0, 0.5], 0.1, 0.8),  # 1 cm, 6°: duplicate of the first
        _grasp([0.01, 0, 0.5], np.pi / 2, 0.7),  # same place, 90° turned: kept
        _grasp([0.2, 0, 0.5], 0.0, 0.6),  # far away: kept
        _grasp([0.0, 0, 0.5], np.pi + 0.05, 0.5),  # the first's 180° twin: duplicate
    ]
    kept = nms(g, 0.03, 30.0)
    assert [k.score for k in kept] == [0.9, 0.7, 0.6]
    for i in range(len(kept)):
        for j in range(i + 1, len(kept)):
            far = np.linalg.norm(kept[i].t - kept[j].t) >= 0.03
            assert far or orientation_distance(kept[i].R, kept[j].R) >= np.radians(30)


def test_graspnet_output_slot(tmp_path):
    g = [_grasp([0, 0, 0.5], 0.0, 0.4, width=0.14), _grasp([0.1, 0, 0.5], 0.0, 0.9)]
    arr = grasps_to_array(g).astype(np.float32)  # graspnetAPI saves float32
    path = tmp_path / "gg.npy"
    np.save(path, arr)
    out = candidates_from_graspnet(path)
    assert [round(x.score, 3) for x in out] == [0.9, 0.4]
    assert out[1].width == pytest.approx(0.12)  # clipped to the gripper
    weighted = candidates_from_graspnet(arr, attention_center=np.array([0.0, 0.0, 0.5]), attention_sigma=0.03)
    assert weighted[0].t[0] == pytest.approx(0.0)
    bad = tmp_path / "bad.npy"
    bad.write_text("not numpy")
    with pytest.raises(ValueError, match="bad.npy"):
        candidates_from_graspnet(bad)
    with pytest.raises(ValueError, match="17"):
        candidates_from_graspnet(np.zeros((3, 5)))


@pytest.mark.parametrize("category", ["mug", "hammer"])
def test_candidates_lift_synthetic_world_objects(category):
    import pybullet as p

    from pipeline.eval.scenes import CAMERA_INTRINSICS, SceneConfig, build_scene
    from pipeline.eval.tasks import load_tasks

    task = next(t for t in load_tasks().values() if t.category == category)
    small = SceneConfig(intrinsics=CAMERA_INTRINSICS.resize(320, 240), min_visible_part_pixels=20)
    scene = build_scene(task, "single", np.random.default_rng(7), small)
    try:
        obs, frame = scene.observe()
        grasps = generate_candidates(obs, FAST, object_mask=scene.target.mask(frame.body))
        assert grasps
        state = p.saveState(physicsClientId=scene.client)
        outcomes = []
        for g in grasps[:5]:
            scene.robot.restore(state)
            result = execute_grasp(scene.robot, scene.robot.gripper, g, obs.T_base_cam,
                                   object_height=lambda: float(scene.target.pose()[2, 3]))
            outcomes.append(result.outcome)
            if result.success:
                assert scene.robot.held_body() == scene.target.body_id
                break
        assert "success" in outcomes, outcomes
    finally:
        scene.close()


def _plane_with_clutter(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.3, 0.3, (6000, 2)), 0.7 + rng.normal(0, 0.002, 6000)]
    clutter = rng.normal(0, 0.04, (2000, 3)) + [0.0, 0.0, 0.6]
    return np.r_[table, clutter]


def test_table_plane_fit_finds_the_table_and_is_seeded():
    from pipeline.candidates import fit_plane_ransac

    pts = _plane_with_clutter()
    n, d, count = fit_plane_ransac(pts, 0.006, 200, seed=3)
    assert abs(abs(n[2]) - 1.0) < 1e-3 and abs(abs(d) - 0.7) < 2e-3
    assert 5800 <= count <= 6300
    again = fit_plane_ransac(pts, 0.006, 200, seed=3)
    assert np.array_equal(n, again[0]) and d == again[1] and count == again[2]


def _fit_in_child(pts):
    from pipeline.candidates import fit_plane_ransac

    return fit_plane_ransac(pts, 0.006, 200, seed=3)


def test_table_plane_fit_is_the_same_in_a_forked_worker():
    # open3d's segment_plane gives another plane in a process forked after it ran; evaluation workers fork
    import multiprocessing as mp

    from pipeline.candidates import fit_plane_ransac

    pts = _plane_with_clutter()
    here = fit_plane_ransac(pts, 0.006, 200, seed=3)
    with mp.get_context("fork").Pool(1) as pool:
        there = pool.apply(_fit_in_child, (pts,))
    assert np.array_equal(here[0], there[0]) and here[1:] == there[1:]


def test_normals_of_some_points_are_those_of_the_whole_cloud():
    # The sampler estimates normals only near its seeds: each must be the one the whole cloud's pass gives.
    from pipeline.candidates import estimate_normals

    pts = _plane_with_clutter(1)
    every = estimate_normals(pts, np.arange(len(pts)), 0.024, 24)
    some = np.random.default_rng(0).choice(len(pts), 300, replace=False)
    assert np.array_equal(estimate_normals(pts, some, 0.024, 24), every[some])
    assert np.allclose(np.linalg.norm(every, axis=1), 1.0) and np.all(np.einsum("ij,ij->i", every, -pts) > 0)


def test_the_column_helpers_match_numpy_s_reductions():
    from pipeline.candidates import _column_max, _column_min, _in_box

    a = np.random.default_rng(2).normal(size=(500, 3))
    assert np.array_equal(_column_min(a), a.min(axis=0)) and np.array_equal(_column_max(a), a.max(axis=0))
    lo, hi = (-0.5, -1.0, 0.0), np.array([0.5, 1.0, 2.0])
    assert np.array_equal(_in_box(a, lo, hi), np.all((a >= lo) & (a <= hi), axis=1))


def test_the_voxel_grid_and_floor_division_helpers_match_numpy_bit_for_bit():
    from pipeline.candidates import _floor_divide, _voxel_downsample

    rng = np.random.default_rng(3)
    pts = _plane_with_clutter(4)
    pts = np.concatenate([pts, pts[::7] + 1e-4])  # several points per voxel, out of order
    flags = rng.random(len(pts)) < 0.4
    got_points, got_flags = _voxel_downsample(pts, flags, 0.004)
    # The reference: np.unique's voxels (sorted keys), each point added in its original order.
    ijk = np.floor((pts - pts.min(axis=0)) / 0.004).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    _, inverse, counts = np.unique((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2], return_inverse=True,
                                   return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=pts[:, k]) for k in range(3)], axis=1)
    assert np.array_equal(got_points, sums / counts[:, None])
    assert np.array_equal(got_flags, np.bincount(inverse, weights=flags.astype(float)) / counts >= 0.5)
    edges = np.arange(40) * 0.004
    a = np.concatenate([rng.uniform(0.0, 0.15, 100000), edges, np.nextafter(edges, 1.0), np.nextafter(edges, -1.0)])
    assert np.array_equal(_floor_divide(a, 0.004), a // 0.004)


def test_the_reach_screen_asks_for_the_grasp_its_pre_grasp_and_its_lift():
    from pipeline.candidates import _reachable
    from pipeline.grasp import GRASPNET_TO_TOOL
    from pipeline.robot import sr3

    # Approaching along the base's x axis (camera = base frame), fingertips 60 cm up: the pre-grasp lies
    # toward the base, the lift higher and as far out, so near the edge of the reach only the lift is out.
    x = np.linspace(0.3, 0.8, 51)
    t = np.stack([x, np.zeros_like(x), np.full_like(x, 0.60)], axis=1)
    Rs, depth = np.repeat(np.eye(3)[None], len(x), axis=0), np.zeros(len(x))
    with_lift = _reachable(t, Rs, depth, np.eye(4), 0.10, 0.15)
    without = _reachable(t, Rs, depth, np.eye(4), 0.10, 0.0)
    assert with_lift.any() and not (with_lift & ~without).any() and (without & ~with_lift).any()
    T = np.tile(np.eye(4), (len(x), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = GRASPNET_TO_TOOL, t
    lifted = T.copy()
    lifted[:, 2, 3] += 0.15
    assert np.array_equal(with_lift, without & sr3.reachable(lifted))
