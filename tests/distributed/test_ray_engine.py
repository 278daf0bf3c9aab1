import json

import pytest
from distributed_clips import BAD_CLIP, CLIPS, RUN_ID, assert_same_bank, bank_rows, failures, ingest
from ray_faults import FaultyRayEngine

from membank.ingest import engines, jobs


def test_ray_engine_makes_the_same_bank_as_the_local_engine(ray_cluster, dataset, reference_bank, tmp_path):
    bank = tmp_path / "bank"
    summary = ingest(dataset, bank, engine="ray", workers=2)
    assert (summary.clips_ok, summary.clips_failed, summary.clips_skipped) == (len(CLIPS), 1, 0)
    assert_same_bank(bank, reference_bank)
    assert failures(bank) == failures(reference_bank)
    assert [f[0] for f in failures(bank)] == [BAD_CLIP]
    reference = json.loads((reference_bank / "runs" / RUN_ID / jobs.SUMMARY_FILE).read_text())
    ours = json.loads((bank / "runs" / RUN_ID / jobs.SUMMARY_FILE).read_text())
    for key in ("clips_total", "clips_ok", "clips_empty", "clips_failed", "clips_skipped", "triplets_added"):
        assert ours[key] == reference[key], key

    # Resume: the same run again skips every clip and adds nothing.
    again = ingest(dataset, bank, engine="ray", workers=2)
    assert again.clips_skipped == len(CLIPS) + 1 and again.triplets_added == 0
    assert_same_bank(bank, reference_bank)


def test_a_worker_killed_mid_clip_is_retried(ray_cluster, dataset, reference_bank, tmp_path):
    victim = CLIPS[2][0]
    marks = tmp_path / "marks"
    marks.mkdir()
    bank = tmp_path / "bank"
    engine = FaultyRayEngine(victim, marks, times=2, workers=2, retries=2)
    summary = ingest(dataset, bank, engine_object=engine)
    assert len(list(marks.glob("kill-*"))) == 2, "the worker was not killed"
    assert summary.clips_ok == len(CLIPS) and summary.clips_failed == 1
    assert_same_bank(bank, reference_bank)  # no duplicates, no gaps
    assert failures(bank) == failures(reference_bank)


def test_a_clip_whose_worker_always_dies_is_a_failure_and_resumes(ray_cluster, dataset, reference_bank, tmp_path):
    victim = CLIPS[0][0]
    marks = tmp_path / "marks"
    marks.mkdir()
    bank = tmp_path / "bank"
    engine = FaultyRayEngine(victim, marks, times=99, workers=2, retries=1)
    summary = ingest(dataset, bank, engine_object=engine)
    assert len(list(marks.glob("kill-*"))) == 2  # first attempt + one retry
    assert summary.clips_ok == len(CLIPS) - 1 and summary.clips_failed == 2
    worker_failures = [f for f in failures(bank) if f[1] == "worker"]
    assert [f[0] for f in worker_failures] == [victim]
    assert "worker died on all 2 attempt(s)" in worker_failures[0][2]
    ids = bank_rows(bank).column("clip").to_pylist()
    assert victim not in ids and len(set(ids)) == len(CLIPS) - 1

    # A clip lost to dead workers is not marked done: resuming the run redoes just that clip.
    again = ingest(dataset, bank, engine="ray", workers=2)
    assert again.clips_skipped == len(CLIPS) and again.clips_ok == 1
    assert_same_bank(bank, reference_bank)


def test_bad_engine_options():
    with pytest.raises(ValueError, match="engine"):
        engines.make_engine(2, engine="spark")
    from membank.ingest.ray_engine import RayEngine

    with pytest.raises(ValueError, match="retries"):
        RayEngine(workers=1, retries=-1)


def test_an_unreachable_cluster_address_fails_fast():
    import socket

    from membank.ingest.ray_engine import _check_reachable

    with socket.socket() as s:  # a port nobody listens on once this closes
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
        with pytest.raises(ConnectionError, match=f"127.0.0.1:{port}"):
            _check_reachable(address, timeout=2)
    _check_reachable("auto")  # left to Ray
