import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pipeline.grasp import (
    Grasp,
    frobenius_deviation,
    grasps_from_array,
    grasps_to_array,
    orientation_distance,
    rotation_angle,
)

rotations = st.integers(0, 100_000).map(lambda s: Rotation.random(random_state=s).as_matrix())
vec3 = st.lists(st.floats(-1, 1, allow_subnormal=False), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(R=rotations, t=vec3, w=st.floats(0, 0.12), d=st.floats(0, 0.05), s=st.floats(-1, 1))
def test_graspnet_row_round_trip_is_exact(R, t, w, d, s):
    g = Grasp(t=t, R=R, width=w, depth=d, score=s, object_id=7)
    row = g.to_graspnet_array()
    assert row.shape == (17,)
    back = Grasp.from_graspnet_array(row)
    np.testing.assert_array_equal(back.to_graspnet_array(), row)
    np.testing.assert_array_equal(grasps_to_array(grasps_from_array(row[None])), row[None])


@settings(max_examples=60, deadline=None)
@given(R=rotations)
def test_twin_is_at_zero_symmetric_distance(R):
    g = Grasp(t=[0, 0, 0.5], R=R, width=0.05)
    assert rotation_angle(g.R, g.twin().R) == pytest.approx(np.pi)
    assert orientation_distance(g.R, g.twin().R) == pytest.approx(0.0, abs=1e-6)
    assert frobenius_deviation(g.R, g.twin().R) == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(g.twin().approach, g.approach)


@settings(max_examples=40, deadline=None)
@given(Ra=rotations, Rb=rotations)
def test_frobenius_form_matches_the_paper_formula(Ra, Rb):
    direct = min(np.linalg.norm(np.eye(3) - Ra.T @ Rb), np.linalg.norm(np.eye(3) - Ra.T @ Rb @ np.diag([1, -1, -1])))
    assert frobenius_deviation(Ra, Rb) == pytest.approx(direct, abs=1e-6)


def test_top_down_grasp_tool_frame_points_down():
    # camera looks down (+z forward = world down); approach along camera +z
    R = np.column_stack([[0, 0, 1], [1, 0, 0], np.cross([0, 0, 1], [1, 0, 0])])
    g = Grasp(t=[0.0, 0.0, 0.6], R=R, width=0.04, depth=0.02)
    T = g.tool_pose()
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1])  # tool z = approach
    np.testing.assert_allclose(T[:3, 1], [1, 0, 0])  # tool y = closing
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.62])
    back = Grasp.from_tool_pose(T, width=0.04, depth=0.02)
    np.testing.assert_allclose(back.R, g.R)
    np.testing.assert_allclose(back.t, g.t)


def test_bad_inputs():
    with pytest.raises(ValueError, match="rotation"):
        Grasp(t=[0, 0, 0], R=np.diag([1, 1, -1]), width=0.01)
    with pytest.raises(ValueError, match="17"):
        Grasp.from_graspnet_array(np.zeros(16))


def test_orientation_distance_takes_the_twin_as_the_matrix_product_would():
    from pipeline.grasp import FLIP_ABOUT_APPROACH, orientation_distance, rotation_angle

    R = Rotation.random(20000, random_state=1).as_matrix()
    A = Rotation.random(1, random_state=2).as_matrix()[0]
    expected = np.minimum(rotation_angle(A, R), rotation_angle(A, R @ FLIP_ABOUT_APPROACH))
    assert np.array_equal(orientation_distance(A, R), expected)
