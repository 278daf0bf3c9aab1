"""MediaPipe Hands (0.10.14, whose wheel ships the palm and landmark models: runs offline).

The landmark model gives 21 keypoints in normalised image coordinates, the same joint order as
membank.hand, plus "world" landmarks: the hand's metric 3D shape about its own centre. The image
keypoints are lifted into the camera frame with the depth map, fused with that shape
(:func:`pipeline.hands.lifting.lift_keypoints`).

Handedness: MediaPipe labels hands as if the image were a mirrored selfie view. For an ordinary
(unmirrored) camera image its "Left" is the person's right hand, so labels are swapped unless
``mirrored=True``.
"""

from __future__ import annotations

import numpy as np

from pipeline.hands.lifting import LiftConfig, lift_keypoints
from pipeline.observation import HandPose, Observation

INSTALL_HINT = (
    "the mediapipe hand backend needs mediapipe 0.10.14 (later releases ship no hand model): "
    "pip install --no-deps mediapipe==0.10.14 && pip install 'membank[hands]'"
)


class MediapipeHandDetector:
    """A :class:`~pipeline.hands.base.HandDetector` on MediaPipe Hands (legacy solution API).

    Args:
        model_complexity: 0 (lite) or 1 (full); both models ship in the wheel.
        min_confidence: palm detection confidence below which a hand is dropped.
        max_hands: most hands reported per image.
        mirrored: the images are mirrored (selfie view); keeps MediaPipe's own side labels.
    """

    name = "mediapipe"

    def __init__(
        self,
        model_complexity: int = 1,
        min_confidence: float = 0.5,
        max_hands: int = 2,
        mirrored: bool = False,
        lift: LiftConfig | None = None,
    ) -> None:
        if model_complexity not in (0, 1):
            raise ValueError(f"model_complexity must be 0 or 1, got {model_complexity}")
        try:
            from mediapipe.python.solutions import hands as mp_hands
        except ImportError as e:
            raise ImportError(INSTALL_HINT) from e
        self.mirrored = mirrored
        self.lift = lift
        self._hands = mp_hands.Hands(
            static_image_mode=True,
            max_num_hands=max_hands,
            model_complexity=model_complexity,
            min_detection_confidence=min_confidence,
        )

    def close(self) -> None:
        self._hands.close()

    def __enter__(self) -> MediapipeHandDetector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def detect(self, observation: Observation) -> list[HandPose]:
        result = self._hands.process(np.ascontiguousarray(observation.color))
        if not result.multi_hand_landmarks:
            return []
        w, h = observation.size
        hands = []
        for image_lm, world_lm, handed in zip(
            result.multi_hand_landmarks, result.multi_hand_world_landmarks, result.multi_handedness, strict=True
        ):
            norm = np.array([(p.x, p.y) for p in image_lm.landmark], dtype=np.float64)
            shape = np.array([(p.x, p.y, p.z) for p in world_lm.landmark], dtype=np.float64)
            label = handed.classification[0]
            hands.append(
                HandPose(
                    keypoints_2d=(k2 := landmarks_to_pixels(norm, w, h)),
                    keypoints_3d=lift_keypoints(k2, observation.depth, observation.intrinsics, shape, self.lift)
                    .keypoints_3d,
                    side=side_from_label(label.label, self.mirrored),
                    score=float(label.score),
                )
            )
        return sorted(hands, key=lambda hp: -hp.score)


def landmarks_to_pixels(normalised: np.ndarray, width: int, height: int) -> np.ndarray:
    """MediaPipe's normalised (x, y) ``(21, 2)`` (0..1 across the image's edges) → pixels with centres at integers."""
    return normalised * np.array([width, height], dtype=np.float64) - 0.5


def side_from_label(label: str, mirrored: bool) -> str:
    """The person's hand side from MediaPipe's 'Left' / 'Right', which assumes a mirrored image."""
    side = label.lower()
    if side not in ("left", "right"):
        raise ValueError(f"unexpected MediaPipe handedness label {label!r}")
    if mirrored:
        return side
    return "right" if side == "left" else "left"
