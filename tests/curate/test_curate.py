import subprocess
import sys
import textwrap

import numpy as np
import pytest

from membank import curate, schema
from membank.bank import Bank
from membank.testing import make_bank, make_row


def _bank_ids(bank: Bank) -> set[str]:
    con = bank.connect()
    try:
        return {r[0] for r in con.execute("select triplet_id from bank").fetchall()}
    finally:
        con.close()


def _all_ids(bank: Bank) -> list[str]:
    return sorted(bank.read_triplets(["triplet_id"]).column("triplet_id").to_pylist())


def test_flag_drops_unflag_restores_and_log_shows_both(small_bank):
    ids = _all_ids(small_bank)
    curate.flag(small_bank, ids[:2], reason="blurry crop", author="ana")
    assert _bank_ids(small_bank) == set(ids[2:])
    curate.unflag(small_bank, [ids[0]], reason="looked again", author="ben")
    assert _bank_ids(small_bank) == set(ids) - {ids[1]}
    log = curate.read_log(small_bank, ids[0]).to_pylist()
    assert [(r["action"], r["reason"], r["author"]) for r in log] == [
        ("flag", "blurry crop", "ana"),
        ("unflag", "looked again", "ben"),
    ]
    assert curate.read_log(small_bank).num_rows == 3
    # re-flagging after an unflag rejects it again: the latest decision wins
    curate.flag(small_bank, [ids[0]], reason="no, really")
    assert ids[0] not in _bank_ids(small_bank)


def test_unknown_id_is_an_error_and_writes_nothing(small_bank):
    ids = _all_ids(small_bank)
    with pytest.raises(ValueError, match="not in bank"):
        curate.flag(small_bank, [ids[0], "nope"], reason="x")
    assert curate.read_log(small_bank).num_rows == 0
    assert not list((small_bank.root.local_path() / "curation").glob("*"))


def test_relabel_changes_bank_view_not_triplets(small_bank):
    ids = _all_ids(small_bank)
    curate.relabel(small_bank, ids[:3], "category", "Cup", reason="wrong class")
    con = small_bank.connect()
    try:
        view = dict(con.execute("select triplet_id, category from bank").fetchall())
        raw = dict(con.execute("select triplet_id, category from triplets").fetchall())
    finally:
        con.close()
    assert all(view[i] == "Cup" for i in ids[:3])
    assert all(raw[i] != "Cup" for i in ids[:3])
    with pytest.raises(ValueError, match="relabel field"):
        curate.relabel(small_bank, ids[:1], "gesture", "x")


def test_two_concurrent_processes_lose_no_decision(small_bank):
    ids = _all_ids(small_bank)
    rounds = 4
    script = textwrap.dedent(
        """
        import sys, time
        from pathlib import Path
        from membank import curate, schema
        from membank.bank import Bank
        bank = Bank.open(sys.argv[1])
        worker, ids = sys.argv[2], sys.argv[3:]
        go = Path(sys.argv[1]) / "go"
        while not go.exists():  # both workers start writing at the same moment
            time.sleep(0.01)
        for round_ in range(ROUNDS):
            for tid in ids:
                curate.flag(bank, [tid], reason=f"{worker} round {round_}", author=worker)
        """
    )
    script = script.replace("ROUNDS", str(rounds))
    half = len(ids) // 2
    procs = [
        subprocess.Popen([sys.executable, "-c", script, str(small_bank.root), name, *part])
        for name, part in (("w1", ids[:half]), ("w2", ids[half:]))
    ]
    (small_bank.root.local_path() / "go").touch()
    for p in procs:
        assert p.wait(timeout=120) == 0
    log = curate.read_log(small_bank)
    assert log.num_rows == rounds * len(ids)
    assert len(list((small_bank.root.local_path() / "curation").glob("*.parquet"))) == rounds * len(ids)
    assert not list((small_bank.root.local_path() / "curation").glob(".*"))
    assert _bank_ids(small_bank) == set()


def test_dedupe_removes_exactly_the_planted_duplicates(tmp_path, rng):
    rows = [make_row(rng, i, category=i % 3) for i in range(10)]
    planted = {}
    for k, src in enumerate((1, 4, 4)):
        kp3 = rows[src]["keypoints_3d"] + rng.normal(0, 2e-4, (21, 3)).astype(np.float32)
        dup = make_row(rng, 100 + k, category=src % 3, kp3=kp3, n_contacts=5, off_mask=1)
        # same picture, slightly noisy: the same grasp seen twice
        img = schema.decode_image(rows[src]["image"]).astype(int) + rng.integers(-3, 4, (64, 64, 3))
        dup["image"] = schema.encode_png(np.clip(img, 0, 255).astype(np.uint8))
        planted[dup["triplet_id"]] = rows[src]["triplet_id"]
        rows.append(dup)
    # a near-twin gesture with a different picture is not a duplicate
    rows.append(make_row(rng, 200, kp3=rows[2]["keypoints_3d"].copy()))
    bank = make_bank(tmp_path / "bank", rows)
    groups, model, path = curate.dedupe(bank)
    assert model == curate.IMAGE_DESCRIPTOR
    assert {tid for g in groups for tid in g.drop} == set(planted)
    # the originals keep all 5 contacts on the mask, the planted copies only 4: the originals are kept
    assert {g.keep for g in groups} == set(planted.values())
    reasons = {r["triplet_id"]: r["reason"] for r in curate.read_log(bank).to_pylist()}
    assert reasons == {d: f"duplicate of {o}" for d, o in planted.items()}
    assert _bank_ids(bank) == {r["triplet_id"] for r in rows} - set(planted)
    again, _, again_path = curate.dedupe(bank)
    assert again == [] and again_path is None


def test_dedupe_uses_stored_embeddings_when_present(tmp_path, rng):
    import pyarrow as pa
    import pyarrow.parquet as pq

    kp = make_row(rng, 0)["keypoints_3d"]
    rows = [make_row(rng, i, kp3=kp) for i in range(3)]  # same gesture, different pictures
    bank = make_bank(tmp_path / "bank", rows)
    ids = [r["triplet_id"] for r in rows]
    folder = bank.root.local_path() / "embeddings" / "tiny-model"
    folder.mkdir(parents=True)
    vectors = [[1.0, 0.0, 0.0], [0.999, 0.01, 0.0], [0.0, 1.0, 0.0]]  # the model says 0 and 1 look alike
    pq.write_table(pa.table({"triplet_id": ids, "vector": pa.array(vectors, pa.list_(pa.float32(), 3))}),
                   folder / "part-0.parquet")
    groups, model, _ = curate.dedupe(bank, dry_run=True)
    assert model == "tiny-model"
    assert [sorted([g.keep, *g.drop]) for g in groups] == [sorted(ids[:2])]
    assert curate.read_log(bank).num_rows == 0  # dry run


@pytest.mark.parametrize("by", ["instance", "clip", "category"])
def test_split_never_puts_one_group_in_two_splits(tmp_path, rng, by):
    rows = []
    for i in range(40):
        inst = i % 7
        clip = f"ZY2021080000{i % 2}/H1/C{1 + inst % 3}/N{inst}/S{i % 5}/s01/T{1 + i % 2}"
        rows.append(make_row(rng, i, clip=clip, category=inst % 3))
    bank = make_bank(tmp_path / "bank", rows)
    assignment, path = curate.split(bank, by=by, ratios=(0.6, 0.2, 0.2), seed=3)
    assert path is not None and len(assignment) == 40
    con = bank.connect()
    try:
        got = con.execute("select triplet_id, clip, category, split from bank").fetchall()
    finally:
        con.close()
    keys = {"instance": lambda c, cat: curate.instance_key(c), "clip": lambda c, cat: c, "category": lambda c, cat: cat}
    key = keys[by]
    splits_of: dict[str, set[str]] = {}
    for tid, clip, cat, s in got:
        assert s == assignment[tid]
        splits_of.setdefault(key(clip, cat), set()).add(s)
    assert all(len(s) == 1 for s in splits_of.values())
    if by != "category":
        assert len({s for _, _, _, s in got}) == 3
    # deterministic for a seed
    again, _ = curate.split(bank, by=by, ratios=(0.6, 0.2, 0.2), seed=3, dry_run=True)
    assert again == assignment


def test_instance_key_groups_hoi4d_clips_of_one_object():
    a = curate.instance_key("ZY20210800001/H1/C1/N19/S100/s02/T1")
    b = curate.instance_key("ZY20210800004/H3/C1/N19/S200/s05/T2")
    c = curate.instance_key("ZY20210800001/H1/C1/N20/S100/s02/T1")
    assert a == b == "C1/N19" and c == "C1/N20"
    assert curate.instance_key("robo-abc/mug/mug_003") == "robo-abc/mug/mug_003"


def test_assign_splits_hits_ratios_with_many_groups():
    sizes = {f"g{i}": 1 + i % 3 for i in range(300)}
    out = curate.assign_splits(sizes, (0.8, 0.1, 0.1), ("train", "val", "test"), seed=0)
    total = sum(sizes.values())
    share = {s: sum(sizes[g] for g in out if out[g] == s) / total for s in ("train", "val", "test")}
    assert abs(share["train"] - 0.8) < 0.01 and abs(share["val"] - 0.1) < 0.01


def test_outliers_find_each_planted_problem(tmp_path, rng):
    from membank.testing import hand_keypoints

    rows = [make_row(rng, i) for i in range(5)]
    tiny = make_row(rng, 10, size=20)
    off = make_row(rng, 11, off_mask=2)
    giant = make_row(rng, 12, kp3=hand_keypoints(rng, scale=3.0))
    rows += [tiny, off, giant]
    bank = make_bank(tmp_path / "bank", rows)
    found = curate.find_outliers(bank)
    by_check = {}
    for o in found:
        by_check.setdefault(o.check, set()).add(o.triplet_id)
    assert by_check["tiny-crop"] == {tiny["triplet_id"]}
    assert by_check["contacts-off-mask"] == {off["triplet_id"]}
    assert by_check["bone-lengths"] == {giant["triplet_id"]}
    assert "contacts-outside-crop" not in by_check and "no-contacts" not in by_check
    counts = curate.stats(bank)
    assert dict(counts["bank"])["triplets"] == 8
    assert dict(counts["hand_side"]) == {"right": 8}


def test_curation_on_a_non_local_filesystem(tmp_path, rng):
    """A bank behind a pyarrow filesystem that is not the local one (as on an object store): the log is
    written with one whole-object write and read back through the same filesystem."""
    import pyarrow.fs as pafs

    from membank import schema as sch
    from membank.storage import Location

    fs = pafs.SubTreeFileSystem(str(tmp_path), pafs.LocalFileSystem())
    bank = Bank.create(Location(fs, "bank"))
    rows = [make_row(rng, i) for i in range(4)]
    bank.append(sch.rows_to_table(rows), run_id="t")
    ids = [r["triplet_id"] for r in rows]
    where = curate.flag(bank, ids[:1], reason="remote")
    assert isinstance(where, Location) and (tmp_path / "bank" / "curation" / where.name).is_file()
    assert _bank_ids(bank) == set(ids[1:])
    assert curate.read_log(bank).column("reason").to_pylist() == ["remote"]


def test_contacts_on_mask_tolerates_a_pixel_of_resampling():
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    pts = np.array([[10, 10], [15.4, 10], [15, 15], [18, 10], [-3, 2]], np.float32)
    # inside; 1 px right of the edge; √2 px diagonally; 4 px off; outside the crop
    assert curate.contacts_on_mask(pts, mask) == 3
    assert curate.contacts_on_mask(pts, mask, tolerance=0) == 1
