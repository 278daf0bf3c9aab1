import numpy as np
import pytest

from membank.camera import Intrinsics
from membank.hand import INDEX_DIP, INDEX_MCP, INDEX_PIP, INDEX_TIP, WRIST
from pipeline.hands.finger import FingerAxisConfig, index_axis, refine_pointing_hand
from pipeline.observation import HandPose
from pipeline.pointing import fit_pointing_ray

K = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
TABLE_Z = 0.90
RADIUS = 0.008
MCP = np.array([-0.03, -0.02, 0.55])
TIP = np.array([0.02, 0.04, 0.63])


def _unit(v):
    return v / np.linalg.norm(v)


def render(with_finger: bool = True, start=MCP, end=TIP, radius=RADIUS) -> np.ndarray:
    """``(H, W)`` depth of a plane at TABLE_Z with, optionally, a finger (a cylinder ``start`` → ``end``)
    before it."""
    vs, us = np.mgrid[0 : K.height, 0 : K.width]
    rays = np.stack([(us - K.cx) / K.fx, (vs - K.cy) / K.fy, np.ones_like(us, float)], -1)
    depth = np.full((K.height, K.width), TABLE_Z)
    if not with_finger:
        return depth
    axis = end - start
    length = np.linalg.norm(axis)
    a = axis / length
    # Ray p = z·r; distance to the axis line = radius, solved for z (quadratic).
    r_perp = rays - (rays @ a)[..., None] * a
    m_perp = -start - (-start @ a) * a
    qa = np.einsum("...c,...c", r_perp, r_perp)
    qb = 2 * (r_perp @ m_perp)
    qc = m_perp @ m_perp - radius**2
    disc = qb**2 - 4 * qa * qc
    hit = disc >= 0
    z = np.where(hit, (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa), TABLE_Z + 1.0)
    s = (z[..., None] * rays - start) @ a
    hit &= (s >= 0) & (s <= length) & (z < TABLE_Z)
    depth[hit] = z[hit]
    return depth


def hand(depth_error: bool = True, pixel_error: float = 3.0) -> HandPose:
    """A pointing hand whose index keypoints are 2-D noisy and, with ``depth_error``, lifted to wrong
    depths (as when a keypoint off a thin finger reads the table behind it)."""
    rng = np.random.default_rng(3)
    chain = [MCP + f * (TIP - MCP) for f in (0.0, 0.45, 0.75, 1.0)]
    k3 = np.zeros((21, 3))
    k3[:] = MCP + np.array([0.0, -0.06, -0.02])
    k3[WRIST] = MCP + 0.09 * _unit(MCP - TIP) + np.array([0.0, 0.01, 0.0])
    for j, p in zip((INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP), chain, strict=True):
        k3[j] = p
    k2 = K.project(k3) + rng.normal(0, pixel_error, (21, 2))
    lifted = K.deproject(k2, k3[:, 2])
    if depth_error:
        lifted[INDEX_DIP] = K.deproject(k2[INDEX_DIP], 0.70)
        lifted[INDEX_TIP] = K.deproject(k2[INDEX_TIP], 0.66)
    return HandPose(k2, lifted, "right")


def _angle(u, v):
    return np.degrees(np.arccos(np.clip(_unit(u) @ _unit(v), -1, 1)))


@pytest.mark.parametrize("background", [True, False], ids=["scene frame", "nearest layer"])
def test_the_axis_is_the_fingers_not_the_keypoints(background):
    depth = render()
    pose = hand()
    truth = TIP - MCP
    _, keypoint_dir, _ = fit_pointing_ray(pose.keypoints_3d)
    assert _angle(keypoint_dir, truth) > 8  # the lifted keypoints' line is well off

    axis = index_axis(pose, depth, K, render(False) if background else None)
    assert axis is not None
    tip, direction = axis
    assert _angle(direction, truth) < 2.0
    # The furthest inlier sits on the finger's surface at its end, within a radius of the true tip.
    assert np.linalg.norm(tip - TIP) < 0.015

    refined = refine_pointing_hand(pose, depth, K, render(False) if background else None)
    _, refined_dir, inliers = fit_pointing_ray(refined.keypoints_3d)
    assert _angle(refined_dir, truth) < 2.0 and inliers.all()
    # Only the index chain moves, and it stays in chain order along the finger.
    others = [j for j in range(21) if j not in (INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP)]
    np.testing.assert_array_equal(refined.keypoints_3d[others], pose.keypoints_3d[others])
    t = refined.keypoints_3d[[INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP]] @ _unit(truth)
    assert (np.diff(t) > 0).all()


def test_no_finger_in_the_depth_leaves_the_hand_as_it_was():
    pose = hand()
    empty = render(False)
    assert index_axis(pose, empty, K, empty) is None
    assert refine_pointing_hand(pose, empty, K, empty) is pose
    # A finger whose pixels read nothing at all (no depth) gives no axis either.
    assert index_axis(pose, np.zeros_like(empty), K) is None


def test_the_same_hand_gives_the_same_axis():
    depth, pose = render(), hand()
    a, b = index_axis(pose, depth, K), index_axis(pose, depth, K)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_membank_grasp_aims_the_pointing_hand_along_its_finger(tmp_path):
    from pipeline.grasp_run import GestureInputs
    from pipeline.hands import write_keypoints_file
    from pipeline.observation import Observation

    scene = Observation(color=np.zeros((K.height, K.width, 3), np.uint8), depth=render(False), intrinsics=K)
    np.save(tmp_path / "pointing_depth.npy", render())
    pose = hand()
    path = write_keypoints_file(tmp_path / "hand.json", [pose])
    depth = tmp_path / "pointing_depth.npy"
    truth = TIP - MCP

    pointing = GestureInputs(scene, "mediapipe", None, None).hand(path, depth, "pointing")
    assert _angle(fit_pointing_ray(pointing.keypoints_3d)[1], truth) < 2.0
    # The grasp hand, the pointing hand with the finger axis off, and a keypoints file without a depth of
    # its own (the scene capture need not show its hand) are the file's keypoints.
    for role, axis, own_depth in (("grasp", True, depth), ("pointing", False, depth), ("pointing", True, None)):
        got = GestureInputs(scene, "mediapipe", None, None, finger_axis=axis).hand(path, own_depth, role)
        np.testing.assert_allclose(got.keypoints_3d, pose.keypoints_3d)


def test_a_depth_without_the_hand_gives_no_axis():
    # The depth was taken without the hand: the corridor along the finger shows a rod 15 cm behind it,
    # parallel to it (a line as good as a finger's, but not where the hand's keypoints are).
    behind = np.array([0.0, 0.0, 0.15])
    depth = render(True, MCP + behind, TIP + behind, radius=0.02)
    pose = hand(depth_error=False)
    assert index_axis(pose, depth, K, config=FingerAxisConfig(max_offset=np.inf)) is not None
    assert index_axis(pose, depth, K) is None
    assert refine_pointing_hand(pose, depth, K) is pose
