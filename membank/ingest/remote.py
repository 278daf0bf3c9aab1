"""HOI4D roots on any pyarrow filesystem (``s3://…``, ``gs://…``, HDFS): fetch a clip, read it locally.

The HOI4D reader decodes videos with PyAV and images with OpenCV, which want local files, and a clip is
read nearly whole anyway (video streams, every mask, every pickle). So a clip on remote storage is copied
to worker-local scratch through ``pyarrow.fs`` — only that clip's slice of each root: its folder under the
RGB, depth and annotation roots, its folders in the hand-pose trees, its camera's ``intrin.npy`` — read
with the same :class:`~membank.ingest.hoi4d.Hoi4dClip` as a local clip, and deleted. Clip discovery lists
the remote folders the same way :meth:`Hoi4dRoots.find_clips` globs local ones.

:func:`discover_roots` picks: local paths and ``file://`` URIs give the ordinary :class:`Hoi4dRoots` (read
in place, no copy); anything else gives :class:`RemoteRoots`, whose clips
:func:`membank.ingest.clip_task.process_remote_clip` fetches and mines.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow.fs as pafs

from membank import storage
from membank.ingest.hoi4d import paths
from membank.ingest.hoi4d.paths import ClipId, Hoi4dRoots
from membank.storage import Location

KINDS = ("rgb", "depth", "annotations", "hands", "camera_params")
SCRATCH_PREFIX = "membank-clip-"  # + "<pid>-<random>" under the temp dir
_ARCHIVES = {"rgb": paths.RGB_ARCHIVE, "depth": paths.DEPTH_ARCHIVE, "annotations": paths.ANNOTATION_ARCHIVE}


@dataclass(frozen=True)
class RemoteRoots:
    """Candidate folders per kind, as :class:`Hoi4dRoots`, but as :class:`~membank.storage.Location` s
    (picklable: Ray workers get them and resolve credentials from their own environment)."""

    rgb: tuple[Location, ...]
    depth: tuple[Location, ...]
    annotations: tuple[Location, ...]
    hands: tuple[Location, ...]
    camera_params: tuple[Location, ...]

    @classmethod
    def discover(cls, root: Location, **explicit: Location | None) -> RemoteRoots:
        """Same rules as :meth:`Hoi4dRoots.discover`: explicit roots win, then the split archive folders
        under ``root``, then ``root`` itself."""
        if not root.is_dir():
            raise FileNotFoundError(f"HOI4D root {root} is not a folder")

        def pick(kind: str) -> tuple[Location, ...]:
            given = explicit.get(kind)
            if given is not None:
                if not given.is_dir():
                    raise FileNotFoundError(f"HOI4D root {given} is not a folder")
                return (given,)
            archive = _ARCHIVES.get(kind)
            cands = [root / archive] if archive and (root / archive).is_dir() else []
            return (*cands, root)

        return cls(**{kind: pick(kind) for kind in KINDS})

    def find_clips(self) -> list[ClipId]:
        """Every clip folder under the RGB and annotation roots, sorted."""
        found: set[ClipId] = set()
        for base in dict.fromkeys((*self.rgb, *self.annotations)):
            for loc in base.glob(paths.CLIP_GLOB):
                if loc.is_dir():
                    with contextlib.suppress(ValueError):
                        found.add(ClipId.parse(loc.path[len(base.path):]))
        return sorted(found)

    def describe(self) -> str:
        return "; ".join(f"{kind}: {', '.join(map(str, getattr(self, kind)))}" for kind in KINDS)

    @contextlib.contextmanager
    def fetched(self, clip: ClipId) -> Iterator[tuple[Hoi4dRoots, dict[str, str]]]:
        """Copy ``clip``'s files to a local scratch folder; yield local :class:`Hoi4dRoots` over the copy and
        a map local prefix → remote location (to name remote files in messages). The copy is deleted after."""
        sweep_orphans()
        scratch = Path(tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-"))
        try:
            local: dict[str, list[Path]] = {kind: [] for kind in KINDS}
            names: dict[str, str] = {}
            copied: dict[Location, Path] = {}  # one copy per distinct base folder
            for kind in KINDS:
                for base in getattr(self, kind):
                    key = base
                    if key not in copied:
                        copied[key] = scratch / str(len(copied))
                        copied[key].mkdir()
                        names[str(copied[key])] = str(base)
                        _fetch_slice(base, copied[key], clip)
                    local[kind].append(copied[key])
            yield Hoi4dRoots(**{kind: tuple(local[kind]) for kind in KINDS}), names
        finally:
            shutil.rmtree(scratch, ignore_errors=True)


def sweep_orphans(tmp: str | None = None) -> list[Path]:
    """Delete the scratch copies left by worker processes that died mid-clip (the OOM killer does not run
    ``finally`` blocks): folders named for a process id that no longer exists. Returns what was deleted."""
    removed = []
    for folder in Path(tmp or tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*-*"):
        pid = folder.name[len(SCRATCH_PREFIX):].split("-", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
        except PermissionError:  # alive, someone else's
            continue
    return removed


def _fetch_slice(base: Location, dest: Path, clip: ClipId) -> None:
    """Copy the parts of ``base`` that belong to ``clip`` (whatever kind of root ``base`` turns out to be)."""
    slices = [clip.path, *(f"{tree}/{clip.path}" for trees in paths.HAND_TREES.values() for tree in trees)]
    for rel in slices:
        src = base / rel
        if src.is_dir():
            (dest / rel).mkdir(parents=True, exist_ok=True)  # copy_files creates subfolders, not the target
            pafs.copy_files(src.path, str(dest / rel), source_filesystem=base.fs,
                            destination_filesystem=pafs.LocalFileSystem())
    intrin = base / paths.INTRINSICS_FILE.format(camera=clip.camera)
    if intrin.is_file():
        target = dest / paths.INTRINSICS_FILE.format(camera=clip.camera)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(intrin.read_bytes())


def discover_roots(
    root: str | os.PathLike | Location, **explicit: str | os.PathLike | None
) -> Hoi4dRoots | RemoteRoots:
    """Roots for a dataset given as paths or URIs (see the module docstring). Raises ``FileNotFoundError`` or
    ``ValueError`` naming the root that is missing or cannot be resolved."""
    base = storage.resolve(root)
    given = {kind: storage.resolve(p) for kind, p in explicit.items() if p is not None}
    if base.is_local and all(loc.is_local for loc in given.values()):
        return Hoi4dRoots.discover(base.local_path(), **{k: v.local_path() for k, v in given.items()})
    return RemoteRoots.discover(base, **given)
