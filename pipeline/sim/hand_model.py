"""A parametric 21-joint hand: anthropometric bones, finger joint angles, named grasp types.

Hand-local frame ``H`` of a RIGHT hand (metres)::

                 z (dorsal: back of the hand)
                 ^
                 |      fingers point along +x
        thumb    |
     (radial) y <---o wrist
                     \\
                      palm faces −z

origin at the wrist joint, x from the wrist towards the middle-finger MCP, y towards the thumb side,
z = x × y out of the back of the hand. Fingers flex towards −z. A LEFT hand is the mirror image of the
right one through H's x–z plane (local y negated), so with the same ``wrist_pose`` a left hand has its
thumb on the −y side and its palm still on −z; ``membank.hand.canonicalize(kp, 'left')`` of it equals the
right hand's canonical gesture.

``wrist_pose`` is a ``(4, 4)`` rigid transform H → the frame you want the joints in (usually the OpenCV
camera frame, or the PyBullet world frame). Joints come out in membank.hand's order (0 wrist, thumb 1–4,
index 5–8, middle 9–12, ring 13–16, pinky 17–20).

Usage::

    model = HandModel(size=1.0)
    kp = model.keypoints("power", wrist_pose, "right")          # (21, 3)
    site = model.grasp_site("pinch_tip", "right")               # (4, 4) H → grasp site

PyBullet bodies for rendering the hand live in :mod:`pipeline.sim.hand_rig` (``HandRig``), so this module
needs no simulator.

Named grasp types (:data:`GRASP_TYPES`): ``open_palm``, ``pointing``, ``power`` (cylindrical wrap; takes
an object radius), ``hook``, ``pinch_tip``, ``pinch_pad``, ``lateral`` (key pinch), ``tripod``. Pinch-like
types place the thumb by inverse kinematics onto the opposing finger, so tips really meet.

Grasp sites: :meth:`HandModel.grasp_site` gives the frame S (in H) of the geometry a grasp holds:
origin at its centre, S.z = the approach direction (the way the hand moves onto the object);
for ``power`` and ``hook`` S.y = the long axis of the gripped bar (index-MCP → pinky-MCP side of the palm);
for pinch-like types S.y = the closing direction (thumb → opposing finger). Put the hand on an object
grasp frame G (same convention, world frame) with ``wrist_pose = G @ inv(S)``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from membank.hand import (
    BONES,
    FINGERS,
    HAND_SIDES,
    INDEX_DIP,
    INDEX_MCP,
    INDEX_PIP,
    INDEX_TIP,
    MIDDLE_DIP,
    MIDDLE_MCP,
    MIDDLE_PIP,
    MIDDLE_TIP,
    NUM_JOINTS,
    PINKY_MCP,
    THUMB_TIP,
    WRIST,
    HandSide,
)

# Anthropometric layout of an adult hand (size 1.0: wrist-to-middle-fingertip 0.19 m), frame H, metres.
MCP_POSITIONS: dict[str, tuple[float, float, float]] = {
    "index": (0.088, 0.025, -0.004),
    "middle": (0.092, 0.003, 0.0),
    "ring": (0.086, -0.017, -0.003),
    "pinky": (0.077, -0.034, -0.008),
}
THUMB_CMC_POSITION = (0.022, 0.021, -0.012)
# Proximal, middle, distal (to the tip) phalanx lengths; for the thumb: metacarpal, proximal, distal.
PHALANX_LENGTHS: dict[str, tuple[float, float, float]] = {
    "thumb": (0.044, 0.032, 0.028),
    "index": (0.040, 0.024, 0.021),
    "middle": (0.045, 0.028, 0.022),
    "ring": (0.042, 0.027, 0.021),
    "pinky": (0.032, 0.019, 0.019),
}
# Rest direction of each finger in the palm plane (rotation about H.z; + towards the thumb), radians.
FINGER_SPLAY = {"index": np.radians(6.0), "middle": 0.0, "ring": np.radians(-5.0), "pinky": np.radians(-11.0)}
# The thumb's rest frame: 45° out of the palm towards the radial side, pronated 60° so that its flexion
# bends it across the palm (ulnar and palmar), as a real thumb does.
THUMB_BASE = Rotation.from_euler("ZX", [45.0, -60.0], degrees=True).as_matrix()

# Capsule radii of the rendered bones (metres at size 1.0), per finger: metacarpal, proximal, middle, distal.
BONE_RADII: dict[str, tuple[float, float, float, float]] = {
    "thumb": (0.0125, 0.0110, 0.0100, 0.0092),
    "index": (0.0110, 0.0095, 0.0085, 0.0078),
    "middle": (0.0110, 0.0098, 0.0088, 0.0080),
    "ring": (0.0105, 0.0092, 0.0083, 0.0076),
    "pinky": (0.0100, 0.0082, 0.0074, 0.0068),
}
PALM_THICKNESS = 0.024
FOREARM_LENGTH = 0.08
FOREARM_RADIUS = 0.024
SKIN_RGBA = (0.86, 0.68, 0.56, 1.0)
# Skin tones (RGB) people of the synthetic world are drawn from.
SKIN_TONES = ((0.86, 0.68, 0.56), (0.76, 0.57, 0.45), (0.62, 0.45, 0.34), (0.93, 0.78, 0.67))


@dataclass(frozen=True)
class FingerAngles:
    """One long finger, radians: ``abduction`` at the MCP (+ towards the thumb), flexion at MCP, PIP, DIP
    (+ towards the palm)."""

    mcp: float = 0.0
    pip: float = 0.0
    dip: float = 0.0
    abduction: float = 0.0


@dataclass(frozen=True)
class ThumbAngles:
    """The thumb, radians: CMC abduction (about the thumb base z) and flexion, MCP and IP flexion."""

    cmc_abduction: float = 0.0
    cmc_flexion: float = 0.0
    mcp: float = 0.0
    ip: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.cmc_abduction, self.cmc_flexion, self.mcp, self.ip])


@dataclass(frozen=True)
class Articulation:
    """Joint angles of the whole hand."""

    thumb: ThumbAngles
    index: FingerAngles
    middle: FingerAngles
    ring: FingerAngles
    pinky: FingerAngles

    def finger(self, name: str) -> FingerAngles:
        return getattr(self, name)

    def lerp(self, other: Articulation, t: float) -> Articulation:
        """Joint-wise linear blend, ``t`` = 0 → self, 1 → other (used to animate closing)."""

        def mix(a, b):
            return type(a)(*(x + (y - x) * t for x, y in zip(a.__dict__.values(), b.__dict__.values(), strict=True)))

        return Articulation(*(mix(getattr(self, f), getattr(other, f)) for f in ("thumb", *_LONG_FINGERS)))

    def jittered(self, rng: np.random.Generator, sigma: float) -> Articulation:
        """Every joint angle plus independent N(0, σ²) radians (no two people hold a part identically)."""

        def j(x):
            return type(x)(*(v + rng.normal(0.0, sigma) for v in x.__dict__.values()))

        return Articulation(*(j(getattr(self, f)) for f in ("thumb", *_LONG_FINGERS)))


_LONG_FINGERS = ("index", "middle", "ring", "pinky")


def _deg(mcp: float, pip: float, dip: float, abduction: float = 0.0) -> FingerAngles:
    return FingerAngles(*np.radians([mcp, pip, dip, abduction]))


def _thumb(abd: float, flex: float, mcp: float, ip: float) -> ThumbAngles:
    return ThumbAngles(*np.radians([abd, flex, mcp, ip]))


@dataclass(frozen=True)
class ThumbTarget:
    """Where inverse kinematics puts the thumb tip: a point on the hand plus an offset.

    ``joints``: the mean of these joints (after the fingers are posed) is the anchor; ``offset`` metres (at
    size 1.0) along ``direction``: 'palmar' (−z of the anchor finger's distal frame) or 'radial' (+y of it,
    towards the thumb).
    """

    joints: tuple[int, ...]
    offset: float
    direction: str = "palmar"


@dataclass(frozen=True)
class GraspType:
    """A named hand pose. ``articulation`` is the pose; pinch-like types override the thumb with IK onto
    ``thumb_target``; ``power`` blends between ``articulation`` (wide) and ``closed`` by object radius."""

    name: str
    articulation: Articulation
    thumb_target: ThumbTarget | None = None
    closed: Articulation | None = None
    # Joints of the two sides of the grip (for the site's closing axis), or None for wraps.
    grip: tuple[tuple[int, ...], tuple[int, ...]] | None = None
    description: str = ""


_CURLED = _deg(80, 100, 55)
_RELAXED_THUMB = _thumb(15, 5, 10, 10)

GRASP_TYPES: dict[str, GraspType] = {
    g.name: g
    for g in (
        GraspType(
            "open_palm",
            Articulation(_thumb(25, 0, 5, 5), _deg(5, 5, 3, 4), _deg(5, 5, 3), _deg(5, 5, 3, -3), _deg(5, 5, 3, -6)),
            description="flat hand, fingers spread",
        ),
        GraspType(
            "pointing",
            Articulation(_thumb(0, 45, 35, 30), _deg(0, 2, 2), _CURLED, _CURLED, _CURLED),
            description="index extended, the others curled, thumb over the middle finger",
        ),
        GraspType(
            "power",
            Articulation(
                _thumb(35, 20, 10, 10), _deg(25, 30, 20, 2), _deg(27, 32, 20), _deg(30, 34, 22), _deg(33, 36, 24)
            ),
            closed=Articulation(
                _thumb(5, 55, 30, 35), _deg(60, 85, 50, 2), _deg(63, 88, 50), _deg(66, 90, 52), _deg(70, 92, 55)
            ),
            description="cylindrical wrap: fingers and thumb around a bar of the given radius",
        ),
        GraspType(
            "hook",
            Articulation(_thumb(20, 5, 5, 5), _deg(5, 95, 65), _deg(5, 95, 65), _deg(6, 95, 65), _deg(8, 95, 65)),
            description="fingers hooked at PIP and DIP, MCP straight, thumb off the grip",
        ),
        GraspType(
            "pinch_tip",
            Articulation(
                _RELAXED_THUMB, _deg(45, 60, 45), _deg(20, 20, 10), _deg(25, 25, 12, -3), _deg(30, 30, 15, -6)
            ),
            thumb_target=ThumbTarget((INDEX_TIP,), 0.013),
            grip=((THUMB_TIP,), (INDEX_TIP,)),
            description="thumb tip meets index tip, the other fingers loosely extended (precision, fingertip)",
        ),
        GraspType(
            "pinch_pad",
            Articulation(_RELAXED_THUMB, _deg(40, 25, 10), _deg(35, 35, 20), _deg(38, 40, 22), _deg(42, 45, 25)),
            thumb_target=ThumbTarget((INDEX_DIP, INDEX_TIP), 0.016),
            grip=((THUMB_TIP,), (INDEX_DIP, INDEX_TIP)),
            description="thumb pad on the index pad, index nearly straight, the others tucked",
        ),
        GraspType(
            "lateral",
            Articulation(_RELAXED_THUMB, _deg(55, 80, 35), _deg(75, 95, 50), _deg(80, 100, 55), _deg(85, 100, 55)),
            thumb_target=ThumbTarget((INDEX_PIP, INDEX_DIP), 0.017, "radial"),
            grip=((THUMB_TIP,), (INDEX_PIP, INDEX_DIP)),
            description="key pinch: thumb pad on the radial side of the curled index",
        ),
        GraspType(
            "tripod",
            Articulation(_RELAXED_THUMB, _deg(42, 50, 30, 3), _deg(45, 55, 35, 4), _deg(75, 95, 50), _deg(80, 95, 50)),
            thumb_target=ThumbTarget((INDEX_TIP, MIDDLE_TIP), 0.012),
            grip=((THUMB_TIP,), (INDEX_TIP, MIDDLE_TIP)),
            description="thumb, index and middle tips meet",
        ),
    )
}

# Power grasp: object radii (metres at size 1.0) at which the wide and the closed articulation fit.
POWER_RADIUS_WIDE = 0.045
POWER_RADIUS_CLOSED = 0.008
_THUMB_BOUNDS = np.radians([[-25.0, -15.0, -10.0, -15.0], [70.0, 85.0, 75.0, 85.0]])


class HandModel:
    """The hand's kinematics at one ``size`` (a uniform scale of all bones; 1.0 = adult, 0.19 m long)."""

    def __init__(self, size: float = 1.0) -> None:
        if not size > 0:
            raise ValueError(f"hand size must be positive, got {size}")
        self.size = float(size)

    # -- kinematics ---------------------------------------------------------------------------------

    def local_keypoints(self, articulation: Articulation, side: HandSide = "right") -> np.ndarray:
        """``(21, 3)`` float64 joints in the hand frame H (see the module docstring), metres."""
        kp, _ = _forward(articulation)
        kp = kp * self.size
        if side == "left":
            kp = kp * np.array([1.0, -1.0, 1.0])
        elif side != "right":
            raise ValueError(f"hand side must be one of {HAND_SIDES}, got {side!r}")
        return kp

    def articulation(self, name: str, radius: float | None = None) -> Articulation:
        """The joint angles of a named grasp type.

        Args:
            name: a key of :data:`GRASP_TYPES`.
            radius: for ``power`` only, the radius (metres) of the bar being wrapped; default a mug-sized 0.03.
        """
        grasp = grasp_type(name)
        if grasp.closed is not None:
            r = 0.03 if radius is None else float(radius)
            return _power_articulation(name, round(r / self.size, 4))
        if grasp.thumb_target is not None:
            return _pinch_articulation(name)
        return grasp.articulation

    def keypoints(
        self,
        pose: str | Articulation,
        wrist_pose: np.ndarray,
        side: HandSide = "right",
        radius: float | None = None,
    ) -> np.ndarray:
        """Joints of a posed hand.

        Args:
            pose: a grasp type name (:data:`GRASP_TYPES`) or an :class:`Articulation`.
            wrist_pose: ``(4, 4)`` H → target frame (usually the camera frame).
            side: 'right' | 'left'.
            radius: the object radius for ``power``.

        Returns:
            ``(21, 3)`` float64 in the target frame, metres, membank.hand joint order.
        """
        art = self.articulation(pose, radius) if isinstance(pose, str) else pose
        T = _as_pose(wrist_pose)
        return self.local_keypoints(art, side) @ T[:3, :3].T + T[:3, 3]

    def bone_lengths(self) -> np.ndarray:
        """``(20,)`` lengths of membank.hand.BONES at this size; every pose preserves them."""
        kp = self.local_keypoints(GRASP_TYPES["open_palm"].articulation)
        return np.array([np.linalg.norm(kp[c] - kp[p]) for p, c in BONES])

    def bone_radii(self) -> np.ndarray:
        """``(20,)`` capsule radii of membank.hand.BONES, metres."""
        radii = {}
        for finger, chain in FINGERS.items():
            for bone_i, child in enumerate(chain):
                radii[child] = BONE_RADII[finger][bone_i]
        return np.array([radii[c] for _, c in BONES]) * self.size

    # -- grasp sites --------------------------------------------------------------------------------

    def grasp_site(self, name: str, side: HandSide = "right", radius: float | None = None) -> np.ndarray:
        """``(4, 4)`` pose of the grasp site S in the hand frame H (convention in the module docstring)."""
        grasp = grasp_type(name)
        art = self.articulation(name, radius)
        kp = self.local_keypoints(art, side)
        palm_normal = -np.cross(kp[INDEX_MCP] - kp[WRIST], kp[PINKY_MCP] - kp[WRIST])
        palm_normal *= 1.0 if side == "right" else -1.0
        palm_normal /= np.linalg.norm(palm_normal)
        if grasp.grip is not None:
            a = kp[list(grasp.grip[0])].mean(axis=0)
            b = kp[list(grasp.grip[1])].mean(axis=0)
            origin = (a + b) / 2
            y = _unit(b - a)
            z = _unit(origin - kp[WRIST])
            z = _unit(z - (z @ y) * y)
        elif name in ("power", "hook"):
            # The bar's centre: the middle finger curls round it; fit a circle to its joints in the
            # finger's plane and put the origin on the bar's axis across the palm.
            chain = [MIDDLE_MCP, MIDDLE_PIP, MIDDLE_DIP, MIDDLE_TIP]
            if name == "hook":
                chain = [MIDDLE_PIP, MIDDLE_DIP, MIDDLE_TIP]
            y = _unit(kp[PINKY_MCP] - kp[INDEX_MCP])
            centre = _circle_centre(kp[chain], y)
            origin = centre
            z = palm_normal - (palm_normal @ y) * y
            z = _unit(z)
        else:
            origin = kp[[INDEX_MCP, MIDDLE_MCP, PINKY_MCP]].mean(axis=0) + palm_normal * 0.03 * self.size
            y = _unit(kp[PINKY_MCP] - kp[INDEX_MCP])
            z = _unit(palm_normal - (palm_normal @ y) * y)
        x = np.cross(y, z)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], axis=1)
        T[:3, 3] = origin
        return T

    def wrist_pose_for(
        self, name: str, site_pose: np.ndarray, side: HandSide = "right", radius: float | None = None
    ) -> np.ndarray:
        """``(4, 4)`` wrist pose that puts the grasp site of ``name`` on ``site_pose`` (same target frame)."""
        return _as_pose(site_pose) @ np.linalg.inv(self.grasp_site(name, side, radius))


def grasp_type(name: str) -> GraspType:
    """The :class:`GraspType` called ``name``; ``ValueError`` listing the known names otherwise."""
    try:
        return GRASP_TYPES[name]
    except KeyError:
        raise ValueError(f"unknown grasp type {name!r}; known: {', '.join(GRASP_TYPES)}") from None


# -- forward kinematics -------------------------------------------------------------------------------


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _forward(art: Articulation) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Right hand at size 1: ``(21, 3)`` joints in H, and each finger's distal segment frame (3, 3)."""
    kp = np.zeros((NUM_JOINTS, 3))
    distal: dict[str, np.ndarray] = {}
    for finger in _LONG_FINGERS:
        a = art.finger(finger)
        mcp, pip, dip, tip = FINGERS[finger]
        kp[mcp] = MCP_POSITIONS[finger]
        # Flexion about the frame's y turns its x towards −z (the palm).
        frame = _rot_z(FINGER_SPLAY[finger] + a.abduction) @ _rot_y(a.mcp)
        lengths = PHALANX_LENGTHS[finger]
        kp[pip] = kp[mcp] + frame[:, 0] * lengths[0]
        frame = frame @ _rot_y(a.pip)
        kp[dip] = kp[pip] + frame[:, 0] * lengths[1]
        frame = frame @ _rot_y(a.dip)
        kp[tip] = kp[dip] + frame[:, 0] * lengths[2]
        distal[finger] = frame
    t = art.thumb
    cmc, mcp, ip, tip = FINGERS["thumb"]
    kp[cmc] = THUMB_CMC_POSITION
    frame = THUMB_BASE @ _rot_z(t.cmc_abduction) @ _rot_y(t.cmc_flexion)
    lengths = PHALANX_LENGTHS["thumb"]
    kp[mcp] = kp[cmc] + frame[:, 0] * lengths[0]
    frame = frame @ _rot_y(t.mcp)
    kp[ip] = kp[mcp] + frame[:, 0] * lengths[1]
    frame = frame @ _rot_y(t.ip)
    kp[tip] = kp[ip] + frame[:, 0] * lengths[2]
    distal["thumb"] = frame
    return kp, distal


_FINGER_OF_JOINT = {j: f for f, chain in FINGERS.items() for j in chain}


def _thumb_goal(art: Articulation, target: ThumbTarget) -> np.ndarray:
    kp, distal = _forward(art)
    anchor = kp[list(target.joints)].mean(axis=0)
    frame = distal[_FINGER_OF_JOINT[target.joints[0]]]
    direction = -frame[:, 2] if target.direction == "palmar" else frame[:, 1]
    return anchor + direction * target.offset


@lru_cache(maxsize=64)
def _pinch_articulation(name: str) -> Articulation:
    grasp = GRASP_TYPES[name]
    base = grasp.articulation
    goal = _thumb_goal(base, grasp.thumb_target)
    rest = base.thumb.as_array()

    def residual(x: np.ndarray) -> np.ndarray:
        kp, _ = _forward(replace(base, thumb=ThumbAngles(*x)))
        # A small pull towards the rest thumb keeps the 4-DOF solution unique and natural.
        return np.concatenate([(kp[THUMB_TIP] - goal) * 100.0, (x - rest) * 0.05])

    sol = least_squares(residual, rest, bounds=_THUMB_BOUNDS)
    return replace(base, thumb=ThumbAngles(*sol.x))


@lru_cache(maxsize=256)
def _power_articulation(name: str, radius: float) -> Articulation:
    grasp = GRASP_TYPES[name]
    # Wrap tighter for thinner bars: blend linearly in the radius between the two calibrated extremes.
    t = np.clip((POWER_RADIUS_WIDE - radius) / (POWER_RADIUS_WIDE - POWER_RADIUS_CLOSED), 0.0, 1.0)
    return grasp.articulation.lerp(grasp.closed, float(t))


def _circle_centre(points: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Centre of the least-squares circle through ``points`` (n, 3) projected on the plane ⟂ ``axis``."""
    mean = points.mean(axis=0)
    u = _unit(np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.cross(axis, [1.0, 0.0, 0.0]))
    v = np.cross(axis, u)
    q = np.stack([(points - mean) @ u, (points - mean) @ v], axis=1)
    A = np.concatenate([2 * q, np.ones((len(q), 1))], axis=1)
    sol, *_ = np.linalg.lstsq(A, (q**2).sum(axis=1), rcond=None)
    return mean + sol[0] * u + sol[1] * v


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, dtype=np.float64) / np.linalg.norm(v)


def _as_pose(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"a pose must be a (4, 4) rigid transform, got {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError("pose rotation is not a proper rotation matrix")
    return T
