"""Decode only the frames a job needs from HOI4D's videos (PyAV), or from the decoded jpg/png folders.

- RGB: ``align_rgb/image.mp4`` (H.264) → ``(H, W, 3)`` uint8 RGB.
- Depth: ``align_depth/depth_video.avi`` (FFV1) decoded as **16-bit** (``gray16le``) → uint16 mm. A video
  whose pixel format is not 16-bit (an 8-bit re-encode, or what a default OpenCV read produces) is a
  :class:`VideoError`, never silently scaled.

Frames are found by presentation time: for each wanted frame we seek to the nearest keyframe before it
only when it is further ahead than decoding forward would be, then decode up to it.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

# Decoding forward beats a seek when the next wanted frame is at most this many frames ahead.
_SEEK_THRESHOLD = 24
DEPTH_16BIT_FORMATS = ("gray16le", "gray16be")


class VideoError(ValueError):
    """A video that cannot be decoded as HOI4D needs (names the file and the problem)."""


def read_video_frames(path: Path, frames: Iterable[int], kind: str = "rgb") -> dict[int, np.ndarray]:
    """Decode ``frames`` (0-based indices) of ``path``.

    Args:
        kind: 'rgb' → ``(H, W, 3)`` uint8 RGB; 'depth' → ``(H, W)`` uint16 (sensor units, mm).

    Raises:
        VideoError: unreadable or truncated file, a wanted frame past the end, or (depth) not 16-bit.
    """
    import av

    wanted = sorted(set(int(f) for f in frames))
    if not wanted:
        return {}
    if wanted[0] < 0:
        raise VideoError(f"{path}: negative frame index {wanted[0]}")
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise VideoError(f"{path}: cannot open video ({exc})") from exc
    out: dict[int, np.ndarray] = {}
    try:
        if not container.streams.video:
            raise VideoError(f"{path}: no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        fmt = stream.codec_context.pix_fmt or ""
        if kind == "depth" and fmt not in DEPTH_16BIT_FORMATS:
            raise VideoError(
                f"{path}: depth video has pixel format '{fmt}', not 16-bit gray; HOI4D depth must decode to "
                "uint16 millimetres (an 8-bit depth video has lost its precision; re-export it as FFV1 gray16le)"
            )
        rate = stream.average_rate or stream.guessed_rate
        if not rate or not stream.time_base:
            raise VideoError(f"{path}: video stream has no frame rate / time base")
        tb = stream.time_base
        start_pts = stream.start_time or 0

        def index_of(frame) -> int:
            pts = frame.pts if frame.pts is not None else frame.dts
            return int(round(float((pts - start_pts) * tb * rate)))

        decoder = None
        position = -1  # index of the last decoded frame
        pending = list(wanted)
        from_start = False  # set when a seek overshot: decode this target from the first frame
        while pending:
            target = pending[0]
            if decoder is None or target > position + _SEEK_THRESHOLD or target <= position or from_start:
                ts = start_pts if from_start else start_pts + int(round(target / float(rate) / float(tb)))
                container.seek(max(ts, start_pts), stream=stream, backward=True, any_frame=False)
                decoder = container.decode(stream)
                position, first = -1, True
            try:
                for frame in decoder:
                    previous, position = position, index_of(frame)
                    if position < target:
                        first = False
                        continue
                    if position > target and first and not from_start:
                        # the seek landed past the wanted frame (imprecise index): start over from frame 0
                        from_start = True
                        break
                    if position > target and previous >= 0 and previous < target:
                        raise VideoError(f"{path}: frame {target} is missing from the stream "
                                         f"(frames {previous} and {position} are adjacent)")
                    out[target] = _to_array(frame, kind, path)
                    pending.pop(0)
                    from_start = False
                    break
                else:
                    raise VideoError(
                        f"{path}: frame {target} is past the end of the video (last decodable frame {position}); "
                        "the file may be truncated"
                    )
            except av.error.FFmpegError as exc:
                raise VideoError(
                    f"{path}: decoding failed near frame {target} ({exc}); file truncated or corrupt"
                ) from exc
    except av.error.FFmpegError as exc:
        raise VideoError(f"{path}: cannot read video ({exc})") from exc
    finally:
        container.close()
    return out


def _to_array(frame, kind: str, path: Path) -> np.ndarray:
    if kind == "depth":
        arr = frame.to_ndarray(format="gray16le")
        if arr.dtype != np.uint16:
            raise VideoError(f"{path}: depth frame decoded as {arr.dtype}, expected uint16")
        return arr
    return frame.to_ndarray(format="rgb24")


def read_image_rgb(path: Path) -> np.ndarray:
    """A decoded ``align_rgb/00000.jpg`` → ``(H, W, 3)`` uint8 RGB."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise VideoError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_png(path: Path) -> np.ndarray:
    """A decoded ``align_depth/00000.png`` → ``(H, W)`` uint16 mm; an 8-bit PNG is a :class:`VideoError`."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise VideoError(f"{path}: not a readable image")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise VideoError(f"{path}: depth PNG is {img.dtype} with shape {img.shape}, expected 16-bit single channel")
    return img
