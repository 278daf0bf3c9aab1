"""Contact mining: from one clip's masks, hand poses and events to affordance triplets (paper §III-B).

Per clip and per hand side, for each interaction window (a run of contact events from ``color.json``:
Grasp → Pickup → carry …, see :func:`membank.ingest.hoi4d.actions.interaction_windows`):

1. **Contact frame** ``t_c``: the first frame of the window that has a valid hand pickle and where the
   hand mask and the object mask touch after a ``dilation``×``dilation`` dilation (HOI4D masks: hand =
   that side's palette index, kept only inside the ``kps2D`` box padded by ``hand_box_pad``, which drops
   stray hand-coloured pixels; object = every object-part index of the category). The contacted object
   is the connected component of object pixels that the hand overlaps most (parts that touch, like a
   bucket body and its handle, form one object).
2. **Contact part**: the palette index most common among the object pixels that touch the hand in 3-D
   (:func:`touching_pixels`: back-projected within ``contact_distance`` of the bones of the lifted skeleton,
   step 7), else among those beside it in the image (:func:`contacted_part`). Where the palette tells
   parts apart (HOI4D's articulated objects: a stapler's lid and base, a bucket's handle), everything
   below keeps to that part; HOI4D gives most rigid objects one index for the whole object.
3. **Provisional contact points** at ``t_c`` (about ``num_contact_points``, like Robo-ABC's items): the
   fingertips (``kps2D``) within a finger radius of the part, then farthest-point samples of the hand–part
   overlap where it touches in 3-D (a part seen beside the fingers but centimetres behind them, the mug
   body behind its handle, is not taken; without depth there, the 2-D rule alone). They find the object
   in the source frame, and are the answer when step 5 finds no touched surface.
4. **Unoccluded source frame** ``t_0``: the latest frame before ``t_c`` (at most ``max_lookback`` back)
   where no hand pixel (either hand) lies inside the object's box (plus a small margin). Points (lifted
   with the *object's* depth around them: the pixel itself is usually the hand, a finger's thickness in
   front) and the skeleton are carried from ``t_c`` to ``t_0`` with the per-frame object pose when the
   category is rigid and both frames have exactly one ``objpose`` entry (the object may have moved), else
   with the ``output.log`` camera poses (static object, moving camera).
5. **Contact points on the unoccluded surface** (:func:`touching_surface`, :func:`surface_contact_points`):
   ``t_0`` shows the faces the fingers hid at ``t_c``. The object's pixels there within
   ``contact_distance`` of the carried skeleton's bones are the touched surface and their majority
   palette index the part; the points are seeded where the thumb and index tips touch it (where one
   does, the other's seed is where its camera ray meets the surface) and grown from the segment joining
   the seeds, closest first, ``contact_spacing`` apart (where neither tip touches, a hook, grown from the
   bones, the palmar side first). Every point is then snapped onto the part's mask at ``t_0`` (the
   object's, where the palette has one index).
6. **Crop** ``t_0`` square around the object (side = ``crop_scale`` × the box's longer side, at least
   ``min_crop_fraction`` of the frame height; may pass the border: zero padding), resized to
   ``crop_size``; contact points are expressed in the stored crop's pixels.
7. **Keypoints** at ``t_c``: ``keypoints_2d`` = the pickle's ``kps2D``; ``keypoints_3d`` from
   :func:`lift_keypoints` (or MANO forward kinematics with ``mano_dir``); ``gesture`` =
   :func:`membank.hand.canonicalize`.

3-D joints from ``kps2D`` and depth: :func:`membank.ingest.lifting.lift_keypoints` (robust least squares
over the joints' ray depths with depth, occlusion, bone-length and hinge-finger terms; see that module).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from membank import hand, schema
from membank.camera import Intrinsics, valid_depth_mask
from membank.ingest.hoi4d import actions, definitions
from membank.ingest.hoi4d.clip import Hoi4dClip
from membank.ingest.hoi4d.pickles import HandPickle, HandPoseError, UnsafePickleError
from membank.ingest.lifting import LiftOptions, lift_keypoints

# Finger radius as a fraction of the wrist–index-MCP distance (≈ 9 mm / 90 mm, generous).
FINGER_RADIUS_FRACTION = 0.15
# Spacing of the points sampled along each bone of the lifted skeleton, metres.
BONE_SAMPLE_STEP = 0.004


@dataclass(frozen=True)
class MiningOptions:
    """Knobs of the contact miner (defaults follow hoi4d-format.md §5)."""

    dilation: int = 5  # px, square kernel for the touch test
    num_contact_points: int = 5
    # m: an object pixel touches the hand when its depth point is this close to the lifted skeleton's bone
    # lines. The skin is a finger's radius (7-12 mm) from the bone line; the rest allows for lifting error.
    # A part seen beside the fingers but behind them (mug body behind the handle) is 2-3 cm away.
    contact_distance: float = 0.015
    contact_spacing: float = 0.01  # m between contact points mined on the unoccluded surface (a fingertip's patch)
    # Contact points from the unoccluded object at the source frame (step 5; one more depth frame decoded);
    # False keeps the contact-frame points of step 3, carried and snapped.
    source_surface: bool = True
    hand_box_pad: float = 0.4  # hand pixels kept inside the kps2D box padded by this fraction
    occlusion_margin: int = 2  # px around the object box that must be hand-free in the source frame
    max_lookback: int | None = 90  # frames searched back from t_c for the source frame (None = to frame 0)
    crop_size: int = 256  # stored crop side (0 = native resolution)
    crop_scale: float = 1.25  # crop side / object box side
    min_crop_fraction: float = 150 / 1080  # minimum crop side / frame height
    lift: LiftOptions = field(default_factory=LiftOptions)  # lifting kps2D to 3-D with depth
    min_component_pixels: int = 20
    sides: tuple[str, ...] = ("right", "left")
    mano_dir: Path | None = None  # MANO_RIGHT/LEFT model folder: 3-D joints by forward kinematics


# Stages whose failure means the clip's files are bad (every window would fail the same way).
CLIP_FATAL_STAGES = frozenset({"open", "events", "hands", "decode"})


class StageError(Exception):
    """A failure of one stage of mining a clip (stage name + message naming the file)."""

    def __init__(self, stage: str, message: str) -> None:
        super().__init__(f"[{stage}] {message}")
        self.stage = stage
        self.message = message


@contextlib.contextmanager
def stage(name: str) -> Iterator[None]:
    """Turn data errors raised inside into :class:`StageError` tagged ``name``."""
    try:
        yield
    except StageError:
        raise
    except (ValueError, OSError, KeyError, IndexError) as exc:
        raise StageError(name, str(exc) or type(exc).__name__) from exc


@dataclass
class MinedClip:
    """Rows (triplet dicts, see :mod:`membank.schema`) and non-fatal warnings of one clip."""

    rows: list[dict]
    warnings: list[str]


def mine_clip(clip: Hoi4dClip, options: MiningOptions, source: str = "hoi4d", run_id: str = "") -> MinedClip:
    """All triplets of one clip. Raises :class:`StageError` when the clip cannot be mined at all."""
    warnings: list[str] = []
    with stage("open"):
        category = clip.category
        K = clip.intrinsics
    with stage("events"):
        windows = actions.interaction_windows(clip.events())
    if not windows:
        warnings.append(f"clip {clip.id}: no contact events in action/color.json")
        return MinedClip([], warnings)
    with stage("hands"):
        sides = [s for s in options.sides if clip.hand_frames(s)]
        if not sides:
            raise StageError("hands", f"clip {clip.id}: no hand pose pickles for any hand under {clip.roots.hands}")
    rows = []
    for side in sides:
        hand_index = category.hand_index(side)
        if hand_index is None:
            warnings.append(f"clip {clip.id}: {side} hand poses exist but category {category.name} has no "
                            f"{side}-hand mask label; skipped")
            continue
        pickle_frames = set(clip.hand_frames(side))
        for window in windows:
            where = f"{side}-hand window '{window.event}' [{window.start}, {window.end})"
            try:
                with stage("contact"):
                    found = _find_contact(clip, side, hand_index, category, window, pickle_frames, options,
                                          warnings)
                if found is None:
                    warnings.append(f"clip {clip.id}: no contact in the {where}")
                    continue
                row = _mine_window(clip, side, category, window, found, K, options, source, run_id, warnings)
            except StageError as exc:
                if exc.stage in CLIP_FATAL_STAGES:
                    raise
                # one bad window (degenerate keypoints, no depth on the hand, …) costs only that window
                warnings.append(f"clip {clip.id}: skipped the {where}: {exc}")
                continue
            if row is not None:
                rows.append(row)
    return MinedClip(rows, warnings)


@dataclass
class _Contact:
    frame: int
    hand: HandPickle
    hand_mask: np.ndarray  # (H, W) bool
    beside: np.ndarray  # (H, W) bool, hand_mask grown by the touch test's dilation
    component: np.ndarray  # (H, W) bool, the contacted object
    labels: np.ndarray  # (H, W) uint8, the frame's palette indices


def _find_contact(clip, side, hand_index, category, window, pickle_frames, opt, warnings) -> _Contact | None:
    import cv2

    kernel = np.ones((opt.dilation, opt.dilation), np.uint8)
    obj_indices = np.array(category.object_indices, np.uint8)
    for t in range(window.start, window.end):
        if t not in pickle_frames or t not in clip.mask_files:
            continue
        try:
            hp = clip.hand(side, t)
        except HandPoseError as exc:
            warnings.append(f"skipped frame {t}: {exc}")
            continue
        except UnsafePickleError as exc:
            raise StageError("hands", str(exc)) from exc
        idx = clip.mask(t)
        hand_mask = hand_mask_of(idx, hand_index, hp.kps2d, opt.hand_box_pad)
        if not hand_mask.any():
            continue
        obj = np.isin(idx, obj_indices)
        hand_d = cv2.dilate(hand_mask.view(np.uint8), kernel).astype(bool)
        touch = hand_d & cv2.dilate(obj.view(np.uint8), kernel).astype(bool)
        if not touch.any():
            continue
        n, labels = cv2.connectedComponents(obj.view(np.uint8), connectivity=8)
        near = labels[cv2.dilate(hand_d.view(np.uint8), kernel).astype(bool) & obj]
        if near.size == 0:
            continue
        comp_label = np.bincount(near, minlength=n)[1:].argmax() + 1
        component = labels == comp_label
        if component.sum() < opt.min_component_pixels:
            continue
        return _Contact(t, hp, hand_mask, hand_d, component, idx)
    return None


def contacted_part(labels: np.ndarray, touched: np.ndarray, near: np.ndarray, component: np.ndarray) -> int:
    """The palette index of the part the hand grasps: the most common index among the object pixels that touch
    the hand in 3-D (``touched``), else among those beside it in the image (``near``), else in the whole
    ``component``. The 2-D overlap alone picks the part the fingers lie over, which for a hand holding a
    stapler's base from the side is often the lid."""
    for where in (touched, near & component, component):
        found = labels[where]
        if found.size:
            return int(np.bincount(found).argmax())
    raise ValueError("the contacted object has no pixels")


def hand_mask_of(idx: np.ndarray, hand_index: int, kps2d: np.ndarray, pad: float) -> np.ndarray:
    """``(H, W)`` bool: palette ``hand_index`` pixels of mask ``idx`` inside the ``kps2d`` box padded by ``pad``."""
    mask = idx == hand_index
    x0, y0 = kps2d.min(axis=0)
    x1, y1 = kps2d.max(axis=0)
    px, py = pad * (x1 - x0) + 2, pad * (y1 - y0) + 2
    keep = np.zeros_like(mask)
    h, w = mask.shape
    xa, ya = int(max(np.floor(x0 - px), 0)), int(max(np.floor(y0 - py), 0))
    xb, yb = int(min(np.ceil(x1 + px) + 1, w)), int(min(np.ceil(y1 + py) + 1, h))
    if xb > xa and yb > ya:
        keep[ya:yb, xa:xb] = True
    return mask & keep


def _mine_window(clip, side, category, window, contact: _Contact, K, opt, source, run_id, warnings):
    t_c = contact.frame
    with stage("decode"):
        depth_c = clip.depth([t_c])[t_c]
        _check_size(depth_c, K, clip, "depth", t_c)
    with stage("lift"):
        kp3d, kp_source = keypoints_3d(contact.hand, side, depth_c, contact.hand_mask, contact.component, K, opt)
        gesture = hand.canonicalize(kp3d, side)
    with stage("contact"):
        touched = touching_pixels(contact.hand_mask, contact.component, contact.hand.kps2d, depth_c, K, kp3d, opt)
        part_index = contacted_part(contact.labels, touched, contact.beside, contact.component)
        # Where the palette tells parts apart (HOI4D's articulated objects), mine the grasped part alone.
        part = contact.component & (contact.labels == part_index)
        touched &= part
        target = touched if touched.any() else part
        uv_c = contact_points(contact.hand_mask, part, contact.hand.kps2d, opt, target)
        points_c = _lift_on_object(uv_c, depth_c, target, K)
    with stage("source-frame"):
        found = _find_source_frame(clip, contact, points_c, K, opt)
    if found is None:
        warnings.append(f"clip {clip.id}: no unoccluded frame before contact frame {t_c} ({side} hand)")
        return None
    t_0, uv_0, comp_0, labels_0 = found
    with stage("decode"):
        rgb = clip.rgb([t_0])[t_0]
        _check_size(rgb, K, clip, "RGB", t_0)
    if opt.source_surface:
        with stage("decode"):
            depth_0 = clip.depth([t_0])[t_0]
            _check_size(depth_0, K, clip, "depth", t_0)
        with stage("contact"):
            # The contact frame's camera centre travels with the joints: their depth is wrong along its rays.
            carried = _carry(np.vstack([kp3d, np.zeros(3)]), clip, t_c, t_0)
            joints_0, eye_0 = carried[:-1], carried[-1]
            surface = touching_surface(comp_0, depth_0, K, joints_0, opt)
            if surface.any():
                # The unoccluded object shows the faces the fingers hid at t_c: mine them there.
                part_index = int(np.bincount(labels_0[surface]).argmax())
                surface &= labels_0 == part_index
                uv_0 = surface_contact_points(surface, depth_0, K, joints_0, opt, eye_0)
    with stage("crop"):
        part_0 = comp_0 & (labels_0 == part_index)
        uv_0 = snap_to_mask(uv_0, part_0 if part_0.any() else comp_0)
        crop = object_crop(rgb, comp_0, uv_0, opt)
    cid = clip.id
    return {
        "triplet_id": schema.triplet_id(source, cid.path, t_c, side),
        "source": source,
        "clip": cid.path,
        "category": category.name,
        "category_id": category.category_id,
        "task": clip.task_name,
        "task_id": cid.task_id,
        "event": window.event,
        "hand_side": side,
        "contact_frame": t_c,
        "source_frame": t_0,
        "keypoints_2d": contact.hand.kps2d.astype(np.float32),
        "keypoints_3d": kp3d.astype(np.float32),
        "gesture": gesture,
        **crop.columns(),
        "intrinsics": K.matrix,
        "frame_width": K.width,
        "frame_height": K.height,
        "camera": cid.camera,
        "part": category.part_label(part_index),
        "part_index": part_index,
        "keypoints_3d_source": kp_source,
        "window_start": window.start,
        "window_end": window.end,
        "run_id": run_id,
    }


@dataclass(frozen=True)
class ObjectCrop:
    """The stored view of a triplet's object: the square crop of the source frame and its contact points."""

    image: np.ndarray  # (S, S, 3) uint8 RGB
    mask: np.ndarray  # (S, S) uint8, 255 = object
    box: tuple[int, int, int, int]  # (x0, y0, x1, y1) source-frame px; may pass the border
    contact_points: np.ndarray  # (k, 2) float (u, v) in crop px

    def columns(self) -> dict:
        """The triplet columns of this crop (:mod:`membank.schema`)."""
        side = self.image.shape[1]
        return {
            "image": schema.encode_png(self.image),
            "image_width": side,
            "image_height": side,
            "crop_box": np.array(self.box, np.int32),
            "contact_points": self.contact_points.astype(np.float32),
            "object_mask": schema.encode_png(self.mask),
        }


def object_crop(rgb: np.ndarray, object_mask: np.ndarray, uv: np.ndarray, opt: MiningOptions) -> ObjectCrop:
    """Crop ``rgb`` ``(H, W, 3)`` square around ``object_mask`` ``(H, W)`` bool (step 6), resized to
    ``opt.crop_size``, with the contact pixels ``uv`` ``(k, 2)`` (full frame) in the crop's pixels."""
    import cv2

    box = square_crop_box(_mask_box(object_mask), rgb.shape[0], opt)
    crop = crop_with_padding(rgb, box)
    mask_crop = crop_with_padding(object_mask.astype(np.uint8) * 255, box)
    side_px = box[2] - box[0]
    out_side = opt.crop_size or side_px
    if out_side != side_px:
        crop = cv2.resize(crop, (out_side, out_side), interpolation=cv2.INTER_AREA)
        mask_crop = cv2.resize(mask_crop, (out_side, out_side), interpolation=cv2.INTER_NEAREST)
    s = out_side / side_px
    uv_crop = (np.asarray(uv, float) - np.array(box[:2], float) + 0.5) * s - 0.5
    return ObjectCrop(crop, mask_crop, box, uv_crop)


def frame_points(row: dict) -> np.ndarray:
    """``(k, 2)`` float contact points of a triplet row in full-frame pixels of its source frame (the inverse
    of :func:`object_crop`'s map; ``row`` has ``crop_box``, ``image_width``, ``contact_points``)."""
    x0, _, x1, _ = row["crop_box"]
    s = row["image_width"] / (x1 - x0)
    origin = np.array(row["crop_box"][:2], float)
    return (np.asarray(row["contact_points"], float).reshape(-1, 2) + 0.5) / s - 0.5 + origin


def _check_size(image: np.ndarray, K: Intrinsics, clip: Hoi4dClip, what: str, frame: int) -> None:
    if image.shape[:2] != (K.height, K.width):
        raise ValueError(f"clip {clip.id}: {what} frame {frame} is {image.shape[1]}x{image.shape[0]} but the "
                         f"2Dseg masks are {K.width}x{K.height}")


def _reach_px(kps2d: np.ndarray, opt: MiningOptions) -> float:
    """Pixels from a fingertip keypoint (the finger's centre) within which the object touches it."""
    palm_px = float(np.linalg.norm(kps2d[hand.INDEX_MCP] - kps2d[hand.WRIST]))
    return opt.dilation // 2 + FINGER_RADIUS_FRACTION * palm_px


def _segment_points(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, 3)`` points every :data:`BONE_SAMPLE_STEP` (or closer) from ``a`` to ``b`` ``(3,)``, both ends included."""
    n = max(int(np.ceil(np.linalg.norm(b - a) / BONE_SAMPLE_STEP)), 1) + 1
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _bone_points(joints: np.ndarray) -> np.ndarray:
    """``(n, 3)`` points every :data:`BONE_SAMPLE_STEP` along the bones of ``joints`` ``(21, 3)``, metres."""
    return np.concatenate([_segment_points(joints[a], joints[b]) for a, b in hand.BONES])


def touching_pixels(hand_mask: np.ndarray, component: np.ndarray, kps2d: np.ndarray, depth: np.ndarray,
                    K: Intrinsics, joints: np.ndarray, opt: MiningOptions) -> np.ndarray:
    """``(H, W)`` bool: pixels of the object ``component`` near the hand in the image whose depth point (camera
    frame, metres) lies within ``opt.contact_distance`` of the bones of ``joints`` ``(21, 3)`` (camera frame,
    metres). All false where depth is missing.

    The skeleton, not the hand's depth surface: the camera sees the skin facing it, and a part seen beside
    the fingers (the mug body through the handle's loop) lies as close to that skin as the grasped part does
    (synthetic clips: 3-8 mm at the 5th percentile for both), while its distance to the bone line is about
    twice the grasped part's (mug handle grasps: 5-11 mm median on the handle, 26-28 mm on the body)."""
    import cv2

    side = 2 * int(np.ceil(_reach_px(kps2d, opt))) + 1
    near = cv2.dilate(hand_mask.view(np.uint8), np.ones((side, side), np.uint8)).astype(bool)
    return touching_surface(component & near, depth, K, joints, opt)


def contact_points(hand_mask: np.ndarray, component: np.ndarray, kps2d: np.ndarray, opt: MiningOptions,
                   touched: np.ndarray | None = None) -> np.ndarray:
    """``(k, 2)`` contact pixels (u, v) on the object ``component`` at the contact frame (k ≤ num_contact_points).

    ``touched`` (default ``component``): the object pixels that touch the hand in 3-D (:func:`touching_pixels`),
    from which the overlap samples are drawn. Fingertips keep the 2-D rule: a fingertip over a face seen
    edge-on touches the side face the camera does not see, which can be farther from the bone line than
    the front face's depth points allow."""
    import cv2

    kernel = np.ones((opt.dilation, opt.dilation), np.uint8)
    h, w = component.shape
    obj_px = _mask_pixels(component)
    # A fingertip keypoint is the finger's centre: it touches when the object is within a finger radius.
    # It is kept where it is (usually over the object it hides); the source frame snaps it onto the object.
    reach = _reach_px(kps2d, opt)
    picked: list[np.ndarray] = []
    for j in hand.FINGERTIPS:
        u, v = kps2d[j]
        iu, iv = int(round(u)), int(round(v))
        if 0 <= iu < w and 0 <= iv < h and _nearest(obj_px, (u, v))[1] <= reach:
            p = np.array([u, v], float)
            if all(np.hypot(*(p - q)) > 2.0 for q in picked):
                picked.append(p)
    overlap = cv2.dilate(hand_mask.view(np.uint8), kernel).astype(bool) & (component if touched is None else touched)
    vs, us = np.nonzero(overlap)
    pool = np.stack([us, vs], axis=1).astype(float)
    if pool.size == 0 and not picked:
        # masks touch only after dilation: the object pixels closest to the hand
        hd = cv2.distanceTransform((~hand_mask).view(np.uint8), cv2.DIST_L2, 3)
        vs, us = np.nonzero(component)
        order = np.argsort(hd[vs, us])[: max(opt.num_contact_points * 4, 1)]
        pool = np.stack([us[order], vs[order]], axis=1).astype(float)
    picked = picked[: opt.num_contact_points]
    if pool.size and len(picked) < opt.num_contact_points:
        picked.extend(_farthest_points(pool, picked, opt.num_contact_points - len(picked)))
    return np.array(picked, float).reshape(-1, 2)


def _farthest_points(pool: np.ndarray, seeds: list[np.ndarray], k: int) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    if seeds:
        d = np.min([np.hypot(*(pool - s).T) for s in seeds], axis=0)
    else:
        d = np.hypot(*(pool - pool.mean(axis=0)).T)
        first = pool[np.argmin(d)]
        out.append(first)
        d = np.hypot(*(pool - first).T)
        k -= 1
    for _ in range(k):
        i = int(np.argmax(d))
        if d[i] < 1.0:
            break
        out.append(pool[i])
        d = np.minimum(d, np.hypot(*(pool - pool[i]).T))
    return out


def _mask_pixels(mask: np.ndarray) -> np.ndarray:
    """``(n, 2)`` float (u, v) of the mask's pixels."""
    vs, us = np.nonzero(mask)
    return np.stack([us, vs], axis=1).astype(float)


def _nearest(pixels: np.ndarray, point) -> tuple[np.ndarray, float]:
    """The pixel of ``pixels`` ``(n, 2)`` nearest ``point`` and its distance (a few points: brute force beats a
    full-frame distance transform)."""
    d2 = ((pixels - np.asarray(point, float)) ** 2).sum(axis=1)
    i = int(np.argmin(d2))
    return pixels[i], float(np.sqrt(d2[i]))


def snap_to_mask(uv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Move each point ``(k, 2)`` that is not on ``mask`` to its nearest mask pixel."""
    if not mask.any():
        raise ValueError("cannot snap contact points: the object mask is empty")
    pixels = _mask_pixels(mask)
    h, w = mask.shape
    out = np.array(uv, float).reshape(-1, 2).copy()
    for i, (u, v) in enumerate(out):
        iu, iv = int(round(u)), int(round(v))
        if not (0 <= iu < w and 0 <= iv < h and mask[iv, iu]):
            out[i] = _nearest(pixels, (u, v))[0]
    return out


def _lift_on_object(uv: np.ndarray, depth: np.ndarray, component: np.ndarray, K: Intrinsics) -> np.ndarray:
    """``(k, 3)`` camera-frame points of contact pixels, using object depth near each pixel."""
    valid = component & (depth > 0)
    if not valid.any():
        raise ValueError("the contacted object has no depth readings at the contact frame")
    fallback = float(np.median(depth[valid]))
    h, w = depth.shape
    r = max(3, int(round(0.01 * w)))
    z = np.empty(len(uv))
    for i, (u, v) in enumerate(uv):
        iu, iv = int(round(u)), int(round(v))
        ys, xs = slice(max(iv - r, 0), min(iv + r + 1, h)), slice(max(iu - r, 0), min(iu + r + 1, w))
        win = depth[ys, xs][valid[ys, xs]]
        z[i] = float(np.median(win)) if win.size else fallback
    return K.deproject(uv, z)


def _carry(points_c: np.ndarray, clip: Hoi4dClip, t_c: int, t: int) -> np.ndarray:
    """``(n, 3)`` camera-frame points of frame ``t`` (metres) where the object-fixed points ``points_c``
    ``(n, 3)`` (camera frame of ``t_c``) are: moved with the object's pose when it is rigid and posed in
    both frames, else with the camera's."""
    if clip.category.articulated is False:
        pc, p0 = clip.objpose(t_c), clip.objpose(t)
        if pc is not None and p0 is not None and len(pc) == 1 and len(p0) == 1:
            local = (points_c - pc[0].t) @ pc[0].R
            return local @ p0[0].R.T + p0[0].t
    cams = clip.camera_poses()
    if cams is None:
        return points_c
    rel = np.linalg.inv(cams[t]) @ cams[t_c]
    return points_c @ rel[:3, :3].T + rel[:3, 3]


def touching_surface(component: np.ndarray, depth: np.ndarray, K: Intrinsics, joints: np.ndarray,
                     opt: MiningOptions) -> np.ndarray:
    """``(H, W)`` bool: pixels of ``component`` whose depth point (camera frame, metres) lies within
    ``opt.contact_distance`` of the bones of ``joints`` ``(21, 3)`` (same frame). All false where depth is
    missing or nothing is that close. At the source frame: the unoccluded object and the grasping hand
    carried there from the contact frame."""
    from scipy.spatial import cKDTree

    out = np.zeros_like(component)
    vs, us = np.nonzero(component & valid_depth_mask(depth))
    if us.size == 0:
        return out
    points = K.deproject(np.stack([us, vs], axis=1), depth[vs, us])
    d, _ = cKDTree(_bone_points(joints)).query(points, distance_upper_bound=opt.contact_distance)
    keep = np.isfinite(d)
    out[vs[keep], us[keep]] = True
    return out


def on_palm_side(points: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: whether each of ``points`` ``(n, 3)`` lies on the palmar side of the bone of ``joints``
    ``(21, 3)`` nearest it (same frame; :func:`membank.hand.palmar_directions`). False beside a straight
    finger's bones."""
    parents, children = np.array(hand.BONES).T
    start, bone = joints[parents], joints[children] - joints[parents]
    t = np.clip(np.einsum("nbk,bk->nb", points[:, None] - start, bone) / (bone**2).sum(axis=1), 0.0, 1.0)
    offsets = points[:, None] - (start + t[..., None] * bone)
    nearest = np.argmin((offsets**2).sum(axis=2), axis=1)
    rows = np.arange(len(points))
    return np.einsum("nk,nk->n", offsets[rows, nearest], hand.palmar_directions(joints)[nearest]) > 0.0


def surface_contact_points(surface: np.ndarray, depth: np.ndarray, K: Intrinsics, joints: np.ndarray,
                           opt: MiningOptions, eye: np.ndarray | None = None) -> np.ndarray:
    """``(k, 2)`` contact pixels (u, v) on ``surface`` (:func:`touching_surface`), k ≤ num_contact_points.

    Where the thumb and index tips of ``joints`` ``(21, 3)`` lie within ``opt.contact_distance`` of the
    surface (in 3-D), the surface pixels nearest them are the seeds, and the points grow from the segment
    joining the seeds: the surface pixels nearest it, closest first, each at least ``opt.contact_spacing``
    from those taken. A grasp holds its part between the opposing digits, and a thumb at the lower edge of
    a pinched bottle cap has the neck as near as the cap around it, while only the cap lies towards the
    index. The grasp is where the fingertips are: the fingers curled out of a pinch's way brush the part
    below (a bottle's shoulder under a pinched cap, a kettle's body around its lid); HOI4D's palette rarely
    tells such parts apart. Thumb and index because they are the opposing pair of every grasp but the hook
    (pinch, tripod, lateral, power), and the digits an egocentric camera sees best: the others curl behind
    the object, where lifting bounds their depth rather than reads it (over 180 synthetic clips a lifted
    tip was > 3 cm off for 3 % of thumbs, 6 % of index fingers, 13–19 % of the others).

    Where only one of the two touches, the other's seed is the surface pixel nearest its ray from ``eye``
    ``(3,)`` (the centre of the camera the joints were lifted in, carried into this frame; default the
    origin), if that is within ``opt.contact_distance`` of the ray; else the one seed grows alone. Lifting
    keeps a joint on its pixel ray and gets its depth wrong, not its place in the image: a pinching index
    tip lifted 4.6 cm behind a bottle's cap left the thumb's seed alone, and growth round it reached the
    neck.

    Where neither touches (a hook, a power grasp with the thumb off the surface), there is no seed: the
    points grow from the bones, those on the palmar side of their nearest bone (:func:`on_palm_side`)
    first. A hand holds on the inside of its curl; the part seen at its back is one the fingers pass (a
    mug's body behind the loop a hook goes through, a knife's blade beyond the little finger). Seeding at
    the other fingers' tips there, as this did before, put 5 of 1494 points off the grasped part over 300
    synthetic clips (none with this rule). Growing from seeds or bones, not farthest-point sampling the
    band, for the same reason: the edge of the band is where the brushed part begins."""
    from scipy.spatial import cKDTree

    vs, us = np.nonzero(surface)
    pool = np.stack([us, vs], axis=1).astype(float)
    points = K.deproject(pool, depth[vs, us])
    tips = joints[[hand.THUMB_TIP, hand.INDEX_TIP]]
    d_tip, i_tip = cKDTree(points).query(tips, distance_upper_bound=opt.contact_distance)
    seeds = [int(i_tip[k]) for k in np.argsort(d_tip, kind="stable") if np.isfinite(d_tip[k])]
    if len(seeds) == 1:
        origin = np.zeros(3) if eye is None else np.asarray(eye, float)
        ray = tips[int(np.flatnonzero(np.isinf(d_tip))[0])] - origin  # to the tip that does not touch
        offsets = points - origin
        off_ray = np.linalg.norm(offsets - np.outer(offsets @ ray, ray) / (ray @ ray), axis=1)
        if off_ray.min() <= opt.contact_distance:
            seeds.append(int(np.argmin(off_ray)))
    if seeds:
        distance = cKDTree(_segment_points(points[seeds[0]], points[seeds[-1]])).query(points)[0]
        order = seeds + np.argsort(distance, kind="stable").tolist()
    else:
        distance = cKDTree(_bone_points(joints)).query(points)[0]
        order = np.lexsort((distance, ~on_palm_side(points, joints))).tolist()
    picked: list[int] = []
    for i in order:
        if len(picked) == opt.num_contact_points:
            break
        if all(np.linalg.norm(points[i] - points[j]) >= opt.contact_spacing for j in picked):
            picked.append(i)
    return pool[picked].reshape(-1, 2)


def _find_source_frame(clip: Hoi4dClip, contact: _Contact, points_c, K, opt):
    import cv2

    category = clip.category
    obj_indices = np.array(category.object_indices, np.uint8)
    hand_indices = [i for i in (definitions.RIGHT_HAND_INDEX, category.left_hand_index) if i is not None]
    stop = 0 if opt.max_lookback is None else max(contact.frame - opt.max_lookback, 0)
    for t in range(contact.frame - 1, stop - 1, -1):
        if t not in clip.mask_files:
            continue
        idx = clip.mask(t)
        uv = K.project(_carry(points_c, clip, contact.frame, t))
        obj = np.isin(idx, obj_indices)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(obj.view(np.uint8), connectivity=8)
        best, best_key = None, None
        centre = uv.mean(axis=0)
        for lab in range(1, n):
            x, y, w, h, area = stats[lab]
            if area < opt.min_component_pixels:
                continue
            dx = max(x - centre[0], 0, centre[0] - (x + w - 1))
            dy = max(y - centre[1], 0, centre[1] - (y + h - 1))
            key = (np.hypot(dx, dy), -area)
            if best_key is None or key < best_key:
                best, best_key = lab, key
        if best is None:
            continue
        x, y, w, h, _ = stats[best]
        m = opt.occlusion_margin
        ys = slice(max(y - m, 0), y + h + m)
        xs = slice(max(x - m, 0), x + w + m)
        if np.isin(idx[ys, xs], hand_indices).any():
            continue
        return t, uv, labels == best, idx
    return None


def _mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    vs, us = np.nonzero(mask)
    return int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1


def square_crop_box(box: tuple[int, int, int, int], frame_height: int, opt: MiningOptions) -> tuple[int, ...]:
    """Square ``(x0, y0, x1, y1)`` around ``box``: side = crop_scale × longer side, ≥ min_crop_fraction × H."""
    x0, y0, x1, y1 = box
    side = max(x1 - x0, y1 - y0) * opt.crop_scale
    side = int(round(max(side, opt.min_crop_fraction * frame_height, 8)))
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    xa, ya = int(round(cx - side / 2)), int(round(cy - side / 2))
    return xa, ya, xa + side, ya + side


def crop_with_padding(image: np.ndarray, box: tuple[int, ...]) -> np.ndarray:
    """``image[y0:y1, x0:x1]`` where the box may pass the border (zeros there)."""
    x0, y0, x1, y1 = box
    h, w = image.shape[:2]
    out = np.zeros((y1 - y0, x1 - x0, *image.shape[2:]), image.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def keypoints_3d(hp: HandPickle, side: str, depth: np.ndarray, hand_mask: np.ndarray, object_mask: np.ndarray,
                 K: Intrinsics, opt: MiningOptions) -> tuple[np.ndarray, str]:
    """``(21, 3)`` m camera-frame joints at the contact frame and how they were made ('mano' | 'depth');
    ``object_mask`` ``(H, W)`` bool is the grasped object there."""
    if opt.mano_dir is not None:
        from membank.ingest.mano import mano_joints

        return mano_joints(opt.mano_dir, hp.pose_coeff, hp.beta, hp.trans, side), "mano"
    return lift_keypoints(hp.kps2d, depth, hand_mask, K, opt.lift, side, object_mask), "depth"
