"""The job behind ``membank grasp``: capture files → gestures → :func:`pipeline.decide.decide` → grasp.json (+ .rrd).

Output (``grasp.json``)::

    grasp          the chosen grasp, camera frame, GraspNet convention: t, R (columns approach, closing,
                   approach × closing), width, depth, height, score; ``graspnet_array`` (graspnetAPI's
                   17 floats); ``tool_pose`` (4×4, z = approach, y = closing, at the fingertip centre);
                   ``*_base`` versions when the camera pose is known
    pointing       u*, p*, the ray (origin, direction), inlier mask, ROI box
    retrieved      the retrieved triplets (id, score, clip, category, hand side), best first
    transferred_points   contact points on the target, full-image pixels; contact_point (3,) camera frame
    transfer_radius      metres from p* the transfer was kept within (null: the whole pointed object)
    R_h            the gripper orientation the grasp gesture asks for (3×3, camera frame)
    candidates     how many grasp candidates were scored (0 for a direct grasp)
    alternatives   the other candidates' ``graspnet_array`` in selection order, best first: what
                   ``membank robot execute`` plans when the arm cannot carry out the chosen grasp
    timings        seconds per stage
    hands          the pointing and grasp hands used, each a keypoints-file record (feed it back with
                   ``--pointing`` / ``--gesture`` after saving it as ``{"hands": [record]}``)
    inputs         the files used
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from membank.camera import Intrinsics
from pipeline.capture import load_color, load_depth, load_observation
from pipeline.grasp import Grasp
from pipeline.hands.keypoints_file import hand_to_record
from pipeline.observation import HandPose, Observation

OUTPUT_VERSION = 1


@dataclass
class GraspRunOptions:
    """The arguments of ``membank grasp`` (see its ``--help``)."""

    bank: Path
    color: Path
    depth: Path
    intrinsics: Path
    pointing: Path
    gesture: Path
    pointing_depth: Path | None = None
    gesture_depth: Path | None = None
    depth_scale: float | None = None
    T_base_cam: Path | None = None
    detector: str = "mediapipe"
    hand_side: str | None = None
    backend: str | None = None
    candidates: bool | None = None
    top_k: int | None = None
    retrieval: str | None = None
    category: str | None = None
    where: str | None = None
    weights: list[tuple[str, str]] | None = None
    device: str | None = None
    roi_size: int | None = None
    epsilon: float = 0.01
    finger_axis: bool = True
    out: Path = Path("grasp.json")
    rerun: argparse.Namespace | None = None  # where to send the recording (membank.rerun_cli); None: nowhere
    # DecideConfig fields set on the command line beyond those above (--transfer-radius).
    decide_overrides: dict[str, object] = field(default_factory=dict)


class GestureInputs:
    """Turns a gesture argument (keypoints file or image) into one :class:`HandPose` in the scene camera.

    The image detector is created on first use and shared by both gestures.
    """

    def __init__(self, scene: Observation, detector: str, depth_scale: float | None, side: str | None,
                 finger_axis: bool = True) -> None:
        self.scene = scene
        self.finger_axis = finger_axis
        self.detector_name = detector
        self.depth_scale = depth_scale
        self.side = side
        self._detector = None

    def hand(self, path: Path, depth: Path | None, role: str) -> HandPose:
        """The best-scored hand (of ``self.side`` if given) in ``path``; ValueError naming the file otherwise.
        A pointing hand's index finger is placed on its axis in the frame's depth
        (:func:`pipeline.hands.finger.refine_pointing_hand`) unless ``finger_axis`` is off or the hand is a
        keypoints file without a depth of its own."""
        from pipeline.hands import KeypointsFileDetector, is_keypoints_file, make_detector

        obs = self._observation(path, depth)
        if is_keypoints_file(path):
            hands = KeypointsFileDetector(path).detect(obs)
        else:
            if self._detector is None:
                self._detector = make_detector(self.detector_name)
            hands = self._detector.detect(obs)
        if self.side is not None:
            hands = [h for h in hands if h.side == self.side]
        if not hands:
            which = f"{self.side} hand" if self.side else "hand"
            raise ValueError(f"{path}: no {which} found for the {role} gesture")
        best = max(hands, key=lambda h: h.score)
        # A keypoints file without a depth of its own need not have been taken with the scene capture, whose
        # depth then does not show the finger: its keypoints are used as they are.
        if role != "pointing" or not self.finger_axis or (depth is None and is_keypoints_file(path)):
            return best
        from pipeline.hands.finger import refine_pointing_hand

        # With its own depth frame the pointing hand stands out against the scene frame (a static camera).
        background = self.scene.depth if depth is not None else None
        return refine_pointing_hand(best, obs.depth, obs.intrinsics, background)

    def _observation(self, path: Path, depth: Path | None) -> Observation:
        from pipeline.hands import is_keypoints_file

        scene = self.scene
        color = scene.color if is_keypoints_file(path) else load_color(path)
        d = scene.depth if depth is None else load_depth(depth, self.depth_scale)
        if color.shape[:2] != scene.color.shape[:2] or d.shape != scene.depth.shape:
            raise ValueError(
                f"{path}: the gesture image and its depth must be the scene camera's size "
                f"{scene.intrinsics.width}×{scene.intrinsics.height} (the same static camera)"
            )
        return Observation(color=color, depth=d, intrinsics=scene.intrinsics)


def run_grasp(options: GraspRunOptions) -> str:
    """Run the whole ``membank grasp`` job; returns a one-line summary. Raises ValueError on bad input.

    Nothing is written unless the decision succeeds; ``--out`` is replaced atomically.
    """
    from membank.bank import Bank
    from pipeline.decide import decide

    timings: dict[str, float] = {}
    start = time.perf_counter()
    obs = load_observation(options.color, options.depth, options.intrinsics, options.depth_scale, options.T_base_cam)
    bank = Bank.open(options.bank)
    timings["load"] = time.perf_counter() - start

    start = time.perf_counter()
    gestures = GestureInputs(obs, options.detector, options.depth_scale, options.hand_side, options.finger_axis)
    pointing = gestures.hand(options.pointing, options.pointing_depth, "pointing")
    grasp_hand = gestures.hand(options.gesture, options.gesture_depth, "grasp")
    timings["hands"] = time.perf_counter() - start

    config = decide_config(options)
    decision = decide(obs, pointing, grasp_hand, bank, config)
    pointed = decision.pointed
    timings.update(decision.timings)
    report = decision_report(decision, pointed, obs, bank, config, options, timings)
    report["hands"] = {"pointing": hand_to_record(pointing), "grasp": hand_to_record(grasp_hand)}
    _write_json(options.out, report)
    saved = None
    if options.rerun is not None:  # after grasp.json: with --serve this returns only on Ctrl-C
        saved = record_decision(options.rerun, obs, pointing, grasp_hand, pointed, decision, bank, config, report)
    g = decision.grasp
    if g is None:
        return f"no grasp found ({'; '.join(decision.notes)}); wrote {options.out}"
    extra = f" and {saved}" if saved else ""
    return (
        f"grasp at ({', '.join(f'{v:.3f}' for v in g.t)}) m camera frame, width {g.width:.3f} m, from "
        f"{len(decision.retrieved_ids)} retrieved triplet(s) [{decision.backend}] in "
        f"{sum(timings.values()):.2f} s; wrote {options.out}{extra}"
    )


def decide_config(options: GraspRunOptions):
    """The :class:`pipeline.decide.DecideConfig` the command-line options ask for (runtime defaults otherwise)."""
    from pipeline.decide import DecideConfig
    from pipeline.pointing import PointingConfig

    kw: dict = {"pointing_config": PointingConfig(roi_size=options.roi_size, epsilon=options.epsilon)}
    if options.backend is not None:
        kw["backend"] = options.backend
    if options.candidates is not None:
        kw["generator"] = options.candidates
    if options.top_k is not None:
        kw["top_k"] = options.top_k
    if options.retrieval is not None:
        kw["retrieval"] = options.retrieval
    if options.category is not None:
        kw["category"] = options.category
    if options.where is not None:
        kw["where"] = options.where
    if options.weights:
        kw["weights"] = dict(options.weights)
    if options.device is not None:
        kw["device"] = options.device
    return DecideConfig(**{**kw, **options.decide_overrides})


def decision_report(decision, pointed, obs: Observation, bank, config, options: GraspRunOptions,
                    timings: dict[str, float]) -> dict:
    """The JSON document ``membank grasp`` writes (see the module docstring)."""
    return {
        "version": OUTPUT_VERSION,
        "grasp": None if decision.grasp is None else grasp_record(decision.grasp, obs.T_base_cam),
        "pointing": pointing_record(pointed),
        "roi_box": [int(v) for v in decision.roi_box],
        "retrieved": retrieved_records(decision, bank, config),
        "source_id": decision.source_id,
        "source_points": _list(decision.source_points),
        "transferred_points": _list(decision.transferred_points),
        "transfer_radius": config.transfer_radius,
        "transfer_confidence": _list(decision.transfer_confidence),
        "contact_pixel": _list(decision.contact_pixel),
        "contact_point": _list(decision.contact_point),
        "R_h": _list(decision.R_h),
        "closing": _list(decision.closing),
        "candidates": len(decision.candidates),
        "chosen_index": decision.chosen_index,
        "alternatives": [g.to_graspnet_array().tolist() for g in decision.alternatives],
        "timings": timings,
        "backend": decision.backend,
        "notes": list(decision.notes),
        "T_base_cam": _list(obs.T_base_cam),
        "inputs": {k: None if v is None else str(v) for k, v in (
            ("bank", options.bank), ("color", options.color), ("depth", options.depth),
            ("intrinsics", options.intrinsics), ("pointing", options.pointing), ("gesture", options.gesture),
            ("T_base_cam", options.T_base_cam))},
    }


def retrieved_records(decision, bank, config) -> list[dict]:
    """The retrieved triplets, best first, with their scores and where they come from."""
    ids = list(decision.retrieved_ids)
    if not ids:
        return []
    table = bank.select(["triplet_id", "source", "clip", "category", "task", "hand_side", "contact_frame"], ids=ids)
    meta = {row["triplet_id"]: row for row in table.to_pylist()}
    out = []
    for rank, tid in enumerate(ids):
        rec = {"rank": rank, "triplet_id": tid, "image_score": float(decision.image_scores[rank])}
        if decision.gesture_scores is not None:
            rec["gesture_score"] = float(decision.gesture_scores[rank])
        rec.update({k: v for k, v in meta.get(tid, {}).items() if k != "triplet_id"})
        out.append(rec)
    return out


def record_decision(sink: argparse.Namespace, obs: Observation, pointing: HandPose, grasp_hand: HandPose, pointed,
                    decision, bank, config, report: dict) -> Path | None:
    """Send the rerun recording of every stage where ``sink`` says (see :mod:`pipeline.grasp_recording`);
    the ``.rrd`` file it was saved to, if any."""
    from pipeline.decide import memory_for
    from pipeline.grasp_recording import GraspRecorder, RetrievedView

    rec = GraspRecorder(sink)
    rec.observation(obs)
    rec.pointing(pointing, pointed, obs)
    views = []
    if decision.retrieved_ids:
        memory = memory_for(bank, config.where, config.mirror)
        entries = memory.entries(decision.retrieved_ids)
        for item, entry in zip(report["retrieved"], entries, strict=True):
            label = f"{item.get('category', '')} ({item.get('hand_side', '')} hand)"
            views.append(RetrievedView(entry.triplet_id, item["image_score"], entry.image, entry.contact_points, label))
    rec.retrieval(views)
    points = decision.transferred_points if decision.transferred_points is not None else np.zeros((0, 2))
    rec.transfer(points, decision.roi_box, decision.contact_point)
    rec.rotation(grasp_hand, decision.R_h, decision.contact_point)
    rec.candidates(decision.candidates)
    rec.chosen(decision.grasp, summary_markdown(report))
    return rec.close()


def summary_markdown(report: dict) -> str:
    """A short markdown summary of a report: grasp, retrieval, timings, notes."""
    lines = ["# membank grasp", ""]
    g = report["grasp"]
    if g is not None:
        lines.append(f"**grasp** t = ({', '.join(f'{v:.3f}' for v in g['t'])}) m, width {g['width']:.3f} m, "
                     f"score {g['score']:.3f}; {report['candidates']} candidates")
    else:
        lines.append("**no grasp**")
    lines += ["", "| rank | triplet | image | gesture | category |", "|---|---|---|---|---|"]
    for r in report["retrieved"]:
        gs = f"{r['gesture_score']:.3f}" if "gesture_score" in r else "–"
        tid, cat = r["triplet_id"], r.get("category", "")
        lines.append(f"| {r['rank'] + 1} | `{tid}` | {r['image_score']:.3f} | {gs} | {cat} |")
    lines += ["", "| stage | seconds |", "|---|---|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in report["timings"].items()]
    if report["notes"]:
        lines += ["", *[f"- {n}" for n in report["notes"]]]
    return "\n".join(lines)


def _list(a) -> list | None:
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def grasp_record(grasp: Grasp, T_base_cam: np.ndarray | None) -> dict:
    """JSON form of a camera-frame grasp (+ base-frame poses when ``T_base_cam`` is given)."""
    rec = {
        "frame": "camera",
        "convention": "graspnet: R columns = approach, closing, approach × closing; t = grasp centre",
        "t": grasp.t.tolist(),
        "R": grasp.R.tolist(),
        "width": grasp.width,
        "depth": grasp.depth,
        "height": grasp.height,
        "score": grasp.score,
        "graspnet_array": grasp.to_graspnet_array().tolist(),
        "tool_pose": grasp.tool_pose().tolist(),
    }
    if T_base_cam is not None:
        base = grasp.transformed(T_base_cam)
        rec["t_base"] = base.t.tolist()
        rec["R_base"] = base.R.tolist()
        rec["tool_pose_base"] = base.tool_pose().tolist()
    return rec


def pointing_record(result) -> dict:
    return {
        "pixel": np.asarray(result.pixel).tolist(),
        "point": np.asarray(result.point).tolist(),
        "origin": np.asarray(result.origin).tolist(),
        "direction": np.asarray(result.direction).tolist(),
        "inliers": np.asarray(result.inliers).tolist(),
        "roi_box": [int(v) for v in result.roi_box],
        "roi_intrinsics": _intrinsics_record(result.roi_intrinsics),
    }


def _intrinsics_record(K: Intrinsics) -> dict:
    return {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width, "height": K.height}


def _write_json(path: Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)
