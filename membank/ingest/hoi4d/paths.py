"""HOI4D on-disk layout: clip ids, path templates, and the roots a clip's files are spread over.

A clip id is the 7-level path ``ZY2021080000k/H*/C*/N*/S*/s*/T*`` (camera, human, category, instance,
room, room layout, task). The release ships one merged tree per clip in its README but separate archives
in practice, each with its own root::

    <rgb root>/<clip>/align_rgb/image.mp4            (or decoded align_rgb/00000.jpg …)
    <depth root>/<clip>/align_depth/depth_video.avi   (or decoded align_depth/00000.png …, uint16 mm)
    <annotation root>/<clip>/2Dseg/{mask|shift_mask}/00000.png, 3Dseg/output.log, objpose/, action/color.json
    <hand root>/{handpose/refinehandpose_<side> | Hand_pose/handpose_<side>_hand}/<clip>/<i>.pickle
    <camera root>/camera_params/<camera>/intrin.npy

:class:`Hoi4dRoots` holds, per kind, the candidate folders to look in (first hit wins), so the merged
and the split layouts are the same code path.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

# Relative to a clip folder.
RGB_VIDEO = "align_rgb/image.mp4"
RGB_FRAME = "align_rgb/{frame:05d}.jpg"
DEPTH_VIDEO = "align_depth/depth_video.avi"
DEPTH_FRAME = "align_depth/{frame:05d}.png"
MASK_DIRS = ("2Dseg/mask", "2Dseg/shift_mask")
MASK_FRAME = "{frame:05d}.png"
CAMERA_LOG = "3Dseg/output.log"
OBJPOSE_DIR = "objpose"
OBJPOSE_FILES = ("objpose/{frame}.json", "objpose/{frame:05d}.json")
ACTION_FILE = "action/color.json"

# Relative to a hand-pose root: both tree names seen in the wild (older README name first).
HAND_TREES = {
    "right": ("handpose/refinehandpose_right", "Hand_pose/handpose_right_hand"),
    "left": ("handpose/refinehandpose_left", "Hand_pose/handpose_left_hand"),
}
HAND_FILE = "{frame}.pickle"  # unpadded

# Relative to a camera-parameter root.
INTRINSICS_FILE = "camera_params/{camera}/intrin.npy"

# Archive folder names of the split download (looked for under the dataset root).
RGB_ARCHIVE = "HOI4D_release"
DEPTH_ARCHIVE = "HOI4D_depth_video"
ANNOTATION_ARCHIVE = "HOI4D_annotations"

CLIP_PATTERN = re.compile(
    r"^(?P<camera>ZY\d+)/(?P<human>H\d+)/(?P<category>C\d+)/(?P<instance>N\d+)/(?P<room>S\d+)/"
    r"(?P<layout>s\d+)/(?P<task>T\d+)$"
)
CLIP_GLOB = "ZY*/H*/C*/N*/S*/s*/T*"


@dataclass(frozen=True, order=True)
class ClipId:
    """A parsed clip id; ``str(clip)`` is the 7-level path."""

    camera: str
    human: str
    category_id: str
    instance: str
    room: str
    layout: str
    task_id: str

    @classmethod
    def parse(cls, text: str) -> ClipId:
        """Parse 'ZY20210800001/H1/C1/N19/S100/s02/T1' (whitespace, CR and slashes at the ends tolerated)."""
        cleaned = text.strip().replace("\\", "/").strip("/")
        m = CLIP_PATTERN.match(cleaned)
        if not m:
            raise ValueError(f"not a HOI4D clip id (ZY…/H*/C*/N*/S*/s*/T*): {text.strip()!r}")
        return cls(*m.group("camera", "human", "category", "instance", "room", "layout", "task"))

    @property
    def path(self) -> str:
        return "/".join(
            (self.camera, self.human, self.category_id, self.instance, self.room, self.layout, self.task_id)
        )

    def __str__(self) -> str:
        return self.path


def read_clip_list(path: str | os.PathLike) -> list[ClipId]:
    """Clip ids from a ``release.txt``-style list: one per line, CRLF tolerated, blank and '#' lines skipped,
    duplicates dropped (``testset.txt`` has them), order kept. A bad line is a ``ValueError`` naming it."""
    out, seen = [], set()
    p = Path(path)
    for n, line in enumerate(p.read_text(encoding="utf-8-sig").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            clip = ClipId.parse(line)
        except ValueError as exc:
            raise ValueError(f"{p}:{n}: {exc}") from None
        if clip not in seen:
            seen.add(clip)
            out.append(clip)
    return out


@dataclass(frozen=True)
class Hoi4dRoots:
    """Candidate folders per kind of file; the first that holds a file wins."""

    rgb: tuple[Path, ...]
    depth: tuple[Path, ...]
    annotations: tuple[Path, ...]
    hands: tuple[Path, ...]
    camera_params: tuple[Path, ...]

    @classmethod
    def discover(
        cls,
        root: str | os.PathLike,
        *,
        rgb: str | os.PathLike | None = None,
        depth: str | os.PathLike | None = None,
        annotations: str | os.PathLike | None = None,
        hands: str | os.PathLike | None = None,
        camera_params: str | os.PathLike | None = None,
    ) -> Hoi4dRoots:
        """Roots for a dataset folder: explicit roots win; otherwise the split archive folders under
        ``root`` (``HOI4D_release``, ``HOI4D_depth_video``, ``HOI4D_annotations``) and then ``root`` itself."""
        base = Path(root)
        if not base.is_dir():
            raise FileNotFoundError(f"HOI4D root {base} is not a folder")

        def pick(explicit, archive: str | None) -> tuple[Path, ...]:
            if explicit is not None:
                p = Path(explicit)
                if not p.is_dir():
                    raise FileNotFoundError(f"HOI4D root {p} is not a folder")
                return (p,)
            cands = [base / archive] if archive and (base / archive).is_dir() else []
            return (*cands, base)

        return cls(
            rgb=pick(rgb, RGB_ARCHIVE),
            depth=pick(depth, DEPTH_ARCHIVE),
            annotations=pick(annotations, ANNOTATION_ARCHIVE),
            hands=pick(hands, None),
            camera_params=pick(camera_params, None),
        )

    def find_clips(self) -> list[ClipId]:
        """Every clip folder under the RGB and annotation roots, sorted."""
        found: set[ClipId] = set()
        for base in dict.fromkeys((*self.rgb, *self.annotations)):
            for path in base.glob(CLIP_GLOB):
                if path.is_dir():
                    try:
                        found.add(ClipId.parse(path.relative_to(base).as_posix()))
                    except ValueError:
                        continue
        return sorted(found)

    def clip_file(self, kind: str, clip: ClipId, relative: str) -> Path | None:
        """First existing ``<root>/<clip>/<relative>`` among the ``kind`` roots, or None."""
        for base in getattr(self, kind):
            p = base / clip.path / relative
            if p.exists():
                return p
        return None

    def hand_dir(self, clip: ClipId, side: str) -> Path | None:
        """The clip's hand-pose folder for ``side`` under either tree name, or None."""
        for base in self.hands:
            for tree in HAND_TREES[side]:
                p = base / tree / clip.path
                if p.is_dir():
                    return p
        return None

    def intrinsics_file(self, clip: ClipId) -> Path | None:
        for base in self.camera_params:
            p = base / INTRINSICS_FILE.format(camera=clip.camera)
            if p.is_file():
                return p
        return None

    def describe(self) -> str:
        def fmt(ps: Iterable[Path]) -> str:
            return ", ".join(str(p) for p in ps)

        return (
            f"rgb: {fmt(self.rgb)}; depth: {fmt(self.depth)}; annotations: {fmt(self.annotations)}; "
            f"hands: {fmt(self.hands)}; camera_params: {fmt(self.camera_params)}"
        )


def frame_files(folder: Path, suffix: str) -> Iterator[tuple[int, Path]]:
    """``(frame, path)`` for files named ``<digits><suffix>`` in ``folder`` (padded or not)."""
    if not folder.is_dir():
        return
    for p in folder.iterdir():
        if p.name.endswith(suffix) and p.name[: -len(suffix)].isdigit():
            yield int(p.name[: -len(suffix)]), p
