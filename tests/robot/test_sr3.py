import numpy as np
import pytest

from pipeline.robot import sr3


def test_flange_at_zero_and_arm_horizontal_match_the_reference():
    np.testing.assert_allclose(sr3.forward_kinematics(np.zeros(6))[:3, 3], [0.0, 0.136, 1.0175], atol=1e-9)
    np.testing.assert_allclose(sr3.forward_kinematics(np.zeros(6))[:3, :3], np.eye(3), atol=1e-12)
    q = np.zeros(6)
    q[1] = np.pi / 2
    np.testing.assert_allclose(sr3.forward_kinematics(q)[:3, 3], [0.6835, 0.136, 0.334], atol=1e-9)


def test_reach_is_about_070m():
    # The reference's figure: arm stretched horizontally, flange √(0.6835² + 0.136²) from the joint-1 axis.
    q = np.zeros(6)
    q[1] = np.pi / 2
    p = sr3.forward_kinematics(q)[:3, 3]
    assert np.hypot(p[0], p[1]) == pytest.approx(sr3.NOMINAL_REACH, abs=0.01)
    rng = np.random.default_rng(3)
    q = rng.uniform(sr3.JOINT_LOWER, sr3.JOINT_UPPER, size=(20000, 6))
    p = sr3.forward_kinematics(q)[:, :3, 3]
    assert 0.68 < np.linalg.norm(p - [0.0, 0.0, sr3.SHOULDER_HEIGHT], axis=1).max() < 0.75


def test_jacobian_matches_finite_differences():
    q = np.array([0.3, -0.4, 0.9, 0.2, -1.1, 0.5])
    J = sr3.jacobian(q)
    eps = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        dp = (sr3.forward_kinematics(q + d)[:3, 3] - sr3.forward_kinematics(q - d)[:3, 3]) / (2 * eps)
        np.testing.assert_allclose(J[:3, i], dp, atol=1e-7)


def test_ik_solves_reachable_poses_and_never_leaves_the_limits():
    rng = np.random.default_rng(0)
    solved = 0
    for _ in range(8):
        # Targets from configurations pressed against the limits, where an unclamped solver wanders out.
        q_true = rng.uniform(sr3.JOINT_LOWER, sr3.JOINT_UPPER)
        edge = rng.random(6) < 0.5
        q_true[edge] = np.where(rng.random(edge.sum()) < 0.5, sr3.JOINT_LOWER[edge], sr3.JOINT_UPPER[edge]) * 0.99
        T = sr3.forward_kinematics(q_true)
        q = sr3.inverse_kinematics(T, seed=rng.uniform(sr3.JOINT_LOWER, sr3.JOINT_UPPER))
        if q is None:
            continue
        solved += 1
        assert sr3.within_limits(q, tol=0.0)
        np.testing.assert_allclose(sr3.forward_kinematics(q)[:3, 3], T[:3, 3], atol=2e-4)
        np.testing.assert_allclose(sr3.forward_kinematics(q)[:3, :3], T[:3, :3], atol=2e-3)
    assert solved >= 6


def test_ik_answers_are_inside_the_limits_even_for_arbitrary_targets():
    rng = np.random.default_rng(1)
    for _ in range(6):
        T = np.eye(4)
        T[:3, :3] = sr3.Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        T[:3, 3] = rng.uniform([-0.7, -0.7, -0.2], [0.7, 0.7, 1.0])
        q = sr3.inverse_kinematics(T, restarts=8)
        assert q is None or sr3.within_limits(q, tol=0.0)


def test_ik_refuses_a_pose_beyond_reach():
    T = np.eye(4)
    T[:3, 3] = [0.9, 0.0, 0.3]
    assert sr3.inverse_kinematics(T, restarts=8) is None


def test_home_points_the_tool_down():
    T = sr3.forward_kinematics(sr3.HOME_Q) @ sr3.T_FLANGE_TCP
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    assert sr3.within_limits(sr3.HOME_Q)


def test_urdf_matches_the_numpy_kinematics_and_limits():
    import pybullet as p

    from pipeline.robot.sim import SimSR3

    robot = SimSR3()
    try:
        for k, j in enumerate(robot.arm_joints):
            info = p.getJointInfo(robot.body, j, physicsClientId=robot.client)
            assert info[8] == pytest.approx(sr3.JOINT_LOWER[k]) and info[9] == pytest.approx(sr3.JOINT_UPPER[k])
            assert info[10] == pytest.approx(sr3.JOINT_EFFORT[k])
        q = np.array([0.4, -0.7, 1.1, -0.3, 0.8, 1.9])
        robot.reset(q)
        state = p.getLinkState(robot.body, robot.tcp_link, computeForwardKinematics=True, physicsClientId=robot.client)
        np.testing.assert_allclose(state[4], robot.tcp_pose()[:3, 3], atol=1e-6)
        R = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        np.testing.assert_allclose(R, robot.tcp_pose()[:3, :3], atol=1e-6)
    finally:
        robot.close()


def test_the_quick_reach_screen_finds_fk_poses_and_rejects_far_ones():
    rng = np.random.default_rng(5)
    T = sr3.forward_kinematics(rng.uniform(sr3.JOINT_LOWER, sr3.JOINT_UPPER, size=(40, 6))) @ sr3.T_FLANGE_TCP
    far = T.copy()
    far[:, :3, 3] *= 3.0 / np.linalg.norm(far[:, :3, 3], axis=1, keepdims=True)  # 3 m from the base
    ok = sr3.reachable(np.concatenate([T, far]))
    assert ok[:40].sum() >= 24  # random configurations anywhere; the seeds are tuned for poses over the table
    assert not ok[40:].any()


def test_the_reach_screen_answers_each_pose_as_if_alone():
    # Solved poses leave the batch while the others iterate on: no pose's answer may depend on the others.
    rng = np.random.default_rng(6)
    T = sr3.forward_kinematics(rng.uniform(sr3.JOINT_LOWER, sr3.JOINT_UPPER, size=(16, 6))) @ sr3.T_FLANGE_TCP
    T[::3, :3, 3] *= 1.6  # some out of reach, iterating to the end
    together = sr3.reachable(T)
    assert 0 < together.sum() < len(T)
    assert np.array_equal(together, [sr3.reachable(T[i : i + 1])[0] for i in range(len(T))])


def test_a_straight_line_is_traced_by_waypoints_on_it_or_refused():
    from pipeline.robot.protocols import UnreachableError

    q0 = sr3.HOME_Q
    T0 = sr3.forward_kinematics(q0) @ sr3.T_FLANGE_TCP
    T1 = T0.copy()
    T1[:3, 3] += [0.03, -0.05, -0.12]
    path = sr3.line_waypoints(q0, T1)
    tcp = sr3.forward_kinematics(path) @ sr3.T_FLANGE_TCP  # (K, 4, 4)
    assert np.array_equal(path[0], q0) and np.all(sr3.within_limits(path))
    assert np.linalg.norm(tcp[-1, :3, 3] - T1[:3, 3]) < 1e-4
    # Every waypoint on the segment, the tool's orientation kept, at most LINE_STEP apart.
    d = T1[:3, 3] - T0[:3, 3]
    off = tcp[:, :3, 3] - T0[:3, 3]
    s = off @ d / (d @ d)
    assert np.all(np.linalg.norm(off - s[:, None] * d, axis=1) < 1e-4) and np.all(np.diff(s) > 0)
    assert np.all(np.linalg.norm(np.diff(tcp[:, :3, 3], axis=0), axis=1) < sr3.LINE_STEP + 1e-4)
    assert np.allclose(tcp[:, :3, :3], T0[:3, :3], atol=1e-3)
    far = T0.copy()
    far[:3, 3] = [1.2, 0.0, 0.3]
    with pytest.raises(UnreachableError, match="leaves the SR3's reach"):
        sr3.line_waypoints(q0, far)


def test_the_closed_form_finds_the_configuration_of_almost_every_pose_and_only_exact_ones():
    rng = np.random.default_rng(7)
    q_true = rng.uniform(sr3.JOINT_LOWER, sr3.JOINT_UPPER, size=(4000, 6))
    T = sr3.forward_kinematics(q_true)
    pose, q = sr3.ik_solutions(T)
    # Every answer is exact (joint limits are not applied: some lie outside them).
    F = sr3.forward_kinematics(q)
    np.testing.assert_allclose(F[:, :3, 3], T[pose, :3, 3], atol=1e-9)
    np.testing.assert_allclose(F[:, :3, :3], T[pose, :3, :3], atol=1e-9)
    # The configuration the pose came from is among them (up to two solutions closer than f's samples).
    found = np.zeros(len(T), bool)
    found[pose[np.abs(q - q_true[pose]).max(axis=1) < 1e-6]] = True
    assert found.mean() > 0.99
    # Beyond the arm's reach: no solution.
    far = T[:50].copy()
    far[:, :3, 3] *= 3.0 / np.linalg.norm(far[:, :3, 3], axis=1, keepdims=True)
    assert len(sr3.ik_solutions(far)[0]) == 0


def _poses_over_the_table(n: int, seed: int) -> np.ndarray:
    """TCP poses like the candidates' (tool pointing down within 60°, anywhere over the table, some far)."""
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    tilt = rng.uniform(0, np.radians(60), n)
    azimuth, spin = rng.uniform(-np.pi, np.pi, (2, n))
    T[:, :3, :3] = sr3.Rotation.from_euler("ZYZ", np.stack([spin, np.pi - tilt, azimuth], axis=1)).inv().as_matrix()
    r, a = rng.uniform(0.1, 0.95, n), rng.uniform(-np.pi, np.pi, n)
    T[:, :3, 3] = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0.0, 0.45, n)], axis=1)
    return T


def test_the_reach_screen_passes_every_pose_a_dls_solves_and_inverse_kinematics_plans_what_it_passes():
    T = _poses_over_the_table(300, 8)
    screen = sr3.reachable(T)
    F = T @ np.linalg.inv(sr3.T_FLANGE_TCP)
    # The former screen: 60 DLS steps from two seeds turned toward the target.
    seeds = np.array([[0.0, -0.3, -2.4, 0.0, -0.5, 0.0], [0.0, 1.0, -1.2, 3.0, 0.9, 0.0]])
    dls = np.zeros(len(T), bool)
    for k in range(len(T)):
        seeds[:, 0] = np.arctan2(F[k, 1, 3], F[k, 0, 3])
        dls[k] = sr3._solve_batch(F[k], seeds, 60, 2e-4, 2e-3, enough=1)[0].size > 0
    assert 0.2 < dls.mean() < 0.8 and 0.2 < screen.mean() < 0.8  # both kinds of pose are there
    assert not (dls & ~screen).any()
    for k in np.flatnonzero(screen)[::4]:
        q = sr3.inverse_kinematics(F[k], sr3.HOME_Q, restarts=8)
        assert q is not None and sr3.within_limits(q, tol=0.0)
        np.testing.assert_allclose(sr3.forward_kinematics(q)[:3, 3], F[k, :3, 3], atol=2e-4)
