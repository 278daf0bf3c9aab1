import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
from rerun.chunk import RrdReader

from membank import curate, viz
from membank.testing import make_bank, make_row


def _entity_steps(path) -> dict[str, set[int]]:
    """Entity path → the `triplet` timeline values it has data at."""
    steps: dict[str, set[int]] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if viz.TRIPLET_TIMELINE not in batch.schema.names:
            continue
        values = pc.cast(batch.column(viz.TRIPLET_TIMELINE), "int64").to_pylist()
        steps.setdefault(chunk.entity_path.lstrip("/"), set()).update(values)
    return steps


def _columns(path, entity: str) -> set[str]:
    names: set[str] = set()
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path.lstrip("/") == entity:
            names.update(chunk.to_record_batch().schema.names)
    return names


def test_rrd_holds_every_entity_for_every_triplet(small_bank, tmp_path):
    out = tmp_path / "view.rrd"
    n = viz.save_view(small_bank, out)
    assert n == 12
    steps = _entity_steps(out)
    for entity in viz.TRIPLET_ENTITIES:
        assert steps.get(entity) == set(range(n)), entity
    skeleton = _columns(out, "hand/keypoints_3d")
    assert {"Points3D:positions", "Points3D:keypoint_ids", "LineStrips3D:strips"} <= skeleton
    assert "SegmentationImage:buffer" in _columns(out, "crop/object_mask")
    # no clip at hand: no source frame logged
    assert not any(e.startswith("source/") for e in steps)
    # and the viewer's own checker accepts the file
    rerun_cli = Path(sys.executable).with_name("rerun")
    if rerun_cli.is_file():
        verified = subprocess.run([str(rerun_cli), "rrd", "verify", str(out)], capture_output=True, text=True)
        assert verified.returncode == 0, verified.stderr


def test_view_applies_where_and_curation(small_bank, tmp_path):
    ids = sorted(small_bank.read_triplets(["triplet_id"]).column("triplet_id").to_pylist())
    curate.flag(small_bank, ids[:2], reason="bad")
    out = tmp_path / "mugs.rrd"
    n = viz.save_view(small_bank, out, where="category = 'Mug'")
    table = viz.query_rows(small_bank, where="category = 'Mug'")
    assert n == table.num_rows == len(set(table.column("triplet_id").to_pylist()) - set(ids[:2]))
    assert not set(table.column("triplet_id").to_pylist()) & set(ids[:2])
    assert _entity_steps(out)["crop/image"] == set(range(n))


def test_source_frame_logged_when_the_clip_is_at_hand(small_bank, tmp_path):
    frame = np.zeros((480, 640, 3), np.uint8)
    out = tmp_path / "with-source.rrd"
    viz.save_view(small_bank, out, limit=3, frame_loader=lambda row: frame)
    steps = _entity_steps(out)
    for entity in viz.SOURCE_ENTITIES:
        assert steps[entity] == {0, 1, 2}
    names = set()
    for chunk in RrdReader(str(out)).stream():
        if chunk.entity_path.lstrip("/") == "source/frame":
            names.update(chunk.to_record_batch().schema.names)
    assert viz.FRAME_TIMELINE in names


def test_gesture_neighbours_rank_by_cosine_and_skip_flagged(tmp_path, rng):
    base = make_row(rng, 0)
    kp = base["keypoints_3d"]
    rows = [base]
    # increasingly perturbed copies of the same hand: the ranking must follow the perturbation
    for i, noise in enumerate((0.001, 0.004, 0.012, 0.03), start=1):
        rows.append(make_row(rng, i, kp3=kp + rng.normal(0, noise, kp.shape).astype(np.float32)))
    bank = make_bank(tmp_path / "bank", rows)
    hits = viz.gesture_neighbours(bank, base["triplet_id"], k=3)
    assert [h[0] for h in hits] == [r["triplet_id"] for r in rows[1:4]]
    assert hits[0][1] >= hits[1][1] >= hits[2][1]
    curate.flag(bank, [rows[1]["triplet_id"]], reason="x")
    assert [h[0] for h in viz.gesture_neighbours(bank, base["triplet_id"], k=2)] == [rows[2]["triplet_id"],
                                                                                   rows[3]["triplet_id"]]
    rec = viz.new_recording()
    out = tmp_path / "nb.rrd"
    rec.save(str(out))
    viz.log_neighbours(rec, bank, base["triplet_id"], hits)
    rec.flush()
    rec.disconnect()
    steps = _entity_steps(out)
    for prefix in ("neighbours/query", "neighbours/1", "neighbours/2", "neighbours/3"):
        for entity in viz.TRIPLET_ENTITIES:
            assert f"{prefix}/{entity}" in steps
    assert {f"overlay/{i}" for i in range(4)} <= set(steps)


def test_view_with_clips_logs_the_real_source_frame(tmp_path):
    """An ingested HOI4D-layout clip: --clips finds the source frame and the crop box lies on it."""
    from typer.testing import CliRunner

    from membank.bank import Bank
    from membank.cli import app
    from membank.ingest.hoi4d.drawn import draw_clip
    from membank.ingest.hoi4d.writer import write_clip

    drawn = draw_clip(seed=0)
    root = tmp_path / "hoi4d"
    write_clip(root, "ZY20210800001/H1/C1/N0/S1/s01/T1", drawn.frames, drawn.depth, drawn.masks, drawn.hands,
               drawn.events, drawn.intrinsics, drawn.camera_poses)
    result = CliRunner().invoke(app, ["ingest", "hoi4d", str(root), "-o", str(tmp_path / "bank"), "-j", "1"])
    assert result.exit_code == 0, result.output
    bank = Bank.open(tmp_path / "bank")
    row = viz.query_rows(bank).to_pylist()[0]
    frame = viz.clip_frame_loader(root)(row)
    assert frame is not None and frame.shape == drawn.frames[0].shape
    # the decoded frame is the stored source frame (lossy mp4: compare loosely)
    assert np.abs(frame.astype(int) - drawn.frames[row["source_frame"]].astype(int)).mean() < 8
    assert viz.clip_frame_loader(tmp_path)(row) is None  # clip not under this root
    out = tmp_path / "v.rrd"
    viz.save_view(bank, out, frame_loader=viz.clip_frame_loader(root))
    assert {"source/frame", "source/crop_box"} <= set(_entity_steps(out))


def test_iter_rows_streams_in_batches_in_order(small_bank):
    rows = list(viz.iter_rows(small_bank, where="category <> 'Mug'", batch_size=3))
    table = viz.query_rows(small_bank, where="category <> 'Mug'")
    assert [r["triplet_id"] for r in rows] == table.column("triplet_id").to_pylist()
    assert viz.count_rows(small_bank, where="category <> 'Mug'") == len(rows) == 8
    assert viz.count_rows(small_bank, limit=5) == 5
