"""One GAT-Grasp decision for one observation: pointing → ROI → retrieval → transfer → R_h → grasp.

    observation + pointing gesture ──► locate_target ──► ROI crop I^T (+ object mask estimate)
    grasp gesture ──► GestureIndex top-K ──► ImageRanker top-1 ──► source (I^S, C^S)
    (I^S, C^S), I^T ──► transfer_points ──► C^T (crop px → image px) ──► C^T 3D (depth + intrinsics)
    grasp gesture ──► hand_closing ──► closing axis c_h (and hand_rotation ──► R_h, the paper's mapping)
    generator on:  generate_candidates(attention at C^T) ──► select_grasp(argmax s_i − λ_c(1 − |c_h·y_i|))
                   (rotation_mapping='paper': argmax s_i − λ‖I − R_hᵀR_i‖_F, the paper's eq. 4)
    generator off: direct_grasp(C^T, R_h)

:func:`decide` is :func:`propose` (everything up to the candidates) then :func:`choose_grasp` (the rotation
mapping and the selection), so variants that differ only in the selection can share one proposal.

Why the closing axis and not R_h by default: the paper's R_h takes the approach from the hand (towards the
index tip), but a person shows a grasp reaching in along their own arm, from where they stand; the robot
across the table reaches in another way, and copying the hand's approach sent it into approaches it
cannot carry out. The closing axis (how the part is squeezed) is the object's, not the arm's. On the
evaluation's dev episodes (seeds 0–3, 34 with candidates) the same candidates ranked by the paper's eq. 4
succeeded in 14, by score alone in 19, by the closing axis in 20 (λ_c = 0.3; 18 with λ_c = 1).

Every stage can be switched off for the paper's ablations (:class:`DecideConfig`):

- ``pointing=False``: no target region; the ROI is the whole image (a centred square) and, without transfer,
  the contact point is the image centre.
- ``transfer=False``: no retrieval or transfer; the contact point is the pointed point p*.
- ``grasp_gesture=False`` (or no grasp hand given): no gesture retrieval (retrieval ranks the whole filtered
  bank by image similarity) and no rotation mapping.
- ``rotation=False``: R_h is not used; candidates are ranked by score, the direct pose approaches along the
  camera's viewing ray with the jaws closing along camera x.
- ``generator=False``: the direct pose from C^T and R_h.
- ``retrieval``: 'gesture' (hierarchical, the paper), 'image' (image similarity only, Robo-ABC style) or
  'category' (the bank filtered to ``category``, then image similarity, RAM style).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Literal

import numpy as np

from membank.camera import depth_to_points
from pipeline.features import load_embedder, load_matcher
from pipeline.features.base import ImageView
from pipeline.grasp import DIRECT_WIDTH, Grasp, contact_point_3d, direct_grasp, nearer_twin, selection_order
from pipeline.observation import HandPose, Observation
from pipeline.retrieval import ImageRanker, Memory
from pipeline.rotation import hand_closing, hand_rotation
from pipeline.transfer import Fuse, transfer_points

if TYPE_CHECKING:
    from membank.bank import Bank
    from pipeline.candidates import CandidateConfig
    from pipeline.pointing import PointingConfig, PointingResult

Retrieval = Literal["gesture", "image", "category"]

# Orientation of the direct pose when there is no R_h: approach along the camera's optical axis (into the
# scene), jaws closing along camera x (GraspNet columns: approach, closing, approach × closing).
VIEW_ALIGNED = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

EMBEDDING_BACKENDS = ("offline", "clip", "dinov2")


@dataclass
class DecideConfig:
    """Switches and knobs of :func:`decide`.

    Attributes:
        pointing, grasp_gesture, transfer, rotation, generator: stage switches (see the module docs).
        retrieval: 'gesture' | 'image' | 'category'.
        category: the target's category for ``retrieval='category'``.
        where: extra SQL predicate on the bank's ``bank`` view (e.g. ``"source = 'hoi4d'"``).
        top_k: K of the gesture stage (Robo-ABC and RAM use 5).
        mirror: compare a query with gestures of both hands (left ones mirrored).
        backend: feature backend of retrieval and transfer ('offline', 'clip', 'dift', 'dinov2').
        embedder: backend of the image-ranking stage when it should differ from ``backend`` (the paper: CLIP
            ranks, DIFT transfers); default ``backend`` if it gives embeddings, else 'offline'.
        weights: backend name → local weights directory.
        device: torch device of model backends.
        restrict_to_mask: transfer only onto the target object's (estimated) mask.
        transfer_radius: with pointing, transfer only onto the object's points within this distance (metres)
            of p*: the pointing says where on the object, the memory refines the contact there. None: the
            whole object.
        tta: Robo-ABC's 8-way source rotation/flip test-time augmentation.
        fuse: how the source's several contact points become one C^T ('median', 'mean', 'best').
        rotation_mapping: 'closing' (rank candidates by the gesture's closing axis, :func:`pipeline.rotation.
            hand_closing`, weight ``lam_closing``) or 'paper' (the paper's R_h in eq. 4, weight ``lam``).
        lam: λ of the paper's selection rule.
        lam_closing: λ_c of the closing-axis rule (chosen on the evaluation's dev episodes).
        attention_sigma: σ (metres) of the Gaussian attention around C^T passed to the generator.
        seed_on_target: let the generator seed grasps only on the target object's estimated mask.
        direct_width, direct_inset: opening and inset of the direct pose (see :func:`direct_grasp`).
        direct_fallback: use the direct pose when the generator finds no candidate.
        pointing_config, candidate_config: passed to the pointing and candidate modules.
    """

    pointing: bool = True
    grasp_gesture: bool = True
    transfer: bool = True
    rotation: bool = True
    generator: bool = True
    retrieval: Retrieval = "gesture"
    category: str | None = None
    where: str | None = None
    top_k: int = 5
    mirror: bool = True
    backend: str = "offline"
    embedder: str | None = None
    weights: dict[str, str] = field(default_factory=dict)
    device: str = "cpu"
    restrict_to_mask: bool = True
    transfer_radius: float | None = 0.02
    tta: bool = False
    fuse: Fuse = "median"
    rotation_mapping: Literal["closing", "paper"] = "closing"
    lam: float = 1.0
    lam_closing: float = 0.3
    attention_sigma: float = 0.03
    seed_on_target: bool = True
    direct_width: float = DIRECT_WIDTH
    direct_inset: float = 0.0
    direct_fallback: bool = True
    pointing_config: PointingConfig | None = None
    candidate_config: CandidateConfig | None = None

    def __post_init__(self) -> None:
        if self.retrieval not in ("gesture", "image", "category"):
            raise ValueError(f"retrieval must be 'gesture', 'image' or 'category', got {self.retrieval!r}")
        if self.retrieval == "category" and not self.category:
            raise ValueError("retrieval='category' needs the target's category (DecideConfig.category)")
        if self.top_k < 1:
            raise ValueError(f"top_k must be at least 1, got {self.top_k}")
        if self.rotation_mapping not in ("closing", "paper"):
            raise ValueError(f"rotation_mapping must be 'closing' or 'paper', got {self.rotation_mapping!r}")

    @property
    def embedder_name(self) -> str:
        if self.embedder:
            return self.embedder
        return self.backend if self.backend in EMBEDDING_BACKENDS else "offline"


@dataclass
class Decision:
    """Everything one decision produced (camera frame, metres; pixels in the full observation image).

    Attributes:
        roi_box: ``(x0, y0, x1, y1)`` of the target crop I^T (may extend past the image).
        target_pixel, target_point: the pointed u* ``(2,)`` and p* ``(3,)`` (None without pointing / depth).
        roi_mask: ``(h, w)`` bool object mask estimated in the crop, or None.
        retrieved_ids: triplet ids ranked by the image stage (best first); ``gesture_scores`` their
            gesture cosines (None when the gesture stage was off) and ``image_scores`` their image cosines.
        source_id: the triplet whose contact points were transferred.
        source_points: ``(k, 2)`` C^S in source-crop pixels; ``transferred_points`` ``(k, 2)`` their
            transfers in image pixels, ``transfer_confidence`` ``(k,)`` max cosines.
        contact_pixel, contact_point: C^T in image pixels ``(2,)`` and camera frame ``(3,)``.
        R_h: ``(3, 3)`` gripper orientation from the grasp gesture (the paper's mapping), or None.
        closing: ``(3,)`` the gesture's closing axis when the selection ranks by it, or None.
        candidates: generator grasps (camera frame, best score first); ``chosen_index`` the one selected;
            ``ranking`` all their indices in selection order (``chosen_index`` first).
        grasp: the chosen grasp (camera frame), or None when nothing could be proposed.
        timings: seconds per stage. backend: 'embedder/matcher' names actually used. notes: what was
            switched off or fell back, in words.
        pointed: the full :class:`pipeline.pointing.PointingResult` (ray, inliers, ROI intrinsics), or None.
    """

    roi_box: tuple[int, int, int, int]
    target_pixel: np.ndarray | None = None
    target_point: np.ndarray | None = None
    roi_mask: np.ndarray | None = None
    retrieved_ids: list[str] = field(default_factory=list)
    gesture_scores: list[float] | None = None
    image_scores: list[float] = field(default_factory=list)
    source_id: str | None = None
    source_points: np.ndarray | None = None
    transferred_points: np.ndarray | None = None
    transfer_confidence: np.ndarray | None = None
    contact_pixel: np.ndarray | None = None
    contact_point: np.ndarray | None = None
    R_h: np.ndarray | None = None
    closing: np.ndarray | None = None
    candidates: list[Grasp] = field(default_factory=list)
    chosen_index: int | None = None
    ranking: list[int] = field(default_factory=list)
    grasp: Grasp | None = None
    timings: dict[str, float] = field(default_factory=dict)
    backend: str = "none"
    notes: list[str] = field(default_factory=list)
    pointed: PointingResult | None = None

    @property
    def alternatives(self) -> list[Grasp]:
        """The candidates after the chosen one, in selection order: what execution plans when the arm
        cannot carry out :attr:`grasp`."""
        return [self.candidates[i] for i in self.ranking[1:]]


@lru_cache(maxsize=8)
def _backend(kind: str, name: str, weights: str | None, device: str):
    return (load_embedder if kind == "embedder" else load_matcher)(name, weights, device)


_MEMORIES: dict[tuple, Memory] = {}


def memory_for(bank: Bank | Memory, where: str | None = None, mirror: bool = True) -> Memory:
    """The :class:`Memory` of a bank with a filter, built once per bank state (:meth:`Bank.state_key`)."""
    if isinstance(bank, Memory):
        if where:
            raise ValueError("SQL filters need a Bank; this Memory was built in memory")
        return bank
    key = (str(bank.root), bank.state_key(), where, mirror)
    if key not in _MEMORIES:
        if len(_MEMORIES) >= 4:
            _MEMORIES.pop(next(iter(_MEMORIES)))
        _MEMORIES[key] = Memory.from_bank(bank, where, mirror)
    return _MEMORIES[key]


def _sql_quote(value: str) -> str:
    return "'" + value.replace("'", "''") + "'"


def _whole_image_box(obs: Observation) -> tuple[int, int, int, int]:
    w, h = obs.size
    side = max(w, h)
    x0, y0 = (w - side) // 2, (h - side) // 2
    return x0, y0, x0 + side, y0 + side


def decide(
    observation: Observation,
    pointing: HandPose | None,
    grasp_gesture: HandPose | None,
    bank: Bank | Memory,
    config: DecideConfig | None = None,
) -> Decision:
    """Run the decision for one observation (see the module docs for the stages and their switches):
    :func:`propose`, then :func:`choose_grasp`.

    Args:
        observation: the RGB-D frame.
        pointing: the pointing hand (None = no pointing stage).
        grasp_gesture: the grasp hand (None = no grasp-gesture stage).
        bank: a :class:`membank.bank.Bank` (its ``bank`` view: curation applied) or a prepared :class:`Memory`.
        config: :class:`DecideConfig`.

    Raises:
        pipeline.pointing.PointingError: the pointing gesture does not hit anything.
        ValueError: no triplet passes the filters; the contact point has no depth.
    """
    cfg = config or DecideConfig()
    return choose_grasp(propose(observation, pointing, grasp_gesture, bank, cfg), grasp_gesture, cfg)


# The DecideConfig fields only :func:`choose_grasp` reads: configs differing in these share a proposal.
SELECTION_FIELDS = ("rotation", "rotation_mapping", "lam", "lam_closing")


def proposal_key(config: DecideConfig) -> str:
    """A key equal for two configs exactly when :func:`propose` makes the same proposal under them."""
    from dataclasses import replace

    return repr(replace(config, **{f: getattr(DecideConfig, f) for f in SELECTION_FIELDS}))


def propose(
    observation: Observation,
    pointing: HandPose | None,
    grasp_gesture: HandPose | None,
    bank: Bank | Memory,
    config: DecideConfig | None = None,
) -> Decision:
    """Everything of a decision that does not depend on how the grasp gesture ranks grasps: the target
    region, retrieval, transfer, C^T and the generator's candidates (no grasp chosen yet). Arguments and
    errors as for :func:`decide`; configs with the same :func:`proposal_key` give the same proposal.
    """
    from pipeline.features.offline import estimate_mask
    from pipeline.pointing import crop_with_padding, locate_target

    cfg = config or DecideConfig()
    timings: dict[str, float] = {}
    notes: list[str] = []
    clock = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = now - clock
        clock = now

    # --- target region
    target_pixel = target_point = pointed = None
    if cfg.pointing and pointing is not None:
        pointed = locate_target(pointing, observation, cfg.pointing_config)
        box = tuple(int(v) for v in pointed.roi_box)
        target_pixel, target_point = np.asarray(pointed.pixel, float), np.asarray(pointed.point, float)
    else:
        notes.append("no pointing: the target region is the whole image")
        box = _whole_image_box(observation)
    crop = crop_with_padding(observation.color, box, 0)
    crop_depth = crop_with_padding(observation.depth, box, 0)
    # The crop may extend past the image (padding): nothing may be transferred onto the padding.
    (x0, y0, x1, y1), (w, h) = box, observation.size
    in_image = np.zeros((y1 - y0, x1 - x0), bool)
    in_image[max(0, -y0) : max(0, h - y0), max(0, -x0) : max(0, w - x0)] = True
    seed = None if target_pixel is None else target_pixel - np.array(box[:2], dtype=np.float64)
    roi_mask = estimate_mask(crop, crop_depth, seed) & in_image
    if not roi_mask.any():
        notes.append("no object found in the target region: matching over the whole crop")
        roi_mask = in_image
    lap("pointing")

    use_gesture = cfg.grasp_gesture and grasp_gesture is not None
    if cfg.grasp_gesture and grasp_gesture is None:
        notes.append("no grasp hand given: gesture retrieval and rotation mapping are off")
    decision = Decision(box, target_pixel, target_point, roi_mask, notes=notes, timings=timings, pointed=pointed)

    # --- retrieval and transfer
    contact_pixel = None
    if cfg.transfer:
        where = cfg.where
        if cfg.retrieval == "category":
            clause = f"category = {_sql_quote(cfg.category)}"
            where = f"({where}) AND {clause}" if where else clause
        memory = memory_for(bank, where, cfg.mirror)
        if len(memory.ids) == 0:
            raise ValueError(f"no triplet in the bank passes the filter {where!r}" if where else "the bank is empty")
        embedder = _backend("embedder", cfg.embedder_name, cfg.weights.get(cfg.embedder_name), cfg.device)
        matcher = _backend("matcher", cfg.backend, cfg.weights.get(cfg.backend), cfg.device)
        decision.backend = f"{embedder.name}/{matcher.name}"
        if use_gesture and cfg.retrieval == "gesture":
            ids, g_scores = memory.index.topk(grasp_gesture.keypoints_3d, grasp_gesture.side, cfg.top_k)
            score_of = dict(zip(ids, g_scores.tolist(), strict=True))
        else:
            ids, score_of = memory.ids, None
            if cfg.retrieval == "gesture":
                notes.append("gesture retrieval off: ranking the whole bank by image similarity")
        lap("gesture_retrieval")
        if len(ids) == 0:
            raise ValueError(
                f"no stored gesture of the {grasp_gesture.side} hand to compare with (mirroring is off)"
            )
        ranked, i_scores = ImageRanker(embedder, memory).rank(ids, crop, roi_mask)
        decision.retrieved_ids = [str(i) for i in ranked]
        decision.image_scores = i_scores.tolist()
        decision.gesture_scores = [score_of[i] for i in ranked] if score_of is not None else None
        lap("image_retrieval")
        source = memory.entries([ranked[0]])[0]
        near = None
        if cfg.transfer_radius is not None and pointed is not None:
            near = roi_mask & _within(crop_depth, pointed.roi_intrinsics, target_point, cfg.transfer_radius)
        result = transfer_points(
            ImageView(source.image, source.mask, category=source.category),
            source.contact_points,
            ImageView(crop, roi_mask, crop_depth, category=source.category),
            matcher,
            restrict_to_mask=cfg.restrict_to_mask,
            tta=cfg.tta,
            allowed=near,
        )
        offset = np.array(box[:2], dtype=np.float64)
        decision.source_id = source.triplet_id
        decision.source_points = source.contact_points
        decision.transferred_points = result.points + offset
        decision.transfer_confidence = result.confidence
        fused = result.fused(cfg.fuse)
        if result.restricted:
            fused = _nearest_on(roi_mask, fused)  # a median of points on a ring need not be on it
        contact_pixel = fused + offset
        lap("transfer")
    else:
        notes.append("no affordance transfer: the contact point is the pointed point")

    # --- contact point in 3D
    object_mask = None if roi_mask is None else paste_mask(roi_mask, box, observation.size)
    if contact_pixel is None and target_point is not None:
        decision.contact_pixel, decision.contact_point = target_pixel, target_point
    else:
        if contact_pixel is None:
            w, h = observation.size
            contact_pixel = np.array([(w - 1) / 2, (h - 1) / 2])
        decision.contact_pixel = contact_pixel
        decision.contact_point = contact_point_3d(contact_pixel, observation.depth, observation.intrinsics,
                                                  mask=object_mask)

    # --- grasp candidates
    if cfg.generator:
        from pipeline.candidates import generate_candidates

        seeds = object_mask if cfg.seed_on_target else None
        decision.candidates = generate_candidates(
            observation, cfg.candidate_config, attention_center=decision.contact_point,
            attention_sigma=cfg.attention_sigma, object_mask=seeds,
        )
        lap("grasp")
    return decision


def choose_grasp(proposal: Decision, grasp_gesture: HandPose | None, config: DecideConfig | None = None) -> Decision:
    """The decision that ranks ``proposal``'s candidates with the grasp gesture's rotation mapping (or the
    direct pose without the generator); a new :class:`Decision`, ``proposal`` is left as it was."""
    from dataclasses import replace

    cfg = config or DecideConfig()
    decision = replace(proposal, timings=dict(proposal.timings), notes=list(proposal.notes))
    timings, notes = decision.timings, decision.notes
    clock = time.perf_counter()
    if cfg.rotation and cfg.grasp_gesture and grasp_gesture is not None:
        decision.R_h = hand_rotation(grasp_gesture.keypoints_3d, grasp_gesture.side)
        if cfg.rotation_mapping == "closing":
            decision.closing = hand_closing(grasp_gesture.keypoints_3d, grasp_gesture.side)
    elif not cfg.rotation:
        notes.append("no rotation mapping")
    timings["rotation"] = time.perf_counter() - clock

    clock = time.perf_counter()
    if cfg.generator:
        if decision.candidates:
            # The generator already weighted its scores by the Gaussian attention around C^T.
            if decision.closing is not None:
                R_h, lam, closing = None, cfg.lam_closing, decision.closing
            else:
                R_h, lam, closing = decision.R_h, cfg.lam, None
            decision.ranking = selection_order(decision.candidates, R_h, lam, closing=closing).tolist()
            decision.chosen_index = decision.ranking[0]
            decision.grasp = nearer_twin(decision.candidates[decision.chosen_index], R_h)
        elif cfg.direct_fallback:
            notes.append("the generator found no candidate: direct pose instead")
        else:
            notes.append("the generator found no candidate")
        timings["grasp"] = timings.get("grasp", 0.0) + time.perf_counter() - clock
    if decision.grasp is None and (not cfg.generator or cfg.direct_fallback):
        R = decision.R_h if decision.R_h is not None else VIEW_ALIGNED
        decision.grasp = direct_grasp(decision.contact_point, R, cfg.direct_width, inset=cfg.direct_inset)
        timings["direct"] = time.perf_counter() - clock
    return decision


def paste_mask(mask: np.ndarray, box: tuple[int, int, int, int], size: tuple[int, int]) -> np.ndarray | None:
    """A crop mask pasted into a full ``size`` (W, H) image mask (None if nothing of it is inside)."""
    w, h = size
    full = np.zeros((h, w), bool)
    x0, y0, x1, y1 = box
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if ix1 <= ix0 or iy1 <= iy0:
        return None
    full[iy0:iy1, ix0:ix1] = mask[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
    return full if full.any() else None


def _within(depth: np.ndarray, intrinsics, point: np.ndarray, radius: float) -> np.ndarray:
    """``(h, w)`` bool pixels of ``depth`` (metres, with ``intrinsics``) whose 3D point lies within ``radius``
    of ``point`` ``(3,)`` camera frame."""
    pts = depth_to_points(depth, intrinsics, organised=True)
    with np.errstate(invalid="ignore"):
        return np.linalg.norm(pts - np.asarray(point, dtype=np.float64), axis=-1) <= radius


def _nearest_on(mask: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """``pixel`` (u, v) if it lies on ``mask``, else the nearest mask pixel."""
    u, v = np.round(pixel).astype(int)
    h, w = mask.shape
    if 0 <= v < h and 0 <= u < w and mask[v, u]:
        return np.asarray(pixel, dtype=np.float64)
    vs, us = np.nonzero(mask)
    i = int(np.argmin((us - pixel[0]) ** 2 + (vs - pixel[1]) ** 2))
    return np.array([us[i], vs[i]], dtype=np.float64)
