"""pipeline.decide end to end on the synthetic world: a rendered scene, simulated gestures, a generated bank."""

import numpy as np
import pytest

from pipeline.candidates import CandidateConfig
from pipeline.decide import VIEW_ALIGNED, DecideConfig, choose_grasp, decide, proposal_key, propose
from pipeline.grasp import closing_deviation, frobenius_deviation
from pipeline.retrieval import Memory, entries_from_table
from pipeline.rotation import hand_closing, hand_rotation
from pipeline.testing.runtime_data import build_bank, triplet_rows

LIGHT = CandidateConfig(num_seeds=16, approach_azimuths=4, num_angles=6, depths=(0.015, 0.03))


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    return build_bank(tmp_path_factory.mktemp("bank") / "bank", per_entry=3)


@pytest.fixture(scope="module")
def episode():
    """An evaluation episode with the person's gestures as exact keypoints: these tests are about the
    decision, not about sensing (tests/eval covers that)."""
    from types import SimpleNamespace

    from pipeline.eval.episode import prepare_episode
    from pipeline.eval.tasks import load_tasks
    from pipeline.observation import HandPose

    ep = prepare_episode(load_tasks()["hammer.handle"], "single", 0)
    K = ep.observation.intrinsics
    exact = {name: HandPose(K.project(g.joints_cam), g.joints_cam, g.side) for name, g in ep.gestures.items()}
    yield SimpleNamespace(observation=ep.observation, part_mask=ep.part_mask, **exact)
    ep.close()


def _task_of(bank, ids):
    con = bank.connect()
    try:
        rows = dict(con.execute("SELECT triplet_id, task FROM bank").fetchall())
    finally:
        con.close()
    return [rows[i] for i in ids]


def test_full_pipeline(bank, episode):
    cfg = DecideConfig(candidate_config=LIGHT, top_k=3)
    d = decide(episode.observation, episode.pointing, episode.grasp, bank, cfg)
    # power gesture → power-grasp triplets (hammer handles, mirrored left-hand mug bodies) → a hammer image
    tasks = _task_of(bank, d.retrieved_ids)
    assert tasks[0] == "hammer.handle" and set(tasks) <= {"hammer.handle", "mug.body"}
    assert len(d.retrieved_ids) == 3 and len(d.gesture_scores) == 3
    u, v = np.round(d.contact_pixel).astype(int)
    assert episode.part_mask[v, u]  # C^T lands on the handle the person meant
    np.testing.assert_allclose(d.R_h, hand_rotation(episode.grasp.keypoints_3d, episode.grasp.side))
    np.testing.assert_allclose(d.closing, hand_closing(episode.grasp.keypoints_3d, episode.grasp.side))
    assert d.candidates and np.allclose(d.grasp.t, d.candidates[d.chosen_index].t)
    # The default ranks by the gesture's closing axis: s_i − λ_c (1 − |c_h · y_i|).
    devs = closing_deviation(d.closing, np.stack([c.R for c in d.candidates]))
    best = np.argmax([c.score for c in d.candidates] - cfg.lam_closing * devs)
    assert d.chosen_index == best
    assert d.ranking[0] == best and sorted(d.ranking) == list(range(len(d.candidates)))
    assert d.backend == "offline/offline" and not d.notes
    assert tuple(d.pointed.roi_box) == d.roi_box
    assert {"pointing", "gesture_retrieval", "image_retrieval", "transfer", "rotation", "grasp"} <= set(d.timings)
    x0, y0, x1, y1 = d.roi_box
    assert x0 <= d.transferred_points[:, 0].min() and d.transferred_points[:, 0].max() < x1
    assert d.roi_mask[v - y0, u - x0]  # C^T is on the target object found under the pointed pixel


def test_selection_variants_share_one_proposal(bank, episode):
    closing = DecideConfig(candidate_config=LIGHT, top_k=3)
    variants = [closing, DecideConfig(candidate_config=LIGHT, top_k=3, rotation_mapping="paper"),
                DecideConfig(candidate_config=LIGHT, top_k=3, rotation=False)]
    assert len({proposal_key(c) for c in variants}) == 1
    assert proposal_key(DecideConfig(candidate_config=LIGHT, top_k=4)) != proposal_key(closing)
    assert proposal_key(DecideConfig(candidate_config=LIGHT, top_k=3, grasp_gesture=False)) != proposal_key(closing)
    proposal = propose(episode.observation, episode.pointing, episode.grasp, bank, closing)
    assert proposal.grasp is None and proposal.R_h is None and proposal.candidates
    for cfg in variants:
        alone = decide(episode.observation, episode.pointing, episode.grasp, bank, cfg)
        shared = choose_grasp(proposal, episode.grasp, cfg)
        assert shared.chosen_index == alone.chosen_index and shared.notes == alone.notes
        np.testing.assert_array_equal(shared.grasp.t, alone.grasp.t)
        np.testing.assert_array_equal(shared.grasp.R, alone.grasp.R)
    assert proposal.grasp is None and proposal.R_h is None and not proposal.notes  # choosing left it as it was


def test_the_papers_rotation_rule_ranks_by_eq_4(bank, episode):
    cfg = DecideConfig(candidate_config=LIGHT, top_k=3, rotation_mapping="paper")
    d = decide(episode.observation, episode.pointing, episode.grasp, bank, cfg)
    assert d.closing is None and d.candidates
    devs = frobenius_deviation(d.R_h, np.stack([c.R for c in d.candidates]))
    assert d.chosen_index == np.argmax([c.score for c in d.candidates] - cfg.lam * devs)
    with pytest.raises(ValueError, match="rotation_mapping"):
        DecideConfig(rotation_mapping="wrist")


def test_without_generator_the_direct_pose(bank, episode):
    d = decide(episode.observation, episode.pointing, episode.grasp, bank, DecideConfig(generator=False))
    np.testing.assert_allclose(d.grasp.t, d.contact_point)
    np.testing.assert_allclose(d.grasp.R, d.R_h)
    assert not d.candidates and d.chosen_index is None


def test_without_transfer_the_pointed_point(bank, episode):
    cfg = DecideConfig(transfer=False, generator=False)
    d = decide(episode.observation, episode.pointing, episode.grasp, bank, cfg)
    assert d.retrieved_ids == [] and d.source_id is None
    np.testing.assert_allclose(d.contact_point, d.target_point)
    assert any("transfer" in n for n in d.notes)


def test_transfer_radius_keeps_the_contact_near_the_pointed_point(bank, episode):
    cfg = DecideConfig(generator=False, transfer_radius=0.02)
    d = decide(episode.observation, episode.pointing, episode.grasp, bank, cfg)
    assert np.linalg.norm(d.contact_point - d.target_point) <= 0.02 + 0.005  # + the 3-pixel depth read-out
    assert d.source_id is not None and d.transferred_points is not None
    # Transferred points are nearest-feature matches inside the neighbourhood, on the object's mask.
    x0, y0, _, _ = d.roi_box
    for u, v in np.round(d.transferred_points).astype(int):
        assert d.roi_mask[v - y0, u - x0]


def test_without_pointing_the_whole_image(bank, episode):
    cfg = DecideConfig(pointing=False, generator=False)
    d = decide(episode.observation, episode.pointing, episode.grasp, bank, cfg)
    w, h = episode.observation.size
    x0, y0, x1, y1 = d.roi_box
    assert x1 - x0 == max(w, h) and x0 <= 0 and y0 <= 0 and x1 >= w and y1 >= h
    assert d.target_point is None and d.pointed is None and any("pointing" in n for n in d.notes)


def test_without_rotation_score_alone(bank, episode):
    d = decide(episode.observation, episode.pointing, episode.grasp, bank,
               DecideConfig(rotation=False, candidate_config=LIGHT))
    assert d.R_h is None
    assert d.chosen_index == int(np.argmax([c.score for c in d.candidates]))
    direct = decide(episode.observation, episode.pointing, episode.grasp, bank,
                    DecideConfig(rotation=False, generator=False))
    np.testing.assert_allclose(direct.grasp.R, VIEW_ALIGNED)


def test_without_grasp_gesture_image_retrieval_over_the_bank(bank, episode):
    d = decide(episode.observation, episode.pointing, None, bank, DecideConfig(generator=False))
    assert d.gesture_scores is None and d.R_h is None
    assert len(d.retrieved_ids) == 12  # the whole bank, ranked by image similarity
    assert d.image_scores == sorted(d.image_scores, reverse=True)
    off = decide(episode.observation, episode.pointing, episode.grasp, bank,
                 DecideConfig(grasp_gesture=False, rotation=False, generator=False, retrieval="image"))
    assert off.gesture_scores is None and len(off.retrieved_ids) == 12


def test_category_and_sql_filters_are_pushed_to_duckdb(bank, episode):
    d = decide(episode.observation, episode.pointing, None, bank,
               DecideConfig(retrieval="category", category="bottle", generator=False))
    assert set(_task_of(bank, d.retrieved_ids)) == {"bottle.cap"}
    d = decide(episode.observation, episode.pointing, episode.grasp, bank,
               DecideConfig(where="hand_side = 'left'", generator=False))
    assert set(_task_of(bank, d.retrieved_ids)) == {"mug.body"}
    with pytest.raises(ValueError, match="no triplet"):
        decide(episode.observation, episode.pointing, episode.grasp, bank,
               DecideConfig(where="category = 'teapot'", generator=False))
    with pytest.raises(ValueError, match="not a valid SQL predicate"):
        decide(episode.observation, episode.pointing, episode.grasp, bank,
               DecideConfig(where="no_such_column = 1", generator=False))
    with pytest.raises(ValueError, match="category"):
        DecideConfig(retrieval="category")


def test_an_in_memory_memory_works_too(episode):
    from membank import schema

    memory = Memory.from_entries(entries_from_table(schema.rows_to_table(triplet_rows(1))))
    d = decide(episode.observation, episode.pointing, episode.grasp, memory, DecideConfig(generator=False, top_k=2))
    assert len(d.retrieved_ids) == 2 and d.grasp is not None
    with pytest.raises(ValueError, match="SQL filters need a Bank"):
        decide(episode.observation, episode.pointing, episode.grasp, memory, DecideConfig(where="true"))
