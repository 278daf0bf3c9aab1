"""The simulated person of an episode: who they are, where they stand, and the two gestures they show.

This module is a person, not a copy of the runtime: it imports nothing of what it is used to judge
(``pipeline.decide``, ``rotation``, ``pointing``, ``retrieval``, ``transfer``, ``candidates``, ``grasp``;
tested). Neither gesture is computed from an intended gripper orientation or from the runtime's fits.

- **The person** (:func:`draw_person`): one hand (right by default), a hand size drawn from the adult
  population, a skin tone, and a place to stand at the robot's left (+y), beside the layout. A person
  showing a gesture to a camera holds it where the camera sees it: given the camera's view (``in_view``),
  they try up to :data:`ATTEMPTS` ways of showing each gesture and keep the first the camera sees.
- **Grasp gesture** (:func:`grasp_gesture`): the hand the person would close on the intended part. The
  object's own grasp target for the part and the task's grasp type is placed by the rule that places the
  bank's clip hands (:func:`pipeline.sim.hand_placement.ranked_placements`: the most comfortable way to
  hold it for someone standing there); then the person shows that hand near the object rather than on it:
  held back along the approach by ``hold_off`` (a few cm), the wrist turned a little (``wrist_deg``), the
  fingers a little more open than on the object (``open_fraction`` of the way to a flat hand) and every
  joint angle a few degrees off (``finger_deg``).
- **Pointing gesture** (:func:`pointing_gesture`): the ``pointing`` hand with its index finger — the
  line from index MCP to fingertip — aimed at the point the person means, fingertip ``point_distance``
  (8–15 cm) from it on the side of the person's shoulder, palm turned down by a random roll; the aim is off by an
  angular error about the fingertip.

Variation defaults (:class:`Variation`) and where they come from:

- ``aim_deg = 3°`` per axis (≈ 4.2° RMS cone) of the finger's direction: mid-air pointing with the
  finger, without a cursor, is off by a few degrees even when people aim carefully, mostly a systematic
  offset between the finger's ray and the eye–fingertip line (Mayer, Wolf, Schneegass, Henze, "Modeling
  Distant Pointing for Compensating Systematic Displacements", CHI 2015; Mayer et al., "The Effect of
  Offset Correction and Cursor on Mid-Air Pointing in Real and Virtual Environments", CHI 2018). The
  figure is the order of magnitude those studies report, not re-measured here.
- ``hand_size``: N(1, 0.05²) times the model's adult hand, clipped to [0.88, 1.12]: adult hand length
  has a coefficient of variation of about 5 % within a population (Pheasant & Haslegrave,
  *Bodyspace*, 3rd ed., 2006, hand-length tables).
- ``hold_off`` 3–6 cm, ``wrist_deg`` 8°, ``open_fraction`` 0–25 %, ``finger_deg`` 3°: chosen, not measured
  — a hand shown in the air is held near the part, not on it, and a little less closed.
- ``reach_deg`` 45°: each try of a pointing gesture comes at the point from up to this far round (and a
  third to a half of it up or down from) the line to the shoulder: the arm moves to be seen. When none
  of those is seen (a point near the edge of the view on the person's own side, where the hand comes
  in from outside it), the person reaches round and comes at it from any side, 10–85° above the table.

All randomness comes from the ``rng`` the caller passes. Frames: world = the robot base frame, z up,
metres; joints are returned in the world frame (the camera senses them, :mod:`pipeline.eval.sensing`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from membank.hand import INDEX_MCP, INDEX_TIP, HandSide
from pipeline.sim.hand_model import GRASP_TYPES, SKIN_TONES, Articulation, HandModel
from pipeline.sim.hand_placement import Placement, ranked_placements
from pipeline.sim.objects import GraspTarget

# Where people stand: shoulder box at the robot's left, beside the layout (world, m).
SHOULDER_X = (0.30, 0.60)
SHOULDER_Y = (0.45, 0.60)
SHOULDER_Z = (0.40, 0.55)
# Eyes above and a little in front of the shoulder.
EYE_FROM_SHOULDER = (0.0, -0.05, 0.28)
# How many ways to show a gesture a person tries before settling for one the camera may not see.
ATTEMPTS = 16


@dataclass(frozen=True)
class Variation:
    """How a person's gestures vary; defaults and their sources in the module docstring (degrees, metres)."""

    aim_deg: float = 3.0
    hand_size_sd: float = 0.05
    hold_off: tuple[float, float] = (0.03, 0.06)
    wrist_deg: float = 8.0
    open_fraction: tuple[float, float] = (0.0, 0.25)
    finger_deg: float = 3.0
    point_distance: tuple[float, float] = (0.08, 0.15)
    roll_deg: float = 25.0
    reach_deg: float = 45.0

    def __post_init__(self) -> None:
        if min(self.aim_deg, self.hand_size_sd, self.wrist_deg, self.finger_deg, self.roll_deg) < 0:
            raise ValueError(f"gesture variation must be non-negative, got {self}")


EXACT = Variation(0.0, 0.0, (0.045, 0.045), 0.0, (0.0, 0.0), 0.0, (0.12, 0.12), 0.0, 0.0)


@dataclass(frozen=True)
class Person:
    """One simulated person.

    Attributes:
        hand: their hand's kinematics (size included).
        side: the hand they gesture with.
        shoulder, eye: ``(3,)`` world, metres.
        skin: RGBA of the rendered hand.
    """

    hand: HandModel
    side: HandSide
    shoulder: np.ndarray
    eye: np.ndarray
    skin: tuple[float, float, float, float]


def draw_person(rng: np.random.Generator, side: HandSide = "right", variation: Variation = Variation()) -> Person:
    """A person drawn from the population the module docstring describes."""
    size = float(np.clip(1.0 + rng.normal(0.0, variation.hand_size_sd), 0.88, 1.12))
    shoulder = np.array([rng.uniform(*SHOULDER_X), rng.uniform(*SHOULDER_Y), rng.uniform(*SHOULDER_Z)])
    skin = (*SKIN_TONES[int(rng.integers(len(SKIN_TONES)))], 1.0)
    return Person(HandModel(size), side, shoulder, shoulder + np.asarray(EYE_FROM_SHOULDER), skin)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _tilted(direction: np.ndarray, sigma_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``direction`` turned by independent N(0, σ²) angles about two axes perpendicular to it."""
    d = _unit(np.asarray(direction, dtype=np.float64))
    if sigma_deg <= 0:
        return d
    a = np.cross(d, [0.0, 0.0, 1.0])
    a = _unit(a if np.linalg.norm(a) > 1e-6 else np.cross(d, [1.0, 0.0, 0.0]))
    b = np.cross(d, a)
    tilt = np.radians(rng.normal(0.0, sigma_deg, 2))
    return (Rotation.from_rotvec(a * tilt[0]) * Rotation.from_rotvec(b * tilt[1])).apply(d)


def grasp_target_for(targets: list[GraspTarget], part: str, grasp_type: str) -> GraspTarget:
    """The object's grasp target for ``part``, shown with ``grasp_type``: the object's own target of that
    part and type, else its first target of the part re-typed (the person holds the part their way).

    Raises:
        ValueError: the object has no grasp target on ``part``.
    """
    on_part = [t for t in targets if t.part == part]
    if not on_part:
        raise ValueError(f"the object has no grasp target on its {part!r}; parts with targets: "
                         f"{sorted({t.part for t in targets})}")
    same = [t for t in on_part if t.grasp_type == grasp_type]
    if same:
        return same[0]
    t = on_part[0]
    return GraspTarget(t.part, grasp_type, t.frame, t.radius, t.yaw_range, t.tilt_range, t.weight)


def grasp_gesture(person: Person, target: GraspTarget, object_pose: np.ndarray, rng: np.random.Generator,
                  variation: Variation = Variation(), table_z: float = 0.0,
                  in_view: Callable[[np.ndarray], bool] | None = None) -> np.ndarray:
    """``(21, 3)`` float64 world joints of the grasp hand the person shows near the object.

    Args:
        person: who shows it.
        target: the grasp target (object frame; :func:`grasp_target_for`).
        object_pose: ``(4, 4)`` the object's pose in the world.
        rng: the episode's generator.
        variation: how the shown hand differs from the hand on the part.
        table_z: the table top's height (a hand does not go through it).
        in_view: whether the camera sees a hand with these ``(21, 3)`` world joints; a person showing a
            gesture to a camera holds it where the camera sees it, so the most comfortable of the first
            :data:`ATTEMPTS` placements that is in view is taken (the most comfortable one when none is).
    """
    hand = person.hand
    closed = hand.articulation(target.grasp_type, target.radius)
    ranked = ranked_placements(hand, target, person.side, person.shoulder, person.eye, rng,
                               object_pose=object_pose, table_z=table_z, articulation=closed)
    shown = [_shown(person, placement, closed, rng, variation) for placement in ranked[:ATTEMPTS]]
    return next((kp for kp in shown if in_view is None or in_view(kp)), shown[0])


def _shown(person: Person, placement: Placement, closed: Articulation, rng: np.random.Generator,
           variation: Variation) -> np.ndarray:
    """The hand of ``placement`` as shown in the air: opened a little, joints and wrist a little off, held back."""
    opened = closed.lerp(GRASP_TYPES["open_palm"].articulation, rng.uniform(*variation.open_fraction))
    art = opened.jittered(rng, np.radians(variation.finger_deg))
    local = person.hand.local_keypoints(art, person.side)
    centre = placement.site[:3, 3]
    turn = Rotation.from_rotvec(np.radians(rng.normal(0.0, variation.wrist_deg, 3))).as_matrix()
    back = -placement.site[:3, 2] * rng.uniform(*variation.hold_off)
    kp = local @ placement.wrist[:3, :3].T + placement.wrist[:3, 3]
    return (kp - centre) @ turn.T + centre + back


def pointing_gesture(person: Person, point: np.ndarray, rng: np.random.Generator,
                     variation: Variation = Variation(),
                     in_view: Callable[[np.ndarray], bool] | None = None) -> np.ndarray:
    """``(21, 3)`` float64 world joints of the person's pointing hand, index finger aimed at ``point``.

    Args:
        person: who points.
        point: ``(3,)`` the point they mean, world.
        rng: the episode's generator.
        variation: aim error, fingertip distance, roll.
        in_view: as for :func:`grasp_gesture`: of up to :data:`ATTEMPTS` tries (each with its own
            distance, aim error and roll) the first the camera sees is taken; when none is seen, of as many
            more coming at the point from any side (the person reaches round); none at all: the first try.
    """
    point = np.asarray(point, dtype=np.float64)
    tries = [_pointing_once(person, point, rng, variation) for _ in range(ATTEMPTS)]
    if in_view is None:
        return tries[0]
    shown = next((kp for kp in tries if in_view(kp)), None)
    if shown is None:
        # None of the comfortable ways is seen (a point near the edge of the view, on the person's side):
        # they reach round to come at it from any side.
        around = [_pointing_once(person, point, rng, variation, around=True) for _ in range(ATTEMPTS)]
        shown = next((kp for kp in around if in_view(kp)), tries[0])
    return shown


def _pointing_once(person: Person, point: np.ndarray, rng: np.random.Generator, variation: Variation,
                   around: bool = False) -> np.ndarray:
    art = GRASP_TYPES["pointing"].articulation.jittered(rng, np.radians(variation.finger_deg))
    local = person.hand.local_keypoints(art, person.side)
    finger = _unit(local[INDEX_TIP] - local[INDEX_MCP])
    # Each try comes at the point from a little elsewhere round the line to the shoulder (the arm moves),
    # or, reaching round, from anywhere above the table.
    to_shoulder = _unit(person.shoulder - point)
    if around:
        azimuth, elevation = rng.uniform(0.0, 2 * np.pi), np.radians(rng.uniform(10.0, 85.0))
    else:
        azimuth = np.arctan2(to_shoulder[1], to_shoulder[0]) + np.radians(rng.uniform(-variation.reach_deg,
                                                                                       variation.reach_deg))
        elevation = np.arcsin(np.clip(to_shoulder[2], -1.0, 1.0)) + np.radians(
            rng.uniform(-variation.reach_deg / 3, variation.reach_deg / 2))
        elevation = float(np.clip(elevation, np.radians(10.0), np.radians(85.0)))
    towards_person = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                               np.sin(elevation)])
    tip = point + rng.uniform(*variation.point_distance) * towards_person
    aim = _tilted(-towards_person, variation.aim_deg, rng)
    # Palm (−z of the hand frame) turned towards the table, then rolled about the finger.
    down = np.array([0.0, 0.0, -1.0])
    palm_world = _unit(down - aim * (down @ aim))
    palm_local = _unit(down + finger * finger[2])
    R = np.column_stack([aim, palm_world, np.cross(aim, palm_world)]) @ np.column_stack(
        [finger, palm_local, np.cross(finger, palm_local)]).T
    roll = Rotation.from_rotvec(aim * np.radians(rng.normal(0.0, variation.roll_deg))).as_matrix()
    return (local - local[INDEX_TIP]) @ (roll @ R).T + tip
