"""Where banks and datasets live: a local path or any URI that pyarrow's filesystem layer resolves.

``resolve("bank")``, ``resolve("file:///data/bank")`` and ``resolve("s3://bucket/bank")`` all give a
:class:`Location`: a ``pyarrow.fs.FileSystem`` plus a path inside it. Everything membank reads or writes
in a bank goes through a Location, so a bank on a shared object store is the same code path as a bank in a
local folder, and Ray workers on other machines can write to it.

Atomicity differs by kind of storage, and :func:`Location.write_atomic` hides it:

- local filesystems: write a hidden temp file next to the target, fsync, rename over the target;
- object stores (S3, GCS, Azure): one PUT is atomic by itself (an object appears whole or not at all),
  and a rename is a copy, so the object is built in memory and written directly under its final key.

Readers never see a half-written file either way. Object stores have no rename and no locks: a bank there
has one writer, the ingest driver (workers only write to their own staging keys).
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
import posixpath
import re
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.fs as pafs

PathOrUri = str | os.PathLike


_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def is_uri(text: str | os.PathLike) -> bool:
    """True for ``scheme://…`` strings (``file://``, ``s3://``, …), False for plain local paths."""
    return isinstance(text, str) and bool(_URI.match(text))


def resolve(where: PathOrUri | Location) -> Location:
    """A :class:`Location` for a local path (relative paths are made absolute) or a URI.

    Raises ``ValueError`` naming the URI when pyarrow cannot resolve it (unknown scheme, missing
    credentials or an unreachable endpoint for an object store).
    """
    if isinstance(where, Location):
        return where
    if isinstance(where, str) and is_uri(where):
        try:
            fs, path = pafs.FileSystem.from_uri(where)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError, OSError) as exc:
            raise ValueError(f"cannot open storage {where!r}: {exc}") from exc
        return Location(fs, _strip(path))
    return Location(pafs.LocalFileSystem(), os.path.abspath(os.fspath(where)))


def _strip(path: str) -> str:
    return path.rstrip("/") if path not in ("", "/") else path


@dataclass(frozen=True)
class Location:
    """A path inside a pyarrow filesystem. ``loc / "a" / "b"`` joins with '/'; ``str(loc)`` is for messages."""

    fs: pafs.FileSystem
    path: str

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Location) and self.path == other.path and self.fs.equals(other.fs)

    def __hash__(self) -> int:  # pyarrow filesystems are not hashable; equal locations share type and path
        return hash((self.fs.type_name, self.path))

    # ------------------------------------------------------------------ naming
    def __truediv__(self, part: str) -> Location:
        return Location(self.fs, posixpath.join(self.path, part) if self.path else part)

    @property
    def name(self) -> str:
        return posixpath.basename(self.path)

    @property
    def parent(self) -> Location:
        return Location(self.fs, posixpath.dirname(self.path))

    @property
    def is_local(self) -> bool:
        """True when the path is a plain local path (``os`` calls, renames and locks work on it)."""
        return isinstance(self.fs, pafs.LocalFileSystem)

    def local_path(self) -> Path:
        """The local ``Path``; ``ValueError`` when the location is on a remote filesystem."""
        if not self.is_local:
            raise ValueError(f"{self} is not on the local filesystem")
        return Path(self.path)

    @property
    def uri(self) -> str:
        """A URI another process (a Ray worker) can :func:`resolve` to the same place.

        Local paths become ``file://`` URIs; remote ones use the filesystem's scheme. Credentials are never
        part of it: workers take them from their own environment, as pyarrow does.
        """
        if self.is_local:
            return Path(self.path).as_uri()
        scheme = {"s3": "s3", "gcs": "gs", "abfs": "abfs", "hdfs": "hdfs"}.get(self.fs.type_name, self.fs.type_name)
        return f"{scheme}://{self.path}"

    def __str__(self) -> str:
        return self.path if self.is_local else self.uri

    # ------------------------------------------------------------------ queries
    def info(self) -> pafs.FileInfo:
        return self.fs.get_file_info(self.path)

    def exists(self) -> bool:
        return self.info().type != pafs.FileType.NotFound

    def is_file(self) -> bool:
        return self.info().type == pafs.FileType.File

    def is_dir(self) -> bool:
        return self.info().type == pafs.FileType.Directory

    def iterdir(self) -> list[Location]:
        """Direct children (files and folders), sorted by name; empty when the folder does not exist."""
        infos = self.fs.get_file_info(pafs.FileSelector(self.path, allow_not_found=True, recursive=False))
        return sorted((Location(self.fs, _strip(i.path)) for i in infos), key=lambda loc: loc.name)

    def glob(self, pattern: str) -> list[Location]:
        """Children matching a '/'-separated pattern of ``fnmatch`` parts (``'part-*.parquet'``,
        ``'ZY*/H*/C*'``), sorted; names starting with '.' match only patterns that start with '.'."""
        level = [self]
        for part in pattern.strip("/").split("/"):
            nxt = []
            for base in level:
                for child in base.iterdir():
                    if child.name.startswith(".") and not part.startswith("."):
                        continue
                    if fnmatch.fnmatchcase(child.name, part):
                        nxt.append(child)
            level = nxt
        return sorted(level, key=lambda loc: loc.path)

    # ------------------------------------------------------------------ reading
    def read_bytes(self) -> bytes:
        with self.fs.open_input_stream(self.path) as f:
            return f.read()

    def read_text(self, encoding: str = "utf-8") -> str:
        return self.read_bytes().decode(encoding)

    def open_input_file(self) -> pa.NativeFile:
        """A seekable binary file (for Parquet readers and PyAV)."""
        return self.fs.open_input_file(self.path)

    # ------------------------------------------------------------------ writing
    def mkdir(self) -> None:
        """Create the folder and its parents (a no-op where folders are implicit, as on S3)."""
        self.fs.create_dir(self.path, recursive=True)

    def write_atomic(self, write: Callable[[pa.NativeFile], object]) -> None:
        """Call ``write(stream)`` and publish the result at this location all at once (see module docs)."""
        if not self.is_local:
            # Build the object in memory first: closing an object-store stream publishes whatever was
            # written, so a writer that fails half-way must never have opened it.
            buffer = pa.BufferOutputStream()
            write(buffer)
            data = buffer.getvalue()
            try:
                out = self.fs.open_output_stream(self.path)
            except FileNotFoundError:  # a filesystem with real folders (HDFS, a subtree): make the parent
                self.parent.mkdir()
                out = self.fs.open_output_stream(self.path)
            with out:
                out.write(data)
            return
        target = self.local_path()
        target.parent.mkdir(parents=True, exist_ok=True)
        # the temp name must not end like the target: a reader globbing "*.parquet" would see a half-written file
        tmp = target.with_name(f".tmp-{uuid.uuid4().hex}-{target.name}.partial")
        try:
            with self.fs.open_output_stream(str(tmp)) as out:
                write(out)
            _fsync(tmp)
            os.replace(tmp, target)
            _fsync(target.parent)
        finally:
            tmp.unlink(missing_ok=True)

    def write_bytes(self, data: bytes) -> None:
        """Atomically replace the file with ``data``."""
        self.write_atomic(lambda out: out.write(data))

    def write_text(self, text: str, encoding: str = "utf-8") -> None:
        self.write_bytes(text.encode(encoding))

    def append_text(self, text: str, encoding: str = "utf-8") -> None:
        """Append to a log file. Local files get an O_APPEND write (each call lands whole); object stores,
        which cannot append, get a read-modify-write (fine for one writer, the driver)."""
        if self.is_local:
            path = self.local_path()
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "a", encoding=encoding) as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            return
        old = self.read_bytes() if self.is_file() else b""
        self.write_bytes(old + text.encode(encoding))

    def delete(self, missing_ok: bool = True) -> None:
        """Delete a file (``missing_ok``: no error when it is already gone)."""
        try:
            self.fs.delete_file(self.path)
        except FileNotFoundError:
            if not missing_ok:
                raise

    def move(self, target: Location) -> None:
        """Move a file onto ``target`` (same filesystem): an atomic rename locally, copy + delete elsewhere."""
        if self.is_local and target.is_local:
            os.replace(self.path, target.path)
            _fsync(Path(target.path).parent)
            return
        self.fs.move(self.path, target.path)

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """An exclusive advisory lock on this file (local filesystems); a no-op on object stores, which have
        no locks: there the driver is the only writer."""
        if not self.is_local:
            yield
            return
        import fcntl

        path = self.local_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)


def _fsync(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
