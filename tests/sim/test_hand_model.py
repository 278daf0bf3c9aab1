import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from membank.hand import (
    BONES,
    FINGERS,
    INDEX_DIP,
    INDEX_MCP,
    INDEX_PIP,
    INDEX_TIP,
    MIDDLE_TIP,
    THUMB_TIP,
    WRIST,
    bone_lengths,
    canonicalize,
    canonicalize_batch,
    palmar_directions,
)
from pipeline.sim.hand_model import GRASP_TYPES, Articulation, HandModel, grasp_type


def _random_pose(rng) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T[:3, 3] = rng.uniform(-0.3, 0.3, 3) + [0, 0, 0.6]
    return T


def _random_articulation(rng) -> Articulation:
    base = GRASP_TYPES["open_palm"].articulation

    def j(x):
        return type(x)(*rng.uniform(-0.5, 1.8, len(x.__dict__)))

    return Articulation(j(base.thumb), j(base.index), j(base.middle), j(base.ring), j(base.pinky))


def _flexion(kp: np.ndarray, finger: str) -> float:
    """Total bend (radians) along a finger's chain, from the wrist→MCP direction to the last bone."""
    chain = (WRIST, *FINGERS[finger])
    bend = 0.0
    for a, b, c in zip(chain, chain[1:], chain[2:], strict=False):
        u, v = kp[b] - kp[a], kp[c] - kp[b]
        bend += np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))
    return bend


@pytest.mark.parametrize("side", ["right", "left"])
def test_bone_lengths_preserved_under_any_pose(side):
    rng = np.random.default_rng(0)
    for size in (0.8, 1.0, 1.2):
        model = HandModel(size)
        ref = model.bone_lengths()
        assert np.all(ref > 0.01 * size) and len(ref) == len(BONES)
        poses = [model.keypoints(n, _random_pose(rng), side) for n in GRASP_TYPES]
        poses += [model.keypoints(_random_articulation(rng), _random_pose(rng), side) for _ in range(20)]
        np.testing.assert_allclose(bone_lengths(np.array(poses)), np.broadcast_to(ref, (len(poses), 20)), atol=1e-9)
    # Size scales every bone.
    np.testing.assert_allclose(HandModel(1.2).bone_lengths(), 1.2 * HandModel(1.0).bone_lengths())


def test_named_poses_have_their_finger_flexion():
    m = HandModel()
    kp = {n: m.local_keypoints(m.articulation(n)) for n in GRASP_TYPES}
    flex = {n: {f: np.degrees(_flexion(k, f)) for f in FINGERS} for n, k in kp.items()}
    # pointing: index straight, the other long fingers curled.
    assert flex["pointing"]["index"] < 15
    assert all(flex["pointing"][f] > 150 for f in ("middle", "ring", "pinky"))
    # open palm: everything nearly straight.
    assert all(flex["open_palm"][f] < 35 for f in ("index", "middle", "ring", "pinky"))
    # power: every long finger wraps.
    assert all(flex["power"][f] > 100 for f in ("index", "middle", "ring", "pinky"))
    # hook: MCP nearly straight, PIP+DIP strongly bent.
    a = m.articulation("hook")
    for f in ("index", "middle", "ring", "pinky"):
        assert np.degrees(a.finger(f).mcp) < 15 and np.degrees(a.finger(f).pip + a.finger(f).dip) > 130
    # pinches: the thumb tip really meets the opposing finger.
    assert np.linalg.norm(kp["pinch_tip"][THUMB_TIP] - kp["pinch_tip"][INDEX_TIP]) < 0.02
    pad = (kp["pinch_pad"][INDEX_DIP] + kp["pinch_pad"][INDEX_TIP]) / 2
    assert np.linalg.norm(kp["pinch_pad"][THUMB_TIP] - pad) < 0.025
    assert flex["pinch_pad"]["index"] < flex["pinch_tip"]["index"]
    side = (kp["lateral"][INDEX_PIP] + kp["lateral"][INDEX_DIP]) / 2
    assert np.linalg.norm(kp["lateral"][THUMB_TIP] - side) < 0.025
    assert flex["lateral"]["index"] > 120
    tri = kp["tripod"]
    assert max(np.linalg.norm(tri[THUMB_TIP] - tri[j]) for j in (INDEX_TIP, MIDDLE_TIP)) < 0.035
    assert flex["tripod"]["ring"] > 150 and flex["tripod"]["index"] < 150


def test_power_wraps_tighter_for_thinner_bars():
    m = HandModel()
    thin = _flexion(m.local_keypoints(m.articulation("power", radius=0.01)), "middle")
    thick = _flexion(m.local_keypoints(m.articulation("power", radius=0.04)), "middle")
    assert thin > thick + np.radians(40)


def test_wrist_pose_places_the_hand_and_left_is_the_mirror():
    rng = np.random.default_rng(1)
    m = HandModel()
    for name in GRASP_TYPES:
        T = _random_pose(rng)
        right = m.keypoints(name, T, "right")
        np.testing.assert_allclose(right[WRIST], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(right, m.local_keypoints(m.articulation(name)) @ T[:3, :3].T + T[:3, 3])
        left = m.keypoints(name, T, "left")
        # The chirality flag undoes the mirror: same gesture.
        np.testing.assert_allclose(canonicalize(left, "left"), canonicalize(right, "right"), atol=1e-5)
        # … and the left hand is not just the right one moved: its thumb is on the other side.
        assert not np.allclose(canonicalize(left, "right"), canonicalize(right, "right"), atol=1e-2)


def test_grasp_types_are_distinguishable_by_canonical_gesture():
    """1-nearest-neighbour over canonical gestures (cosine, as retrieval does) recovers the grasp type
    under 5° joint noise, hand sizes 0.85–1.15 and power radii 1–4.5 cm."""
    rng = np.random.default_rng(0)
    names = list(GRASP_TYPES)
    kps, labels = [], []
    for i, n in enumerate(names):
        for _ in range(25):
            m = HandModel(rng.uniform(0.85, 1.15))
            a = m.articulation(n, radius=rng.uniform(0.01, 0.045))

            def j(x):
                return type(x)(*(v + rng.normal(0, np.radians(5)) for v in x.__dict__.values()))

            a = Articulation(j(a.thumb), j(a.index), j(a.middle), j(a.ring), j(a.pinky))
            kps.append(m.keypoints(a, _random_pose(rng), "right"))
            labels.append(i)
    g = canonicalize_batch(np.array(kps), "right").reshape(len(kps), -1)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    sim = g @ g.T
    np.fill_diagonal(sim, -np.inf)
    labels = np.array(labels)
    assert (labels[sim.argmax(axis=1)] == labels).mean() > 0.95


@pytest.mark.parametrize("name", ["power", "hook", "pinch_tip", "pinch_pad", "lateral", "tripod"])
@pytest.mark.parametrize("side", ["right", "left"])
def test_grasp_site_puts_the_grip_on_the_target(name, side):
    m = HandModel()
    S = m.grasp_site(name, side, radius=0.015)
    R = S[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) > 0
    target = _random_pose(np.random.default_rng(2))
    wrist = m.wrist_pose_for(name, target, side, radius=0.015)
    np.testing.assert_allclose(wrist @ S, target, atol=1e-9)
    kp = m.local_keypoints(m.articulation(name, 0.015), side)
    # The site lies in front of the palm, within reach of the fingers.
    assert 0.03 < np.linalg.norm(S[:3, 3] - kp[WRIST]) < 0.16
    # Approach points away from the wrist, roughly the way the fingers or the palm face.
    assert S[:3, 2] @ (S[:3, 3] - kp[INDEX_MCP] * 0.5) > -0.05


def test_bad_names_and_poses_are_clear_errors():
    m = HandModel()
    with pytest.raises(ValueError, match="unknown grasp type 'fist'"):
        m.keypoints("fist", np.eye(4))
    with pytest.raises(ValueError, match="proper rotation"):
        m.keypoints("power", np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="hand side"):
        m.keypoints("power", np.eye(4), "both")
    with pytest.raises(ValueError, match="positive"):
        HandModel(0)
    assert grasp_type("hook").description


MCPS = [chain[0] for chain in FINGERS.values()]


@pytest.mark.parametrize("side", ["right", "left"])
def test_palmar_directions_of_a_wrapping_hand_face_the_bar_it_holds(side):
    m = HandModel()
    for name in ("power", "hook"):
        kp = m.local_keypoints(m.articulation(name), side)
        site = m.grasp_site(name, side)
        axis_point, axis = site[:3, 3], site[:3, 1]  # the bar's axis
        out = palmar_directions(kp)
        for b, (parent, child) in enumerate(BONES):
            if parent == WRIST or child in FINGERS["thumb"] or (name == "hook" and parent in MCPS):
                continue  # the hook's straight proximal phalanges lead to the bar, not round it
            middle = (kp[parent] + kp[child]) / 2
            to_bar = axis_point + ((middle - axis_point) @ axis) * axis - middle
            if np.linalg.norm(to_bar) < 0.01:
                continue  # the hook's bar is fitted to the middle finger; the pinky's DIP passes 5 mm from it
            assert out[b] @ to_bar > 0.5 * np.linalg.norm(to_bar), (name, side, b)
    pointing = palmar_directions(m.local_keypoints(m.articulation("pointing"), side))
    assert (pointing[4:8, 2] < -0.9).all()  # the pointing index's slight curl still faces the palm (-z)
