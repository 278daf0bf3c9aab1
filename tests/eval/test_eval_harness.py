"""The evaluation harness with a stand-in episode runner: suite, resume, parallel determinism, report."""

import json
import zlib

import numpy as np
import pytest

from pipeline.eval.methods import METHODS, method_stages, resolve_methods
from pipeline.eval.record import FUNNEL, EpisodeRecord, RecordStore
from pipeline.eval.report import build_report, render_markdown, write_report
from pipeline.eval.runner import build_suite, plan, run_plan


def fake_runner_factory():
    """Success probability depends on the method, draws depend only on (task, scene, seed, method)."""
    p = {"full": 0.9, "no_pointing": 0.2, "robo_abc": 0.3}

    def run(spec, methods):
        out = []
        for m in methods:
            rng = np.random.default_rng([spec.seed, zlib.crc32(spec.task.encode()), zlib.crc32(m.name.encode())])
            ok = bool(rng.random() < p.get(m.name, 0.5))
            outcome = "success" if ok else "no_contact"
            dtm = 0.0 if ok else float(rng.random() * 0.3)
            funnel = {k: (ok if v is not None else None) for k, v in method_stages(m).items()}
            funnel.update(contact_on_part=ok, executed=True, success=ok)
            out.append(EpisodeRecord(spec.task, spec.scene, spec.seed, m.name, outcome=outcome, success=ok, lifted=ok,
                                     dtm=dtm, dtm_crop=dtm * 3, funnel=funnel, objects=4,
                                     gesture_error_mm={"pointing": 10.0 + spec.seed, "grasp": None}))
        return out

    return run


def failing_factory():
    def run(spec, methods):
        if spec.seed == 1:
            raise RuntimeError("boom")
        return fake_runner_factory()(spec, methods)

    return run


def test_suite_and_methods():
    suite = build_suite(["a", "b"], ["single", "clutter"], 3, seed=10)
    assert len(suite) == 12 and suite[0].seed == 10 and suite[-1].seed == 12
    assert [s.seed for s in suite[:4]] == [10] * 4  # interleaved by seed
    with pytest.raises(ValueError, match="scene"):
        build_suite(["a"], ["kitchen"], 1)
    ms = resolve_methods(["full", "robo_abc", "full"], backends=["clip"])
    assert [m.name for m in ms] == ["full", "robo_abc", "backend:clip"]
    with pytest.raises(ValueError, match="unknown method"):
        resolve_methods(["nope"])


def test_resume_and_torn_line(tmp_path):
    suite = build_suite(["a", "b"], ["clutter"], 4)
    methods = resolve_methods(["full", "no_pointing", "robo_abc"])
    store = RecordStore(tmp_path)
    work = plan(suite[:5], methods, store.done())
    assert run_plan(work, fake_runner_factory, store, progress=False) == 15
    # A crash mid-write leaves a torn line; the next run ignores it and completes the rest.
    with store.path.open("a") as f:
        f.write('{"task": "a", "sce')
    work = plan(suite, methods, store.done())
    assert work.skipped == 15 and work.runs == 9
    run_plan(work, fake_runner_factory, store, progress=False)
    assert len(store.load()) == 24
    assert plan(suite, methods, store.done()).runs == 0


def test_parallel_equals_serial(tmp_path):
    suite = build_suite(["a", "b", "c"], ["single", "clutter"], 3)
    methods = resolve_methods(["full", "robo_abc"])
    serial, parallel = RecordStore(tmp_path / "s"), RecordStore(tmp_path / "p")
    run_plan(plan(suite, methods, set()), fake_runner_factory, serial, workers=1, progress=False)
    run_plan(plan(suite, methods, set()), fake_runner_factory, parallel, workers=2, progress=False)
    key = lambda r: r.key  # noqa: E731
    assert sorted((r.to_json() for r in serial.load()), key=json.dumps) == sorted(
        (r.to_json() for r in parallel.load()), key=json.dumps)
    assert sorted(serial.load(), key=key)[0].key == sorted(parallel.load(), key=key)[0].key


def test_failure_is_recorded_and_run_goes_on(tmp_path):
    suite = build_suite(["a"], ["clutter"], 3)
    store = RecordStore(tmp_path)
    run_plan(plan(suite, resolve_methods(["full"]), set()), failing_factory, store, progress=False)
    recs = {r.seed: r for r in store.load()}
    assert recs[1].outcome == "error" and "boom" in recs[1].error
    assert recs[0].outcome != "error" and recs[2].outcome != "error"


def test_report(tmp_path):
    suite = build_suite(["a", "b"], ["clutter"], 30)
    methods = resolve_methods(["full", "no_pointing", "robo_abc"])
    store = RecordStore(tmp_path)
    run_plan(plan(suite, methods, set()), fake_runner_factory, store, progress=False)
    report = write_report(tmp_path, list(METHODS), meta={"bank": "x"})
    rows = {r["method"]: r for r in report["suites"]["clutter/seen"]}
    assert rows["full"]["sr"]["n"] == 60
    assert rows["full"]["sr"]["low"] > rows["no_pointing"]["sr"]["high"]
    assert report["paired"]["clutter/seen"]["no_pointing"]["low"] > 0
    # The funnel: counts per stage, null for a stage the method does not have (Robo-ABC: no gesture top-K).
    full, robo = rows["full"]["funnel"], rows["robo_abc"]["funnel"]
    assert list(full) == list(FUNNEL) and full["success"] == rows["full"]["sr"]["successes"]
    assert robo["topk_has_part"] is None and robo["source_matches_part"] == rows["robo_abc"]["sr"]["successes"]
    picks = report["target_picks"]["clutter/seen"]
    assert picks["chance"] == pytest.approx(0.25) and picks["picks"]["n"] == 60
    sensing = report["gesture_sensing"]["clutter/seen"]
    assert sensing["pointing"]["episodes"] == 60 and sensing["pointing"]["median_mm"] == pytest.approx(24.5)
    assert sensing["grasp"]["sensed"] == 0 and sensing["grasp"]["median_mm"] is None
    md = (tmp_path / "report.md").read_text()
    assert "| Full pipeline |" in md and "w/o pointing gesture" in md and "Per-task" in md
    assert "Stage funnel" in md and "± half-width" in md and "chance (1 / objects) is 25%" in md
    assert rows["full"]["dtm_crop"]["n"] == 60
    assert json.loads((tmp_path / "report.json").read_text())["meta"]["bank"] == "x"
    assert (tmp_path / "sr.png").stat().st_size > 1000
    assert render_markdown(build_report([], list(METHODS))) == ""
