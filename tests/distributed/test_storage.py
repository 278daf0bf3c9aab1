import pyarrow.fs as pafs
import pytest

from membank.storage import Location, is_uri, resolve


def test_paths_and_file_uris_resolve_to_the_same_local_place(tmp_path):
    a = resolve(tmp_path / "bank")
    b = resolve((tmp_path / "bank").as_uri())
    assert a.is_local and b.is_local and a.path == b.path
    assert resolve(a.uri).path == a.path
    assert is_uri("s3://bucket/x") and is_uri("file:///x") and not is_uri("/x") and not is_uri("rel/x:y")


def test_unknown_scheme_is_a_clear_error():
    with pytest.raises(ValueError, match="nosuch://x"):
        resolve("nosuch://x")


@pytest.fixture(params=["local", "subtree"])
def base(request, tmp_path):
    # A SubTreeFileSystem is not a LocalFileSystem, so it takes the object-store branch (direct writes,
    # no rename, no lock) while staying on disk.
    if request.param == "local":
        return resolve(tmp_path)
    return Location(pafs.SubTreeFileSystem(str(tmp_path), pafs.LocalFileSystem()), "root")


def test_write_read_glob_move_delete(base):
    d = base / "triplets"
    d.mkdir()
    (d / "part-b.parquet").write_bytes(b"2")
    (d / "part-a.parquet").write_bytes(b"1")
    (d / ".tmp-x-part-c.parquet").write_bytes(b"half")
    (d / "notes.txt").write_text("n")
    assert [x.name for x in d.glob("part-*.parquet")] == ["part-a.parquet", "part-b.parquet"]
    assert (d / "part-a.parquet").read_bytes() == b"1"
    (d / "part-a.parquet").write_bytes(b"replaced")
    assert (d / "part-a.parquet").read_text() == "replaced"
    (d / "part-b.parquet").move(d / "part-z.parquet")
    assert not (d / "part-b.parquet").exists() and (d / "part-z.parquet").is_file()
    (d / "part-z.parquet").delete()
    (d / "part-z.parquet").delete()
    with pytest.raises(FileNotFoundError):
        (d / "part-z.parquet").delete(missing_ok=False)
    log = base / "runs" / "r1" / "failures.jsonl"
    log.parent.mkdir()
    log.append_text("a\n")
    log.append_text("b\n")
    assert log.read_text() == "a\nb\n"
    assert d.is_dir() and not (base / "nothing").exists() and (base / "nothing").iterdir() == []
    with (base / ".lock").lock():
        pass


def test_failed_write_leaves_the_old_file(base):
    f = base / "manifest.json"
    f.write_text("old")

    def boom(out):
        out.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        f.write_atomic(boom)
    assert f.read_text() == "old"
    assert [x.name for x in base.iterdir()] == ["manifest.json"]


def test_s3_uris_resolve_offline_and_pickle_for_workers():
    import pickle

    loc = resolve("s3://bucket/banks/hoi4d?region=us-east-1&endpoint_override=localhost:9000&scheme=http")
    assert not loc.is_local and loc.path == "bucket/banks/hoi4d" and loc.uri == "s3://bucket/banks/hoi4d"
    assert (loc / "triplets").path == "bucket/banks/hoi4d/triplets"
    again = pickle.loads(pickle.dumps(loc))  # what a Ray worker receives: same filesystem options
    assert again == loc and hash(again) == hash(loc)
