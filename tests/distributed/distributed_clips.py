"""A small HOI4D-layout dataset for the engine tests, and helpers to ingest it and compare banks."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa

from membank import storage
from membank.bank import Bank
from membank.ingest import clip_task, engines, jobs
from membank.ingest.hoi4d import Hoi4dRoots, drawn, writer

RUN_ID = "dist-test"
# (clip id, draw_clip kwargs): right and left hands, a moving camera, different contact frames.
CLIPS = [
    ("ZY20210800001/H1/C2/N01/S100/s01/T1", {"seed": 0}),
    ("ZY20210800001/H1/C2/N02/S100/s01/T1", {"seed": 1, "contact_frame": 10}),
    ("ZY20210800001/H2/C2/N03/S101/s02/T1", {"seed": 2, "camera_shift": 0.03}),
    ("ZY20210800002/H1/C2/N04/S102/s01/T2", {"seed": 3, "contact_frame": 14}),
    ("ZY20210800001/H3/C20/N05/S100/s03/T1", {"seed": 4, "side": "left"}),
    ("ZY20210800001/H3/C2/N06/S100/s03/T1", {"seed": 5, "num_frames": 26}),
]
BAD_CLIP = "ZY20210800001/H1/C2/N07/S100/s01/T1"  # its RGB video is truncated: a failure record


def write_dataset(root: Path) -> Path:
    for clip, kwargs in [*CLIPS, (BAD_CLIP, {"seed": 6})]:
        c = drawn.draw_clip(**{"num_frames": 24, **kwargs})
        writer.write_clip(root, clip, c.frames, c.depth, c.masks, c.hands, c.events, c.intrinsics, c.camera_poses)
    video = root / BAD_CLIP / "align_rgb" / "image.mp4"
    video.write_bytes(video.read_bytes()[:200])
    return root


def ingest(root, bank, engine: str = "local", workers: int = 2, run_id: str = RUN_ID, **kwargs) -> jobs.RunSummary:
    roots = Hoi4dRoots.discover(root)
    clips = jobs.select_clips(roots)
    eng = kwargs.pop("engine_object", None) or engines.make_engine(workers, engine=engine, **kwargs)
    return jobs.run_ingest(bank, roots, clips, clip_task.IngestOptions(run_id=run_id), engine=eng, progress=False)


def bank_rows(bank) -> pa.Table:
    """Every triplet, sorted by triplet_id (shard boundaries and row order do not matter)."""
    table = Bank.open(bank).read_triplets()
    return table.sort_by("triplet_id")


def failures(bank, run_id: str = RUN_ID) -> list[tuple[str, str, str]]:
    path = storage.resolve(bank) / "runs" / run_id / jobs.FAILURES_FILE
    if not path.exists():
        return []
    return sorted((r["clip"], r["stage"], r["error"]) for r in map(json.loads, path.read_text().splitlines()))


def assert_same_bank(actual, expected) -> None:
    """Same triplet ids and the same value in every column, row by row."""
    a, e = bank_rows(actual), bank_rows(expected)
    assert a.column("triplet_id").to_pylist() == e.column("triplet_id").to_pylist()
    assert len(set(a.column("triplet_id").to_pylist())) == a.num_rows, "duplicate triplet ids"
    assert a.schema.names == e.schema.names
    for name in e.schema.names:
        assert a.column(name).equals(e.column(name)), f"column {name} differs"
