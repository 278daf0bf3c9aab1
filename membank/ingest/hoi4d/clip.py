"""One HOI4D clip, read lazily: only the frames asked for are decoded, and each is decoded once.

``Hoi4dClip(roots, clip_id)`` finds the clip's files across the roots (merged or split layout, either
hand-pose tree, ``mask`` or ``shift_mask``, mp4 or decoded jpgs, avi or decoded pngs) and exposes:

- ``num_frames``, ``frame_size`` (W, H), ``intrinsics`` (full frame)
- ``rgb(frames)`` → {frame: (H, W, 3) uint8 RGB}; ``depth(frames)`` → {frame: (H, W) float32 m}
- ``mask(frame)`` → (H, W) uint8 palette indices (the raw ``mask`` folder of cameras 2–4 is shifted onto
  the RGB grid with the official per-camera offset; ``shift_mask`` is used as is)
- ``hand_frames(side)``, ``hand(side, frame)`` → :class:`~membank.ingest.hoi4d.pickles.HandPickle`
- ``events()``, ``camera_poses()`` (T, 4, 4) camera-to-world or None, ``objpose(frame)``

Time spent reading and decoding files is summed in ``io_seconds`` (the benchmark's "decode" share).
Every problem is a ``ValueError`` subclass naming the file.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path

import numpy as np

from membank.camera import Intrinsics, depth_from_millimetres
from membank.ingest.hoi4d import actions, definitions, palette, paths, pickles, poses, video

# Official correction of the raw 2Dseg masks of cameras 2–4 (HOI4D ObjTracking `shift_mask`): (dx, dy) px
# at 1920×1080, applied as a translation; `shift_mask` folders already have it.
RAW_MASK_SHIFT = {
    "ZY20210800001": (0, 0),
    "ZY20210800002": (15, -3),
    "ZY20210800003": (15, -30),
    "ZY20210800004": (15, -3),
}
FULL_WIDTH = 1920


class ClipError(ValueError):
    """A clip whose files are missing or unusable."""


class Hoi4dClip:
    """Lazy reader of one clip (see the module docstring)."""

    def __init__(self, roots: paths.Hoi4dRoots, clip: paths.ClipId | str, shift_raw_masks: bool = True) -> None:
        self.roots = roots
        self.id = clip if isinstance(clip, paths.ClipId) else paths.ClipId.parse(clip)
        self.shift_raw_masks = shift_raw_masks
        self.io_seconds = 0.0
        self._masks: dict[int, np.ndarray] = {}
        self._hands: dict[tuple[str, int], pickles.HandPickle] = {}

    # ------------------------------------------------------------------ metadata
    @cached_property
    def category(self) -> definitions.Category:
        return definitions.category(self.id.category_id)

    @property
    def task_name(self) -> str:
        return self.category.task_name(self.id.task_id)

    @cached_property
    def mask_dir(self) -> Path:
        for rel in paths.MASK_DIRS:
            p = self.roots.clip_file("annotations", self.id, rel)
            if p is not None and p.is_dir():
                return p
        raise ClipError(
            f"clip {self.id}: no 2Dseg masks ({' or '.join(paths.MASK_DIRS)}) under {self.roots.describe()}"
        )

    @cached_property
    def mask_files(self) -> dict[int, Path]:
        files = dict(paths.frame_files(self.mask_dir, ".png"))
        if not files:
            raise ClipError(f"{self.mask_dir}: no mask PNGs")
        return files

    @cached_property
    def rgb_video(self) -> Path | None:
        return self.roots.clip_file("rgb", self.id, paths.RGB_VIDEO)

    @cached_property
    def depth_video(self) -> Path | None:
        return self.roots.clip_file("depth", self.id, paths.DEPTH_VIDEO)

    @cached_property
    def num_frames(self) -> int:
        """Frame count, from the masks (one PNG per frame, 0-based), which mining needs anyway."""
        return max(self.mask_files) + 1

    @cached_property
    def frame_size(self) -> tuple[int, int]:
        """``(width, height)`` of the full frame, from the first mask."""
        first = self.mask(min(self.mask_files))
        return first.shape[1], first.shape[0]

    @cached_property
    def intrinsics(self) -> Intrinsics:
        path = self.roots.intrinsics_file(self.id)
        if path is None:
            raise ClipError(
                f"clip {self.id}: no {paths.INTRINSICS_FILE.format(camera=self.id.camera)} under "
                f"{', '.join(map(str, self.roots.camera_params))}"
            )
        return poses.read_intrinsics(path, *self.frame_size)

    # ------------------------------------------------------------------ pixels
    def rgb(self, frames: Iterable[int]) -> dict[int, np.ndarray]:
        """``{frame: (H, W, 3) uint8 RGB}`` from ``image.mp4``, or from decoded ``align_rgb/00000.jpg`` files."""
        frames = sorted(set(frames))
        with self._io():
            if self.rgb_video is not None:
                return video.read_video_frames(self.rgb_video, frames, "rgb")
            out = {}
            for f in frames:
                p = self.roots.clip_file("rgb", self.id, paths.RGB_FRAME.format(frame=f))
                if p is None:
                    raise ClipError(f"clip {self.id}: no {paths.RGB_VIDEO} and no {paths.RGB_FRAME.format(frame=f)}")
                out[f] = video.read_image_rgb(p)
            return out

    def depth(self, frames: Iterable[int]) -> dict[int, np.ndarray]:
        """``{frame: (H, W) float32 m}`` (0 = no reading) from the 16-bit depth video or decoded PNGs."""
        frames = sorted(set(frames))
        with self._io():
            if self.depth_video is not None:
                raw = video.read_video_frames(self.depth_video, frames, "depth")
            else:
                raw = {}
                for f in frames:
                    p = self.roots.clip_file("depth", self.id, paths.DEPTH_FRAME.format(frame=f))
                    if p is None:
                        raise ClipError(
                            f"clip {self.id}: no {paths.DEPTH_VIDEO} and no {paths.DEPTH_FRAME.format(frame=f)}"
                        )
                    raw[f] = video.read_depth_png(p)
        return {f: depth_from_millimetres(d) for f, d in raw.items()}

    def mask(self, frame: int) -> np.ndarray:
        """``(H, W)`` uint8 palette indices of ``frame`` (cached)."""
        if frame in self._masks:
            return self._masks[frame]
        import cv2

        path = self.mask_files.get(frame)
        if path is None:
            raise ClipError(f"{self.mask_dir}: no mask for frame {frame}")
        with self._io():
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ClipError(f"{path}: not a readable PNG")
        idx = palette.index_map(bgr, bgr=True)
        if self.shift_raw_masks and self.mask_dir.name == "mask":
            idx = self._shift_raw(idx)
        if len(self._masks) > 64:
            self._masks.pop(next(iter(self._masks)))
        self._masks[frame] = idx
        return idx

    def _shift_raw(self, idx: np.ndarray) -> np.ndarray:
        dx, dy = RAW_MASK_SHIFT.get(self.id.camera, (0, 0))
        if dx == 0 and dy == 0:
            return idx
        s = idx.shape[1] / FULL_WIDTH
        dx, dy = int(round(dx * s)), int(round(dy * s))
        out = np.zeros_like(idx)
        h, w = idx.shape
        ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
        xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
        out[yd, xd] = idx[ys, xs]
        return out

    # ------------------------------------------------------------------ hands
    @cached_property
    def _hand_files(self) -> dict[str, dict[int, Path]]:
        out = {}
        for side in paths.HAND_TREES:
            d = self.roots.hand_dir(self.id, side)
            out[side] = dict(paths.frame_files(d, ".pickle")) if d is not None else {}
        return out

    def hand_frames(self, side: str) -> list[int]:
        """Frames that have a ``side`` hand pickle (sparse), sorted."""
        return sorted(self._hand_files[side])

    def hand(self, side: str, frame: int) -> pickles.HandPickle:
        """The validated ``side`` hand at ``frame``; raises HandPoseError / UnsafePickleError / KeyError."""
        key = (side, frame)
        if key not in self._hands:
            with self._io():
                self._hands[key] = pickles.read_hand_pickle(self._hand_files[side][frame])
        return self._hands[key]

    # ------------------------------------------------------------------ annotations
    def events(self) -> list[actions.ActionEvent]:
        path = self.roots.clip_file("annotations", self.id, paths.ACTION_FILE)
        if path is None:
            raise ClipError(f"clip {self.id}: no {paths.ACTION_FILE}")
        return actions.read_events(path, self.num_frames)

    @cached_property
    def _camera_poses(self) -> np.ndarray | None:
        path = self.roots.clip_file("annotations", self.id, paths.CAMERA_LOG)
        if path is None:
            return None
        with self._io():
            traj = poses.read_camera_log(path)
        if len(traj) < self.num_frames:
            raise ClipError(f"{path}: {len(traj)} poses for {self.num_frames} frames")
        return traj

    def camera_poses(self) -> np.ndarray | None:
        """``(T, 4, 4)`` camera-to-world per frame from ``3Dseg/output.log``, or None when absent."""
        return self._camera_poses

    def objpose(self, frame: int) -> list[poses.ObjectPose] | None:
        """Object poses of ``frame`` from ``objpose/{frame}.json`` or ``objpose/{frame:05d}.json``, or None."""
        for template in paths.OBJPOSE_FILES:
            p = self.roots.clip_file("annotations", self.id, template.format(frame=frame))
            if p is not None:
                return poses.read_objpose(p)
        return None

    @contextmanager
    def _io(self):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.io_seconds += time.perf_counter() - t0
