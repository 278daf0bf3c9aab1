"""Lifting kps2D to 3-D with depth (membank.ingest.lifting) on rendered anatomical hands with occluded joints."""

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from membank import hand
from membank.camera import Intrinsics
from membank.curate import MAX_BONE_M, MIN_BONE_M
from membank.ingest.lifting import TEMPLATE_BONE_LENGTHS, LiftOptions, lift_keypoints

W, H = 480, 360
K = Intrinsics(520.0, 520.0, (W - 1) / 2, (H - 1) / 2, W, H)  # centred: a horizontal flip is an exact mirror
RADIUS = 0.009  # m, finger capsule radius of the rendered hand
OBJECT_LABEL, HAND_LABEL = 1, 2


@dataclass
class Scene:
    truth: np.ndarray  # (21, 3) m camera frame
    kps: np.ndarray  # (21, 2) px
    depth: np.ndarray  # (H, W) m
    labels: np.ndarray  # (H, W) 0 background, 1 object, 2 hand

    @property
    def hand_mask(self) -> np.ndarray:
        return self.labels == HAND_LABEL


def _right_hand(flex: float, seed: int) -> np.ndarray:
    """(21, 3) joints of a right hand in its palm frame (x along the fingers, index towards +y, palmar = −z):
    template bones ×0.95 with ±5 % per-bone noise, long fingers flexed by ``flex`` rad per joint."""
    rng = np.random.default_rng(seed)
    lengths = TEMPLATE_BONE_LENGTHS * 0.95 * rng.uniform(0.95, 1.05, len(TEMPLATE_BONE_LENGTHS))
    kp = np.zeros((21, 3))
    bone = dict(zip(hand.BONES, lengths, strict=True))
    for name, splay in (("index", 0.24), ("middle", 0.02), ("ring", -0.2), ("pinky", -0.42)):
        mcp, *rest = hand.FINGERS[name]
        kp[mcp] = bone[(hand.WRIST, mcp)] * np.array([np.cos(splay), np.sin(splay), 0.0])
        phi, prev = 0.0, mcp
        for j, k in enumerate(rest):
            phi += flex * (1.0, 1.2, 0.8)[j]
            direction = np.array([np.cos(phi) * np.cos(splay), np.cos(phi) * np.sin(splay), -np.sin(phi)])
            kp[k] = kp[prev] + bone[(prev, k)] * direction
            prev = k
    cmc, *rest = hand.FINGERS["thumb"]
    kp[cmc] = bone[(hand.WRIST, cmc)] * np.array([0.75, 0.6, -0.28])
    prev, direction = cmc, np.array([0.6, 0.6, -0.5])
    for k in rest:
        direction = direction / np.linalg.norm(direction)
        kp[k] = kp[prev] + bone[(prev, k)] * direction
        direction = direction + np.array([0.15, -0.25, -0.2])
        prev = k
    return kp


def _render(truth: np.ndarray, occluder: tuple[float, float, float, float] | None, occluder_depth: float) -> Scene:
    """Z-buffer capsules along the bones and across the palm, and an optional object rectangle (x0, y0, x1, y1
    px) at ``occluder_depth`` in front of the background."""
    depth = np.full((H, W), 1.2, np.float32)
    labels = np.zeros((H, W), np.uint8)
    if occluder is not None:
        x0, y0, x1, y1 = (int(v) for v in occluder)
        depth[y0:y1, x0:x1], labels[y0:y1, x0:x1] = occluder_depth, OBJECT_LABEL
    segments = [*hand.BONES, (5, 9), (9, 13), (13, 17), (0, 9), (0, 13), (1, 5), (2, 5)]
    theta = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    sphere = np.random.default_rng(0).normal(size=(4000, 3))
    sphere *= RADIUS / np.linalg.norm(sphere, axis=1, keepdims=True)
    surfaces = [(truth[:, None] + sphere[None]).reshape(-1, 3)]  # a ball at every joint closes the capsules
    for p, c in segments:
        axis = truth[c] - truth[p]
        e1 = np.cross(axis, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis / np.linalg.norm(axis), e1)
        s = np.linspace(0, 1, 80)[:, None, None]
        ring = RADIUS * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2)
        surfaces.append((truth[p] + s * axis + ring[None]).reshape(-1, 3))
    for pts in surfaces:
        uv = np.round(K.project(pts)).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        for (u, v), z in zip(uv[ok], pts[ok, 2], strict=True):
            if z < depth[v, u]:
                depth[v, u], labels[v, u] = z, HAND_LABEL
    return Scene(truth, K.project(truth), depth, labels)


def _scene(flex=0.5, seed=0, occlude=True) -> Scene:
    R = Rotation.from_euler("xyz", [20.0, -25.0, -80.0], degrees=True).as_matrix()  # palm towards the camera
    truth = _right_hand(flex, seed) @ R.T + np.array([0.0, 0.02, 0.45])
    kps = K.project(truth)
    box = None
    if occlude:  # an object in front of the middle, ring and pinky tips
        tips = kps[[hand.MIDDLE_DIP, hand.MIDDLE_TIP, hand.RING_TIP, hand.PINKY_DIP, hand.PINKY_TIP]]
        box = (*(tips.min(axis=0) - 6), *(tips.max(axis=0) + 6))
    front = truth[[hand.MIDDLE_TIP, hand.RING_TIP, hand.PINKY_TIP], 2].min() - 0.02
    return _render(truth, box, front)


def _hidden(scene: Scene) -> np.ndarray:
    iu, iv = np.round(scene.kps).astype(int).T
    return scene.labels[iv, iu] == OBJECT_LABEL


def _gesture_rms(a: np.ndarray, b: np.ndarray, side: str = "right") -> float:
    return float(np.sqrt(((hand.canonicalize(a, side) - hand.canonicalize(b, side)) ** 2).mean()))


@pytest.mark.parametrize("flex", [0.3, 0.7])
def test_lifted_joints_are_near_the_truth_with_joints_hidden_behind_the_object(flex):
    s = _scene(flex)
    hidden = _hidden(s)
    assert hidden.sum() >= 4  # the fixture really hides finger joints behind the object
    lifted = lift_keypoints(s.kps, s.depth, s.hand_mask, K)
    assert np.allclose(K.project(lifted), s.kps, atol=1e-4)  # every joint stays on its pixel ray
    err = np.linalg.norm(lifted - s.truth, axis=1)
    assert err[~hidden].mean() < 0.008 and err[~hidden].max() < 0.025
    # the hidden joints land behind the object at plausible places, not on its face
    assert (lifted[hidden, 2] > s.depth[tuple(np.round(s.kps[hidden, ::-1]).astype(int).T)]).all()
    assert err[hidden].mean() < 0.02
    bones = hand.bone_lengths(lifted)
    assert ((bones > MIN_BONE_M) & (bones < MAX_BONE_M)).all()
    assert np.abs(bones / hand.bone_lengths(s.truth) - 1).max() < 0.2
    assert _gesture_rms(lifted, s.truth) < 0.1


def test_reading_every_joint_at_its_pixel_is_much_worse_than_lifting():
    s = _scene(0.7)
    iu, iv = np.round(s.kps).astype(int).T
    naive = K.deproject(s.kps, s.depth[iv, iu] + LiftOptions().joint_depth_offset)  # one finger radius
    lifted = lift_keypoints(s.kps, s.depth, s.hand_mask, K)
    assert _gesture_rms(lifted, s.truth) < 0.5 * _gesture_rms(naive, s.truth)


def test_mirrored_frame_lifts_the_mirrored_left_hand():
    s = _scene(0.5, seed=3)
    right = lift_keypoints(s.kps, s.depth, s.hand_mask, K, side="right")
    kps = s.kps.copy()
    kps[:, 0] = W - 1 - kps[:, 0]
    left = lift_keypoints(kps, s.depth[:, ::-1], s.hand_mask[:, ::-1], K, side="left")
    assert np.allclose(left, hand.mirror(right), atol=1e-3)
    assert np.allclose(hand.canonicalize(left, "left"), hand.canonicalize(right, "right"), atol=0.02)


def test_a_mislabelled_far_patch_over_a_joint_is_ignored():
    s = _scene(0.3, occlude=False)
    u, v = np.round(s.kps[hand.INDEX_PIP]).astype(int)
    depth = s.depth.copy()
    depth[v - 4 : v + 5, u - 4 : u + 5] = 1.1  # background depth inside the hand mask
    mask = s.hand_mask.copy()
    mask[v - 4 : v + 5, u - 4 : u + 5] = True
    lifted = lift_keypoints(s.kps, depth, mask, K)
    err = np.linalg.norm(lifted - s.truth, axis=1)
    assert err[hand.INDEX_PIP] < 0.02 and err.mean() < 0.01


def test_a_hand_without_depth_is_a_clear_error():
    s = _scene(occlude=False)
    with pytest.raises(ValueError, match="no depth readings on the hand mask"):
        lift_keypoints(s.kps, np.zeros_like(s.depth), s.hand_mask, K)
    with pytest.raises(ValueError, match=r"object_mask is \(10, 10\), the depth map is \(360, 480\)"):
        lift_keypoints(s.kps, s.depth, s.hand_mask, K, object_mask=np.zeros((10, 10), bool))


def test_a_finger_hidden_behind_the_object_under_other_skin_is_kept_behind_the_object():
    # A pinky wrapped behind a mug while the thumb lies across it in front: the pinky joints' own pixels show
    # the object, the skin around them is the thumb's, centimetres nearer than the pinky.
    s = _scene(0.5, occlude=False)
    joints = list(hand.FINGERS["pinky"])
    depth, labels = s.depth.copy(), s.labels.copy()
    z_obj = s.truth[joints, 2].min() - 0.02
    for j in joints:
        u, v = np.round(s.kps[j]).astype(int)
        depth[v - 7 : v + 8, u - 7 : u + 8], labels[v - 7 : v + 8, u - 7 : u + 8] = z_obj - 0.03, HAND_LABEL
    for j in joints:
        u, v = np.round(s.kps[j]).astype(int)
        depth[v - 1 : v + 2, u - 1 : u + 2], labels[v - 1 : v + 2, u - 1 : u + 2] = z_obj, OBJECT_LABEL
    hand_mask, obj = labels == HAND_LABEL, labels == OBJECT_LABEL
    fooled = lift_keypoints(s.kps, depth, hand_mask, K)
    bounded = lift_keypoints(s.kps, depth, hand_mask, K, object_mask=obj)
    assert (fooled[joints, 2] < z_obj - 0.015).any()  # without the object's mask the thumb's skin is read
    assert (bounded[joints, 2] > z_obj - LiftOptions().finger_radius - 0.002).all()
    err, err_fooled = (np.linalg.norm(p[joints] - s.truth[joints], axis=1) for p in (bounded, fooled))
    assert err.max() < 0.5 * err_fooled.max()


@pytest.mark.parametrize("flex", [0.3, 0.4])
def test_a_finger_behind_another_finger_is_not_pulled_onto_it(flex):
    # seen from the thumb's side, the middle finger lies 3-6 cm behind the index: its pixels show index skin
    R = Rotation.from_euler("xyz", [70.0, 0.0, -100.0], degrees=True).as_matrix()
    s = _render(_right_hand(flex, 0) @ R.T + np.array([0.0, 0.0, 0.45]), None, 0.0)
    iu, iv = np.round(s.kps).astype(int).T
    shown = s.depth[iv, iu]
    behind = s.hand_mask[iv, iu] & (s.truth[:, 2] - shown > 0.03)
    assert behind[list(hand.FINGERS["middle"])].sum() >= 2  # the fixture really stacks the fingers
    lifted = lift_keypoints(s.kps, s.depth, s.hand_mask, K)
    err = np.linalg.norm(lifted - s.truth, axis=1)
    assert err.max() < 0.025, np.round(err * 1000)
    assert (lifted[behind, 2] > shown[behind] + 0.015).all()  # kept behind the skin in front, not on it
