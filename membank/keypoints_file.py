"""The keypoints file: hands from any detector (or by hand) as JSON, read one way by the runtime and the bank.

Format (one hand, or ``{"hands": [hand, ...]}``)::

    {
      "side": "right",                      # the person's own hand: "right" | "left" (required)
      "score": 0.93,                        # optional, default 1
      "keypoints_2d": [[u, v], ...],        # 21 × 2 pixels in the colour image, membank.hand order
      "keypoints_3d": [[x, y, z], ...],     # 21 × 3 camera frame (OpenCV), metres
      "relative_3d": [[x, y, z], ...]       # 21 × 3 metric shape in any frame (WiLoR/HaMeR, mediapipe world)
    }

Give ``keypoints_2d``, ``keypoints_3d``, or both; ``"keypoints"`` is accepted for either (its column
count tells which). A hand with ``"format": "wilor"`` holds WiLoR/HaMeR's raw outputs instead (read by the
runtime's ``pipeline.hands.wilor``; passed through unchecked here).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from membank.hand import HAND_SIDES, NUM_JOINTS


def read_keypoints_file(path: str | Path) -> list[dict]:
    """The hand records of a keypoints file, checked for shape and side; raises ValueError naming the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: keypoints file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a JSON keypoints file ({e})") from None
    records = data.get("hands", [data]) if isinstance(data, dict) else data
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise ValueError(f"{path}: expected a hand object or {{'hands': [...]}}")
    for i, rec in enumerate(records):
        if rec.get("format", "keypoints") == "wilor":
            continue
        if rec.get("side") not in HAND_SIDES:
            raise ValueError(f"{path}: hand {i}: 'side' must be 'right' or 'left', got {rec.get('side')!r}")
        if "keypoints" in rec:
            arr = np.asarray(rec["keypoints"], dtype=np.float64)
            key = "keypoints_2d" if arr.ndim == 2 and arr.shape[1] == 2 else "keypoints_3d"
            rec.setdefault(key, rec["keypoints"])
        if "keypoints_2d" not in rec and "keypoints_3d" not in rec:
            raise ValueError(f"{path}: hand {i} has neither 'keypoints_2d' nor 'keypoints_3d'")
        for key, dim in (("keypoints_2d", 2), ("keypoints_3d", 3), ("relative_3d", 3)):
            if key in rec:
                try:
                    arr = np.asarray(rec[key], dtype=np.float64)
                except (TypeError, ValueError):
                    raise ValueError(f"{path}: hand {i}: '{key}' is not a numeric array") from None
                if arr.shape != (NUM_JOINTS, dim):
                    raise ValueError(f"{path}: hand {i}: '{key}' must be 21 × {dim}, got shape {arr.shape}")
    return records
