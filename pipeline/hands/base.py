"""The hand detector protocol every backend implements."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from pipeline.observation import HandPose, Observation


@runtime_checkable
class HandDetector(Protocol):
    """Finds hands in one RGB-D frame.

    ``detect`` returns one :class:`HandPose` per hand, best score first: 21 keypoints in pixels of
    ``observation.color``, their camera-frame positions in metres (lifted with ``observation.depth`` and
    ``observation.intrinsics``), the person's own hand side, and a confidence. No hand → an empty list.
    """

    name: str

    def detect(self, observation: Observation) -> list[HandPose]: ...
