"""Synthetic HOI4D clips: a hand reaches out, grasps a part of a procedural object, lifts it and puts it down.

Rendered in PyBullet (fixed camera, Kinect2 intrinsics scaled to the frame size) and written through the
HOI4D-layout writer (:func:`membank.ingest.hoi4d.writer.write_clip`) in the real folder scheme, so the
HOI4D reader ingests them like downloaded clips. This module lives in ``pipeline`` rather than
``datasets/`` because it needs the runtime's objects and hand model and ``membank`` never imports
``pipeline``; ``pipeline/sim/tables`` holds its data tables.

Per clip (``OUT/<clip>`` = ``ZY2021080000k/Hk/C*/N**/S*/s**/T1``, k = 1…4 in turn):

- RGB, depth (metres → uint16 mm on disk), the 2Dseg palette mask (object parts per
  ``pipeline/sim/tables/parts.csv``, right hand 2, left hand per ``categories.csv``; the hand label
  covers the drawn forearm stub too, so a frame whose arm lies over the object is not "unoccluded"),
  one ``objpose`` entry per frame (the object's box centre, intrinsic-XYZ Euler rotation and dimensions, camera frame),
  identity camera poses in ``3Dseg/output.log`` (the camera is fixed), ``camera_params/<camera>/intrin.npy``.
- Hand pickles for every frame in which the hand is in view: ``kps2D`` = the projection of the model's 21
  joints; ``poseCoeff`` (48) = the wrist rotation (axis-angle, camera frame) and per-joint flexion
  axis-angles in MANO's joint order; ``beta`` (10) fixed per human id; ``trans`` = the wrist position.
  There is no MANO model here, so ``poseCoeff``/``beta``/``trans`` are plausible, not MANO-exact.
- ``action/color.json`` events matching the motion: ``Reachout`` → ``Grasp`` → ``Pickup`` → ``putdown`` →
  ``rest`` (the hand opens and withdraws).

Ground truth sidecar, outside the HOI4D layout (:data:`TRUTH_JSON`, :data:`TRUTH_NPZ`)::

    OUT/_truth/<clip>/truth.json   category, split, parameters, hand side and size, grasp type, grasped
                                   part, contact frame, events, contact points on the grasped part
                                   (3-D camera frame and 2-D full-frame pixels at the contact frame,
                                   with a flag: in view, i.e. not behind the object itself)
    OUT/_truth/<clip>/truth.npz    keypoints_3d (T, 21, 3) float32 camera frame (NaN = hand not posed),
                                   object_poses (T, 4, 4) camera frame, part_labels (H, W) uint8 of the
                                   object at rest with no hand (0 = not the object, 1 + i = part i)
    OUT/_truth/failures.jsonl      clips that failed (the job goes on)
    OUT/release.txt                the clips written, CRLF like the official list

Deterministic for a seed: clip ``i`` draws everything from ``SeedSequence(seed).spawn(N)[i]``. Resumable:
a clip whose ``truth.json`` exists is skipped (it is written last).
"""

from __future__ import annotations

import json
import multiprocessing
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation, Slerp

from membank.camera import Intrinsics
from membank.hand import NUM_JOINTS, HandSide
from membank.ingest.hoi4d.writer import Event, WriterOptions, write_clip, write_release_list
from pipeline.sim.catalog import RIGHT_HAND_INDEX, category, seen_categories
from pipeline.sim.hand_model import SKIN_TONES, Articulation, HandModel
from pipeline.sim.hand_placement import ranked_placements
from pipeline.sim.hand_rig import HandRig
from pipeline.sim.objects import GraspTarget, ObjectModel, SpawnedObject, build_object
from pipeline.sim.render import Camera, RenderedFrame, composite, kinect2_intrinsics, render

DEFAULT_SIZE = (640, 360)
DEFAULT_FRAMES = 40
TRUTH_DIR = "_truth"
TRUTH_JSON = TRUTH_DIR + "/{clip}/truth.json"
TRUTH_NPZ = TRUTH_DIR + "/{clip}/truth.npz"
FAILURES_FILE = TRUTH_DIR + "/failures.jsonl"
RELEASE_FILE = "release.txt"
CAMERAS = ("ZY20210800001", "ZY20210800002", "ZY20210800003", "ZY20210800004")

# Share of the clip each phase takes (the rest is 'rest'); the grasp is complete at the first Grasp frame.
PHASES = (("Reachout", 0.35), ("Grasp", 0.12), ("Pickup", 0.2), ("putdown", 0.2))
# MANO's joint order of the 15 articulated joints in poseCoeff[3:] (manopth): index, middle, pinky, ring, thumb.
_MANO_FINGERS = ("index", "middle", "pinky", "ring", "thumb")

TABLE_TOP_Z = 0.0
# A contact point counts as visible when the surface seen at its pixel is at most this much nearer (m).
VISIBLE_CONTACT_DEPTH = 0.025


@dataclass(frozen=True)
class ClipSpec:
    """One clip to render: its index in the set, its own seed, what to show, and where it goes."""

    index: int
    seed: int
    category: str
    side: HandSide
    clip: str
    width: int = DEFAULT_SIZE[0]
    height: int = DEFAULT_SIZE[1]
    frames: int = DEFAULT_FRAMES


def plan_clips(
    n: int,
    seed: int,
    categories: list[str] | None = None,
    size: tuple[int, int] = DEFAULT_SIZE,
    frames: int = DEFAULT_FRAMES,
) -> list[ClipSpec]:
    """The clip list of a set: categories in turn (shuffled by ``seed``), a left hand now and then where the
    category's palette has one, unique HOI4D clip paths."""
    if n < 1:
        raise ValueError(f"need at least one clip, got {n}")
    if frames < 12:
        raise ValueError(f"a clip needs at least 12 frames for reach, grasp, lift and put down, got {frames}")
    names = list(categories) if categories else seen_categories()
    for name in names:
        category(name)
    rng = np.random.default_rng(seed)
    order = [names[i] for i in rng.permutation(len(names))]
    children = np.random.SeedSequence(seed).spawn(n)
    instances: dict[str, int] = {}
    specs = []
    for i in range(n):
        name = order[i % len(order)]
        info = category(name)
        instances[name] = instances.get(name, 0) + 1
        side: HandSide = "left" if info.left_hand_index is not None and rng.random() < 0.5 else "right"
        k = i % len(CAMERAS)
        clip = (
            f"{CAMERAS[k]}/H{k + 1}/{info.hoi4d_id}/N{instances[name]:02d}/S{int(rng.integers(1, 400))}/"
            f"s{int(rng.integers(1, 6)):02d}/{info.task_id}"
        )
        specs.append(ClipSpec(i, int(children[i].generate_state(1)[0]), name, side, clip, size[0], size[1], frames))
    return specs


@dataclass
class RenderedClip:
    """Everything :func:`write_synthetic_clip` writes; arrays as in the writer's signature."""

    spec: ClipSpec
    frames: np.ndarray  # (T, H, W, 3) uint8 RGB
    depth: np.ndarray  # (T, H, W) float32 m
    masks: np.ndarray  # (T, H, W) uint8 palette indices
    hands: dict[str, dict[int, dict]]
    events: list[Event]
    intrinsics: Intrinsics
    objposes: dict[int, list[dict]]
    keypoints_3d: np.ndarray  # (T, 21, 3) float32 camera frame, NaN where no hand
    object_poses: np.ndarray  # (T, 4, 4) camera frame
    part_labels: np.ndarray  # (H, W) uint8
    truth: dict = field(default_factory=dict)


# --- scene --------------------------------------------------------------------------------------------


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _add_box(client: int, half, centre, rgba) -> int:
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba), physicsClientId=client)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=client)
    return p.createMultiBody(0.0, col, vis, basePosition=list(centre), physicsClientId=client)


def _add_room(client: int, rng: np.random.Generator) -> list[int]:
    """A table top at z = 0 and a wall behind it, in plain varied colours (palette background)."""
    wood = np.array([0.62, 0.48, 0.34]) + rng.normal(0, 0.05, 3)
    table = _add_box(client, (2.0, 1.2, 0.02), (0.0, 0.4, TABLE_TOP_Z - 0.02), (*np.clip(wood, 0, 1), 1.0))
    paint = np.array([0.85, 0.85, 0.82]) + rng.normal(0, 0.04, 3)
    wall = _add_box(client, (3.0, 0.02, 1.5), (0.0, 0.9, 0.5), (*np.clip(paint, 0, 1), 1.0))
    return [table, wall]


def _render_room(client: int, room: list[int], camera: Camera) -> RenderedFrame:
    """Render the room alone once, then take it out of the scene (frames are merged onto it)."""
    shown = {body: p.getBasePositionAndOrientation(body, physicsClientId=client) for body in room}
    others = [
        b
        for b in range(p.getNumBodies(physicsClientId=client))
        if p.getBodyUniqueId(b, physicsClientId=client) not in room
    ]
    parked = {}
    for i in others:
        body = p.getBodyUniqueId(i, physicsClientId=client)
        parked[body] = p.getBasePositionAndOrientation(body, physicsClientId=client)
        p.resetBasePositionAndOrientation(body, [0.0, 0.0, -20.0], [0, 0, 0, 1], physicsClientId=client)
    backdrop = render(client, camera)
    for body, (pos, quat) in parked.items():
        p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=client)
    for body in shown:
        p.resetBasePositionAndOrientation(body, [0.0, 0.0, -30.0], [0, 0, 0, 1], physicsClientId=client)
    return backdrop


def _camera(model: ObjectModel, size: tuple[int, int], rng: np.random.Generator) -> Camera:
    """A head-height view of the object from the user's side (−y), distance scaled to the object."""
    extent = float(model.dimensions.max())
    distance = float(np.clip(0.22 + 1.1 * extent, 0.34, 0.6)) * rng.uniform(0.95, 1.08)
    # Tall objects (buckets, bottles, kettles) are seen from lower down, so a hand on their top shows
    # against the room rather than over the object's inside.
    tall = model.dimensions[2] > 0.15
    elevation = np.radians(rng.uniform(22, 36) if tall else rng.uniform(38, 58))
    azimuth = np.radians(rng.uniform(-20, 20))
    target = np.array([0.0, 0.0, model.dimensions[2] * 0.45])
    eye = target + distance * np.array(
        [np.sin(azimuth) * np.cos(elevation), -np.cos(azimuth) * np.cos(elevation), np.sin(elevation)]
    )
    return Camera.look_at(kinect2_intrinsics(*size), eye, target)


# --- the grasp ----------------------------------------------------------------------------------------


def _user_position(camera: Camera) -> np.ndarray:
    """Where the person's shoulder is: below and a little behind the head-mounted camera (world)."""
    return camera.T_world_cam[:3, 3] + np.array([0.0, -0.1, -0.35])


@dataclass
class _Grasp:
    target: GraspTarget
    wrist: np.ndarray  # (4, 4) world
    articulation: Articulation
    site: np.ndarray  # (4, 4) world
    object_pose: np.ndarray  # (4, 4) world, the object at rest


def _choose_grasp(
    model: ObjectModel,
    obj: SpawnedObject,
    rig: HandRig,
    side: HandSide,
    camera: Camera,
    rng: np.random.Generator,
) -> _Grasp:
    """Pick a grasp target by weight, then the object yaw and the grasp's yaw/tilt/flip a person filming
    themselves would use.

    Two stages: 64 placements ranked for comfort (:func:`pipeline.sim.hand_placement.ranked_placements`,
    the rule the evaluation's person follows too); the best 12 are rendered at quarter size and scored for
    what the camera sees: little of the object hidden by the hand, the contacts on the grasped part in
    view (on the part or on the hand–part boundary), the band where hand and object meet in the image
    close to the contacts and on the grasped part (a clear view of the grasp), the hand in the frame.
    """
    hand = rig.model
    weights = np.array([g.weight for g in model.grasps])
    target = model.grasps[int(rng.choice(len(weights), p=weights / weights.sum()))]
    name = target.grasp_type
    art = hand.articulation(name, target.radius)
    candidates = ranked_placements(hand, target, side, _user_position(camera), camera.T_world_cam[:3, 3], rng,
                                   table_z=TABLE_TOP_Z, articulation=art)
    small = Camera(
        camera.intrinsics.resize(camera.intrinsics.width // 4, camera.intrinsics.height // 4),
        camera.T_world_cam,
        camera.near,
        camera.far,
    )
    k = small.intrinsics
    link = obj.link_of_part[target.part]
    best, best_score = None, -np.inf
    for placement in candidates[:12]:
        comfort, wrist, site, kp = placement.comfort, placement.wrist, placement.site, placement.keypoints
        T_world_obj = placement.T_world_obj
        obj.set_pose(T_world_obj)
        rig.hide()
        still = render(obj.client, small)
        alone, alone_part = still.body == obj.body_id, still.mask(obj.body_id, link)
        rig.set_keypoints(kp)
        seen = render(obj.client, small)
        hand_px = rig.mask(seen.body)
        occluded = float((hand_px & alone).sum()) / max(1, int(alone.sum()))
        contacts = rig.contact_points(obj.body_id, link, 0.006)
        if len(contacts) == 0:
            continue
        part_px = seen.mask(obj.body_id, link)
        near_hand = cv2.dilate(hand_px.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        boundary = part_px | (near_hand & alone_part)
        uv = np.rint(small.project(contacts)).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < k.width) & (uv[:, 1] >= 0) & (uv[:, 1] < k.height)
        visible = np.zeros(len(uv), bool)
        visible[ok] = boundary[uv[ok, 1], uv[ok, 0]]
        joints = small.project(kp)
        in_frame = np.mean(
            (joints[:, 0] >= 0) & (joints[:, 0] < k.width) & (joints[:, 1] >= 0) & (joints[:, 1] < k.height)
        )
        # Where the hand meets the object in the image should be where it touches it: the distance
        # (full-size pixels) from the hand–object band to the nearest contact, at its 75th percentile.
        band = np.argwhere(near_hand & alone)[:, ::-1]
        if len(band) == 0:
            continue
        spread = np.linalg.norm(band[:, None, :] - small.project(contacts)[None], axis=-1).min(axis=1)
        spread = 4.0 * float(np.percentile(spread, 75))
        # … and on the grasped part, not on a neighbouring one (a kettle's body behind its handle).
        elsewhere = float((near_hand & alone & ~alone_part).sum()) / len(band)
        score = comfort + float(visible.mean()) - 2.0 * occluded + 0.5 * float(in_frame) - 0.06 * spread
        score -= 4.0 * elsewhere
        if score > best_score:
            best, best_score = (T_world_obj, wrist, site), score
    rig.hide()
    if best is None:
        raise RuntimeError(f"no {name} grasp of the {model.category} {target.part} touches it")
    obj.set_pose(best[0])
    return _Grasp(target, best[1], art.jittered(rng, np.radians(3.0)), best[2], best[0])


def _smooth(t: float) -> float:
    t = float(np.clip(t, 0.0, 1.0))
    return t * t * (3 - 2 * t)


def _interp_pose(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))([t]).as_matrix()[0]
    return _pose(rot, a[:3, 3] + (b[:3, 3] - a[:3, 3]) * t)


def _phase_bounds(frames: int) -> list[tuple[str, int, int]]:
    bounds, start = [], 0
    for name, share in PHASES:
        end = start + max(2, round(share * frames))
        bounds.append((name, start, end))
        start = end
    bounds.append(("rest", start, frames))
    return bounds


def _trajectory(grasp: _Grasp, frames: int, open_art: Articulation, user: np.ndarray, rng):
    """Per frame: wrist pose (4, 4) world, articulation, and whether the object moves with the hand."""
    approach = grasp.site[:3, 2]
    pre = grasp.wrist.copy()
    pre[:3, 3] -= approach * 0.07
    start_rot = grasp.wrist[:3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.25, 3)).as_matrix()
    # Start well on the way to the user's body, so the first frames show the object unoccluded.
    start = _pose(start_rot, pre[:3, 3] + (user - pre[:3, 3]) * rng.uniform(0.85, 0.95))
    lift = np.eye(4)
    lift[:3, 3] = [0.0, 0.0, rng.uniform(0.07, 0.11)]
    lifted = lift @ grasp.wrist
    retreat = grasp.wrist.copy()
    retreat[:3, 3] -= approach * 0.09
    retreat[2, 3] += 0.03
    out = []
    for name, a, b in _phase_bounds(frames):
        for t in range(a, b):
            s = (t - a) / max(1, b - a - 1)
            if name == "Reachout":
                if s < 0.7:
                    wrist = _interp_pose(start, pre, _smooth(s / 0.7))
                else:
                    wrist = _interp_pose(pre, grasp.wrist, _smooth((s - 0.7) / 0.3))
                art, carry = (
                    open_art.lerp(grasp.articulation, 0.45 * _smooth(s / 0.7) + 0.55 * _smooth((s - 0.7) / 0.3)),
                    False,
                )
            elif name == "Grasp":
                wrist, art, carry = grasp.wrist, grasp.articulation, False
            elif name == "Pickup":
                wrist, art, carry = _interp_pose(grasp.wrist, lifted, _smooth(s)), grasp.articulation, True
            elif name == "putdown":
                wrist, art, carry = _interp_pose(lifted, grasp.wrist, _smooth(s)), grasp.articulation, True
            else:
                wrist = _interp_pose(grasp.wrist, retreat, _smooth(s))
                art, carry = grasp.articulation.lerp(open_art, 0.6 * _smooth(s)), False
            out.append((wrist, art, carry))
    return out


# --- hand pickles -------------------------------------------------------------------------------------


def _pose_coeff(wrist_cam: np.ndarray, art: Articulation) -> np.ndarray:
    """``(48,)`` float32: global axis-angle, then 15 joints × axis-angle (flexion about the joint's local
    lateral axis, abduction about its normal) in MANO's finger order."""
    coeff = [Rotation.from_matrix(wrist_cam[:3, :3]).as_rotvec()]
    for finger in _MANO_FINGERS:
        a = art.finger(finger) if finger != "thumb" else art.thumb
        if finger == "thumb":
            angles = [(a.cmc_flexion, a.cmc_abduction), (a.mcp, 0.0), (a.ip, 0.0)]
        else:
            angles = [(a.mcp, a.abduction), (a.pip, 0.0), (a.dip, 0.0)]
        coeff.extend(np.array([0.0, abduction, -flexion]) for flexion, abduction in angles)
    return np.concatenate(coeff).astype(np.float32)


def _beta(human: str) -> np.ndarray:
    """MANO shape: the same for every clip of a human id, as in HOI4D."""
    return np.random.default_rng(int(human.lstrip("H")) + 7919).normal(0.0, 0.6, 10).astype(np.float32)


# --- rendering ----------------------------------------------------------------------------------------


def render_clip(spec: ClipSpec, merge_backdrop: bool = True) -> RenderedClip:
    """Render one clip in a private PyBullet client (DIRECT, CPU).

    ``merge_backdrop=False`` draws the room in every frame instead of z-merging one render of it (the
    same pictures, about 3× slower; kept as the benchmark's baseline).
    """
    client = p.connect(p.DIRECT)
    try:
        return _render(spec, client, merge_backdrop)
    finally:
        p.disconnect(client)


def _render(spec: ClipSpec, client: int, merge_backdrop: bool) -> RenderedClip:
    rng = np.random.default_rng(spec.seed)
    info = category(spec.category)
    model = build_object(spec.category, rng)
    room = _add_room(client, rng)
    obj: SpawnedObject = model.spawn(client)
    camera = _camera(model, (spec.width, spec.height), rng)
    backdrop = _render_room(client, room, camera) if merge_backdrop else None
    K = camera.intrinsics
    T_cam_world = camera.T_cam_world
    hand = HandModel(size=float(rng.uniform(0.9, 1.08)))
    skin = (*SKIN_TONES[int(rng.integers(len(SKIN_TONES)))], 1.0)
    rig = HandRig(client, hand, spec.side, rgba=skin)
    if backdrop is None:
        room_poses = [p.getBasePositionAndOrientation(b, physicsClientId=client) for b in room]
        for body in room:
            p.resetBasePositionAndOrientation(body, [0.0, 0.0, -30.0], [0, 0, 0, 1], physicsClientId=client)
    grasp = _choose_grasp(model, obj, rig, spec.side, camera, rng)
    T_world_obj0 = grasp.object_pose

    # The object alone: which pixel is which part, before any hand shows up.
    still = render(client, camera)
    part_labels = np.zeros((K.height, K.width), np.uint8)
    for i, part in enumerate(model.part_names):
        part_labels[obj.part_mask(part, still.body, still.link)] = i + 1

    hand_index = RIGHT_HAND_INDEX if spec.side == "right" else info.left_hand_index
    palette = {i - 1: q.palette_index for i, q in enumerate(model.parts)}
    open_art = hand.articulation("open_palm")
    plan = _trajectory(grasp, spec.frames, open_art, _user_position(camera), rng)
    bounds = _phase_bounds(spec.frames)
    contact_frame = bounds[1][1]

    if backdrop is None:
        for body, (pos, quat) in zip(room, room_poses, strict=True):
            p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=client)
    T, H, W = spec.frames, K.height, K.width
    frames = np.zeros((T, H, W, 3), np.uint8)
    depth = np.zeros((T, H, W), np.float32)
    masks = np.zeros((T, H, W), np.uint8)
    keypoints_3d = np.full((T, NUM_JOINTS, 3), np.nan, np.float32)
    object_poses = np.zeros((T, 4, 4))
    hands: dict[int, dict] = {}
    objposes: dict[int, list[dict]] = {}
    T_wrist_obj = np.linalg.inv(grasp.wrist) @ T_world_obj0
    lo, hi = model.bounds()
    box_centre = (lo + hi) / 2
    beta = _beta(spec.clip.split("/")[1])
    truth_contacts = np.zeros((0, 3))
    for t, (wrist, art, carry) in enumerate(plan):
        T_world_obj = wrist @ T_wrist_obj if carry else T_world_obj0
        obj.set_pose(T_world_obj)
        kp_world = hand.keypoints(art, wrist, spec.side)
        rig.set_keypoints(kp_world)
        frame = render(client, camera) if backdrop is None else composite(render(client, camera), backdrop)
        frames[t], depth[t] = frame.rgb, frame.depth
        on_obj = frame.body == obj.body_id
        for link, index in palette.items():
            masks[t][on_obj & (frame.link == link)] = index
        masks[t][rig.mask(frame.body)] = hand_index
        kp_cam = camera.to_camera(kp_world)
        keypoints_3d[t] = kp_cam
        T_cam_obj = T_cam_world @ T_world_obj
        object_poses[t] = T_cam_obj
        objposes[t] = [_objpose_entry(info.objpose_label, T_cam_obj, box_centre, hi - lo)]
        uv = K.project(kp_cam)
        inside = (kp_cam[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        if inside.sum() >= NUM_JOINTS // 2 + 1:
            wrist_cam = T_cam_world @ wrist
            hands[t] = {
                "poseCoeff": _pose_coeff(wrist_cam, art),
                "beta": beta,
                "trans": wrist_cam[:3, 3].astype(np.float32),
                "kps2D": uv.astype(np.float32),
            }
        if t == contact_frame:
            truth_contacts = rig.contact_points(obj.body_id, obj.link_of_part[grasp.target.part], 0.006)
            contact_depth = frame.depth
    rig.remove()
    if len(truth_contacts) == 0:
        raise RuntimeError(f"{spec.clip}: the {grasp.target.grasp_type} grasp does not touch {grasp.target.part}")
    contacts_cam = camera.to_camera(truth_contacts)
    contacts_uv = K.project(contacts_cam)
    # A contact is in view when nothing more than a finger's thickness lies in front of it (a finger on
    # it may; the far side of the object may not).
    px = np.rint(contacts_uv).astype(int)
    in_image = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    visible = np.zeros(len(px), bool)
    seen_depth = contact_depth[px[in_image, 1], px[in_image, 0]]
    visible[in_image] = (seen_depth == 0) | (seen_depth > contacts_cam[in_image, 2] - VISIBLE_CONTACT_DEPTH)
    events = [Event(name, a, b) for name, a, b in bounds if b > a]
    truth = {
        "clip": spec.clip,
        "seed": spec.seed,
        "category": spec.category,
        "hoi4d_category_id": info.hoi4d_id,
        "split": info.split,
        "parameters": model.params,
        "parts": {q: i + 1 for i, q in enumerate(model.part_names)},
        "palette": {q.name: q.palette_index for q in model.parts},
        "hand_side": spec.side,
        "hand_palette_index": hand_index,
        "hand_size": hand.size,
        "grasp_type": grasp.target.grasp_type,
        "grasped_part": grasp.target.part,
        "contact_frame": contact_frame,
        "events": [asdict(e) for e in events],
        "contact_points_3d": contacts_cam.round(5).tolist(),
        "contact_points_2d": contacts_uv.round(2).tolist(),
        "contact_visible": visible.tolist(),
        "intrinsics": K.matrix.tolist(),
        "frame_size": [W, H],
        "num_frames": T,
        "hand_frames": sorted(hands),
    }
    return RenderedClip(
        spec=spec,
        frames=frames,
        depth=depth,
        masks=masks,
        hands={spec.side: hands},
        events=events,
        intrinsics=K,
        objposes=objposes,
        keypoints_3d=keypoints_3d,
        object_poses=object_poses,
        part_labels=part_labels,
        truth=truth,
    )


def _objpose_entry(label: str, T_cam_obj: np.ndarray, box_centre: np.ndarray, dims: np.ndarray) -> dict:
    centre = T_cam_obj[:3, :3] @ box_centre + T_cam_obj[:3, 3]
    euler = Rotation.from_matrix(T_cam_obj[:3, :3]).as_euler("XYZ")
    return {
        "id": 1,
        "label": label,
        "2dBox": {"camera1": []},
        "center": dict(zip("xyz", (round(float(v), 6) for v in centre), strict=True)),
        "rotation": dict(zip("xyz", (round(float(v), 6) for v in euler), strict=True)),
        "dimensions": {"length": float(dims[0]), "width": float(dims[1]), "height": float(dims[2])},
        "properties": {},
    }


# --- writing ------------------------------------------------------------------------------------------


def write_synthetic_clip(out: str | Path, clip: RenderedClip) -> None:
    """Write a rendered clip through the HOI4D-layout writer, then its ground truth (last = complete)."""
    out = Path(out)
    camera = clip.spec.clip.split("/")[0]
    # The real release ships `mask` for camera 1 and (shift-corrected) `shift_mask` for cameras 2–4.
    options = WriterOptions(mask_folder="mask" if camera == CAMERAS[0] else "shift_mask")
    write_clip(
        out,
        clip.spec.clip,
        clip.frames,
        clip.depth,
        clip.masks,
        clip.hands,
        clip.events,
        clip.intrinsics,
        camera_poses=None,
        objposes=clip.objposes,
        options=options,
    )
    truth_npz = out / TRUTH_NPZ.format(clip=clip.spec.clip)
    truth_npz.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        truth_npz, keypoints_3d=clip.keypoints_3d, object_poses=clip.object_poses, part_labels=clip.part_labels
    )
    truth_json = out / TRUTH_JSON.format(clip=clip.spec.clip)
    tmp = truth_json.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(clip.truth, indent=1))
    tmp.replace(truth_json)


def read_truth(out: str | Path, clip: str) -> dict:
    """The ``truth.json`` of one clip, plus the arrays of ``truth.npz`` under 'keypoints_3d',
    'object_poses' and 'part_labels'."""
    out = Path(out)
    path = out / TRUTH_JSON.format(clip=clip)
    if not path.is_file():
        raise FileNotFoundError(f"no ground truth for clip {clip!r} under {out} (expected {path})")
    truth = json.loads(path.read_text())
    with np.load(out / TRUTH_NPZ.format(clip=clip)) as arrays:
        truth.update({k: arrays[k] for k in arrays.files})
    return truth


@dataclass
class SynthReport:
    """What a :func:`synth_hoi4d` run did."""

    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    seconds: float = 0.0


def synth_hoi4d(
    out: str | Path,
    clips: int,
    seed: int = 0,
    size: tuple[int, int] = DEFAULT_SIZE,
    frames: int = DEFAULT_FRAMES,
    categories: list[str] | None = None,
    progress: bool = False,
    workers: int = 1,
) -> SynthReport:
    """Render and write a set of synthetic clips under ``out`` (see the module docstring).

    ``workers`` > 1 renders clips in that many processes; the clips are the same either way.
    """
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    specs = plan_clips(clips, seed, categories, size, frames)
    report = SynthReport()
    start = time.perf_counter()
    todo = []
    for spec in specs:
        (report.skipped if (out / TRUTH_JSON.format(clip=spec.clip)).is_file() else todo).append(spec)
    report.skipped = [s.clip for s in report.skipped]
    bar = tqdm(total=len(todo), desc="synth clips", unit="clip", disable=not progress)
    if workers > 1 and len(todo) > 1:
        pool = ProcessPoolExecutor(min(workers, len(todo)), mp_context=multiprocessing.get_context("fork"))
        results = pool.map(_produce, [out] * len(todo), todo)
    else:
        pool, results = None, (_produce(out, spec) for spec in todo)
    try:
        for spec, failure in zip(todo, results, strict=True):
            bar.update()
            if failure is None:
                report.written.append(spec.clip)
                continue
            report.failed.append(spec.clip)
            failures = out / FAILURES_FILE
            failures.parent.mkdir(parents=True, exist_ok=True)
            with failures.open("a") as f:
                f.write(json.dumps(failure) + "\n")
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown()
    done = [s.clip for s in specs if (out / TRUTH_JSON.format(clip=s.clip)).is_file()]
    write_release_list(out / RELEASE_FILE, done)
    report.seconds = time.perf_counter() - start
    return report


def _produce(out: Path, spec: ClipSpec) -> dict | None:
    """Render and write one clip; a failure record instead of an exception (the set goes on)."""
    try:
        write_synthetic_clip(out, render_clip(spec))
        return None
    except Exception as exc:
        return {
            "clip": spec.clip,
            "index": spec.index,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=4),
        }
