"""Episodes end to end on the simulated SR3: deterministic for a seed, scored, recorded."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from pipeline.eval.episode import prepare_episode  # noqa: E402
from pipeline.eval.methods import METHODS, Runtime, run_methods  # noqa: E402
from pipeline.eval.record import FUNNEL, OUTCOMES  # noqa: E402
from pipeline.eval.tasks import load_tasks  # noqa: E402


def _run(bank, methods, task="mug.handle", scene="single", seed=2):
    prep = prepare_episode(load_tasks()[task], scene, seed)
    try:
        return prep, run_methods(prep, [METHODS[m] for m in methods], Runtime(bank))[-1]
    finally:
        prep.close()


def test_episode_is_deterministic_scored_and_order_free(tiny_bank):
    # Same episode twice; the second time another method runs first.
    prep_a, a = _run(tiny_bank, ["random_point"])
    prep_b, b = _run(tiny_bank, ["oracle", "random_point"])
    assert np.array_equal(prep_a.observation.color, prep_b.observation.color)
    assert np.array_equal(prep_a.pointing.pose.keypoints_3d, prep_b.pointing.pose.keypoints_3d)
    ja, jb = a.to_json(), b.to_json()
    ja.pop("timings"), jb.pop("timings")
    assert ja == jb
    assert a.outcome in OUTCOMES and a.point is not None
    assert a.success == (a.outcome == "success")
    assert a.success <= (a.lifted and a.part_contact)
    assert set(a.funnel) == set(FUNNEL) and a.funnel["success"] == a.success
    assert a.funnel["topk_has_part"] is None and a.funnel["source_matches_part"] is None  # no retrieval stage
    assert a.objects == 1 and a.gesture_error_mm["pointing"] > 0


def test_methods_differing_in_selection_share_the_proposal_not_the_result(tiny_bank):
    shared = ["full", "no_rotation", "paper_rotation"]
    prep = prepare_episode(load_tasks()["mug.handle"], "single", 2)
    try:
        together = run_methods(prep, [METHODS[m] for m in shared], Runtime(tiny_bank))
        assert len(prep.proposals) == 1
    finally:
        prep.close()
    for name, rec in zip(shared, together, strict=True):
        _, alone = _run(tiny_bank, [name])
        a, b = rec.to_json(), alone.to_json()
        a.pop("timings"), b.pop("timings")
        assert a == b


def test_every_execution_starts_from_the_prepared_world(tiny_bank):
    # Restoring a snapshot in the world an earlier grasp ran in kept some of that run's solver state: on
    # this cluttered episode the oracle's grasp left the scene differently after a random point's grasp.
    from pipeline.eval.episode import after_image, execute

    prep = prepare_episode(load_tasks()["mug.handle"], "clutter", 0)
    try:
        runtime = Runtime(tiny_bank)
        oracle = runtime.decide(prep, METHODS["oracle"]).grasp
        other = runtime.decide(prep, METHODS["random_point"]).grasp
        assert oracle is not None and other is not None
        first = execute(prep, oracle)
        image = after_image(prep)
        execute(prep, other)
        again = execute(prep, oracle)
        assert first["outcome"] == again["outcome"]
        assert np.array_equal(image, after_image(prep))
        assert not np.array_equal(image, prep.scene.render().rgb)  # the prepared world itself never runs
    finally:
        prep.close()


def test_episode_cli_writes_a_readable_rrd(tiny_bank, tmp_path):
    from rerun.chunk import RrdReader
    from typer.testing import CliRunner

    from membank.cli import _register_plugins, app

    _register_plugins(app)
    rrd = tmp_path / "ep.rrd"
    result = CliRunner().invoke(app, ["episode", "--bank", str(tiny_bank), "--task", "hammer.handle",
                                      "--scene", "single", "--seed", "0", "--method", "random_point",
                                      "--rrd", str(rrd), "--json"])
    assert result.exit_code == 0, result.output
    assert '"method": "random_point"' in result.output
    paths = {c.entity_path.lstrip("/") for c in RrdReader(str(rrd)).stream()}
    assert {"scene/camera/image", "summary", "episode/after"} <= paths
    bad = CliRunner().invoke(app, ["episode", "--bank", str(tiny_bank), "--task", "nope.part"])
    assert bad.exit_code == 2 and "unknown task" in bad.output


def test_run_eval_wires_suite_records_and_report(tiny_bank, tmp_path):
    from pipeline.eval.runner import EvalOptions, run_eval

    opts = EvalOptions(bank=tiny_bank, out=tmp_path / "ev", episodes=1, tasks=["hammer.handle"], scenes=["single"],
                       methods=["random_point"], workers=1, progress=False)
    report = run_eval(opts)
    rows = report["suites"]["single/seen"]
    assert [r["method"] for r in rows] == ["random_point"] and rows[0]["sr"]["n"] == 1
    assert set(rows[0]["funnel"]) == set(FUNNEL) and rows[0]["funnel"]["topk_has_part"] is None
    assert report["meta"]["seeds"] == "0…0" and report["gesture_sensing"]["single/seen"]["pointing"]["episodes"] == 1
    assert (tmp_path / "ev" / "report.md").exists() and (tmp_path / "ev" / "sr.png").exists()
    again = run_eval(opts)
    assert again["suites"] == report["suites"]  # resumed: nothing left to run, same numbers
    assert again["meta"]["runs this call"] == 0
    assert again["meta"]["wall s, all calls"] == report["meta"]["wall s, all calls"]
    more = run_eval(EvalOptions(**{**vars(opts), "methods": ["random_point", "no_generator"]}))  # resumed with more
    assert more["meta"]["runs this call"] == 1
    assert more["meta"]["wall s, all calls"] == pytest.approx(report["meta"]["wall s, all calls"]
                                                              + more["meta"]["wall s this call"], abs=0.11)
    with pytest.raises(ValueError, match="unknown tasks"):
        run_eval(EvalOptions(bank=tiny_bank, out=tmp_path / "ev2", tasks=["nope"]))
    assert EvalOptions(bank=tiny_bank, out=tmp_path, split="test", seed=3).first_seed == 1003
    with pytest.raises(ValueError, match="leave the dev split"):
        _ = EvalOptions(bank=tiny_bank, out=tmp_path, seed=995, episodes=10).first_seed


def test_methods_map_onto_decide_configs(tiny_bank):
    from types import SimpleNamespace

    from pipeline.eval.methods import resolve_methods

    tasks = load_tasks()
    rt = Runtime(tiny_bank, weights={"clip": "/models/clip"})
    prep = SimpleNamespace(task=tasks["mug.handle"], candidate_seed=7)
    by = {m.name: rt.decide_config(prep, m) for m in resolve_methods(list(METHODS), backends=["clip"])
          if m.retrieval not in ("random", "oracle")}
    assert by["full"].retrieval == "gesture" and by["full"].grasp_gesture and by["full"].rotation
    assert by["full"].candidate_config.seed == 7
    assert not by["no_pointing"].pointing and not by["no_generator"].generator and not by["no_transfer"].transfer
    assert by["robo_abc"].retrieval == "image" and by["robo_abc"].tta and by["robo_abc"].fuse == "mean"
    assert not by["robo_abc"].grasp_gesture and not by["no_grasp_gesture"].grasp_gesture
    assert by["ram"].retrieval == "category" and by["ram"].category == "Mug"
    assert by["backend:clip"].backend == "clip" and by["backend:clip"].weights == {"clip": "/models/clip"}
    # A category the bank lacks (unseen): RAM falls back to image retrieval over the whole bank.
    unseen = rt.decide_config(SimpleNamespace(task=tasks["pan.handle"], candidate_seed=0), METHODS["ram"])
    assert unseen.retrieval == "image" and unseen.category is None
    assert by["full"].rotation_mapping == "closing" and by["paper_rotation"].rotation_mapping == "paper"
    assert by["backend:clip"].embedder_name == "clip" and by["full"].embedder_name == "offline"
    # The paper ranks with CLIP whatever transfers: one ranking embedder for every row.
    ranked = Runtime(tiny_bank, weights={"clip": "/models/clip", "dift": "/models/sd"}, embedder="clip")
    dift = ranked.decide_config(prep, resolve_methods(["backend:dift"])[0])
    assert dift.backend == "dift" and dift.embedder_name == "clip"
    # Robo-ABC as the paper ran it: the pointing picks the object only, the transfer goes over all of it.
    assert by["full"].transfer_radius == by["robo_abc"].transfer_radius == 0.02
    assert by["robo_abc_object"].transfer_radius is None and by["robo_abc_object"].retrieval == "image"
    # A run's overrides reach every row but what a method sets itself.
    wide = Runtime(tiny_bank, decide_overrides={"transfer_radius": 0.05, "top_k": 3})
    assert wide.decide_config(prep, METHODS["full"]).transfer_radius == 0.05
    assert wide.decide_config(prep, METHODS["full"]).top_k == 3
    assert wide.decide_config(prep, METHODS["robo_abc_object"]).transfer_radius is None


def test_label_parts_names_the_grasped_parts_for_the_funnel(tiny_bank, tmp_path):
    import shutil

    from typer.testing import CliRunner

    from membank.bank import Bank
    from membank.cli import _register_plugins, app
    from pipeline.sim.clips import read_truth

    bank = tmp_path / "bank"
    shutil.copytree(tiny_bank, bank)
    clips = tiny_bank.parent / "hoi4d"
    _register_plugins(app)
    result = CliRunner().invoke(app, ["synth", "label-parts", str(bank), "--clips", str(clips)])
    assert result.exit_code == 0, result.output
    assert "| category | part | grasp type | hand | triplets |" in result.output
    con = Bank.open(bank).connect()
    rows = con.execute("SELECT clip, part FROM bank").fetchall()
    con.close()
    assert rows and all(part == read_truth(clips, clip)["grasped_part"] for clip, part in rows)
    again = CliRunner().invoke(app, ["synth", "label-parts", str(bank), "--clips", str(clips)])
    assert "0 triplets relabelled" in again.output


def test_a_bank_filter_limits_what_the_methods_retrieve(tiny_bank):
    everything = Runtime(tiny_bank)
    categories = sorted({everything.triplet_part(i)[0] for i in _all_ids(everything)})
    assert len(categories) == 2  # mug and hammer
    kept = categories[0]
    runtime = Runtime(tiny_bank, where=f"category = '{kept}'")
    prep = prepare_episode(load_tasks()["mug.handle"], "single", 2)
    try:
        for name in ("full", "robo_abc"):
            decided = runtime.decide(prep, METHODS[name])
            assert decided.retrieved and all(runtime.triplet_part(i)[0] == kept for i in decided.retrieved)
    finally:
        prep.close()


def _all_ids(runtime):
    return runtime.bank.select(("triplet_id",)).column("triplet_id").to_pylist()


def test_resuming_with_another_bank_filter_or_decision_setting_is_refused(tiny_bank, tmp_path):
    from pipeline.eval.runner import EvalOptions, run_eval

    (tmp_path / "report.json").write_text('{"meta": {"bank filter": "hash(triplet_id) % 2 = 0"}}')
    with pytest.raises(ValueError, match="bank filter"):
        run_eval(EvalOptions(bank=tiny_bank, out=tmp_path, episodes=1, tasks=["mug.handle"], scenes=["single"],
                             methods=["oracle"], progress=False))
    (tmp_path / "report.json").write_text('{"meta": {"bank filter": "none", "decide overrides": "none"}}')
    with pytest.raises(ValueError, match="decide overrides 'none', not 'transfer_radius=None'"):
        run_eval(EvalOptions(bank=tiny_bank, out=tmp_path, episodes=1, tasks=["mug.handle"], scenes=["single"],
                             methods=["oracle"], progress=False, decide_overrides={"transfer_radius": None}))


def test_a_grasp_the_arm_cannot_carry_out_falls_back_on_the_next_candidate(tiny_bank):
    from dataclasses import replace

    from pipeline.eval.episode import execute, score
    from pipeline.grasp import Grasp

    prep = prepare_episode(load_tasks()["mug.handle"], "single", 2)
    try:
        decided = Runtime(tiny_bank).decide(prep, METHODS["oracle"])
        g = decided.grasp
        assert decided.alternatives and not any(a is g for a in decided.alternatives)
        alone = execute(prep, g)
        # Two metres further along the camera's view: out of the arm's reach.
        away = Grasp(g.t + [0.0, 0.0, 2.0], g.R, g.width, g.depth, g.height, g.score)
        assert execute(prep, away)["outcome"] == "unreachable"
        rec = score(prep, "oracle", replace(decided, grasp=away, alternatives=[g, *decided.alternatives]))
        assert rec.plan_rank == 1
        assert rec.outcome == alone["outcome"] and alone["plan_rank"] == 0
    finally:
        prep.close()
