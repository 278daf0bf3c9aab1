import numpy as np

from membank.camera import Intrinsics
from membank.segment import _plane_depth, mask_in_front_of_plane, segment_objects

K = Intrinsics(500.0, 500.0, 159.5, 119.5, 320, 240)


def _tilted_table(n_over_d=(0.0, -1.6, -0.9)) -> np.ndarray:
    """``(240, 320)`` depth of the plane n·X = -1 seen by ``K`` (a table below and ahead of the camera)."""
    vv, uu = np.mgrid[0:240, 0:320].astype(np.float64)
    rays = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], axis=-1)
    return -1.0 / (rays @ np.asarray(n_over_d))


def test_the_plane_is_recovered_from_inverse_depth():
    depth = _tilted_table()
    valid = np.ones(depth.shape, bool)
    plane = _plane_depth(depth, valid, valid, 200)
    np.testing.assert_allclose(plane, depth, rtol=1e-9)


def test_objects_in_front_of_the_table_are_segmented_apart():
    depth = _tilted_table()
    depth[100:140, 60:100] -= 0.08  # a box standing on the table
    depth[150:200, 200:230] -= 0.05  # another, not touching it
    depth[10, 10] -= 0.3  # one flying pixel: too small to be an object
    labels = segment_objects(depth)
    assert labels.max() == 2
    # The box's first row and column are where its depth jumps, which splits parts; the rest is one object.
    assert len(np.unique(labels[101:140, 61:100])) == 1 and labels[120, 80] > 0
    assert labels[175, 215] > 0 and labels[175, 215] != labels[120, 80]
    assert labels[10, 10] == 0 and labels[5, 300] == 0
    crop = depth[80:160, 40:120]
    mask = mask_in_front_of_plane(crop, seed=np.array([40.0, 40.0]))
    assert mask is not None and mask[20:60, 20:60].all() and mask.sum() == 40 * 40  # the crop's own plane
