"""Episode scenes: a table in front of the simulated SR3, a static RGB-D camera, and seeded object layouts.

Layout (PyBullet world = the robot's base frame, z up, metres)::

            camera (0.84, 0, 0.50), looking at (0.44, 0, 0)
                         │
      ┌──────── table top z = 0, x ∈ [0.10, 1.00], y ∈ [−0.55, 0.55] ────────┐
      │   every object, target included, in x ∈ [0.30, 0.60], y ∈ [−0.20, 0.20] │
      │   (placed in a random order); footprints (x–y boxes + 15 mm) never overlap │
      └────────────────────────────────────────────────────────────────────────┘
    SR3 base at the origin, facing +x

The camera sits across the table from the robot, as the paper's statically mounted camera that sees both
the scene and the person's hands; ``T_base_cam`` is known exactly. A user stands at the robot's left
(+y) to point (see :mod:`pipeline.eval.user`).

Scenes: ``single`` (the task's object alone) and ``clutter`` (the task's object plus 2–5 distractors of
other categories, so 3–6 objects). Every object is a fresh sample of the synthetic world's parameter
ranges and colours, drawn from the episode's own generator: the ingested clips were rendered from other
seeds, so the instances and colours here were not in the bank. Unseen categories (the catalogue's
'unseen' split) appear as targets of their own tasks and as distractors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from membank.camera import Intrinsics
from pipeline.eval.tasks import Task
from pipeline.observation import Observation

SCENE_KINDS = ("single", "clutter")
TABLE_Z = 0.0
TABLE_CENTRE = (0.55, 0.0)
TABLE_HALF = (0.45, 0.55, 0.025)
TABLE_RGBA = (0.78, 0.74, 0.66, 1.0)
# Where every object may stand (the SR3 reaches all of it from above).
LAYOUT_X = (0.30, 0.60)
LAYOUT_Y = (-0.20, 0.20)
CAMERA_EYE = (0.84, 0.0, 0.50)
CAMERA_TARGET = (0.44, 0.0, 0.0)
# A 640×480 RGB-D camera with a 71° × 56° field of view, between a RealSense D435's colour (69° × 42°) and
# depth (87° × 58°) cameras: wide enough to see the whole layout and the person's hands above it.
CAMERA_INTRINSICS = Intrinsics(fx=450.0, fy=450.0, cx=319.5, cy=239.5, width=640, height=480)
CLUTTER_OBJECTS = (3, 6)
MIN_VISIBLE_PART_PIXELS = 80
MIN_GAP = 0.015
SETTLE_SECONDS = 0.6
MAX_LAYOUT_TRIES = 12


@dataclass(frozen=True)
class SceneConfig:
    """How scenes are built.

    Attributes:
        intrinsics: the camera.
        clutter_objects: (min, max) objects in a cluttered scene, target included.
        with_robot: load the simulated SR3 into the scene's client (needed to execute).
        min_visible_part_pixels: a layout where the intended part shows fewer pixels is redrawn (a person
            cannot point at what the camera does not see).
    """

    intrinsics: Intrinsics = CAMERA_INTRINSICS
    clutter_objects: tuple[int, int] = CLUTTER_OBJECTS
    with_robot: bool = True
    min_visible_part_pixels: int = MIN_VISIBLE_PART_PIXELS


@dataclass
class Scene:
    """A built scene in its own PyBullet DIRECT client.

    Attributes:
        client: PyBullet client id.
        camera: :class:`pipeline.sim.render.Camera` (``T_world_cam`` = ``T_base_cam``: world is the base frame).
        task: the task the scene was built for.
        target: the task's object (:class:`pipeline.sim.objects.SpawnedObject`).
        objects: every object, target first.
        robot: the :class:`pipeline.robot.sim.SimSR3`, or None.
        table: the table's body id.
        tries: how many layouts were drawn before one showed the intended part.
        kind: 'single' | 'clutter'; config: the :class:`SceneConfig` it was built with (None = default).
        layout: the table pose ``(x, y, yaw)`` each object (in ``objects``' order) was dropped at before
            the scene settled; with the objects' models, what :func:`rebuild_scene` needs.
    """

    client: int
    camera: object
    task: Task
    target: object
    objects: list = field(default_factory=list)
    robot: object | None = None
    table: int = -1
    tries: int = 1
    kind: str = "single"
    config: SceneConfig | None = None
    layout: list[tuple[float, float, float]] = field(default_factory=list)

    @property
    def T_base_cam(self) -> np.ndarray:
        return np.asarray(self.camera.T_world_cam, dtype=np.float64)

    def render(self):
        """:class:`pipeline.sim.render.RenderedFrame` of the camera now."""
        from pipeline.sim.render import render

        return render(self.client, self.camera)

    def observe(self) -> tuple[Observation, object]:
        """The observation the runtime gets (with scoring masks), and the raw rendered frame."""
        frame = self.render()
        object_masks, part_masks = {}, {}
        for i, obj in enumerate(self.objects):
            name = obj.model.category if i == 0 else f"{obj.model.category}#{i}"
            object_masks[name] = obj.mask(frame.body)
            if i == 0:
                part_masks.update(obj.part_masks(frame.body, frame.link))
        obs = Observation(
            color=frame.rgb,
            depth=frame.depth,
            intrinsics=self.camera.intrinsics,
            T_base_cam=self.T_base_cam,
            object_masks=object_masks,
            part_masks=part_masks,
        )
        return obs, frame

    def part_mask(self, frame) -> np.ndarray:
        """``(H, W)`` bool pixels of the intended part of the target in ``frame``."""
        return self.target.part_mask(self.task.part, frame.body, frame.link)

    def part_points(self) -> np.ndarray:
        """``(N, 3)`` corners of the intended part's primitives, world (= base) frame, now."""
        T = self.target.pose()
        corners = np.concatenate([s.corners() for s in self.target.model.part(self.task.part).shapes])
        return corners @ T[:3, :3].T + T[:3, 3]

    def close(self) -> None:
        import pybullet as p

        if p.isConnected(self.client):
            p.disconnect(self.client)


def _footprint(bounds: tuple[np.ndarray, np.ndarray], x: float, y: float, yaw: float, gap: float = 0.0) -> np.ndarray:
    """``(4, 2)`` corners of an object's x–y bounding box (``model.bounds()``, grown by ``gap``) at a table pose."""
    lo, hi = bounds
    lo, hi = lo[:2] - gap / 2, hi[:2] + gap / 2
    box = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    c, s = np.cos(yaw), np.sin(yaw)
    return box @ np.array([[c, s], [-s, c]]) + (x, y)


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quads ``(4, 2)``."""
    for quad in (a, b):
        for i in range(4):
            edge = quad[(i + 1) % 4] - quad[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _pose(x: float, y: float, yaw: float, z: float = TABLE_Z + 0.002) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


def _place(models: list, rng: np.random.Generator, tries: int = 100) -> list[tuple[float, float, float]] | None:
    """Table poses ``(x, y, yaw)`` (in ``models``' order) whose footprints do not overlap, every one drawn
    from the same area and placed in a random order; None when they do not fit."""
    order = rng.permutation(len(models))
    bounds = [m.bounds() for m in models]
    placed: list[np.ndarray] = []
    poses: dict[int, tuple[float, float, float]] = {}
    for i in order:
        for _ in range(tries):
            x, y, yaw = rng.uniform(*LAYOUT_X), rng.uniform(*LAYOUT_Y), rng.uniform(-np.pi, np.pi)
            quad = _footprint(bounds[i], x, y, yaw, MIN_GAP)
            if not any(_overlap(quad, q) for q in placed):
                placed.append(quad)
                poses[int(i)] = (x, y, yaw)
                break
        else:
            return None
    return [poses[i] for i in range(len(models))]


def _table(client: int) -> int:
    import pybullet as p

    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=TABLE_HALF, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=TABLE_HALF, rgbaColor=TABLE_RGBA, physicsClientId=client)
    body = p.createMultiBody(0.0, col, vis, [TABLE_CENTRE[0], TABLE_CENTRE[1], TABLE_Z - TABLE_HALF[2]],
                             physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=client)
    return body


def _upright(obj, max_tilt_deg: float = 25.0) -> bool:
    return float(obj.pose()[2, 2]) > np.cos(np.radians(max_tilt_deg))


def _world(client: int, config: SceneConfig) -> tuple[int, object | None]:
    """Gravity, the table and (with ``config.with_robot``) the SR3 in an empty client: ``(table, robot)``."""
    import pybullet as p

    p.setGravity(0, 0, -9.81, physicsClientId=client)
    table = _table(client)
    robot = None
    if config.with_robot:
        from pipeline.robot.sim import SimSR3

        robot = SimSR3(client)
    return table, robot


def _drop(client: int, models: list, layout: list[tuple[float, float, float]]) -> list:
    """Spawn ``models`` at their table poses ``layout`` and let them settle: the spawned objects."""
    import pybullet as p

    objects = [m.spawn(client, _pose(*pose)) for m, pose in zip(models, layout, strict=True)]
    for _ in range(int(SETTLE_SECONDS * 240)):
        p.stepSimulation(physicsClientId=client)
    return objects


def build_scene(task: Task, kind: str, rng: np.random.Generator, config: SceneConfig | None = None,
                accept_try: int | None = None) -> Scene:
    """A seeded scene for ``task``: objects sampled, placed, settled, all upright, the intended part in view.

    Args:
        task: the task (its category is the target object).
        kind: 'single' | 'clutter'.
        rng: the episode's generator (all sampling comes from it).
        config: scene knobs.
        accept_try: take the layout of this try without rendering it to check the part is in view (a
            replay, :func:`rebuild_scene`, that knows which try the original took); None = check each.

    Raises:
        ValueError: unknown kind; RuntimeError when no layout in :data:`MAX_LAYOUT_TRIES` shows the part.
    """
    import pybullet as p

    from pipeline.sim.catalog import categories
    from pipeline.sim.objects import build_object
    from pipeline.sim.render import Camera

    if kind not in SCENE_KINDS:
        raise ValueError(f"unknown scene kind {kind!r}; expected one of {SCENE_KINDS}")
    cfg = config or SceneConfig()
    others = [c for c in categories() if c != task.category]
    client = p.connect(p.DIRECT)
    try:
        table, robot = _world(client, cfg)
        camera = Camera.look_at(cfg.intrinsics, CAMERA_EYE, CAMERA_TARGET)
        for attempt in range(1, MAX_LAYOUT_TRIES + 1):
            if kind == "single":
                names = [task.category]
            else:
                n = int(rng.integers(cfg.clutter_objects[0], cfg.clutter_objects[1] + 1))
                names = [task.category, *rng.choice(others, size=n - 1, replace=False).tolist()]
            models = [build_object(name, rng) for name in names]
            poses = _place(models, rng)
            if poses is None:
                continue
            objects = _drop(client, models, poses)
            scene = Scene(client, camera, task, objects[0], objects, robot, table, attempt, kind, config, poses)
            if accept_try is not None:
                if attempt == accept_try:
                    return scene
            elif all(_upright(obj) for obj in objects):
                frame = scene.render()
                if int(scene.part_mask(frame).sum()) >= cfg.min_visible_part_pixels:
                    return scene
            for obj in objects:
                obj.remove()
        raise RuntimeError(
            f"no {kind} layout for task {task.name!r} in {MAX_LAYOUT_TRIES} tries showed its {task.part} to the camera"
        )
    except BaseException:
        p.disconnect(client)
        raise


def rebuild_scene(scene: Scene, reuse: Scene | None = None, rng: np.random.Generator | None = None) -> Scene:
    """``scene`` built again in a world of its own: the same table and robot, the same object models dropped
    at the same table poses and settled the same way. For executing several grasps from one scene: each in
    a world of its own, since ``restoreState`` in a world a grasp already ran in keeps some of that run's
    solver state.

    The layouts :func:`build_scene` drew and rejected before the one it kept are not redone, which is exact
    for most scenes; where it is not (the rejected bodies changed how the kept ones settled), ``rng`` — the
    episode's generator in the state the original build started from — replays the whole build.

    Args:
        scene: the scene to copy (left as it is).
        reuse: a finished world (an earlier rebuild) whose PyBullet client to empty (``resetSimulation``)
            and build in, instead of connecting a new one (which costs as much as the settling);
            ``reuse`` is then spent. None: a new client.
        rng: the generator for the replay; None: no replay.

    Raises ``RuntimeError`` when the rebuilt objects do not stand exactly where ``scene``'s do (no replay,
    a nondeterministic build, or ``scene``'s objects moved since it was built).
    """
    import pybullet as p

    if reuse is not None and p.isConnected(reuse.client):
        client = reuse.client
        p.resetSimulation(physicsClientId=client)
    else:
        client = p.connect(p.DIRECT)
    try:
        table, robot = _world(client, scene.config or SceneConfig())
        objects = _drop(client, [obj.model for obj in scene.objects], scene.layout)
    except BaseException:
        p.disconnect(client)
        raise
    world = Scene(client, scene.camera, scene.task, objects[0], objects, robot, table, scene.tries, scene.kind,
                  scene.config, scene.layout)
    if _same_poses(world, scene):
        return world
    world.close()
    if rng is not None and scene.tries > 1:
        world = build_scene(scene.task, scene.kind, rng, scene.config, accept_try=scene.tries)
        if _same_poses(world, scene):
            return world
        world.close()
    raise RuntimeError(f"the rebuilt {scene.kind} scene for task {scene.task.name!r} differs from the original")


def _same_poses(world: Scene, scene: Scene) -> bool:
    return len(world.objects) == len(scene.objects) and all(
        np.array_equal(a.pose(), b.pose()) for a, b in zip(world.objects, scene.objects, strict=True))
