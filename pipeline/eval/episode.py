"""One grasp episode: scene → observation → the person's gestures, sensed → decision → simulated SR3 → score.

``prepare_episode(task, scene, seed)`` builds everything a method is judged on, once: the scene, the
observation the runtime crops from (no hand in it; the intended part's and object's masks kept for
scoring), the person (:mod:`pipeline.eval.user`), their pointing and grasp gestures, each rendered into a
frame of the same camera and sensed as a camera and detector would (:mod:`pipeline.eval.sensing`).
``run_methods(prepared, methods, runtime)`` (:mod:`pipeline.eval.methods`) then runs each method on it:
the decision, the execution, the score. All methods of an episode see the same scene, gestures and
noise, so their results are paired. Each execution gets a world of its own, rebuilt from the prepared
scene's objects and layout, or by replaying the build from the episode's seed where that settles
otherwise (:func:`pipeline.eval.scenes.rebuild_scene`), and checked against it: a PyBullet snapshot
restored in the world an earlier method ran in keeps some of that run's solver state.

Randomness: one generator per episode, ``numpy.random.default_rng([seed, crc32(task), crc32(scene)])``;
the scene draws from it first, then the point the person means, the person, the gestures and the
detector's noise. Same (task, scene, seed) → same episode, in any process and in any order. The grasp
candidate sampler is seeded from the episode too.

Scoring (the paper's SR): **success** = the target object is lifted (≥ 10 cm) and held after the lift AND
both fingers touch the intended part. **DTM** = Robo-ABC's distance-to-mask (:mod:`pipeline.metrics`) of
the method's contact point against the intended part's mask, twice: in the full observation image (the
same frame for every method) and at the paper's scale, in the target crop (:func:`target_crop`: the
intended object's box, squared and padded by :data:`CROP_PADDING`, the same crop for every method, as
Robo-ABC scores a point on an object-centred image).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.eval.record import EpisodeRecord
from pipeline.eval.sensing import DetectorNoise, GestureFrame, SensedHand, gesture_frame, sense, sense_pointing
from pipeline.eval.tasks import Task, intended_rotation
from pipeline.eval.user import Variation, draw_person, grasp_gesture, grasp_target_for, pointing_gesture
from pipeline.metrics import distance_to_mask

HOLD_SECONDS = 0.5  # after the lift, the object must still be held this long
CROP_PADDING = 0.15  # of the object's box side, on every side of the target crop
# A person holds a gesture where the camera sees this many of its joints (in frame, ≥ 10 cm away).
JOINTS_IN_VIEW = 18


def episode_rng(task: str, scene: str, seed: int) -> np.random.Generator:
    """The episode's generator (see the module docstring)."""
    return np.random.default_rng([int(seed), zlib.crc32(task.encode()), zlib.crc32(scene.encode())])


@dataclass(frozen=True)
class EpisodeConfig:
    """Knobs of an episode.

    Attributes:
        variation: how the person's gestures vary (:class:`pipeline.eval.user.Variation`).
        detector: the simulated detector's error (:class:`pipeline.eval.sensing.DetectorNoise`).
        side: the person's hand.
        min_lift: how far the object must rise to count as lifted, metres.
    """

    variation: Variation = field(default_factory=Variation)
    detector: DetectorNoise = field(default_factory=DetectorNoise)
    side: str = "right"
    min_lift: float = 0.10


@dataclass
class PreparedEpisode:
    """Everything the methods of one episode share.

    Attributes:
        task, scene_kind, seed: the episode.
        scene: :class:`pipeline.eval.scenes.Scene` (its PyBullet client is live until :meth:`close`).
        observation: the :class:`pipeline.observation.Observation` the runtime crops from (no hand).
        part_mask: ``(H, W)`` bool intended part in the observation (scoring only).
        object_mask: ``(H, W)`` bool the whole target object in the observation (scoring only).
        objects: how many objects the scene holds (chance of picking the target is 1 / objects).
        pointing, grasp: what the runtime sensed of the two gestures (:class:`SensedHand`; ``.pose`` None
            when no hand was detected).
        gestures: ``{'pointing', 'grasp'}`` → the rendered :class:`GestureFrame` with the true joints.
        target_cam: ``(3,)`` the point the person meant, camera frame.
        R_intended_cam: ``(3, 3)`` the task's gripper orientation, camera frame (the oracle's only).
        candidate_seed: seed for the grasp candidate sampler.
        executed: the world of the latest execution (:func:`execute`), None before the first.
        proposals: the decision proposals its methods share (:func:`pipeline.decide.propose`, by
            :func:`pipeline.decide.proposal_key`; filled by :class:`pipeline.eval.methods.Runtime`).
    """

    task: Task
    scene_kind: str
    seed: int
    scene: object
    observation: object
    part_mask: np.ndarray
    object_mask: np.ndarray
    objects: int
    pointing: SensedHand
    grasp: SensedHand
    gestures: dict[str, GestureFrame]
    target_cam: np.ndarray
    R_intended_cam: np.ndarray
    candidate_seed: int
    timings: dict[str, float] = field(default_factory=dict)
    executed: object | None = None
    proposals: dict[str, object] = field(default_factory=dict)

    @property
    def key(self) -> str:
        return f"{self.task.name}/{self.scene_kind}/{self.seed}"

    def gesture_errors(self) -> dict[str, float]:
        """Mean 3-D joint error of each sensed gesture against the person's true joints, metres."""
        return {name: getattr(self, name).error_3d(g.joints_cam) for name, g in self.gestures.items()}

    def close(self) -> None:
        self.scene.close()
        if self.executed is not None:
            self.executed.close()


def _target_pixel(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random pixel well inside the visible part (eroded mask; the mask itself when erosion empties it)."""
    import cv2

    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2).astype(bool)
    vs, us = np.nonzero(inner if inner.any() else mask)
    i = int(rng.integers(len(us)))
    return np.array([us[i], vs[i]], dtype=np.float64)


def _in_view(camera):
    """Whether ``camera`` sees :data:`JOINTS_IN_VIEW` of a hand's ``(21, 3)`` world joints."""
    K = camera.intrinsics
    w, h = K.size

    def seen(joints_world: np.ndarray) -> bool:
        cam = camera.to_camera(joints_world)
        uv = K.project(cam)
        ok = (cam[:, 2] > 0.10) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        return int(ok.sum()) >= JOINTS_IN_VIEW

    return seen


def prepare_episode(task: Task, scene_kind: str, seed: int, config: EpisodeConfig | None = None,
                    scene_config=None) -> PreparedEpisode:
    """Build the episode's scene, observation, person and sensed gestures (see the module docstring)."""
    from pipeline.eval.scenes import TABLE_Z, build_scene

    cfg = config or EpisodeConfig()
    rng = episode_rng(task.name, scene_kind, seed)
    t0 = time.perf_counter()
    scene = build_scene(task, scene_kind, rng, scene_config)
    try:
        t1 = time.perf_counter()
        obs, frame = scene.observe()
        part_mask = scene.part_mask(frame)
        object_mask = obs.object_masks[task.category]
        t2 = time.perf_counter()
        K = obs.intrinsics
        T_base_cam = obs.T_base_cam
        pixel = _target_pixel(part_mask, rng)
        target_cam = K.deproject(pixel, float(obs.depth[int(pixel[1]), int(pixel[0])]))
        target_base = T_base_cam[:3, :3] @ target_cam + T_base_cam[:3, 3]
        R_base = intended_rotation(task, scene.part_points(), target_base=target_base,
                                   object_axis_base=scene.target.pose()[:3, 3])
        person = draw_person(rng, cfg.side, cfg.variation)
        seen = _in_view(scene.camera)
        pointing_world = pointing_gesture(person, target_base, rng, cfg.variation, in_view=seen)
        target = grasp_target_for(scene.target.model.grasps, task.part, task.grasp_type)
        grasp_world = grasp_gesture(person, target, scene.target.pose(), rng, cfg.variation, TABLE_Z, in_view=seen)
        t3 = time.perf_counter()
        gestures = {"pointing": gesture_frame(scene, pointing_world, person),
                    "grasp": gesture_frame(scene, grasp_world, person)}
        t4 = time.perf_counter()
        sensed = {"pointing": sense_pointing(gestures["pointing"], K, rng, obs.depth, cfg.detector),
                  "grasp": sense(gestures["grasp"], K, rng, cfg.detector)}
        timings = {"scene": t1 - t0, "render": t2 - t1, "gestures": t3 - t2, "gesture_frames": t4 - t3,
                   "sensing": time.perf_counter() - t4}
        return PreparedEpisode(
            task, scene_kind, seed, scene, obs, part_mask, object_mask, len(scene.objects), sensed["pointing"],
            sensed["grasp"], gestures, target_cam, T_base_cam[:3, :3].T @ R_base, int(rng.integers(2**31)), timings,
        )
    except BaseException:
        scene.close()
        raise


def target_crop(object_mask: np.ndarray) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` the square crop round the target object used for the crop-scale DTM."""
    vs, us = np.nonzero(object_mask)
    x0, x1, y0, y1 = us.min(), us.max() + 1, vs.min(), vs.max() + 1
    side = max(x1 - x0, y1 - y0) * (1 + 2 * CROP_PADDING)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return (int(np.floor(cx - side / 2)), int(np.floor(cy - side / 2)),
            int(np.ceil(cx + side / 2)), int(np.ceil(cy + side / 2)))


def crop_dtm(part_mask: np.ndarray, object_mask: np.ndarray, point) -> float:
    """DTM of ``point`` (observation px) against the part, in :func:`target_crop`'s frame and diagonal."""
    from pipeline.pointing import crop_with_padding

    box = target_crop(object_mask)
    crop = crop_with_padding(part_mask.astype(np.uint8), box, 0).astype(bool)
    return distance_to_mask(crop, (float(point[0]) - box[0], float(point[1]) - box[1]))


def _outcome_of(result, held_target: bool, part_contact: bool) -> str:
    if result.outcome == "refused":
        return "unreachable"
    if result.outcome == "motion_error":
        return "collision"
    if result.outcome in ("no_contact", "slipped"):
        return result.outcome
    if not held_target or not part_contact:
        return "wrong_part"
    return "success"


def _finger_parts(scene) -> tuple[set[int], set[int]]:
    """Links of the target touched by the left and by the right finger."""
    import pybullet as p

    robot = scene.robot
    out = []
    for link in robot.finger_joints:
        pts = p.getContactPoints(bodyA=robot.body, bodyB=scene.target.body_id, linkIndexA=link,
                                 physicsClientId=scene.client)
        out.append({c[4] for c in pts})
    return out[0], out[1]


def execute(prep: PreparedEpisode, grasp, min_lift: float = 0.10) -> dict:
    """Run ``grasp`` (camera frame; or grasps best first, the first that plans) on the simulated SR3 in a
    fresh copy of the episode's world (:func:`pipeline.eval.scenes.rebuild_scene`, kept as ``prep.executed``
    until the next execution); the scoring facts, ``plan_rank`` the grasp carried out (None: none was)."""
    from pipeline.eval.scenes import rebuild_scene
    from pipeline.robot import sr3
    from pipeline.robot.execute import ExecuteConfig, execute_grasp

    previous, prep.executed = prep.executed, None
    rng = episode_rng(prep.task.name, prep.scene_kind, prep.seed)  # the build's, for a replay
    scene = prep.executed = rebuild_scene(prep.scene, reuse=previous, rng=rng)
    scene.robot.reset(sr3.HOME_Q, scene.robot.geometry.max_width)
    target = scene.target
    result = execute_grasp(scene.robot, scene.robot.gripper, grasp, prep.observation.T_base_cam,
                           ExecuteConfig(min_lift=min_lift), object_height=lambda: float(target.pose()[2, 3]))
    held_target = False
    part_contact = False
    if result.outcome == "success":
        scene.robot.step(int(HOLD_SECONDS / scene.robot.time_step))
        held_target = scene.robot.held_body() == target.body_id
        left, right = _finger_parts(scene)
        link = target.link_of_part[prep.task.part]
        part_contact = link in left and link in right
    return {
        "outcome": _outcome_of(result, held_target, part_contact),
        "lifted": bool(result.outcome == "success" and held_target),
        "part_contact": bool(part_contact),
        "message": result.message,
        "timings": result.timings,
        "plan_rank": None if result.plan is None else result.plan.rank,
    }


# Outcomes in which the arm carried out the grasp (reached it without hitting the scene first).
EXECUTED = ("success", "wrong_part", "slipped", "no_contact")


def _grasp_key(grasp) -> bytes:
    return b"".join(np.asarray(v, dtype=np.float64).tobytes() for v in (grasp.t, grasp.R, grasp.width, grasp.depth,
                                                                        grasp.height))


def score(prep: PreparedEpisode, method: str, decided, min_lift: float = 0.10,
          executions: dict | None = None) -> EpisodeRecord:
    """Execute a method's decision (:class:`pipeline.eval.methods.MethodDecision`) and turn it into an
    :class:`EpisodeRecord`, funnel included (the decision's own stages, then contact, execution, success).

    ``executions``: facts of grasps already executed in this episode, by grasp; a grasp another method
    chose too is not executed again (every execution starts from the same rebuilt world, so its facts
    would be the same). None executes every time (``prep.executed`` is then this grasp's world)."""
    errors = prep.gesture_errors()
    rec = EpisodeRecord(prep.task.name, prep.scene_kind, prep.seed, method, split=prep.task.split,
                        backend=decided.backend, retrieved=list(decided.retrieved), timings=dict(decided.timings),
                        objects=prep.objects,
                        gesture_error_mm={k: None if v != v else round(1000 * v, 2) for k, v in errors.items()})
    funnel = dict(decided.stages)
    if decided.point is not None:
        rec.point = [float(decided.point[0]), float(decided.point[1])]
        rec.dtm = distance_to_mask(prep.part_mask, decided.point)
        rec.dtm_crop = crop_dtm(prep.part_mask, prep.object_mask, decided.point)
        funnel["contact_on_part"] = rec.dtm == 0.0
    else:
        funnel["contact_on_part"] = False
    if decided.grasp is None:
        rec.outcome = decided.outcome or ("error" if decided.error else "no_grasp")
        rec.error = decided.error
    else:
        t = time.perf_counter()
        grasps = [decided.grasp, *decided.alternatives]
        key = b"|".join(map(_grasp_key, grasps)) if executions is not None else None
        if key is not None and key in executions:
            facts = executions[key]
        else:
            facts = execute(prep, grasps, min_lift)
            if key is not None:
                executions[key] = facts
        rec.timings["execute"] = time.perf_counter() - t
        rec.outcome = facts["outcome"]
        rec.lifted = facts["lifted"]
        rec.part_contact = facts["part_contact"]
        rec.plan_rank = facts["plan_rank"]
        rec.success = rec.outcome == "success"
        if facts["message"] and not rec.success:
            rec.error = facts["message"]
    funnel["executed"] = rec.outcome in EXECUTED
    funnel["success"] = rec.success
    rec.funnel = funnel
    return rec


def after_image(prep: PreparedEpisode) -> np.ndarray:
    """``(H, W, 3)`` uint8 the camera's view after the latest execution (before any: the prepared scene)."""
    return (prep.executed or prep.scene).render().rgb


def write_rrd(path: str | Path, prep: PreparedEpisode, record: EpisodeRecord, decided, bank=None) -> Path:
    """One episode and method as a rerun recording: the two gesture frames as the camera saw them, the
    grasp recorder's stages, the intended part, the outcome and the camera's view after the lift."""
    import rerun as rr

    from pipeline.grasp_recording import POINTING_COLOUR, GraspRecorder, RetrievedView, grasp_blueprint
    from pipeline.pointing import crop_with_padding

    layout = grasp_blueprint([(f"gestures/{name}", f"{name} gesture") for name in prep.gestures]
                             + [("episode/after", "after the lift")])
    rec = GraspRecorder(path, application_id="membank_episode", blueprint=layout)
    obs = prep.observation
    rec.observation(obs)
    rec.rec.log("scene/camera/image/intended_part", rr.SegmentationImage(prep.part_mask.astype(np.uint8)))
    for name, g in prep.gestures.items():
        rec.rec.log(f"gestures/{name}/image", rr.Image(g.frame.rgb))
        sensed = getattr(prep, name)
        if sensed.keypoints_2d is not None:
            rec.rec.log(f"gestures/{name}/image/keypoints", rr.Points2D(sensed.keypoints_2d, radii=2.0))
    d = decided.decision
    rec.rec.set_time("stage", sequence=1)
    if prep.pointing.pose is not None:
        rec.hand("pointing", prep.pointing.pose, POINTING_COLOUR)
    if d is not None and d.target_pixel is not None:
        x0, y0, x1, y1 = d.roi_box
        rec.rec.log("scene/camera/image/roi", rr.Boxes2D(array=[x0, y0, x1, y1], array_format=rr.Box2DFormat.XYXY,
                                                         labels="ROI", colors=POINTING_COLOUR))
        rec.rec.log("scene/camera/image/target", rr.Points2D([d.target_pixel], colors=POINTING_COLOUR, radii=5.0))
        rec.rec.log("roi/image", rr.Image(crop_with_padding(obs.color, d.roi_box)))
    if d is not None and d.retrieved_ids and bank is not None:
        from pipeline.decide import memory_for

        ids = d.retrieved_ids[:3]
        entries = memory_for(bank).entries(ids)
        rec.retrieval([RetrievedView(e.triplet_id, float(sc), e.image, e.contact_points, e.category or "")
                       for e, sc in zip(entries, d.image_scores, strict=False)])
    if decided.point is not None:
        pts = d.transferred_points if d is not None and d.transferred_points is not None else [decided.point]
        rec.transfer(np.asarray(pts), d.roi_box if d is not None else None,
                     d.contact_point if d is not None else None)
    rec.rotation(prep.grasp.pose, d.R_h if d is not None else None, d.contact_point if d is not None else None)
    if d is not None and d.candidates:
        rec.candidates(d.candidates)
    dtm = "–" if record.dtm != record.dtm else f"{record.dtm:.3f}"
    summary = (
        f"**{record.method}** on `{record.episode}` ({record.split}): **{record.outcome}**  \n"
        f"lifted {record.lifted}, both fingers on the {prep.task.part}: {record.part_contact}, DTM {dtm}  \n"
        f"retrieved: {', '.join(record.retrieved) or '–'}  \n"
        + (f"error: {record.error}  \n" if record.error else "")
        + (f"notes: {'; '.join(d.notes)}  \n" if d is not None and d.notes else "")
        + "timings: " + ", ".join(f"{k} {v:.2f}s" for k, v in record.timings.items())
    )
    rec.chosen(decided.grasp, summary)
    rec.rec.log("episode/after", rr.Image(after_image(prep)))
    return rec.close()
