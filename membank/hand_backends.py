"""Hand keypoint backends for the bank's own ingest: 21 joints found in a colour image, looked up by name.

membank itself ships no detector (they need models and live with the runtime). A backend is registered in
the entry-point group :data:`ENTRY_POINT_GROUP` as a callable that takes no arguments and returns a
:class:`HandBackend`; the runtime registers ``mediapipe`` there (``pyproject.toml``), so
``membank ingest captures --hands mediapipe`` finds hands without membank importing the runtime. Register
your own detector the same way in your package's metadata::

    [project.entry-points."membank.hand_backends"]
    mydetector = "mypackage.hands:MyBackend"
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Protocol

import numpy as np

from membank.camera import Intrinsics
from membank.hand import HandSide

ENTRY_POINT_GROUP = "membank.hand_backends"


@dataclass(frozen=True)
class DetectedHand:
    """One hand a backend found: the person's own side, ``(21, 2)`` float pixels (membank.hand order), a score."""

    side: HandSide
    keypoints_2d: np.ndarray
    score: float = 1.0


class HandBackend(Protocol):
    """Finds hands in one registered RGB-D frame; best score first, ``[]`` when there is none.

    ``rgb`` ``(H, W, 3)`` uint8, ``depth`` ``(H, W)`` float metres (0 = no reading), ``intrinsics`` of both.
    """

    def detect(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics) -> list[DetectedHand]: ...


def hand_backend_names() -> list[str]:
    """Names of the installed backends, sorted."""
    return sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def load_hand_backend(name: str) -> HandBackend:
    """A new instance of the backend registered as ``name``; ValueError naming the installed ones if none is."""
    found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not found:
        installed = ", ".join(hand_backend_names()) or "none"
        raise ValueError(f"no hand backend {name!r} in entry-point group {ENTRY_POINT_GROUP!r} "
                         f"(installed: {installed})")
    return found[0].load()()
