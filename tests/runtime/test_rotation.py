import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from membank.hand import INDEX_MCP, INDEX_TIP, THUMB_MCP, mirror
from pipeline.rotation import hand_axes, hand_closing, hand_rotation
from pipeline.testing.runtime_data import pinch, random_hands


def test_documented_pinch_gives_documented_gripper():
    R = hand_rotation(pinch(), "right")
    np.testing.assert_allclose(R, [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-9)
    assert np.allclose(R[:, 1], [1, 0, 0])  # closing axis = camera x
    assert np.allclose(R[:, 0], [0, 0, 1])  # approach = the way the fingers point


def test_rotation_is_proper_and_equivariant():
    hands = random_hands(20, seed=1)
    for i, kp in enumerate(hands):
        Q = Rotation.random(random_state=i).as_matrix()
        R = hand_rotation(kp, "right")
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(hand_rotation(kp @ Q.T + 0.3, "right"), Q @ R, atol=1e-9)


def test_mirrored_left_hand_gives_mirrored_gripper_axes():
    M = np.diag([-1.0, 1.0, 1.0])
    for kp in random_hands(10, seed=2):
        right = hand_rotation(kp, "right")
        left = hand_rotation(mirror(kp), "left")
        np.testing.assert_allclose(left[:, :2], M @ right[:, :2], atol=1e-9)
        np.testing.assert_allclose(left[:, 2], np.cross(left[:, 0], left[:, 1]), atol=1e-9)
        assert np.linalg.det(left) == pytest.approx(1.0)


def test_hand_axes_lie_in_the_reference_plane():
    kp = random_hands(1, seed=5)[0]
    X, Y, Z = hand_axes(kp).T
    for j in (INDEX_MCP, INDEX_TIP):
        assert abs((kp[j] - kp[THUMB_MCP]) @ Z) < 1e-9
    assert (kp[INDEX_TIP] - kp[THUMB_MCP]) @ Y > 0


def test_degenerate_gestures_are_clear_errors():
    kp = pinch()
    same = kp.copy()
    same[INDEX_MCP] = same[THUMB_MCP]
    with pytest.raises(ValueError, match="coincide"):
        hand_rotation(same, "right")
    line = kp.copy()
    line[INDEX_TIP] = kp[THUMB_MCP] + 3 * (kp[INDEX_MCP] - kp[THUMB_MCP])
    with pytest.raises(ValueError, match="collinear"):
        hand_rotation(line, "right")
    nan = kp.copy()
    nan[INDEX_TIP] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        hand_rotation(nan, "left")
    with pytest.raises(ValueError, match="side"):
        hand_rotation(kp, "both")


def test_closing_axis_runs_across_the_knuckles_in_the_palm():
    from membank.hand import PINKY_MCP, WRIST

    for kp in random_hands(10, seed=3):
        c = hand_closing(kp, "right")
        assert np.linalg.norm(c) == pytest.approx(1.0)
        assert abs(c @ (kp[PINKY_MCP] - kp[INDEX_MCP])) < 1e-9  # across the knuckle line
        normal = np.cross(kp[INDEX_MCP] - kp[WRIST], kp[PINKY_MCP] - kp[WRIST])
        assert abs(c @ normal) < 1e-9  # in the palm's plane


def test_closing_axis_is_equivariant_and_the_same_line_for_a_mirrored_hand():
    M = np.diag([-1.0, 1.0, 1.0])
    for i, kp in enumerate(random_hands(10, seed=4)):
        Q = Rotation.random(random_state=i).as_matrix()
        c = hand_closing(kp, "right")
        assert abs(hand_closing(kp @ Q.T - 0.2, "right") @ (Q @ c)) == pytest.approx(1.0)
        assert abs(hand_closing(mirror(kp), "left") @ (M @ c)) == pytest.approx(1.0)


def test_degenerate_palm_is_a_clear_error():
    from membank.hand import PINKY_MCP, WRIST

    kp = pinch()
    flat = kp.copy()
    flat[PINKY_MCP] = kp[WRIST] + 2 * (kp[INDEX_MCP] - kp[WRIST])
    with pytest.raises(ValueError, match="collinear"):
        hand_closing(flat, "right")
    with pytest.raises(ValueError, match="side"):
        hand_closing(kp, "both")
