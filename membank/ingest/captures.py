"""Your own demonstrations into the bank: capture folders from a static RGB-D camera → affordance triplets.

A capture is one folder (anywhere under the folder given to ``membank ingest captures``), two frames of one
still camera, the object not moved between them::

    object.png                     colour of the object alone (8-bit RGB), the crop's source frame
    object_depth.png | .npy        its depth: 16-bit PNG in millimetres, or float metres .npy
    grasp.png                      the same view with the hand grasping the object
    grasp_depth.png | .npy         its depth
    intrinsics.json | .npy | .txt  fx, fy, cx, cy (or a 3×3 "K"), or a 3×3 matrix (membank.rgbd_files)
    meta.json                      optional: {"category", "part", "task", "event", "hand_side", "camera",
                                   "depth_scale"} (sensor units per metre of integer depth; default 1000)
    keypoints.json                 optional: the grasping hand's 21 joints, 2-D px or 3-D m (camera frame),
                                   membank.hand order, in the keypoints-file format (membank.keypoints_file)
    object_mask.png                optional: the object in object.png (nonzero = object)

Mining follows the HOI4D route (:mod:`membank.ingest.contact`), on two frames instead of a video:

1. **Hand** at the grasp frame: ``keypoints.json`` if the capture has one, else the ``--hands`` backend
   (:mod:`membank.hand_backends`) on ``grasp.png``; ``meta.json``'s ``hand_side`` picks among several.
2. **Hand mask**: what the camera sees nearer in ``grasp_depth`` than in ``object_depth`` by more than
   ``hand_depth_margin`` (the camera and the object stay put, so only the hand and arm moved in), kept
   inside the keypoints' box padded as HOI4D's palette masks are (:func:`contact.hand_mask_of`).
3. **Object mask** at the object-alone frame: ``object_mask.png``, else the runtime's segmentation
   (:func:`membank.segment.mask_in_front_of_plane`: in front of the plane fitted to the border of a window
   ``object_extent`` wide at the grasp, within half that in depth of the hand, the connected part at the
   pixel the hand hid nearest its thumb and index tips at the hand's depth).
4. **Joints**: ``keypoints_3d`` as given, else the 2-D joints lifted with the grasp depth
   (:func:`membank.ingest.lifting.lift_keypoints`, bounded by the object mask); gesture =
   :func:`membank.hand.canonicalize`.
5. **Contact points** on the unoccluded object (the object-alone frame) near the grasping skeleton
   (:func:`contact.touching_surface`, :func:`contact.surface_contact_points`; one camera, so nothing is
   carried), snapped to the object mask; then the square crop (:func:`contact.object_crop`).

Frame indices in the row: ``source_frame`` 0 = object.png, ``contact_frame`` 1 = grasp.png.
"""

from __future__ import annotations

import functools
import json
import os
import time
import traceback
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from membank import hand, schema
from membank.camera import Intrinsics, valid_depth_mask
from membank.hand_backends import DetectedHand, load_hand_backend
from membank.ingest import contact, jobs
from membank.ingest.contact import MiningOptions, StageError, stage
from membank.ingest.engines import Engine
from membank.ingest.jobs import RunSummary
from membank.ingest.lifting import lift_keypoints
from membank.ingest.results import ClipResult
from membank.keypoints_file import read_keypoints_file
from membank.rgbd_files import CaptureError, load_color, load_depth, load_intrinsics
from membank.segment import mask_in_front_of_plane

OBJECT_COLOR = "object.png"
OBJECT_DEPTH = ("object_depth.png", "object_depth.npy")
GRASP_COLOR = "grasp.png"
GRASP_DEPTH = ("grasp_depth.png", "grasp_depth.npy")
INTRINSICS = ("intrinsics.json", "intrinsics.npy", "intrinsics.txt")
META = "meta.json"
KEYPOINTS = "keypoints.json"
OBJECT_MASK = "object_mask.png"
README = "README.txt"
# Any of these makes a folder a capture (so an incomplete one becomes a failure record, not invisible).
CAPTURE_FILES = (OBJECT_COLOR, GRASP_COLOR, *OBJECT_DEPTH, *GRASP_DEPTH, META, KEYPOINTS)
SOURCE = "capture"
OBJECT_FRAME, GRASP_FRAME = 0, 1
KEYPOINTS_FILE_BACKEND = "keypoints-file"  # --hands value: keypoints.json only, no detector


@dataclass(frozen=True)
class CaptureMeta:
    """``meta.json``: labels of the triplet ('' = unknown) and the depth unit of integer depth images."""

    category: str = ""
    part: str = ""
    task: str = ""
    event: str = "Grasp"
    hand_side: hand.HandSide | None = None
    camera: str = ""
    depth_scale: float | None = None

    @classmethod
    def read(cls, path: Path) -> CaptureMeta:
        """From ``path`` (absent: all defaults); ValueError naming the file for bad JSON or unknown keys."""
        if not path.is_file():
            return cls()
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not JSON ({exc})") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: must be a JSON object")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{path}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        values = {k: v for k, v in data.items() if v not in (None, "")}  # a template's blanks are unknowns
        if values.get("hand_side", "right") not in hand.HAND_SIDES:
            raise ValueError(f"{path}: hand_side must be 'right' or 'left', got {values['hand_side']!r}")
        return cls(**values)


@dataclass(frozen=True)
class CaptureOptions:
    """Options of one capture ingest run (picklable; shipped to workers)."""

    run_id: str
    mining: MiningOptions = field(default_factory=MiningOptions)
    hands: str = "mediapipe"  # backend for captures without keypoints.json; KEYPOINTS_FILE_BACKEND = none
    hand_depth_margin: float = 0.008  # m: a grasp-frame pixel this much nearer than the object frame is hand
    object_extent: float = 0.4  # m: side of the window the object is segmented in, at the grasp's depth
    source: str = SOURCE


@dataclass(frozen=True)
class CaptureSpec:
    """One capture: its name in the bank's ``clip`` column (path under the root) and its folder."""

    clip: str
    folder: str


@dataclass
class Capture:
    """The two frames of a capture, read and checked: ``(H, W, 3)`` uint8 RGB, ``(H, W)`` float32 metres."""

    object_rgb: np.ndarray
    object_depth: np.ndarray
    grasp_rgb: np.ndarray
    grasp_depth: np.ndarray
    intrinsics: Intrinsics
    meta: CaptureMeta
    keypoints: Path | None  # keypoints.json, when the capture has one
    object_mask: np.ndarray | None  # (H, W) bool, when the capture has one


def find_captures(root: Path) -> list[CaptureSpec]:
    """Every capture folder under ``root`` (itself included), sorted; names relative to ``root``."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder")
    folders = {p.parent for name in CAPTURE_FILES for p in root.rglob(name)}
    return [CaptureSpec(_name(root, f), str(f)) for f in sorted(folders)]


def _name(root: Path, folder: Path) -> str:
    rel = folder.relative_to(root).as_posix()
    return root.resolve().name if rel == "." else rel


def read_capture(folder: Path) -> Capture:
    """Read and check one capture folder; :class:`StageError` 'open' naming the file and the problem."""
    with stage("open"):
        meta = CaptureMeta.read(folder / META)
        object_rgb = load_color(folder / OBJECT_COLOR)
        grasp_rgb = load_color(folder / GRASP_COLOR)
        object_depth = load_depth(_one_of(folder, OBJECT_DEPTH, "depth of " + OBJECT_COLOR), meta.depth_scale)
        grasp_depth = load_depth(_one_of(folder, GRASP_DEPTH, "depth of " + GRASP_COLOR), meta.depth_scale)
        sizes = {OBJECT_COLOR: object_rgb.shape[:2], GRASP_COLOR: grasp_rgb.shape[:2],
                 "object depth": object_depth.shape, "grasp depth": grasp_depth.shape}
        mask = None
        if (folder / OBJECT_MASK).is_file():
            mask = _read_mask(folder / OBJECT_MASK)
            sizes[OBJECT_MASK] = mask.shape
        if len(set(sizes.values())) > 1:
            listed = ", ".join(f"{k} {w}x{h}" for k, (h, w) in sizes.items())
            raise CaptureError(f"{folder}: mismatched sizes: {listed}; every image of a capture must be the same "
                               "size (depth registered to colour)")
        for name, depth in (("object", object_depth), ("grasp", grasp_depth)):
            if not valid_depth_mask(depth).any():
                raise CaptureError(f"{folder}: the {name} depth has no readings (all zero)")
        h, w = object_depth.shape
        K = load_intrinsics(_one_of(folder, INTRINSICS, "intrinsics"), w, h)
    keypoints = folder / KEYPOINTS
    return Capture(object_rgb, object_depth, grasp_rgb, grasp_depth, K, meta,
                   keypoints if keypoints.is_file() else None, mask)


def _one_of(folder: Path, names: tuple[str, ...], what: str) -> Path:
    for name in names:
        if (folder / name).is_file():
            return folder / name
    raise CaptureError(f"{folder}: {what} missing: none of {', '.join(names)}")


def _read_mask(path: Path) -> np.ndarray:
    import cv2

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise CaptureError(f"{path}: cannot decode the object mask")
    mask = (raw if raw.ndim == 2 else raw[..., :3].max(axis=2)) > 0
    if not mask.any():
        raise CaptureError(f"{path}: the object mask is empty")
    return mask


@functools.cache
def _backend(name: str):
    """One backend instance per worker process (detectors load models once)."""
    return load_hand_backend(name)


def grasping_hand(capture: Capture, folder: Path, backend: str) -> tuple[DetectedHand, np.ndarray | None]:
    """The grasping hand and its ``(21, 3)`` m camera-frame joints when ``keypoints.json`` gives them (else
    None: they are lifted). :class:`StageError` 'hand' when no hand is found."""
    with stage("hand"):
        if capture.keypoints is not None:
            hands = [_file_hand(rec, capture.intrinsics, capture.keypoints, i)
                     for i, rec in enumerate(read_keypoints_file(capture.keypoints))]
        elif backend == KEYPOINTS_FILE_BACKEND:
            raise StageError("hand", f"{folder}: no hand found: no {KEYPOINTS} (and --hands {backend} runs no "
                                     "detector)")
        else:
            hands = [(h, None) for h in _backend(backend).detect(capture.grasp_rgb, capture.grasp_depth,
                                                                 capture.intrinsics)]
        side = capture.meta.hand_side
        found = [h for h in hands if side is None or h[0].side == side]
        if not found:
            where = capture.keypoints or f"{folder / GRASP_COLOR} (hand backend {backend})"
            which = f"{side} hand" if side else "hand"
            raise StageError("hand", f"no {which} found in {where}")
        return max(found, key=lambda h: h[0].score)


def _file_hand(record: dict, K: Intrinsics, path: Path, i: int) -> tuple[DetectedHand, np.ndarray | None]:
    if record.get("format", "keypoints") != "keypoints":
        raise ValueError(f"{path}: hand {i}: format {record['format']!r} is not read here; give keypoints_2d or "
                         "keypoints_3d")
    k3 = np.asarray(record["keypoints_3d"], float) if "keypoints_3d" in record else None
    if k3 is not None and (k3[:, 2] <= 0).any():
        raise ValueError(f"{path}: hand {i}: keypoints_3d must be in front of the camera (z > 0, metres)")
    k2 = np.asarray(record["keypoints_2d"], float) if "keypoints_2d" in record else K.project(k3)
    return DetectedHand(record["side"], k2, float(record.get("score", 1.0))), k3


def hand_mask(capture: Capture, kps2d: np.ndarray, options: CaptureOptions) -> np.ndarray:
    """``(H, W)`` bool: the hand at the grasp frame (step 2 of the module docstring)."""
    seen = valid_depth_mask(capture.grasp_depth)
    before = valid_depth_mask(capture.object_depth)
    nearer = seen & (~before | (capture.grasp_depth < capture.object_depth - options.hand_depth_margin))
    return contact.hand_mask_of(nearer.view(np.uint8), 1, kps2d, options.mining.hand_box_pad)


def object_mask(capture: Capture, kps2d: np.ndarray, hand_px: np.ndarray, options: CaptureOptions) -> np.ndarray:
    """``(H, W)`` bool: the object at the object-alone frame (step 3 of the module docstring); ``hand_px`` is
    :func:`hand_mask`, whose depth at the joints scales the window and picks the seed."""
    if capture.object_mask is not None:
        return capture.object_mask
    depth, K = capture.object_depth, capture.intrinsics
    seed = kps2d[[hand.THUMB_TIP, hand.INDEX_TIP]].mean(axis=0)
    # the hand's depth where its joints are (the mask also holds the forearm, nearer the camera)
    px = np.clip(np.rint(kps2d).astype(int), 0, [K.width - 1, K.height - 1])
    at = capture.grasp_depth[px[:, 1], px[:, 0]]
    at = at[hand_px[px[:, 1], px[:, 0]] & (at > 0)]
    z = float(np.median(at)) if at.size else float(np.median(depth[valid_depth_mask(depth)]))
    # The seed: of what the hand hid, the pixel nearest the fingertips at the hand's depth (the held object;
    # the pixel between the fingertips of a hook shows the wall behind it).
    behind = hand_px & valid_depth_mask(depth) & (np.abs(depth - z) < options.object_extent / 8)
    if behind.any():
        vs, us = np.nonzero(behind)
        i = int(np.argmin((us - seed[0]) ** 2 + (vs - seed[1]) ** 2))
        seed = np.array([us[i], vs[i]], float)
    u, v = np.clip(np.rint(seed).astype(int), 0, [K.width - 1, K.height - 1])
    half = int(round(options.object_extent * K.fx / z / 2))
    x0, y0 = max(u - half, 0), max(v - half, 0)
    x1, y1 = min(u + half + 1, K.width), min(v + half + 1, K.height)
    crop = depth[y0:y1, x0:x1].astype(np.float64)
    # A wall beyond the table's edge is "in front of" the table's plane; no object reaches that far back.
    window = mask_in_front_of_plane(crop, seed - [x0, y0], np.abs(crop - z) < options.object_extent / 2)
    if window is None:
        raise ValueError(f"cannot segment the object in the object depth around ({u}, {v}) (too few readings); "
                         f"give {OBJECT_MASK}")
    mask = np.zeros((K.height, K.width), bool)
    mask[y0:y1, x0:x1] = window
    return mask


def mine_capture(spec: CaptureSpec, options: CaptureOptions) -> dict:
    """The triplet row of one capture; :class:`StageError` naming the stage and the file when it cannot be mined."""
    folder = Path(spec.folder)
    cap = read_capture(folder)
    detected, given_3d = grasping_hand(cap, folder, options.hands)
    side, kps2d, K, opt = detected.side, detected.keypoints_2d, cap.intrinsics, options.mining
    with stage("hand"):
        hand_px = hand_mask(cap, kps2d, options)
        if given_3d is None and not hand_px.any():
            raise StageError("hand", f"{folder}: no hand found: nothing in {GRASP_COLOR}'s depth is nearer than the "
                                     "object-alone frame's around the keypoints (same still camera for both?)")
    with stage("object"):
        obj = object_mask(cap, kps2d, hand_px, options)
    with stage("lift"):
        if given_3d is None:
            joints = lift_keypoints(kps2d, cap.grasp_depth, hand_px, K, opt.lift, side, obj & ~hand_px)
        else:
            joints = given_3d
        gesture = hand.canonicalize(joints, side)
    with stage("contact"):
        surface = contact.touching_surface(obj, cap.object_depth, K, joints, opt)
        if not surface.any():
            raise StageError("contact", f"{folder}: hand not touching the object: no object pixel of "
                                        f"{OBJECT_COLOR} within {opt.contact_distance * 1000:.0f} mm of the "
                                        "hand's bones")
        uv = contact.snap_to_mask(contact.surface_contact_points(surface, cap.object_depth, K, joints, opt), obj)
    with stage("crop"):
        crop = contact.object_crop(cap.object_rgb, obj, uv, opt)
    meta = cap.meta
    return {
        "triplet_id": schema.triplet_id(options.source, spec.clip, GRASP_FRAME, side),
        "source": options.source,
        "clip": spec.clip,
        "category": meta.category,
        "category_id": "",  # HOI4D's ids; a capture's category and task are their names alone
        "task": meta.task,
        "task_id": "",
        "event": meta.event,
        "hand_side": side,
        "contact_frame": GRASP_FRAME,
        "source_frame": OBJECT_FRAME,
        "keypoints_2d": kps2d.astype(np.float32),
        "keypoints_3d": joints.astype(np.float32),
        "gesture": gesture,
        **crop.columns(),
        "intrinsics": K.matrix,
        "frame_width": K.width,
        "frame_height": K.height,
        "camera": meta.camera,
        "part": meta.part,
        "keypoints_3d_source": "depth" if given_3d is None else "file",
        "run_id": options.run_id,
    }


def process_capture(spec: CaptureSpec, options: CaptureOptions) -> ClipResult:
    """Mine one capture; every error becomes ``failure = {clip, stage, error}`` (as
    :func:`membank.ingest.clip_task.process_clip`). Pure: reads files, writes none."""
    t0 = time.perf_counter()
    try:
        row = mine_capture(spec, options)
        try:
            table = schema.rows_to_table([row])
        except ValueError as exc:
            raise StageError("validate", str(exc)) from exc
        return ClipResult(spec.clip, table, None, [], time.perf_counter() - t0, 0.0)
    except StageError as exc:
        failure = {"clip": spec.clip, "stage": exc.stage, "error": exc.message}
    except Exception as exc:  # a bug or an unforeseen file problem must not stop the job
        failure = {"clip": spec.clip, "stage": "internal", "error": f"{type(exc).__name__}: {exc}",
                   "traceback": traceback.format_exc(limit=8)}
    return ClipResult(spec.clip, None, failure, [], time.perf_counter() - t0, 0.0)


def _spec_name(spec: CaptureSpec) -> str:
    return spec.clip


def run_captures(
    bank_path: str | os.PathLike,
    specs: Sequence[CaptureSpec],
    options: CaptureOptions,
    workers: int = 1,
    engine: Engine | None = None,
    flush_rows: int = 256,
    progress: bool = True,
    config: dict | None = None,
) -> RunSummary:
    """Mine ``specs`` into the bank at ``bank_path`` (created if missing), resuming ``options.run_id``: the
    HOI4D ingest's runner (:func:`membank.ingest.jobs.run_jobs`: parallel, resumable, failures.jsonl)."""
    return jobs.run_jobs(
        bank_path, options.run_id, list(specs), functools.partial(process_capture, options=options), _spec_name,
        config={"capture_options": jobs._jsonable(asdict(options)), **(config or {})},
        workers=workers, engine=engine, flush_rows=flush_rows, progress=progress, unit="capture",
    )


TEMPLATE_README = f"""One capture for `membank ingest captures` (see docs/captures.md). A static RGB-D camera, two shots
of the same view; do not move the camera or the object between them.

  {OBJECT_COLOR:<28} the object alone, colour (8-bit)
  {" | ".join(OBJECT_DEPTH):<28} its depth: 16-bit PNG in millimetres (or meta.json's depth_scale
  {"":<28} units per metre), or float32 metres .npy; registered to the colour
  {GRASP_COLOR:<28} the same view, your hand grasping the object as the robot should
  {" | ".join(GRASP_DEPTH):<28} its depth
  {" | ".join(INTRINSICS):<28} {{"fx", "fy", "cx", "cy", "width", "height"}} or {{"K": 3x3}}; or a 3x3 matrix
  {META:<28} labels, all optional: category, part, task, event, hand_side, camera, depth_scale
  {KEYPOINTS:<28} optional: the hand's 21 joints (membank.hand order) as {{"side": "right",
  {"":<28} "keypoints_2d": 21x2 px}} or "keypoints_3d": 21x3 m camera frame; without it the
  {"":<28} --hands detector finds the hand in {GRASP_COLOR}
  {OBJECT_MASK:<28} optional: the object in {OBJECT_COLOR} (nonzero = object); without it the object is
  {"":<28} segmented from the depth (in front of the table, the part under the fingertips)
"""

TEMPLATE_META = {"category": "", "part": "", "task": "", "event": "Grasp", "hand_side": "right"}


def write_template(folder: Path) -> list[Path]:
    """An empty capture folder: README.txt (what goes where) and a meta.json to fill in. Never overwrites."""
    folder = Path(folder)
    files = {folder / README: TEMPLATE_README, folder / META: json.dumps(TEMPLATE_META, indent=1) + "\n"}
    existing = [str(p) for p in files if p.exists()]
    if existing:
        raise FileExistsError(f"{', '.join(existing)} already exist(s); not overwriting")
    folder.mkdir(parents=True, exist_ok=True)
    for path, text in files.items():
        path.write_text(text)
    return list(files)
