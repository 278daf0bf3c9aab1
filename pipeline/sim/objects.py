"""Procedural part-labelled objects for PyBullet, built from primitives (boxes, cylinders, capsules).

Object frame: z up, origin on the support plane under the centre of the object's footprint (x–y bounding
box); an object spawned at a pose with z = table height rests on the table. Every part is one link whose
frame coincides with the object frame (link index = position in ``model.parts``; the first part is the
base, link −1), so segmentation (body id, link index) names the part::

    model = build_object("mug", rng=np.random.default_rng(0))    # sampled sizes, proportions, colours
    model = build_object("mug", radius=0.04, height=0.1)        # or fixed parameters (the rest sampled)
    obj = model.spawn(client_id, T_world_obj)                    # SpawnedObject
    obj.body_id, obj.link_of_part["handle"], obj.part_of_link[-1]
    masks = obj.part_masks(frame.body, frame.link)               # {'mug/body': (H, W) bool, 'mug/handle': …}
    obj.pose(); obj.set_pose(T)                                  # (4, 4) object frame ↔ world
    model.grasps                                                  # GraspTarget list: where a hand holds it

Categories, their HOI4D ids, palette indices, densities and frictions come from ``pipeline/sim/tables``
(:mod:`pipeline.sim.catalog`); the geometry of each category is a builder function here with its
parameter ranges in :data:`PARAMETER_RANGES` (metres). Masses are density × primitive volume; lateral
friction is per part, with a little spinning friction so a two-finger grasp can hold a swinging object.

Grasp targets use the hand model's site convention (:mod:`pipeline.sim.hand_model`): a frame in the object
frame whose z is the approach direction and whose y is the bar axis (``power``, ``hook``) or the closing
direction (pinch-like types). A target may be turned about the object's vertical axis (``yaw_range``)
and tilted about its own y axis (``tilt_range``); :meth:`GraspTarget.site` applies both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from pipeline.sim.catalog import CategoryInfo, category

# --- geometry -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Shape:
    """One primitive in the object frame.

    ``kind`` 'box' (size = half extents), 'cylinder' or 'capsule' (size = (radius, length), along the
    shape's local z; a capsule's length excludes its caps) or 'sphere' (size = (radius,)).
    ``position`` (3,) and ``quat`` (x, y, z, w) place it in the object frame.
    """

    kind: str
    size: tuple[float, ...]
    position: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return 8.0 * float(np.prod(self.size))
        if self.kind == "sphere":
            return 4.0 / 3.0 * np.pi * self.size[0] ** 3
        r, length = self.size
        v = np.pi * r * r * length
        return v + (4.0 / 3.0 * np.pi * r**3 if self.kind == "capsule" else 0.0)

    def corners(self) -> np.ndarray:
        """``(8, 3)`` corners of the shape's bounding box in the object frame (for extents)."""
        if self.kind == "box":
            half = np.asarray(self.size)
        elif self.kind == "sphere":
            half = np.full(3, self.size[0])
        else:
            r, length = self.size
            half = np.array([r, r, length / 2 + (r if self.kind == "capsule" else 0.0)])
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        R = Rotation.from_quat(self.quat).as_matrix()
        return (signs * half) @ R.T + np.asarray(self.position)

    def moved(self, offset: np.ndarray) -> Shape:
        return Shape(self.kind, self.size, tuple(np.asarray(self.position) + offset), self.quat)


def _quat_z_to(direction) -> tuple[float, float, float, float]:
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    rot, _ = Rotation.align_vectors([d], [[0.0, 0.0, 1.0]])
    return tuple(rot.as_quat())


def box(centre, half, quat=(0.0, 0.0, 0.0, 1.0)) -> Shape:
    return Shape("box", tuple(float(h) for h in half), tuple(float(c) for c in centre), tuple(quat))


def cylinder(centre, radius: float, length: float, axis=(0.0, 0.0, 1.0)) -> Shape:
    return Shape("cylinder", (float(radius), float(length)), tuple(float(c) for c in centre), _quat_z_to(axis))


def capsule(a, b, radius: float) -> Shape:
    """A capsule whose axis runs from ``a`` to ``b`` (cap centres), radius ``radius``."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return Shape("capsule", (float(radius), float(np.linalg.norm(b - a))), tuple((a + b) / 2), _quat_z_to(b - a))


def sphere(centre, radius: float) -> Shape:
    return Shape("sphere", (float(radius),), tuple(float(c) for c in centre))


def arc(centre, radius: float, tube: float, u, v, start: float, stop: float, segments: int) -> list[Shape]:
    """A torus arc of capsules: points ``centre + radius·(cos θ·u + sin θ·v)`` for θ in [start, stop]."""
    c, u, v = (np.asarray(x, dtype=np.float64) for x in (centre, u, v))
    theta = np.linspace(start, stop, segments + 1)
    pts = c + radius * (np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v)
    return [capsule(pts[i], pts[i + 1], tube) for i in range(segments)]


def wall(r_bottom: float, r_top: float, z0: float, z1: float, thickness: float, segments: int) -> list[Shape]:
    """A (possibly flared) cylindrical wall of ``segments`` boxes, open at the top."""
    shapes = []
    for k in range(segments):
        phi = 2 * np.pi * k / segments
        radial = np.array([np.cos(phi), np.sin(phi), 0.0])
        tangent = np.array([-np.sin(phi), np.cos(phi), 0.0])
        a = radial * r_bottom + [0, 0, z0]
        b = radial * r_top + [0, 0, z1]
        up = (b - a) / np.linalg.norm(b - a)
        normal = np.cross(tangent, up)
        R = np.stack([normal, tangent, up], axis=1)
        width = 2 * np.pi * max(r_bottom, r_top) / segments * 1.08
        half = (thickness / 2, width / 2, np.linalg.norm(b - a) / 2)
        shapes.append(box((a + b) / 2, half, tuple(Rotation.from_matrix(R).as_quat())))
    return shapes


# --- models -------------------------------------------------------------------------------------------


@dataclass
class Part:
    """One link: a named set of primitives (object frame) with a colour, density and friction."""

    name: str
    shapes: list[Shape]
    rgba: tuple[float, float, float, float]
    density: float
    lateral_friction: float
    palette_index: int

    @property
    def volume(self) -> float:
        return float(sum(s.volume for s in self.shapes))

    @property
    def mass(self) -> float:
        return self.density * self.volume

    @property
    def centre_of_mass(self) -> np.ndarray:
        """``(3,)`` volume-weighted centre of the primitives, object frame (overlaps ignored)."""
        w = np.array([s.volume for s in self.shapes])
        return (np.array([s.position for s in self.shapes]) * w[:, None]).sum(axis=0) / w.sum()


def site_frame(origin, approach, axis) -> np.ndarray:
    """``(4, 4)`` grasp-site frame: z = ``approach``, y = ``axis`` (made orthogonal to z), x = y × z."""
    z = np.asarray(approach, dtype=np.float64)
    z = z / np.linalg.norm(z)
    y = np.asarray(axis, dtype=np.float64)
    y = y - (y @ z) * z
    y = y / np.linalg.norm(y)
    T = np.eye(4)
    T[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    T[:3, 3] = origin
    return T


@dataclass(frozen=True)
class GraspTarget:
    """Where a hand may hold a part (see the module docstring for the frame convention).

    Attributes:
        part: part name.
        grasp_type: a :data:`pipeline.sim.hand_model.GRASP_TYPES` name suited to that geometry.
        frame: ``(4, 4)`` site frame in the object frame at yaw = tilt = 0.
        radius: the held geometry's radius (power) or half-width (pinch-like), metres.
        yaw_range: allowed turn of the frame about the object's vertical axis, radians.
        tilt_range: allowed turn about the frame's own y axis, radians.
        weight: relative frequency when a clip picks a target at random.
    """

    part: str
    grasp_type: str
    frame: np.ndarray
    radius: float
    yaw_range: tuple[float, float] = (0.0, 0.0)
    tilt_range: tuple[float, float] = (0.0, 0.0)
    weight: float = 1.0

    def site(self, yaw: float = 0.0, tilt: float = 0.0) -> np.ndarray:
        """``(4, 4)`` site frame in the object frame for a yaw and tilt within the ranges."""
        Rz = np.eye(4)
        Rz[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
        Ry = np.eye(4)
        Ry[:3, :3] = Rotation.from_euler("y", tilt).as_matrix()
        return Rz @ self.frame @ Ry

    def moved(self, offset: np.ndarray) -> GraspTarget:
        frame = self.frame.copy()
        frame[:3, 3] += offset
        return GraspTarget(self.part, self.grasp_type, frame, self.radius, self.yaw_range, self.tilt_range, self.weight)


@dataclass
class ObjectModel:
    """A built object: category, parts (first = base link), the parameters used, and grasp targets."""

    category: str
    parts: list[Part]
    params: dict[str, float]
    grasps: list[GraspTarget]
    info: CategoryInfo = field(repr=False)

    def part(self, name: str) -> Part:
        for q in self.parts:
            if q.name == name:
                return q
        raise ValueError(f"{self.category} has no part {name!r}; parts: {[q.name for q in self.parts]}")

    @property
    def part_names(self) -> list[str]:
        return [q.name for q in self.parts]

    @property
    def mass(self) -> float:
        return float(sum(q.mass for q in self.parts))

    def bounds(self, part: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(lo (3,), hi (3,))`` axis-aligned bounds in the object frame (of one part, or all)."""
        parts = self.parts if part is None else [self.part(part)]
        corners = np.concatenate([s.corners() for q in parts for s in q.shapes])
        return corners.min(axis=0), corners.max(axis=0)

    @property
    def dimensions(self) -> np.ndarray:
        """``(3,)`` extents of the bounds (x, y, z), metres."""
        lo, hi = self.bounds()
        return hi - lo

    def spawn(self, client: int, pose: np.ndarray | None = None, fixed: bool = False) -> SpawnedObject:
        """Create the multibody in PyBullet client ``client`` with its object frame at ``pose`` (4, 4) world.

        ``fixed`` gives it zero mass (a static body). Returns the :class:`SpawnedObject` handle.
        """
        col, vis = [], []
        for q in self.parts:
            col.append(_collision_shape(client, q.shapes))
            vis.append(_visual_shape(client, q.shapes, q.rgba))
        base, links = self.parts[0], self.parts[1:]
        n = len(links)
        identity = [0.0, 0.0, 0.0, 1.0]
        body = p.createMultiBody(
            baseMass=0.0 if fixed else base.mass,
            baseCollisionShapeIndex=col[0],
            baseVisualShapeIndex=vis[0],
            basePosition=[0.0, 0.0, 0.0],
            baseInertialFramePosition=base.centre_of_mass.tolist(),
            linkMasses=[0.0 if fixed else q.mass for q in links],
            linkCollisionShapeIndices=col[1:],
            linkVisualShapeIndices=vis[1:],
            # Every link frame is the object frame; PyBullet places shapes relative to link frames.
            linkPositions=[[0.0, 0.0, 0.0]] * n,
            linkOrientations=[identity] * n,
            linkInertialFramePositions=[q.centre_of_mass.tolist() for q in links],
            linkInertialFrameOrientations=[identity] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[p.JOINT_FIXED] * n,
            linkJointAxis=[[0.0, 0.0, 1.0]] * n,
            physicsClientId=client,
        )
        for link, q in zip(range(-1, n), self.parts, strict=True):
            p.changeDynamics(
                body,
                link,
                lateralFriction=q.lateral_friction,
                spinningFriction=0.002,
                rollingFriction=0.0001,
                physicsClientId=client,
            )
        obj = SpawnedObject(client, body, self)
        obj.set_pose(np.eye(4) if pose is None else pose)
        return obj


@dataclass
class SpawnedObject:
    """An object in a PyBullet client: its body id and the link index ↔ part name maps."""

    client: int
    body_id: int
    model: ObjectModel

    @property
    def link_of_part(self) -> dict[str, int]:
        return {q.name: i - 1 for i, q in enumerate(self.model.parts)}

    @property
    def part_of_link(self) -> dict[int, str]:
        return {i - 1: q.name for i, q in enumerate(self.model.parts)}

    def pose(self) -> np.ndarray:
        """``(4, 4)`` object frame → world, now."""
        pos, quat = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
        R = Rotation.from_quat(quat).as_matrix()
        T = np.eye(4)
        T[:3, :3] = R
        # PyBullet reports the base's centre of mass; the object frame sits that offset behind it.
        T[:3, 3] = np.asarray(pos) - R @ self.model.parts[0].centre_of_mass
        return T

    def set_pose(self, pose: np.ndarray) -> None:
        """Teleport the object frame to ``pose`` (4, 4) world, at rest."""
        T = np.asarray(pose, dtype=np.float64)
        com = T[:3, :3] @ self.model.parts[0].centre_of_mass + T[:3, 3]
        quat = Rotation.from_matrix(T[:3, :3]).as_quat()
        p.resetBasePositionAndOrientation(self.body_id, com.tolist(), quat.tolist(), physicsClientId=self.client)
        p.resetBaseVelocity(self.body_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.client)

    def part_mask(self, part: str, body: np.ndarray, link: np.ndarray) -> np.ndarray:
        """``(H, W)`` bool pixels of one part in a segmentation (RenderedFrame.body, .link)."""
        return (body == self.body_id) & (link == self.link_of_part[part])

    def part_masks(self, body: np.ndarray, link: np.ndarray) -> dict[str, np.ndarray]:
        """``{'category/part': (H, W) bool}`` for every part."""
        return {f"{self.model.category}/{q}": self.part_mask(q, body, link) for q in self.model.part_names}

    def mask(self, body: np.ndarray) -> np.ndarray:
        """``(H, W)`` bool pixels of the whole object."""
        return body == self.body_id

    def remove(self) -> None:
        p.removeBody(self.body_id, physicsClientId=self.client)


# PyBullet's shape arrays crash (segfault) beyond this many primitives per link.
MAX_SHAPES_PER_PART = 16

_GEOM = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "capsule": p.GEOM_CAPSULE, "sphere": p.GEOM_SPHERE}


def _shape_arrays(shapes: list[Shape]) -> dict:
    half, radii, lengths = [], [], []
    for s in shapes:
        half.append(list(s.size) if s.kind == "box" else [0.0, 0.0, 0.0])
        radii.append(0.0 if s.kind == "box" else s.size[0])
        lengths.append(s.size[1] if s.kind in ("cylinder", "capsule") else 0.0)
    return {"shapeTypes": [_GEOM[s.kind] for s in shapes], "halfExtents": half, "radii": radii, "lengths": lengths}


def _collision_shape(client: int, shapes: list[Shape]) -> int:
    a = _shape_arrays(shapes)
    return p.createCollisionShapeArray(
        a["shapeTypes"],
        radii=a["radii"],
        halfExtents=a["halfExtents"],
        lengths=a["lengths"],
        collisionFramePositions=[list(s.position) for s in shapes],
        collisionFrameOrientations=[list(s.quat) for s in shapes],
        physicsClientId=client,
    )


def _visual_shape(client: int, shapes: list[Shape], rgba) -> int:
    a = _shape_arrays(shapes)
    return p.createVisualShapeArray(
        a["shapeTypes"],
        radii=a["radii"],
        halfExtents=a["halfExtents"],
        lengths=a["lengths"],
        rgbaColors=[list(rgba)] * len(shapes),
        visualFramePositions=[list(s.position) for s in shapes],
        visualFrameOrientations=[list(s.quat) for s in shapes],
        physicsClientId=client,
    )


# --- categories ---------------------------------------------------------------------------------------

# Sampling ranges of each builder's parameters (metres).
PARAMETER_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "mug": {
        "radius": (0.034, 0.045),
        "height": (0.08, 0.11),
        "handle_radius": (0.022, 0.03),
        "handle_tube": (0.005, 0.007),
    },
    "bottle": {
        "radius": (0.028, 0.037),
        "height": (0.16, 0.22),
        "neck_radius": (0.011, 0.015),
        "cap_height": (0.018, 0.026),
    },
    "bowl": {"radius": (0.06, 0.08), "height": (0.045, 0.065)},
    "bucket": {"radius": (0.085, 0.105), "height": (0.13, 0.17), "handle_tube": (0.0035, 0.005)},
    "kettle": {"radius": (0.062, 0.078), "height": (0.13, 0.17), "handle_radius": (0.042, 0.052)},
    "knife": {
        "handle_length": (0.09, 0.12),
        "handle_radius": (0.009, 0.012),
        "blade_length": (0.10, 0.16),
        "blade_width": (0.022, 0.032),
    },
    "stapler": {"length": (0.12, 0.16), "width": (0.032, 0.04)},
    "hammer": {
        "handle_length": (0.22, 0.30),
        "handle_radius": (0.012, 0.016),
        "head_length": (0.085, 0.11),
        "head_size": (0.022, 0.03),
    },
    "pan": {"radius": (0.085, 0.11), "height": (0.03, 0.045), "handle_length": (0.13, 0.17)},
    "screwdriver": {"handle_length": (0.085, 0.11), "handle_radius": (0.012, 0.016), "shaft_length": (0.07, 0.12)},
}

# Colour choices per (category, part); a sample picks one and jitters it a little.
_COLOURS: dict[str, list[tuple[float, float, float]]] = {
    "ceramic": [(0.92, 0.92, 0.88), (0.2, 0.45, 0.75), (0.8, 0.25, 0.2), (0.95, 0.8, 0.3), (0.3, 0.6, 0.4)],
    "plastic": [(0.2, 0.55, 0.85), (0.9, 0.35, 0.2), (0.25, 0.7, 0.35), (0.95, 0.75, 0.15), (0.6, 0.3, 0.7)],
    "metal": [(0.72, 0.74, 0.78), (0.55, 0.57, 0.6), (0.3, 0.31, 0.33)],
    "dark": [(0.12, 0.12, 0.13), (0.25, 0.18, 0.12), (0.15, 0.2, 0.3)],
    "wood": [(0.65, 0.45, 0.25), (0.55, 0.36, 0.2), (0.75, 0.58, 0.38)],
    "glass": [(0.55, 0.8, 0.6), (0.45, 0.65, 0.85), (0.7, 0.85, 0.9)],
}
_MATERIALS: dict[str, dict[str, str]] = {
    "mug": {"body": "ceramic", "handle": "ceramic"},
    "bottle": {"body": "glass", "cap": "plastic"},
    "bowl": {"body": "ceramic"},
    "bucket": {"body": "plastic", "handle": "metal"},
    "kettle": {"body": "metal", "handle": "dark", "lid": "metal"},
    "knife": {"handle": "dark", "blade": "metal"},
    "stapler": {"base": "dark", "lid": "plastic"},
    "hammer": {"head": "metal", "handle": "wood"},
    "pan": {"body": "dark", "handle": "wood"},
    "screwdriver": {"handle": "plastic", "shaft": "metal"},
}
# Parts whose colour follows another part of the same object (a mug's handle is the mug's colour).
_SAME_COLOUR_AS = {("mug", "handle"): "body", ("kettle", "lid"): "body"}

_FULL_TURN = (-np.pi, np.pi)
_DOWN = (0.0, 0.0, -1.0)


def _mug(q: dict[str, float]) -> tuple[dict[str, list[Shape]], list[GraspTarget]]:
    r, h, hr, ht = q["radius"], q["height"], q["handle_radius"], q["handle_tube"]
    centre = (r - 0.2 * hr, 0.0, h / 2)
    handle = arc(centre, hr, ht, (1, 0, 0), (0, 0, 1), -np.radians(75), np.radians(75), 7)
    grasps = [
        GraspTarget("body", "power", site_frame((0, 0, 0.5 * h), (1, 0, 0), (0, 0, 1)), r, (-2.2, 2.2), (0, 0), 1.0),
        GraspTarget(
            "handle",
            "hook",
            site_frame((centre[0] + hr, 0, h / 2), (-1, 0, 0), (0, 0, 1)),
            ht,
            (0, 0),
            (-0.3, 0.3),
            1.0,
        ),
    ]
    return {"body": [cylinder((0, 0, h / 2), r, h)], "handle": handle}, grasps


def _bottle(q):
    r, h, nr, ch = q["radius"], q["height"], q["neck_radius"], q["cap_height"]
    body = [
        cylinder((0, 0, 0.34 * h), r, 0.68 * h),
        cylinder((0, 0, 0.74 * h), 0.72 * r, 0.12 * h),
        cylinder((0, 0, (0.8 * h + h - ch) / 2), nr, h - ch - 0.8 * h),
    ]
    cap = [cylinder((0, 0, h - ch / 2), nr + 0.002, ch)]
    grasps = [
        GraspTarget("body", "power", site_frame((0, 0, 0.4 * h), (1, 0, 0), (0, 0, 1)), r, _FULL_TURN, (0, 0), 1.0),
        GraspTarget(
            "cap", "pinch_tip", site_frame((0, 0, h - ch / 2), _DOWN, (1, 0, 0)), nr + 0.002, _FULL_TURN, (0, 0), 0.6
        ),
    ]
    return {"body": body, "cap": cap}, grasps


def _bowl(q):
    R, H = q["radius"], q["height"]
    rb = 0.55 * R
    body = [cylinder((0, 0, 0.004), rb, 0.008), *wall(rb, R, 0.004, H, 0.006, 15)]
    grasps = [
        GraspTarget(
            "body", "pinch_pad", site_frame((R, 0, H - 0.006), _DOWN, (-1, 0, 0)), 0.005, _FULL_TURN, (0, 0.35), 1.0
        )
    ]
    return {"body": body}, grasps


def _bucket(q):
    R, H, t = q["radius"], q["height"], q["handle_tube"]
    rb = 0.8 * R
    body = [cylinder((0, 0, 0.005), rb, 0.01), *wall(rb, R, 0.005, H, 0.006, 15)]
    handle = arc((0, 0, H), 0.95 * R, t, (1, 0, 0), (0, 0, 1), 0.0, np.pi, 10)
    grasps = [
        GraspTarget("handle", "hook", site_frame((0, 0, H + 0.95 * R), _DOWN, (1, 0, 0)), t, (0, 0), (-0.4, 0.4), 1.0)
    ]
    return {"body": body, "handle": handle}, grasps


def _kettle(q):
    R, H, hr = q["radius"], q["height"], q["handle_radius"]
    body = [
        cylinder((0, 0, 0.425 * H), R, 0.85 * H),
        cylinder((0, 0, 0.925 * H), 0.8 * R, 0.15 * H),
        capsule((-0.7 * R, 0, 0.35 * H), (-(R + 0.05), 0, 0.8 * H), 0.011),
    ]
    lid = [cylinder((0, 0, H + 0.006), 0.55 * R, 0.012), sphere((0, 0, H + 0.024), 0.013)]
    centre = (R - 0.005, 0.0, 0.55 * H)
    handle = arc(centre, hr, 0.009, (1, 0, 0), (0, 0, 1), -np.radians(70), np.radians(80), 8)
    grasps = [
        GraspTarget(
            "handle",
            "power",
            site_frame((centre[0] + hr, 0, 0.55 * H), (-1, 0, 0), (0, 0, 1)),
            0.009,
            (0, 0),
            (-0.3, 0.3),
            1.0,
        ),
        GraspTarget(
            "lid", "pinch_tip", site_frame((0, 0, H + 0.024), _DOWN, (1, 0, 0)), 0.013, _FULL_TURN, (0, 0), 0.5
        ),
    ]
    return {"body": body, "handle": handle, "lid": lid}, grasps


def _knife(q):
    hl, hr, bl, bw = q["handle_length"], q["handle_radius"], q["blade_length"], q["blade_width"]
    handle = [capsule((-hl + hr, 0, hr), (-hr, 0, hr), hr)]
    blade = [box((bl / 2, 0, 0.0012), (bl / 2, bw / 2, 0.0012)), box((0.004, 0, hr * 0.7), (0.004, bw * 0.4, hr * 0.7))]
    grasps = [
        GraspTarget("handle", "power", site_frame((-hl / 2, 0, hr), _DOWN, (1, 0, 0)), hr, (0, 0), (-0.5, 0.5), 1.0)
    ]
    return {"handle": handle, "blade": blade}, grasps


def _stapler(q):
    L, W = q["length"], q["width"]
    base = [box((0, 0, 0.008), (L / 2, W / 2, 0.008)), box((-L / 2 + 0.012, 0, 0.02), (0.012, W / 2, 0.012))]
    lid = [box((-0.01, 0, 0.027), (0.42 * L, 0.42 * W, 0.011))]
    grasps = [
        GraspTarget("lid", "power", site_frame((0, 0, 0.02), _DOWN, (1, 0, 0)), 0.02, (0, 0), (-0.4, 0.4), 1.0),
        GraspTarget(
            "base", "pinch_pad", site_frame((L / 2 - 0.008, 0, 0.008), _DOWN, (0, 1, 0)), W / 2, (0, 0), (0, 0), 0.4
        ),
    ]
    return {"base": base, "lid": lid}, grasps


def _hammer(q):
    L, r, hl, s = q["handle_length"], q["handle_radius"], q["head_length"], q["head_size"]
    z = max(r, s / 2)
    head = [box((L, 0, s / 2), (s / 2, hl / 2, s / 2))]
    handle = [cylinder((L / 2, 0, z), r, L, axis=(1, 0, 0))]
    grasps = [
        GraspTarget("handle", "power", site_frame((0.7 * L, 0, z), _DOWN, (1, 0, 0)), r, (0, 0), (-0.5, 0.5), 1.0),
        GraspTarget("head", "power", site_frame((L, 0, s / 2), _DOWN, (0, 1, 0)), s / 2, (0, 0), (-0.4, 0.4), 0.4),
    ]
    return {"head": head, "handle": handle}, grasps


def _pan(q):
    R, H, hl = q["radius"], q["height"], q["handle_length"]
    body = [cylinder((0, 0, 0.003), 0.92 * R, 0.006), *wall(0.92 * R, R, 0.003, H, 0.005, 15)]
    a, b = np.array([R - 0.005, 0, 0.7 * H]), np.array([R + hl, 0, H + 0.02])
    handle = [capsule(a, b, 0.011)]
    axis = (b - a) / np.linalg.norm(b - a)
    grasps = [
        GraspTarget("handle", "power", site_frame(a + 0.45 * (b - a), _DOWN, axis), 0.011, (0, 0), (-0.4, 0.4), 1.0),
        GraspTarget(
            "body", "pinch_pad", site_frame((-R, 0, H - 0.006), _DOWN, (1, 0, 0)), 0.005, (-1.2, 1.2), (0, 0.3), 0.4
        ),
    ]
    return {"body": body, "handle": handle}, grasps


def _screwdriver(q):
    hl, hr, sl = q["handle_length"], q["handle_radius"], q["shaft_length"]
    handle = [cylinder((-hl / 2, 0, hr), hr, hl, axis=(1, 0, 0))]
    shaft = [capsule((0, 0, hr), (sl, 0, hr), 0.0028)]
    grasps = [
        GraspTarget("handle", "power", site_frame((-hl / 2, 0, hr), _DOWN, (1, 0, 0)), hr, (0, 0), (-0.5, 0.5), 1.0),
        GraspTarget(
            "shaft", "pinch_tip", site_frame((0.6 * sl, 0, hr), _DOWN, (0, 1, 0)), 0.0028, (0, 0), (-0.3, 0.3), 0.3
        ),
    ]
    return {"handle": handle, "shaft": shaft}, grasps


BUILDERS: dict[str, Callable[[dict[str, float]], tuple[dict[str, list[Shape]], list[GraspTarget]]]] = {
    "mug": _mug,
    "bottle": _bottle,
    "bowl": _bowl,
    "bucket": _bucket,
    "kettle": _kettle,
    "knife": _knife,
    "stapler": _stapler,
    "hammer": _hammer,
    "pan": _pan,
    "screwdriver": _screwdriver,
}


def sample_parameters(name: str, rng: np.random.Generator) -> dict[str, float]:
    """Uniform sample of a category's :data:`PARAMETER_RANGES`."""
    return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in PARAMETER_RANGES[name].items()}


def build_object(name: str, rng: np.random.Generator | int | None = None, **params: float) -> ObjectModel:
    """Build one object of category ``name``.

    Args:
        name: a category of ``pipeline/sim/tables/categories.csv``.
        rng: generator (or seed) for the parameters not given and for the colours; None = seed 0.
        **params: fixed parameter values (names as in :data:`PARAMETER_RANGES`).
    """
    info = category(name)
    if name not in BUILDERS:
        raise ValueError(f"category {name!r} is in the tables but has no geometry builder")
    unknown = set(params) - set(PARAMETER_RANGES[name])
    if unknown:
        raise ValueError(f"unknown {name} parameters {sorted(unknown)}; known: {sorted(PARAMETER_RANGES[name])}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(0 if rng is None else rng)
    values = {**sample_parameters(name, rng), **{k: float(v) for k, v in params.items()}}
    shapes, grasps = BUILDERS[name](values)
    too_many = [part for part, s in shapes.items() if len(s) > MAX_SHAPES_PER_PART]
    if too_many:
        raise ValueError(f"{name} parts {too_many} have more than {MAX_SHAPES_PER_PART} primitives (PyBullet's limit)")
    if list(shapes) != [q.part for q in info.parts]:
        raise ValueError(
            f"builder of {name!r} makes parts {list(shapes)}, the table lists {[q.part for q in info.parts]}"
        )
    colours: dict[str, tuple[float, float, float, float]] = {}
    for part in shapes:
        same = _SAME_COLOUR_AS.get((name, part))
        if same is not None and same in colours:
            colours[part] = colours[same]
            continue
        choices = _COLOURS[_MATERIALS[name][part]]
        base = np.asarray(choices[rng.integers(len(choices))])
        colours[part] = (*np.clip(base + rng.normal(0.0, 0.03, 3), 0.0, 1.0).tolist(), 1.0)
    # Centre the footprint on the origin so that every category spawns the same way.
    corners = np.concatenate([s.corners() for part in shapes.values() for s in part])
    offset = -np.array(
        [(corners[:, 0].min() + corners[:, 0].max()) / 2, (corners[:, 1].min() + corners[:, 1].max()) / 2, 0.0]
    )
    parts = [
        Part(
            part,
            [s.moved(offset) for s in shapes[part]],
            colours[part],
            pinfo.density,
            pinfo.lateral_friction,
            pinfo.palette_index,
        )
        for part, pinfo in zip(shapes, info.parts, strict=True)
    ]
    return ObjectModel(name, parts, values, [g.moved(offset) for g in grasps], info)
