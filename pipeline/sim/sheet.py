"""A contact sheet of the synthetic world: one grasp per category, as the clip renderer shows it.

``contact_sheet(seed)`` renders, for every category of ``pipeline/sim/tables/categories.csv``, the contact
frame of a short clip (the hand holding the part it grasps) and lays them out in a labelled grid::

    sheet = contact_sheet(seed=0)            # (H, W, 3) uint8 RGB
    save_contact_sheet("docs/synth_contact_sheet.png")
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.sim.catalog import categories
from pipeline.sim.clips import plan_clips, render_clip


def category_frames(seed: int = 0, size: tuple[int, int] = (640, 360), frames: int = 16) -> dict[str, np.ndarray]:
    """``{category: (H, W, 3) uint8}`` contact frame of one clip per category (seed per category)."""
    out = {}
    for i, name in enumerate(categories()):
        spec = plan_clips(1, seed + i, [name], size, frames)[0]
        clip = render_clip(spec)
        frame = clip.frames[clip.truth["contact_frame"]].copy()
        label = f"{name} ({clip.truth['split']}): {clip.truth['grasp_type']} on {clip.truth['grasped_part']}"
        (w, h), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.8, 2)
        cv2.rectangle(frame, (0, 0), (w + 16, h + 16), (0, 0, 0), -1)
        cv2.putText(frame, label, (8, h + 8), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
        out[name] = frame
    return out


def contact_sheet(seed: int = 0, columns: int = 5, size: tuple[int, int] = (640, 360)) -> np.ndarray:
    """The labelled grid of :func:`category_frames`, ``columns`` wide."""
    tiles = list(category_frames(seed, size).values())
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (-len(tiles) % columns)
    rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
    return np.concatenate(rows, axis=0)


def save_contact_sheet(path: str | Path, seed: int = 0, scale: float = 0.5) -> Path:
    """Write the sheet as PNG, resized by ``scale``."""
    sheet = contact_sheet(seed)
    if scale != 1.0:
        sheet = cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), sheet[..., ::-1])
    return path
