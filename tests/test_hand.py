import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from membank import hand


def _hand(seed: int) -> np.ndarray:
    """A plausible right hand (metres): a palm fan of fingers with random flexion."""
    rng = np.random.default_rng(seed)
    kp = np.zeros((21, 3))
    bases = {"thumb": (0.025, -0.02), "index": (0.09, -0.025), "middle": (0.095, 0.0),
             "ring": (0.09, 0.02), "pinky": (0.08, 0.04)}
    for name, (forward, side) in bases.items():
        chain = hand.FINGERS[name]
        direction = np.array([1.0, side * 4, 0.0])
        direction /= np.linalg.norm(direction)
        p = np.array([forward * (0.4 if name == "thumb" else 1.0), side, 0.0])
        for j, idx in enumerate(chain):
            kp[idx] = p
            bend = rng.uniform(0.0, 0.6)
            c, s = np.cos(bend), np.sin(bend)
            direction = np.array([c * direction[0], direction[1], -s + 0 * direction[2]])
            direction /= np.linalg.norm(direction)
            p = p + 0.03 * direction * (1 if j < 3 else 0.7)
    return kp + rng.normal(0, 1e-3, kp.shape)


seeds = st.integers(0, 10_000)
rotations = st.integers(0, 10_000).map(lambda s: Rotation.random(random_state=s).as_matrix())


@settings(max_examples=60, deadline=None)
@given(seed=seeds, R=rotations, t=st.lists(st.floats(-2, 2), min_size=3, max_size=3),
       scale=st.floats(0.05, 20.0), side=st.sampled_from(hand.HAND_SIDES))
def test_canonicalize_is_invariant_to_similarity_transforms(seed, R, t, scale, side):
    kp = _hand(seed)
    moved = scale * kp @ R.T + np.asarray(t)
    np.testing.assert_allclose(hand.canonicalize(moved, side), hand.canonicalize(kp, side), atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(seed=seeds, R=rotations)
def test_mirrored_right_hand_canonicalised_as_left_equals_original_as_right(seed, R):
    kp = _hand(seed) @ R.T
    np.testing.assert_allclose(hand.canonicalize(hand.mirror(kp), "left"), hand.canonicalize(kp, "right"),
                               atol=1e-5)


def test_canonical_frame_puts_reference_joints_where_alg1_says():
    canon = hand.canonicalize(_hand(3), "right")
    np.testing.assert_allclose(canon[hand.WRIST], 0, atol=1e-6)
    np.testing.assert_allclose(canon[hand.INDEX_MCP], [1, 0, 0], atol=1e-6)
    assert abs(canon[hand.PINKY_MCP, 2]) < 1e-6  # pinky MCP lies in the canonical x–y plane
    assert canon.dtype == np.float32


def test_left_and_right_of_one_shape_differ_without_mirroring():
    kp = _hand(5)
    assert not np.allclose(hand.canonicalize(kp, "right"), hand.canonicalize(kp, "left"), atol=1e-3)


def test_batch_matches_single():
    kps = np.stack([_hand(s) for s in range(5)])
    sides = np.array(["right", "left", "right", "left", "left"])
    batch = hand.canonicalize_batch(kps, sides)
    for k, s, b in zip(kps, sides, batch, strict=True):
        np.testing.assert_array_equal(hand.canonicalize(k, s), b)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda k: k.__setitem__(hand.INDEX_MCP, k[hand.WRIST]), "wrist and index_mcp coincide"),
        (lambda k: k.__setitem__(hand.PINKY_MCP, 2 * k[hand.INDEX_MCP] - k[hand.WRIST]), "collinear"),
        (lambda k: k.__setitem__((hand.RING_TIP, 1), np.nan), "ring_tip"),
    ],
)
def test_degenerate_hands_raise_and_name_the_joints(mutate, message):
    kp = _hand(1)
    mutate(kp)
    with pytest.raises(ValueError, match=message):
        hand.canonicalize(kp, "right")


def test_shape_and_side_errors():
    with pytest.raises(ValueError, match="shape"):
        hand.validate(np.zeros((20, 3)))
    with pytest.raises(ValueError, match="hand side"):
        hand.canonicalize(_hand(0), "up")  # type: ignore[arg-type]


@settings(max_examples=20, deadline=None)
@given(seed=seeds, R=rotations)
def test_bone_lengths_survive_rigid_motion_and_mirroring(seed, R):
    kp = _hand(seed)
    np.testing.assert_allclose(hand.bone_lengths(hand.mirror(kp @ R.T)), hand.bone_lengths(kp), atol=1e-12)
    assert len(hand.BONES) == 20


@settings(max_examples=20, deadline=None)
@given(seed=seeds, R=rotations)
def test_palmar_directions_are_unit_normals_of_the_bones_that_turn_with_the_hand_and_its_mirror(seed, R):
    kp = _hand(seed)
    kp[list(hand.FINGERS["pinky"])] = kp[hand.PINKY_MCP] + np.outer([0.0, 1.0, 2.0, 3.0], [0.025, 0.01, 0.0])
    out = hand.palmar_directions(kp)
    parents, children = np.array(hand.BONES).T
    bones = kp[children] - kp[parents]
    curled = np.linalg.norm(out, axis=1) > 0
    assert not curled[16:].any()  # the straight pinky has no palmar side to tell
    np.testing.assert_allclose(np.linalg.norm(out[curled], axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("bk,bk->b", out, bones), 0.0, atol=1e-12)
    np.testing.assert_allclose(hand.palmar_directions(kp @ R.T), out @ R.T, atol=1e-9)
    np.testing.assert_allclose(hand.palmar_directions(hand.mirror(kp)), out * [-1.0, 1.0, 1.0], atol=1e-12)
    with pytest.raises(ValueError, match="one hand"):
        hand.palmar_directions(np.zeros((2, 21, 3)))
