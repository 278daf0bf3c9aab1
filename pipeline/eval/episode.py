"""One grasp episode: scene → observation → gestures → decision → simulated SR3 → score.

``prepare_episode(task, scene, seed)`` builds everything a method is judged on, once: the scene, the
observation (with the intended part's mask) and the person's pointing and grasp gestures.
``run_methods(prepared, methods, runtime)`` then runs each method (pipeline variant or baseline) on it: the
decision, the execution, and the score. All methods of an episode see the same scene, gestures and noise,
so their results are paired. Each execution gets a world of its own, rebuilt from the episode's seed and
checked against the prepared one: a PyBullet snapshot restored in the world an earlier method ran in
keeps some of that run's solver state, and a method's outcome then depended on which methods ran before
it (mug.handle/clutter/0: the oracle's grasp left the mug 1 cm elsewhere after the full pipeline ran).

Randomness: one generator per episode, ``numpy.random.default_rng([seed, crc32(task), crc32(scene)])``;
the scene draws from it first, then the gestures. Same (task, scene, seed) → same episode, in any
process and in any order. The grasp candidate sampler is seeded from the episode too.

Scoring (the paper's SR): **success** = the target object is lifted (≥ 10 cm) and held after the lift AND
both fingers touch the intended part. **DTM** = Robo-ABC's distance-to-mask (:mod:`pipeline.metrics`)
of the method's contact point against the intended part's mask in the full observation image (all
methods share the image, so their DTMs are comparable; the paper's target-crop DTM would differ in
scale between methods with and without a pointing ROI).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.metrics import distance_to_mask
from pipeline.sim.episode_record import EpisodeRecord
from pipeline.sim.gestures import GRASP_SHOW_OFFSET, GestureNoise, grasp_gesture, pointing_gesture
from pipeline.sim.tasks import Task, intended_rotation

HOLD_SECONDS = 0.5  # after the lift, the object must still be held this long


def episode_rng(task: str, scene: str, seed: int) -> np.random.Generator:
    """The episode's generator (see the module docstring)."""
    return np.random.default_rng([int(seed), zlib.crc32(task.encode()), zlib.crc32(scene.encode())])


@dataclass(frozen=True)
class EpisodeConfig:
    """Knobs of an episode.

    Attributes:
        noise: gesture noise (defaults justified in :mod:`pipeline.sim.gestures`).
        side: the person's hand.
        min_lift: how far the object must rise to count as lifted, metres.
    """

    noise: GestureNoise = field(default_factory=GestureNoise)
    side: str = "right"
    min_lift: float = 0.10


@dataclass
class PreparedEpisode:
    """Everything the methods of one episode share.

    Attributes:
        task, scene_kind, seed: the episode.
        scene: :class:`pipeline.sim.scenes.Scene` (its PyBullet client is live until :meth:`close`).
        observation: the :class:`pipeline.observation.Observation` the runtime gets.
        part_mask: ``(H, W)`` bool intended part in the observation (scoring only).
        pointing, grasp: the two gestures (:class:`pipeline.observation.HandPose`, camera frame).
        target_cam: ``(3,)`` the point the person meant, camera frame.
        R_intended_cam: ``(3, 3)`` the intended gripper orientation, camera frame.
        candidate_seed: seed for the grasp candidate sampler.
        executed: the world of the latest execution (:func:`execute`), None before the first.
    """

    task: Task
    scene_kind: str
    seed: int
    scene: object
    observation: object
    part_mask: np.ndarray
    pointing: object
    grasp: object
    target_cam: np.ndarray
    R_intended_cam: np.ndarray
    candidate_seed: int
    timings: dict[str, float] = field(default_factory=dict)
    executed: object | None = None

    @property
    def key(self) -> str:
        return f"{self.task.name}/{self.scene_kind}/{self.seed}"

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


def prepare_episode(task: Task, scene_kind: str, seed: int, config: EpisodeConfig | None = None,
                    scene_config=None) -> PreparedEpisode:
    """Build the episode's scene, observation and gestures (see the module docstring)."""
    from pipeline.sim.hand_model import HandModel
    from pipeline.sim.scenes import build_scene

    cfg = config or EpisodeConfig()
    rng = episode_rng(task.name, scene_kind, seed)
    t0 = time.perf_counter()
    scene = build_scene(task, scene_kind, rng, scene_config)
    try:
        t1 = time.perf_counter()
        obs, frame = scene.observe()
        part_mask = scene.part_mask(frame)
        t2 = time.perf_counter()
        K = obs.intrinsics
        T_base_cam = obs.T_base_cam
        pixel = _target_pixel(part_mask, rng)
        target_cam = K.deproject(pixel, float(obs.depth[int(pixel[1]), int(pixel[0])]))
        target_base = T_base_cam[:3, :3] @ target_cam + T_base_cam[:3, 3]
        R_base = intended_rotation(task, scene.part_points(), target_base=target_base,
                                   object_axis_base=scene.target.pose()[:3, 3])
        model = HandModel(size=float(rng.uniform(0.9, 1.1)))
        pointing = pointing_gesture(model, target_base, T_base_cam, K, rng, cfg.noise, side=cfg.side)
        radius = next((g.radius for g in scene.target.model.grasps if g.part == task.part), None)
        grasp = grasp_gesture(model, task.grasp_type, R_base, target_base + np.asarray(GRASP_SHOW_OFFSET),
                              T_base_cam, K, rng, cfg.noise, side=cfg.side, radius=radius)
        timings = {"scene": t1 - t0, "render": t2 - t1, "gestures": time.perf_counter() - t2}
        return PreparedEpisode(
            task, scene_kind, seed, scene, obs, part_mask, pointing, grasp, target_cam,
            T_base_cam[:3, :3].T @ R_base, int(rng.integers(2**31)), timings,
        )
    except BaseException:
        scene.close()
        raise


@dataclass
class MethodDecision:
    """What a method decided: its contact point (observation px), grasp (camera frame) and provenance."""

    point: np.ndarray | None
    grasp: object | None
    retrieved: list[str] = field(default_factory=list)
    backend: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    decision: object | None = None
    error: str | None = None
    outcome: str | None = None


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
    """Run ``grasp`` (camera frame) on the simulated SR3 in a fresh copy of the episode's world
    (:func:`pipeline.sim.scenes.rebuild_scene`, kept as ``prep.executed`` until the next execution); the
    scoring facts."""
    from pipeline.robot import sr3
    from pipeline.robot.execute import ExecuteConfig, execute_grasp
    from pipeline.sim.scenes import rebuild_scene

    if prep.executed is not None:
        prep.executed.close()
        prep.executed = None
    rng = episode_rng(prep.task.name, prep.scene_kind, prep.seed)
    scene = prep.executed = rebuild_scene(prep.scene, rng)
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
    }


def score(prep: PreparedEpisode, method: str, decided: MethodDecision, min_lift: float = 0.10) -> EpisodeRecord:
    """Execute a method's decision and turn it into an :class:`EpisodeRecord`."""
    rec = EpisodeRecord(prep.task.name, prep.scene_kind, prep.seed, method, split=prep.task.split,
                        backend=decided.backend, retrieved=list(decided.retrieved), timings=dict(decided.timings))
    if decided.point is not None:
        rec.point = [float(decided.point[0]), float(decided.point[1])]
        rec.dtm = distance_to_mask(prep.part_mask, decided.point)
    if decided.grasp is None:
        rec.outcome = decided.outcome or ("error" if decided.error else "no_grasp")
        rec.error = decided.error
        return rec
    t = time.perf_counter()
    facts = execute(prep, decided.grasp, min_lift)
    rec.timings["execute"] = time.perf_counter() - t
    rec.outcome = facts["outcome"]
    rec.lifted = facts["lifted"]
    rec.part_contact = facts["part_contact"]
    rec.success = rec.outcome == "success"
    if facts["message"] and not rec.success:
        rec.error = facts["message"]
    return rec


def after_image(prep: PreparedEpisode) -> np.ndarray:
    """``(H, W, 3)`` uint8 the camera's view after the latest execution (before any: the prepared scene)."""
    return (prep.executed or prep.scene).render().rgb


def write_rrd(path: str | Path, prep: PreparedEpisode, record: EpisodeRecord, decided: MethodDecision,
              bank=None) -> Path:
    """One episode and method as a rerun recording: the grasp recorder's stages plus the intended part, the
    outcome and the camera's view after the lift."""
    import rerun as rr

    from pipeline.grasp_recording import POINTING_COLOUR, GraspRecorder, RetrievedView
    from pipeline.pointing import crop_with_padding

    rec = GraspRecorder(path, application_id="membank_episode")
    obs = prep.observation
    rec.observation(obs)
    rec.rec.log("scene/camera/image/intended_part", rr.SegmentationImage(prep.part_mask.astype(np.uint8)))
    d = decided.decision
    rec.rec.set_time("stage", sequence=1)
    rec.hand("pointing", prep.pointing, POINTING_COLOUR)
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
    rec.rotation(prep.grasp, d.R_h if d is not None else None, d.contact_point if d is not None else None)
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


# ------------------------------------------------------------------------------------------- methods


class Runtime:
    """What deciding needs, built once per process: the bank, feature backends, and per-method configs.

    Args:
        bank: path of the affordance memory bank.
        backend: the default feature backend name (None = the runtime's default).
        weights: backend name → local weights path, for model backends.
        candidate_config: overrides of the grasp candidate sampler (a lighter budget than the runtime's
            default keeps an evaluation affordable on a laptop; see :data:`EVAL_CANDIDATES`).
    """

    def __init__(self, bank, backend: str | None = None, weights: dict[str, str] | None = None,
                 candidate_config: dict | None = None, min_lift: float = 0.10) -> None:
        from membank.bank import Bank

        self.bank = Bank.open(bank)
        self.backend = backend
        self.weights = dict(weights or {})
        self.candidate_config = dict(EVAL_CANDIDATES if candidate_config is None else candidate_config)
        self.min_lift = min_lift
        self._categories: dict[str, str] | None = None

    def bank_category(self, category: str) -> str | None:
        """The bank's category name for a synthetic-world category (its HOI4D name), if the bank has it."""
        if self._categories is None:
            from pipeline.sim.catalog import categories

            con = self.bank.connect()
            try:
                present = {r[0] for r in con.execute("SELECT DISTINCT category FROM bank").fetchall()}
            finally:
                con.close()
            # The bank names a category by its HOI4D name, or by its id where the official table has no name.
            self._categories = {}
            for n, c in categories().items():
                for label in (c.hoi4d_name, c.hoi4d_id):
                    if label in present:
                        self._categories[n] = label
                        break
        return self._categories.get(category)

    def decide(self, prep: PreparedEpisode, method) -> MethodDecision:
        """Run ``method`` (a :class:`pipeline.eval.Method`) on the episode's observation and gestures."""
        if method.retrieval == "random":
            return self._random_point(prep)
        if method.retrieval == "oracle":
            return self._oracle(prep)
        return self._pipeline(prep, method)

    def decide_config(self, prep: PreparedEpisode, method):
        """The :class:`pipeline.decide.DecideConfig` of ``method`` on this episode."""
        from pipeline.decide import DecideConfig

        retrieval, category = method.retrieval, None
        if retrieval == "category":
            # RAM's language level: the task names the object, so filter the bank to its category. A category
            # the bank lacks (an unseen one) leaves RAM with image retrieval over the whole bank.
            category = self.bank_category(prep.task.category)
            if category is None:
                retrieval = "image"
        extra = {"fuse": method.fuse} if method.fuse else {}
        return DecideConfig(
            pointing=method.pointing, grasp_gesture=method.grasp_gesture, transfer=method.transfer,
            rotation=method.rotation, generator=method.generator, retrieval=retrieval, category=category,
            backend=method.backend or self.backend or DecideConfig.backend, weights=self.weights,
            tta=method.tta, attention_sigma=ATTENTION_SIGMA,
            candidate_config=self.candidates_config(prep.candidate_seed), **extra,
        )

    def _pipeline(self, prep: PreparedEpisode, method) -> MethodDecision:
        from pipeline.decide import decide
        from pipeline.pointing import PointingError

        cfg = self.decide_config(prep, method)
        pointing = prep.pointing if method.pointing else None
        grasp = prep.grasp if method.grasp_gesture else None
        try:
            d = decide(prep.observation, pointing, grasp, self.bank, cfg)
        except PointingError as exc:
            return MethodDecision(None, None, error=str(exc), outcome="pointing_failed")
        except ValueError as exc:  # no triplet passes the filter, no depth under the contact point
            return MethodDecision(None, None, error=str(exc), outcome="no_grasp")
        return MethodDecision(d.contact_pixel, d.grasp, retrieved=list(d.retrieved_ids[:5]), backend=d.backend,
                              timings=dict(d.timings), decision=d)

    def candidates_config(self, seed: int):
        from dataclasses import replace

        from pipeline.candidates import CandidateConfig

        return replace(CandidateConfig(), seed=seed, **self.candidate_config)

    def _oracle(self, prep: PreparedEpisode) -> MethodDecision:
        """Reference, not a method: the point the person meant and the intended orientation, then the same
        generator and selection as the full pipeline. Its SR is the ceiling the execution side allows."""
        from pipeline.candidates import generate_candidates
        from pipeline.grasp import select_grasp

        t0 = time.perf_counter()
        pixel = prep.observation.intrinsics.project(prep.target_cam)
        cands = generate_candidates(prep.observation, self.candidates_config(prep.candidate_seed),
                                    attention_center=prep.target_cam, attention_sigma=ATTENTION_SIGMA)
        timings = {"candidates": time.perf_counter() - t0}
        if not cands:
            return MethodDecision(pixel, None, backend="none", timings=timings, outcome="no_grasp")
        _, grasp = select_grasp(cands, prep.R_intended_cam, ORACLE_LAMBDA, attention_center=prep.target_cam,
                                attention_sigma=ATTENTION_SIGMA)
        return MethodDecision(pixel, grasp, backend="none", timings=timings)

    def _random_point(self, prep: PreparedEpisode) -> MethodDecision:
        """Baseline: a uniformly random object pixel in the pointed ROI, then the grasp generator around it.

        "Object pixel" = valid depth more than :data:`RANDOM_POINT_MIN_HEIGHT` above the table plane (the
        robot knows its table; without this, most draws land on the table and the baseline is a straw man).
        No gesture: candidates are ranked by score and attention alone.
        """
        from membank.camera import depth_to_points
        from pipeline.candidates import generate_candidates
        from pipeline.grasp import select_grasp
        from pipeline.pointing import PointingError, locate_target

        t0 = time.perf_counter()
        obs = prep.observation
        try:
            pointed = locate_target(prep.pointing, obs)
        except PointingError as exc:
            return MethodDecision(None, None, error=str(exc), outcome="pointing_failed")
        x0, y0, x1, y1 = pointed.roi_box
        h, w = obs.depth.shape
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        pts = depth_to_points(obs.depth, obs.intrinsics)[y0:y1, x0:x1]
        T = obs.T_base_cam
        height = pts @ T[2, :3] + T[2, 3]
        ok = (obs.depth[y0:y1, x0:x1] > 0) & (height > RANDOM_POINT_MIN_HEIGHT)
        vs, us = np.nonzero(ok)
        if len(us) == 0:
            return MethodDecision(None, None, error="no object pixel in the pointed region", outcome="no_grasp")
        rng = np.random.default_rng([prep.candidate_seed, 1])
        i = int(rng.integers(len(us)))
        pixel = np.array([us[i] + x0, vs[i] + y0], dtype=np.float64)
        point = pts[vs[i], us[i]]
        t1 = time.perf_counter()
        cands = generate_candidates(obs, self.candidates_config(prep.candidate_seed), attention_center=point,
                                    attention_sigma=ATTENTION_SIGMA)
        timings = {"pointing": t1 - t0, "candidates": time.perf_counter() - t1}
        if not cands:
            return MethodDecision(pixel, None, backend="none", timings=timings, outcome="no_grasp")
        _, grasp = select_grasp(cands, None, 0.0, attention_center=point, attention_sigma=ATTENTION_SIGMA)
        return MethodDecision(pixel, grasp, backend="none", timings=timings)


RANDOM_POINT_MIN_HEIGHT = 0.005
ATTENTION_SIGMA = 0.03
ORACLE_LAMBDA = 1.0

# The grasp sampler budget of the evaluation: about a tenth of the runtime default's work per call, which
# kept oracle success on 5 cluttered tasks (4/5 vs 3/5 with the default budget) at a quarter of the time.
EVAL_CANDIDATES = {"num_seeds": 24, "approach_azimuths": 4, "num_angles": 6, "depths": (0.015, 0.03)}


def run_methods(prep: PreparedEpisode, methods, runtime: Runtime, rrd: str | Path | None = None) -> list[EpisodeRecord]:
    """Every method on one prepared episode, in order; a failing method is recorded and the others go on."""
    records = []
    for method in methods:
        t = time.perf_counter()
        try:
            decided = runtime.decide(prep, method)
        except Exception as exc:  # one method's failure must not cost the episode's other methods
            decided = MethodDecision(None, None, error=f"{type(exc).__name__}: {exc}")
        decided.timings.setdefault("decide", time.perf_counter() - t)
        rec = score(prep, method.name, decided, runtime.min_lift)
        rec.timings.update({f"prepare_{k}": v for k, v in prep.timings.items()})
        records.append(rec)
        if rrd is not None:
            path = Path(rrd)
            if len(methods) > 1:
                path = path.with_name(f"{path.stem}.{method.name.replace(':', '_')}{path.suffix or '.rrd'}")
            path.parent.mkdir(parents=True, exist_ok=True)
            write_rrd(path, prep, rec, decided, runtime.bank)
    return records


def run_episode(bank, task: str, scene: str, seed: int, methods, backend: str | None = None,
                weights: dict[str, str] | None = None, rrd: str | Path | None = None,
                config: EpisodeConfig | None = None, tasks_csv=None) -> list[EpisodeRecord]:
    """``membank episode``: prepare one episode, run ``methods`` on it, optionally write rerun recordings."""
    from pipeline.sim.tasks import TASKS_CSV, load_tasks

    table = load_tasks(tasks_csv or TASKS_CSV)
    if task not in table:
        raise ValueError(f"unknown task {task!r}; known: {', '.join(table)}")
    runtime = Runtime(bank, backend, weights)
    prep = prepare_episode(table[task], scene, seed, config)
    try:
        return run_methods(prep, methods, runtime, rrd)
    finally:
        prep.close()
