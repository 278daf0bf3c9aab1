"""The runtime's image hand detectors as membank hand backends (:mod:`membank.hand_backends`).

Registered in ``pyproject.toml`` under the entry-point group ``membank.hand_backends``, so
``membank ingest captures --hands mediapipe`` runs the runtime's detector while membank never imports
the runtime. Only the 2-D keypoints, side and score cross over: the bank lifts joints its own way.
"""

from __future__ import annotations

import numpy as np

from membank.camera import Intrinsics
from membank.hand_backends import DetectedHand
from pipeline.hands import make_detector
from pipeline.observation import Observation


class DetectorBackend:
    """A :class:`membank.hand_backends.HandBackend` over the runtime detector ``name`` (see ``make_detector``)."""

    def __init__(self, name: str) -> None:
        self.detector = make_detector(name)

    def detect(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics) -> list[DetectedHand]:
        hands = self.detector.detect(Observation(color=rgb, depth=depth, intrinsics=intrinsics))
        return [DetectedHand(h.side, np.asarray(h.keypoints_2d, float), float(h.score)) for h in hands]


def mediapipe() -> DetectorBackend:
    """MediaPipe Hands (:mod:`pipeline.hands.mediapipe_backend`)."""
    return DetectorBackend("mediapipe")
