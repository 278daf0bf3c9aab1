import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from membank.hand import canonicalize_batch, mirror
from pipeline.retrieval import GestureIndex
from pipeline.testing.runtime_data import random_hands

N = 10_000


@pytest.fixture(scope="module")
def bank_hands():
    hands = random_hands(N, seed=11)
    sides = np.where(np.arange(N) % 3 == 0, "left", "right")
    # store left hands as real left hands: the mirror images of generated right hands
    hands[sides == "left"] = mirror(hands[sides == "left"])
    ids = [f"t{i:05d}" for i in range(N)]
    return ids, hands, sides


def _brute_force(gestures, sides, query_vec, side, k, mirror_on):
    g = gestures.reshape(len(gestures), -1).astype(np.float64)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    s = g @ (query_vec / np.linalg.norm(query_vec))
    if not mirror_on:
        s[sides != side] = -np.inf
    order = np.argsort(-s, kind="stable")[:k]
    return order, s[order]


@pytest.mark.parametrize("mirror_on", [True, False])
def test_topk_equals_brute_force_on_10k(bank_hands, mirror_on):
    ids, hands, sides = bank_hands
    gestures = canonicalize_batch(hands, sides)
    index = GestureIndex(ids, gestures, sides, mirror=mirror_on)
    queries = random_hands(20, seed=99)
    for qi, q in enumerate(queries):
        side = "left" if qi % 2 else "right"
        q = mirror(q) if side == "left" else q
        got_ids, got_scores = index.topk(q, side, k=10)
        qv = canonicalize_batch(q[None], side)[0].ravel().astype(np.float64)
        order, ref = _brute_force(gestures, sides, qv, side, 10, mirror_on)
        assert list(got_ids) == [ids[i] for i in order]
        np.testing.assert_allclose(got_scores, ref, atol=1e-5)
        if not mirror_on:
            assert all(sides[int(i[1:])] == side for i in got_ids)


def test_rigid_motion_and_scale_retrieve_itself_first(bank_hands):
    ids, hands, sides = bank_hands
    index = GestureIndex.from_keypoints(ids, hands, sides, mirror=False)
    rng = np.random.default_rng(5)
    for i in rng.choice(N, 25, replace=False):
        Q = Rotation.random(random_state=int(i)).as_matrix()
        moved = rng.uniform(0.3, 3.0) * hands[i] @ Q.T + rng.normal(0, 1.0, 3)
        got, scores = index.topk(moved, sides[i], k=3)
        assert got[0] == ids[i]
        assert scores[0] == pytest.approx(1.0, abs=1e-5)


def test_left_query_with_mirroring_retrieves_its_right_twin():
    hands = random_hands(500, seed=4)
    ids = [f"r{i}" for i in range(500)]
    right_only = GestureIndex.from_keypoints(ids, hands, ["right"] * 500, mirror=True)
    rng = np.random.default_rng(0)
    for i in rng.choice(500, 10, replace=False):
        Q = Rotation.random(random_state=int(i)).as_matrix()
        left_query = mirror(hands[i] @ Q.T)
        got, scores = right_only.topk(left_query, "left", k=1)
        assert got[0] == ids[i] and scores[0] == pytest.approx(1.0, abs=1e-5)
    no_mirror = GestureIndex.from_keypoints(ids, hands, ["right"] * 500, mirror=False)
    got, _ = no_mirror.topk(mirror(hands[0]), "left", k=5)
    assert len(got) == 0  # no left hands stored, and mirroring is off


def test_index_errors():
    hands = random_hands(3)
    with pytest.raises(ValueError, match="63"):
        GestureIndex(["a", "b", "c"], np.zeros((3, 60)), ["right"] * 3)
    with pytest.raises(ValueError, match="differ in number"):
        GestureIndex(["a"], canonicalize_batch(hands, "right"), ["right"] * 3)
    with pytest.raises(ValueError, match="hand_side"):
        GestureIndex(["a", "b", "c"], canonicalize_batch(hands, "right"), ["right", "up", "left"])
    index = GestureIndex(["a", "b", "c"], canonicalize_batch(hands, "right"), ["right"] * 3)
    got, _ = index.topk(hands[1], "right", k=10)
    assert len(got) == 3 and got[0] == "b"
    with pytest.raises(ValueError, match="k must"):
        index.topk(hands[1], "right", k=0)


def test_index_from_a_bank_pushes_filters_to_duckdb_and_skips_rejected(tmp_path):
    from membank import curate, schema
    from membank.hand import canonicalize
    from pipeline.testing.runtime_data import build_bank

    bank = build_bank(tmp_path / "bank", per_entry=2)
    table = bank.read_triplets(["triplet_id", "hand_side", "gesture", "category", "keypoints_3d"])
    full = GestureIndex.from_bank(bank)
    assert len(full) == table.num_rows == 8
    kp = schema.keypoints_3d(table)
    ids, sides = table.column("triplet_id").to_pylist(), table.column("hand_side").to_pylist()
    got, score = full.topk(kp[3], sides[3], k=1)
    assert got[0] == ids[3] and score[0] == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(canonicalize(kp[3], sides[3]).ravel(), schema.gestures(table)[3].ravel(), atol=1e-5)
    mugs = GestureIndex.from_bank(bank, where="category = 'mug' AND hand_side = 'right'")
    cats = dict(zip(ids, table.column("category").to_pylist(), strict=True))
    assert len(mugs) == 2 and {cats[i] for i in mugs.ids} == {"mug"}
    curate.flag(bank, [ids[0]], reason="test")
    after = GestureIndex.from_bank(bank)
    assert len(after) == 7 and ids[0] not in set(after.ids)
    with pytest.raises(ValueError, match="not a valid SQL predicate"):
        GestureIndex.from_bank(bank, where="nonsense ==")
