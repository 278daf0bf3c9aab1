import cv2
import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from membank.camera import Intrinsics
from pipeline.sim.hand_model import GRASP_TYPES, HandModel
from pipeline.sim.hand_rig import HandRig
from pipeline.sim.render import Camera, composite, kinect2_intrinsics, render


def _squares(client, rng, n=30):
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.012, 0.012, 0.0005], physicsClientId=client)
    bodies, centres = [], []
    # A jittered grid, so that no square hides another.
    grid = [(x, y) for x in np.linspace(-0.24, 0.24, 6) for y in np.linspace(-0.11, 0.11, 5)][:n]
    for x, y in grid:
        c = np.array([x + rng.uniform(-0.01, 0.01), y + rng.uniform(-0.01, 0.01), rng.uniform(0.0, 0.1)])
        bodies.append(p.createMultiBody(0, -1, vis, basePosition=c.tolist(), physicsClientId=client))
        centres.append(c + [0, 0, 0.0005])
    return bodies, np.array(centres)


def test_pixels_land_where_intrinsics_project(client):
    """Square centroids in the render vs Intrinsics.project of their centres: sub-pixel, no bias."""
    rng = np.random.default_rng(0)
    bodies, centres = _squares(client, rng)
    K = Intrinsics(500.0, 480.0, 317.3, 181.9, 640, 360)
    cam = Camera.look_at(K, eye=(0.02, -0.03, 0.6), target=(0.0, 0.0, 0.0), up=(0, 1, 0))
    frame = render(client, cam)
    err = []
    for b, c in zip(bodies, centres, strict=True):
        ys, xs = np.nonzero(frame.body == b)
        assert len(xs) > 50
        err.append([xs.mean(), ys.mean()] - cam.project(c))
        # Depth is z along the optical axis, metres.
        z = cam.to_camera(c)[2]
        assert abs(np.median(frame.depth[ys, xs]) - z) < 0.003
    err = np.array(err)
    assert np.abs(err.mean(axis=0)).max() < 0.35
    assert np.abs(err).max() < 1.2
    assert (frame.depth[frame.body == -1] == 0).all()
    assert frame.rgb.shape == (360, 640, 3) and frame.rgb.dtype == np.uint8


def test_camera_frames_round_trip():
    cam = Camera.look_at(kinect2_intrinsics(640, 360), eye=(0.1, -0.5, 0.4), target=(0, 0, 0.05))
    pts = np.random.default_rng(1).normal(0, 0.1, (10, 3))
    np.testing.assert_allclose(cam.to_world(cam.to_camera(pts)), pts, atol=1e-12)
    # OpenCV frame: the target is straight ahead (+z), image-up is world +z so camera y points down.
    t = cam.to_camera(np.array([0, 0, 0.05]))
    assert t[2] > 0 and abs(t[0]) < 1e-9 and abs(t[1]) < 1e-9
    assert cam.T_world_cam[2, 1] < 0
    k = kinect2_intrinsics(640, 360)
    assert k.size == (640, 360) and abs(k.fx - 1059.9718 / 3) < 1e-6


@pytest.mark.parametrize("side", ["right", "left"])
def test_joint_pixels_fall_on_the_rendered_hand(client, side):
    """kps2D (the joints projected with K) lie inside the (3×3-dilated) hand mask, for every named pose."""
    model = HandModel(1.0)
    rig = HandRig(client, model, side)
    K = kinect2_intrinsics(640, 360)
    cam = Camera(K, np.eye(4))
    rng = np.random.default_rng(4)
    for name in GRASP_TYPES:
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        T[:3, 3] = [rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03), 0.45]
        kp = model.keypoints(name, T, side)
        rig.set_keypoints(kp)
        frame = render(client, cam)
        mask = cv2.dilate(rig.mask(frame.body).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        uv = np.rint(K.project(kp)).astype(int)
        assert mask[uv[:, 1], uv[:, 0]].all(), name
        hand_only = rig.mask(frame.body, forearm=False)
        assert (hand_only <= rig.mask(frame.body)).all() and hand_only.sum() < rig.mask(frame.body).sum()
    rig.remove()


def test_composite_equals_rendering_together(client):
    rng = np.random.default_rng(2)
    back = p.createMultiBody(
        0, -1, p.createVisualShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.01], physicsClientId=client),
        basePosition=[0, 0, -0.01], physicsClientId=client,
    )
    _squares(client, rng, 10)
    cam = Camera.look_at(kinect2_intrinsics(320, 180), eye=(0.0, -0.4, 0.4), target=(0, 0, 0))
    together = render(client, cam)
    p.resetBasePositionAndOrientation(back, [0, 0, -5], [0, 0, 0, 1], physicsClientId=client)
    front = render(client, cam)
    for b in range(p.getNumBodies(physicsClientId=client)):
        if b != back:
            p.resetBasePositionAndOrientation(b, [0, 0, -9], [0, 0, 0, 1], physicsClientId=client)
    p.resetBasePositionAndOrientation(back, [0, 0, -0.01], [0, 0, 0, 1], physicsClientId=client)
    merged = composite(front, render(client, cam))
    assert (merged.body == together.body).mean() > 0.999
    assert (np.abs(merged.depth - together.depth) < 1e-4).mean() > 0.999
    assert (np.abs(merged.rgb.astype(int) - together.rgb).max(axis=-1) <= 2).mean() > 0.999
