"""Write one clip in the real HOI4D on-disk layout from in-memory arrays (fixtures, synthetic clips).

Used by the tests and by the synthetic world (``pipeline/sim``) to produce clips that the HOI4D reader
ingests exactly like downloaded ones. Every layout variant the reader must survive is an option of
:class:`WriterOptions` (hoi4d-format.md §8).

Signature::

    write_clip(
        root: str | PathLike,                 # dataset root (merged: clips under it; split: archive folders)
        clip: str | ClipId,                   # 'ZY20210800001/H1/C2/N01/S100/s01/T1'
        frames: (T, H, W, 3) uint8 RGB,
        depth: (T, H, W) float32 metres (0 = no reading),
        masks: (T, H, W) uint8 palette indices (0 background, 1 object, 2 right hand, … per category),
                                              # frames/depth/masks may also be sequences (len + [t]) of per-frame
                                              # arrays, e.g. rendered on demand: one pass, one frame in memory
        hands: {'right' | 'left': {frame: hand}},   # hand = dict with 'kps2D' (21, 2) px, 'poseCoeff' (48,),
                                                    # 'beta' (10,), 'trans' (3,) m — pickled as given —
                                                    # or raw bytes written verbatim (malformed-file fixtures)
        events: [Event(name, start_frame, end_frame)],   # end exclusive, frames of this clip
        intrinsics: membank.camera.Intrinsics,     # full frame; written as camera_params/<camera>/intrin.npy
        camera_poses: (T, 4, 4) camera-to-world or None (= identity for every frame),
        objposes: {frame: [object dict, …]} or None,  # 'dataList' entries (center/rotation/dimensions …)
        options: WriterOptions = WriterOptions(),
    ) -> WrittenClip                               # the paths that were written

Files (merged layout, relative to ``root``; split layout: the same under the archive folders
``HOI4D_release`` (RGB), ``HOI4D_depth_video`` (depth), ``HOI4D_annotations`` (the rest); hand trees and
``camera_params`` always sit directly under ``root``)::

    <clip>/align_rgb/image.mp4            H.264 yuv420p, 15 fps (or 00000.jpg … with rgb_format='jpg')
    <clip>/align_depth/depth_video.avi    FFV1 gray16le, uint16 mm (or 00000.png …; depth_pix_fmt='gray'
                                          writes the broken 8-bit video that readers must reject)
    <clip>/2Dseg/mask|shift_mask/00000.png  Pascal-VOC palette RGB
    <clip>/3Dseg/output.log               Open3D .log: "i i i+1" + 4×4 camera-to-world per frame
    <clip>/objpose/{i}.json | {i:05d}.json
    <clip>/action/color.json              schema A (events/startTime) or B (markResult.marks/hdTimeStart)
    handpose/refinehandpose_<side>/<clip>/<i>.pickle  or  Hand_pose/handpose_<side>_hand/<clip>/<i>.pickle
    camera_params/<camera>/intrin.npy

Times in ``color.json`` are written on a clock of ``T / fps × clock_scale`` seconds (``clock_scale=0.5``
reproduces the real files whose 20 s videos carry a 10 s clock); the reader maps them back with
``frame = t × T / duration``. :func:`write_release_list` writes a ``release.txt``-style list (CRLF).
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Literal

import numpy as np

from membank.camera import Intrinsics, depth_to_millimetres
from membank.ingest.hoi4d import paths
from membank.ingest.hoi4d.palette import colorize

FPS = 15


@dataclass(frozen=True)
class Event:
    """An action event over frames ``[start, end)`` of the clip; ``name`` is written as given (any case)."""

    name: str
    start: int
    end: int


@dataclass(frozen=True)
class WriterOptions:
    """Layout variants (defaults: the README's merged tree with the older hand-tree name)."""

    layout: Literal["merged", "split"] = "merged"
    hand_tree: Literal["handpose", "Hand_pose"] = "handpose"  # refinehandpose_<side> | handpose_<side>_hand
    mask_folder: Literal["mask", "shift_mask"] = "mask"
    objpose_names: Literal["plain", "padded"] = "plain"  # {i}.json | {i:05d}.json
    action_schema: Literal["A", "B"] = "A"
    clock_scale: float = 1.0  # 0.5 = the files whose 20 s videos carry a 10 s clock
    write_duration: bool = True  # False: color.json without a duration
    rgb_format: Literal["mp4", "jpg"] = "mp4"
    depth_format: Literal["avi", "png"] = "avi"
    depth_pix_fmt: Literal["gray16le", "gray"] = "gray16le"  # 'gray' = an 8-bit video, for bad-input tests
    fps: int = FPS
    crf: int = 12  # x264 quality; low = near-lossless so fixture colours survive
    write_output_log: bool = True
    write_intrinsics: bool = True
    extra_action: Mapping = field(default_factory=dict)  # merged into color.json's "info"


@dataclass(frozen=True)
class WrittenClip:
    """Where a clip's files went."""

    clip: paths.ClipId
    rgb_dir: Path
    depth_dir: Path
    annotation_dir: Path
    hand_dirs: dict[str, Path]
    intrinsics_file: Path | None


def write_clip(
    root: str | os.PathLike,
    clip: str | paths.ClipId,
    frames: np.ndarray | Sequence[np.ndarray],
    depth: np.ndarray | Sequence[np.ndarray],
    masks: np.ndarray | Sequence[np.ndarray],
    hands: Mapping[str, Mapping[int, Mapping | bytes]],
    events: Sequence[Event],
    intrinsics: Intrinsics,
    camera_poses: np.ndarray | None = None,
    objposes: Mapping[int, list[dict]] | None = None,
    options: WriterOptions | None = None,
) -> WrittenClip:
    """Write one clip (see the module docstring for the arguments and the files)."""
    opt = options or WriterOptions()
    cid = clip if isinstance(clip, paths.ClipId) else paths.ClipId.parse(clip)
    n, (h, w) = _check_arrays(frames, depth, masks, intrinsics)
    root = Path(root)
    split = opt.layout == "split"
    rgb_dir = (root / paths.RGB_ARCHIVE if split else root) / cid.path
    depth_dir = (root / paths.DEPTH_ARCHIVE if split else root) / cid.path
    ann_dir = (root / paths.ANNOTATION_ARCHIVE if split else root) / cid.path
    _write_pixels(rgb_dir, depth_dir, ann_dir / "2Dseg" / opt.mask_folder, frames, depth, masks, (h, w), opt)

    if opt.write_output_log:
        poses = np.broadcast_to(np.eye(4), (n, 4, 4)) if camera_poses is None else np.asarray(camera_poses, float)
        if poses.shape != (n, 4, 4):
            raise ValueError(f"camera_poses must be ({n}, 4, 4), got {poses.shape}")
        write_camera_log(ann_dir / paths.CAMERA_LOG, poses)

    for frame, objects in (objposes or {}).items():
        name = paths.OBJPOSE_FILES[0 if opt.objpose_names == "plain" else 1].format(frame=int(frame))
        doc = {"frameId": int(frame), "filePath": "", "isEffective": 1, "dataList": list(objects)}
        _write_text(ann_dir / name, json.dumps(doc))

    _write_text(ann_dir / paths.ACTION_FILE, json.dumps(action_json(events, n, opt)))

    hand_dirs = {}
    for side, per_frame in hands.items():
        tree = paths.HAND_TREES[side][0 if opt.hand_tree == "handpose" else 1]
        hdir = root / tree / cid.path
        hdir.mkdir(parents=True, exist_ok=True)
        for frame, hand in per_frame.items():
            data = hand if isinstance(hand, bytes) else pickle.dumps(dict(hand), protocol=2)
            (hdir / paths.HAND_FILE.format(frame=int(frame))).write_bytes(data)
        hand_dirs[side] = hdir

    intrin_file = None
    if opt.write_intrinsics:
        intrin_file = root / paths.INTRINSICS_FILE.format(camera=cid.camera)
        intrin_file.parent.mkdir(parents=True, exist_ok=True)
        np.save(intrin_file, intrinsics.matrix)
    return WrittenClip(cid, rgb_dir, depth_dir, ann_dir, hand_dirs, intrin_file)


def action_json(events: Sequence[Event], num_frames: int, options: WriterOptions) -> dict:
    """``color.json`` content for ``events`` in schema A or B on the options' clock."""
    duration = num_frames / options.fps * options.clock_scale
    scale = duration / num_frames

    def t(frame: int) -> float:
        return round(frame * scale, 6)

    if options.action_schema == "A":
        info = {"duration": duration} if options.write_duration else {}
        info.update(options.extra_action)
        marks = [{"id": i, "event": e.name, "startTime": t(e.start), "endTime": t(e.end)} for i, e in enumerate(events)]
        return {"filePath": "color.mp4", "info": info, "events": marks}
    info = {"Duration": duration} if options.write_duration else {}
    info.update(options.extra_action)
    marks = [{"id": i, "event": e.name, "hdTimeStart": t(e.start), "hdTimeEnd": t(e.end)} for i, e in enumerate(events)]
    return {"info": info, "markResult": {"marks": marks}, "workload": 1}


def write_camera_log(path: Path, poses: np.ndarray) -> None:
    """Open3D/Redwood ``.log`` trajectory: per frame ``i i i+1`` then the 4×4 camera-to-world matrix."""
    lines = []
    for i, pose in enumerate(poses):
        lines.append(f"{i} {i} {i + 1}")
        lines.extend(" ".join(f"{v:.8f}" for v in row) for row in pose)
    _write_text(path, "\n".join(lines) + "\n")


def write_release_list(path: str | os.PathLike, clips: Iterable[str | paths.ClipId], crlf: bool = True) -> Path:
    """A ``release.txt``-style clip list (CRLF line endings like the official file)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    eol = "\r\n" if crlf else "\n"
    p.write_bytes("".join(f"{c}{eol}" for c in clips).encode())
    return p


def _check_arrays(frames, depth, masks, intrinsics: Intrinsics) -> tuple[int, tuple[int, int]]:
    """Frame count and (H, W); arrays or sequences of per-frame arrays (checked frame by frame when written)."""
    n = len(frames)
    if n == 0:
        raise ValueError("a clip needs at least one frame")
    if len(depth) != n or len(masks) != n:
        raise ValueError(f"frames, depth and masks must have the same length, got {n}, {len(depth)}, {len(masks)}")
    first = np.asarray(frames[0])
    if first.ndim != 3 or first.shape[2] != 3 or first.dtype != np.uint8:
        raise ValueError(f"frames must be (T, H, W, 3) uint8, got frames of {first.shape} {first.dtype}")
    h, w = first.shape[:2]
    if (intrinsics.width, intrinsics.height) != (w, h):
        raise ValueError(f"intrinsics are for {intrinsics.size}, frames are {w}x{h}")
    if w % 2 or h % 2:
        raise ValueError(f"H.264 yuv420p needs even frame sizes, got {w}x{h}")
    return n, (h, w)


def _write_pixels(rgb_dir: Path, depth_dir: Path, mask_dir: Path, frames, depth, masks, size, opt) -> None:
    """One pass over the frames: RGB video (or jpgs), depth video (or pngs), palette mask PNGs."""
    import cv2

    h, w = size
    with contextlib.ExitStack() as stack:
        rgb_sink = depth_sink = None
        if opt.rgb_format == "mp4":
            rgb_sink = stack.enter_context(_VideoSink(rgb_dir / paths.RGB_VIDEO, "libx264", "yuv420p", w, h, opt.fps,
                                                      {"crf": str(opt.crf), "preset": "veryfast", "g": "30"}))
        if opt.depth_format == "avi":
            # every frame a keyframe: exact, cheap seeks
            depth_sink = stack.enter_context(_VideoSink(depth_dir / paths.DEPTH_VIDEO, "ffv1", opt.depth_pix_fmt, w,
                                                        h, opt.fps, {"g": "1"}))
        for t in range(len(frames)):
            f, d, m = np.asarray(frames[t]), np.asarray(depth[t], dtype=np.float32), np.asarray(masks[t])
            if f.shape != (h, w, 3) or f.dtype != np.uint8:
                raise ValueError(f"frame {t} is {f.shape} {f.dtype}, expected {(h, w, 3)} uint8")
            if d.shape != (h, w):
                raise ValueError(f"depth {t} is {d.shape}, expected {(h, w)} metres")
            if m.shape != (h, w) or m.dtype != np.uint8:
                raise ValueError(f"mask {t} is {m.shape} {m.dtype}, expected {(h, w)} uint8 palette indices")
            if rgb_sink is not None:
                rgb_sink.write(f, "rgb24")
            else:
                _imwrite(rgb_dir / paths.RGB_FRAME.format(frame=t), f[..., ::-1])
            mm = depth_to_millimetres(d)
            if depth_sink is None:
                _imwrite(depth_dir / paths.DEPTH_FRAME.format(frame=t), mm)
            elif opt.depth_pix_fmt == "gray16le":
                depth_sink.write(mm, "gray16le")
            else:
                depth_sink.write(np.clip(mm // 16, 0, 255).astype(np.uint8), "gray")
            _imwrite(mask_dir / paths.MASK_FRAME.format(frame=t), cv2.cvtColor(colorize(m), cv2.COLOR_RGB2BGR))


class _VideoSink:
    """A PyAV encoder writing frames to ``path`` (context manager: flushes and closes on exit)."""

    def __init__(self, path: Path, codec: str, pix_fmt: str, width: int, height: int, fps: int, options: dict):
        self.path, self.codec, self.pix_fmt = path, codec, pix_fmt
        self.size, self.fps, self.options = (width, height), fps, options

    def __enter__(self) -> _VideoSink:
        import av

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(self.path), "w")
        self.stream = self.container.add_stream(self.codec, rate=Fraction(self.fps))
        self.stream.width, self.stream.height = self.size
        self.stream.pix_fmt = self.pix_fmt
        self.stream.options = self.options
        return self

    def write(self, array: np.ndarray, fmt: str) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(array), format=fmt)
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def __exit__(self, *exc) -> None:
        try:
            if exc[0] is None:
                for packet in self.stream.encode():
                    self.container.mux(packet)
        finally:
            self.container.close()


def _imwrite(path: Path, image: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(image)):
        raise OSError(f"could not write {path}")


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
