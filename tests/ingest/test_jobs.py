"""The ingest job end to end through the CLI: bad inputs, resume, SIGKILL crash safety, info and sql."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from ingest_clips import CLIP, membank, write_drawn

from membank.bank import Bank
from membank.ingest import clip_task, jobs, results
from membank.ingest.contact import MiningOptions
from membank.ingest.hoi4d import Hoi4dRoots

GOOD = [CLIP, "ZY20210800002/H2/C5/N03/S101/s02/T2", "ZY20210800001/H1/C13/N04/S100/s01/T1"]


def _dataset(root, clips=GOOD):
    for i, clip in enumerate(clips):
        cam2 = not clip.startswith("ZY20210800001")
        write_drawn(root, clip=clip, seed=i, draw=dict(camera_shift=0.02 * i),
                    mask_folder="shift_mask" if cam2 else "mask")


class _Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    """One good clip and five broken ones, each broken in one way."""
    root = tmp_path_factory.mktemp("bad")
    write_drawn(root, clip=GOOD[0])
    broken = {
        "ZY20210800001/H1/C2/N02/S100/s01/T1": "truncated mp4",
        "ZY20210800001/H1/C2/N03/S100/s01/T1": "8-bit depth",
        "ZY20210800001/H1/C2/N04/S100/s01/T1": "evil pickle",
        "ZY20210800001/H1/C2/N05/S100/s01/T1": "no hand pose",
        "ZY20210800001/H1/C2/N06/S100/s01/T1": "empty color.json",
    }
    marker = root / "PWNED"
    for clip, what in broken.items():
        c = write_drawn(root, clip=clip, depth_pix_fmt="gray" if what == "8-bit depth" else "gray16le")
        if what == "truncated mp4":
            mp4 = root / clip / "align_rgb/image.mp4"
            mp4.write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 3])
        elif what == "evil pickle":
            for f in c.hands["right"]:
                (root / "handpose/refinehandpose_right" / clip / f"{f}.pickle").write_bytes(
                    pickle.dumps({"kps2D": _Exploit(marker)}, protocol=2))
        elif what == "no hand pose":
            for p in (root / "handpose/refinehandpose_right" / clip).iterdir():
                p.unlink()
        elif what == "empty color.json":
            (root / clip / "action/color.json").write_text("")
    bank = root.parent / (root.name + "-bank")
    out = membank("ingest", "hoi4d", str(root), "--out", str(bank), "-j", "2", "--no-progress", subprocess_run=True)
    return root, bank, broken, out, marker


def test_bad_inputs_become_failure_records(bad_inputs):
    root, bank, broken, out, marker = bad_inputs
    assert out.returncode == 1, out.stderr
    assert "1 ok" in out.stdout and "5 failed" in out.stdout
    run_dir = next((bank / "runs").iterdir())
    failures = {f["clip"]: f for f in map(json.loads, (run_dir / "failures.jsonl").read_text().splitlines())}
    assert set(failures) == set(broken)
    expect = {
        "truncated mp4": ("decode", "image.mp4"),
        "8-bit depth": ("decode", "not 16-bit"),
        "evil pickle": ("hands", "not plain data"),
        "no hand pose": ("hands", "no hand pose"),
        "empty color.json": ("events", "empty action file"),
    }
    for clip, what in broken.items():
        stage, text = expect[what]
        assert failures[clip]["stage"] == stage, (what, failures[clip])
        assert text in failures[clip]["error"], (what, failures[clip])
    assert not marker.exists()  # the pickle's payload never ran
    con = Bank.open(bank).connect()
    assert con.execute("select clip from triplets").fetchall() == [(GOOD[0],)]


def test_sql_and_info(bad_inputs):
    _, bank, _, _, _ = bad_inputs
    out = membank("sql", str(bank), "select category, count(*) from triplets group by 1")
    assert out.returncode == 0, out.stderr
    assert "Mug" in out.stdout and "(1 rows)" in out.stdout
    out = membank("sql", str(bank), "select category, count(*) as n, image from triplets group by all", "-f", "json")
    assert json.loads(out.stdout)[0]["n"] == 1
    out = membank("sql", str(bank), "select clip, contact_frame from bank", "-f", "csv")
    assert out.stdout.splitlines() == ["clip,contact_frame", f"{GOOD[0]},12"]
    out = membank("sql", str(bank), "select nope from triplets")
    assert out.returncode == 2 and "SQL error" in out.stderr
    out = membank("info", str(bank))
    assert out.returncode == 0, out.stderr
    assert "by category: Mug 1" in out.stdout and "runs (1)" in out.stdout and "1 ok / 5 failed" in out.stdout
    assert membank("info", str(bank / "runs")).returncode == 2


def test_resume_and_filters(tmp_path):
    root, bank = tmp_path / "ds", tmp_path / "bank"
    _dataset(root)
    lst = tmp_path / "list.txt"
    lst.write_bytes(("\r\n".join([GOOD[1], GOOD[2], GOOD[1]]) + "\r\n").encode())
    out = membank("ingest", "hoi4d", str(root), "--out", str(bank), "--clips", str(lst), "-c", "Bottle",
                  "-j", "1", "--no-progress")
    assert out.returncode == 0, out.stderr
    con = Bank.open(bank).connect()
    assert con.execute("select clip from triplets").fetchall() == [(GOOD[1],)]
    out = membank("ingest", "hoi4d", str(root), "--out", str(bank), "--limit", "2", "-j", "1", "--no-progress")
    assert "2 ok" in out.stdout
    again = membank("ingest", "hoi4d", str(root), "--out", str(bank), "--limit", "2", "-j", "1", "--no-progress")
    assert "0 ok" in again.stdout and "2 skipped" in again.stdout
    redo = membank("ingest", "hoi4d", str(root), "--out", str(bank), "--no-resume", "-j", "1", "--no-progress")
    assert "3 ok" in redo.stdout and "0 triplets added (3 already in the bank)" in redo.stdout
    con = Bank.open(bank).connect()
    assert con.execute("select count(*), count(distinct triplet_id) from triplets").fetchall() == [(3, 3)]


def test_process_pool_matches_serial(tmp_path):
    root = tmp_path / "ds"
    _dataset(root)
    roots = Hoi4dRoots.discover(root)
    clips = jobs.select_clips(roots)
    opts = clip_task.IngestOptions("r", MiningOptions(crop_size=64))
    s1 = jobs.run_ingest(tmp_path / "b1", roots, clips, opts, workers=1, progress=False)
    s2 = jobs.run_ingest(tmp_path / "b2", roots, clips, opts, workers=2, progress=False)
    assert s1.clips_ok == s2.clips_ok == 3
    t1 = Bank.open(tmp_path / "b1").read_triplets().sort_by("triplet_id")
    t2 = Bank.open(tmp_path / "b2").read_triplets().sort_by("triplet_id")
    assert t1.equals(t2)
    assert 0 < s1.io_seconds < s1.worker_seconds


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "Ctrl-C"])
def test_killed_mid_run_then_rerun_gives_exactly_the_uninterrupted_triplets(tmp_path, sig):
    root = tmp_path / "ds"
    clips = [f"ZY20210800001/H1/C2/N{n:02d}/S100/s01/T1" for n in range(1, 11)]
    _dataset(root, clips)
    reference = tmp_path / "reference"
    assert membank("ingest", "hoi4d", str(root), "--out", str(reference), "-j", "1", "--no-progress").returncode == 0
    bank = tmp_path / "bank"
    code = "import sys; from membank.cli import main; sys.argv = ['membank', *sys.argv[1:]]; main()"
    proc = subprocess.Popen([sys.executable, "-c", code, "ingest", "hoi4d", str(root), "--out", str(bank), "-j", "1",
                             "--flush-rows", "1", "--no-progress"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    shards = bank / "triplets"
    deadline = time.time() + 60
    while time.time() < deadline and len(list(shards.glob("part-*.parquet"))) < 2:
        time.sleep(0.005)
    alive = proc.poll() is None
    proc.send_signal(sig)
    rc = proc.wait(timeout=60)
    assert alive, "the job finished before it could be killed"
    if sig == signal.SIGINT:  # Ctrl-C: buffered rows flushed, summary written, exit code 130
        assert rc == 130
        run_dir = next((bank / "runs").iterdir())
        assert json.loads((run_dir / "summary.json").read_text())["interrupted"] is True
    written = list(shards.glob("part-*.parquet"))
    assert 2 <= len(written) < 10
    for shard in written:  # every committed shard is complete, readable Parquet
        assert pq.read_table(shard).num_rows == 1
    rerun = membank("ingest", "hoi4d", str(root), "--out", str(bank), "-j", "1", "--no-progress")
    assert rerun.returncode == 0, rerun.stderr
    got = Bank.open(bank).connect()
    want = Bank.open(reference).connect()
    q = "select triplet_id, clip, contact_frame, source_frame, keypoints_3d, contact_points from triplets order by 1"
    rows = got.execute(q).fetchall()
    assert rows == want.execute(q).fetchall()
    assert len(rows) == 10 and len({r[0] for r in rows}) == 10
    assert Bank.open(bank).manifest["counts"]["triplets"] == 10
    kp = np.array(rows[0][4])
    assert kp.shape == (63,)


def test_a_dying_worker_costs_only_its_clip():
    from ingest_clips import die_on_item

    from membank.ingest.clip_task import ClipSpec
    from membank.ingest.engines import ProcessPoolEngine

    items = [ClipSpec(f"c{i}", None) for i in range(3)]
    engine = ProcessPoolEngine(2, retries=1)
    try:
        spec_die = ClipSpec("die", None)
        out = list(engine.map_unordered(_clip_or_die, [*items[:2], spec_die, items[2]]))
    finally:
        engine.close()
    ok = sorted(r for r in out if isinstance(r, str))
    failed = [r for r in out if not isinstance(r, str)]
    assert ok == ["c0", "c1", "c2"]
    assert [(f.clip, f.failure["stage"]) for f in failed] == [("die", results.WORKER_STAGE)]
    assert die_on_item  # imported so forkserver workers can resolve the module


def _clip_or_die(spec):
    from ingest_clips import die_on_item

    return die_on_item(spec.clip)


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--categories", "Spoon"], "unknown HOI4D category"), (["--mano", "/nonexistent"], "is not a folder"),
     (["--crop-size", "-1"], "--crop-size"), (["--clips", "/nonexistent.txt"], "nonexistent.txt")],
)
def test_option_errors(tmp_path, args, message):
    write_drawn(tmp_path / "ds")
    out = membank("ingest", "hoi4d", str(tmp_path / "ds"), "--out", str(tmp_path / "bank"), *args)
    assert out.returncode == 2 and message in out.stderr, out.stderr


def test_missing_root_and_empty_root(tmp_path):
    out = membank("ingest", "hoi4d", str(tmp_path / "nope"), "--out", str(tmp_path / "bank"))
    assert out.returncode == 2 and "not a folder" in out.stderr
    (tmp_path / "empty").mkdir()
    out = membank("ingest", "hoi4d", str(tmp_path / "empty"), "--out", str(tmp_path / "bank"))
    assert out.returncode == 2 and "no clips" in out.stderr


def test_no_source_surface_keeps_the_contact_frame_points(tmp_path):
    from membank.ingest.contact import mine_clip
    from membank.ingest.hoi4d import Hoi4dClip

    root = tmp_path / "ds"
    write_drawn(root)
    points = {}
    for flag, surface in (("--source-surface", True), ("--no-source-surface", False)):
        bank = tmp_path / flag
        out = membank("ingest", "hoi4d", str(root), "--out", str(bank), flag, "-j", "1", "--no-progress")
        assert out.returncode == 0, out.stderr
        (stored,) = Bank.open(bank).connect().execute("select contact_points from triplets").fetchall()
        mined = mine_clip(Hoi4dClip(Hoi4dRoots.discover(root), CLIP), MiningOptions(source_surface=surface))
        np.testing.assert_allclose(np.asarray(stored[0]), mined.rows[0]["contact_points"], atol=1e-5)
        points[surface] = np.asarray(stored[0])
    assert not np.allclose(points[True], points[False])  # the two miners differ on this clip
