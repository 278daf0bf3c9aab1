"""Hand keypoint detectors behind one protocol (:class:`HandDetector`).

Backends: ``mediapipe`` (offline, bundled models), ``keypoints-file`` (JSON from any detector), and a
WiLoR/HaMeR adapter (:mod:`pipeline.hands.wilor`, also reachable through the file format). Each returns
:class:`pipeline.observation.HandPose` with camera-frame keypoints lifted against the depth map.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.hands.base import HandDetector
from pipeline.hands.keypoints_file import KeypointsFileDetector, read_keypoints_file, write_keypoints_file
from pipeline.hands.lifting import LiftConfig, LiftedHand, lift_keypoints
from pipeline.hands.wilor import hand_from_wilor

DETECTORS = ("mediapipe",)
KEYPOINT_SUFFIXES = (".json",)

__all__ = [
    "DETECTORS",
    "HandDetector",
    "KeypointsFileDetector",
    "LiftConfig",
    "LiftedHand",
    "hand_from_wilor",
    "is_keypoints_file",
    "lift_keypoints",
    "make_detector",
    "read_keypoints_file",
    "write_keypoints_file",
]


def make_detector(name: str, **options) -> HandDetector:
    """An image detector by name (``mediapipe``); ``options`` go to its constructor."""
    if name == "mediapipe":
        from pipeline.hands.mediapipe_backend import MediapipeHandDetector

        return MediapipeHandDetector(**options)
    raise ValueError(f"unknown hand detector {name!r}; choose one of {', '.join(DETECTORS)}")


def is_keypoints_file(path: str | Path) -> bool:
    """Whether a gesture argument is a keypoints file (by suffix) rather than an image."""
    return Path(path).suffix.lower() in KEYPOINT_SUFFIXES
