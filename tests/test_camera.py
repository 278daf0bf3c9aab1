import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from membank.camera import (
    Intrinsics,
    depth_from_millimetres,
    depth_to_millimetres,
    depth_to_points,
)

K = Intrinsics(fx=1000.0, fy=998.0, cx=960.5, cy=540.2, width=1920, height=1080)


@settings(max_examples=100, deadline=None)
@given(u=st.floats(-100, 2000), v=st.floats(-100, 1200), z=st.floats(0.05, 10.0))
def test_project_inverts_deproject(u, v, z):
    uv = np.array([u, v])
    np.testing.assert_allclose(K.project(K.deproject(uv, z)), uv, atol=1e-8)


def test_matrix_round_trip_and_validation():
    assert Intrinsics.from_matrix(K.matrix, 1920, 1080) == K
    with pytest.raises(ValueError, match="3x3"):
        Intrinsics.from_matrix(np.eye(4), 10, 10)
    with pytest.raises(ValueError, match="positive"):
        Intrinsics(0, 1, 0, 0, 10, 10)


def test_crop_and_resize_keep_projection_consistent():
    p = np.array([0.1, -0.05, 0.8])
    uv = K.project(p)
    c = K.crop(400, 100, 1400, 900)
    np.testing.assert_allclose(c.project(p), uv - [400, 100])
    assert c.size == (1000, 800)
    r = K.resize(640, 360)
    # a pixel centre u maps to (u + 0.5)·s − 0.5 under cv2.resize
    np.testing.assert_allclose(r.project(p), (uv + 0.5) * [640 / 1920, 360 / 1080] - 0.5)


def test_depth_to_points_organised_and_flat():
    small = Intrinsics(100.0, 100.0, 1.5, 1.0, 4, 3)
    depth = np.full((3, 4), 2.0)
    depth[0, 0] = 0.0
    depth[2, 3] = np.nan
    org = depth_to_points(depth, small)
    assert org.shape == (3, 4, 3)
    assert np.isnan(org[0, 0]).all() and np.isnan(org[2, 3]).all()
    np.testing.assert_allclose(org[1, 2], [(2 - 1.5) / 100 * 2, 0.0, 2.0])
    flat = depth_to_points(depth, small, organised=False)
    assert flat.shape == (10, 3)
    np.testing.assert_array_equal(flat[0], org[0, 1])
    with pytest.raises(ValueError, match="intrinsics"):
        depth_to_points(np.ones((4, 3)), small)


def test_depth_to_points_is_deproject_of_every_pixel_bit_for_bit():
    depth = np.random.default_rng(3).uniform(0.3, 4.0, (K.height, K.width))
    depth[::7, ::5] = 0.0
    depth[3, :40] = np.nan
    valid = np.isfinite(depth) & (depth > 0)
    expected = K.deproject(K.pixel_grid(), np.where(valid, depth, np.nan))
    assert np.array_equal(depth_to_points(depth, K), expected, equal_nan=True)
    assert np.array_equal(depth_to_points(depth, K, organised=False), expected[valid])


def test_millimetre_conversion_round_trip():
    mm = np.array([[0, 1, 65535], [500, 1234, 7]], dtype=np.uint16)
    np.testing.assert_array_equal(depth_to_millimetres(depth_from_millimetres(mm)), mm)
    assert depth_to_millimetres(np.array([np.nan, -1.0, 70.0])).tolist() == [0, 0, 0]
