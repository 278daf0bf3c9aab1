"""The evaluated methods and how each decides on a prepared episode.

- **Methods** (:data:`METHODS`): the full pipeline, the paper's Table II ablations (w/o pointing, w/o
  affordance transfer, w/o rotation mapping, w/o grasp gesture, w/o grasp generator), one row per extra
  feature backend, and the Table I baselines that can be made honest offline: Robo-ABC-style (image
  retrieval only, no gesture), RAM-style (category filter from the task's phrase, then image retrieval),
  a random point in the pointed region; Robo-ABC as the paper ran it for its Table I (the target object given,
  as a detector's crop would, and the transfer over the whole object: Robo-ABC has no input for where on
  the object); and the oracle reference (the true target point and the task's
  orientation through the same generator: what execution allows).
- :class:`Runtime` runs one method on a :class:`pipeline.eval.episode.PreparedEpisode`: the runtime's own
  :func:`pipeline.decide.decide` with the method's stage switches, on the observation and the gestures as
  the runtime sensed them. Methods that differ only in the selection share the episode's
  :func:`pipeline.decide.propose` (the decisions are the same as alone, the time is spent once). Its
  :class:`MethodDecision` carries the stages of the funnel the decision itself reaches (the pointed
  target on the intended object; the gesture top-K holding a triplet of the target's category and part;
  the chosen source of that category and part); :func:`pipeline.eval.episode.score` adds contact,
  execution and success.

A triplet "is of the target's category and part" when its bank ``category`` is the bank's name of the
task's category and its ``part`` is the task's part, or the part's HOI4D label (``pipeline/sim/tables/
parts.csv``): a bank ingested from HOI4D names parts by palette label, which one label may cover for two
parts (a mug's body and handle), so there the funnel cannot tell those apart. The benchmark bank carries
the synthetic world's part names (``membank synth label-parts``).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.eval.episode import EpisodeConfig, PreparedEpisode, prepare_episode, score, write_rrd
from pipeline.eval.record import EpisodeRecord


@dataclass(frozen=True)
class Method:
    """One evaluated variant: which stages of :func:`pipeline.decide.decide` run, or which baseline.

    Attributes:
        name: id used in records and on the command line.
        label: row label in the report.
        group: 'ablation' (the paper's Table II rows incl. the full pipeline), 'backend', 'baseline', or
            'reference' (the oracle: what execution allows when the decision is perfect).
        pointing, grasp_gesture, transfer, rotation, generator: stage switches.
        retrieval: 'gesture' (hierarchical: gesture top-K then image), 'image' (image only, Robo-ABC),
            'category' (category filter then image, RAM), 'random' (random point in the pointed region), or
            'oracle' (the true target point and intended orientation).
        backend: feature backend; None = the run's default.
        tta, fuse: transfer options (Robo-ABC: 8-way test-time augmentation, points averaged).
        whole_object: transfer over the whole pointed object, not near the pointed point
            (:attr:`pipeline.decide.DecideConfig.transfer_radius` None): the pointing only picks the object.
        rotation_mapping: how the grasp gesture ranks candidates ('closing' | 'paper'); None = the runtime's.
    """

    name: str
    label: str
    group: str
    pointing: bool = True
    grasp_gesture: bool = True
    transfer: bool = True
    rotation: bool = True
    generator: bool = True
    retrieval: str = "gesture"
    backend: str | None = None
    tta: bool = False
    fuse: str | None = None
    whole_object: bool = False
    rotation_mapping: str | None = None


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("full", "Full pipeline", "ablation"),
        Method("no_pointing", "w/o pointing gesture", "ablation", pointing=False),
        Method("no_transfer", "w/o affordance transfer", "ablation", transfer=False),
        Method("no_rotation", "w/o rotation mapping", "ablation", rotation=False),
        Method("paper_rotation", "Full pipeline, the paper's R_h in eq. 4", "ablation", rotation_mapping="paper"),
        Method("no_grasp_gesture", "w/o grasp gesture", "ablation", grasp_gesture=False, rotation=False),
        Method("no_generator", "w/o grasp generator", "ablation", generator=False),
        Method("robo_abc", "Robo-ABC-style (image retrieval only)", "baseline", grasp_gesture=False,
               rotation=False, retrieval="image", tta=True, fuse="mean"),
        Method("robo_abc_object", "Robo-ABC, the paper's protocol (the object given, transfer over it)", "baseline",
               grasp_gesture=False, rotation=False, retrieval="image", tta=True, fuse="mean", whole_object=True),
        Method("ram", "RAM-style (category filter + image retrieval)", "baseline", grasp_gesture=False,
               rotation=False, retrieval="category"),
        Method("random_point", "Random point in the pointed region", "baseline", grasp_gesture=False,
               rotation=False, transfer=False, retrieval="random"),
        Method("oracle", "Reference: true target point + intended orientation", "reference", retrieval="oracle"),
    )
}
# The oracle is a ceiling, not a method; ask for it by name.
DEFAULT_METHODS: tuple[str, ...] = tuple(m for m in METHODS if m != "oracle")
# The comparison the issue asks to show on the cluttered suite.
HEADLINE = ("no_pointing", "no_grasp_gesture", "robo_abc")


def backend_method(backend: str) -> Method:
    """A full-pipeline row with another feature backend (the paper's SD → SD-DINOv2 → CLIP rows)."""
    return Method(f"backend:{backend}", f"Full pipeline, {backend} features", "backend", backend=backend)


def resolve_methods(names: Iterable[str], backends: Iterable[str] = ()) -> list[Method]:
    """Methods by name, plus one backend row per extra backend; an unknown name is a clear error."""
    out = []
    for name in names:
        if name.startswith("backend:"):
            out.append(backend_method(name.split(":", 1)[1]))
        elif name in METHODS:
            out.append(METHODS[name])
        else:
            raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)} or backend:<name>")
    out.extend(backend_method(b) for b in backends)
    seen = set()
    return [m for m in out if not (m.name in seen or seen.add(m.name))]


# The stages of the funnel a decision reaches (score adds contact_on_part, executed, success).
DECISION_STAGES = ("target_on_object", "topk_has_part", "source_matches_part")


def method_stages(method: Method) -> dict[str, bool | None]:
    """The decision stages ``method`` has (False until reached) and those it has not (None)."""
    retrieves = method.transfer and method.retrieval in ("gesture", "image", "category")
    gesture_topk = retrieves and method.grasp_gesture and method.retrieval == "gesture"
    return {
        "target_on_object": False,
        "topk_has_part": False if gesture_topk else None,
        "source_matches_part": False if retrieves else None,
    }


@dataclass
class MethodDecision:
    """What a method decided: its contact point (observation px), grasp (camera frame), the other candidates
    in selection order (``alternatives``: what execution plans when the arm cannot carry out ``grasp``),
    provenance and the funnel stages it reached (:data:`DECISION_STAGES`; None = the method has no such
    stage)."""

    point: np.ndarray | None
    grasp: object | None
    alternatives: list = field(default_factory=list)
    retrieved: list[str] = field(default_factory=list)
    backend: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    decision: object | None = None
    error: str | None = None
    outcome: str | None = None
    stages: dict[str, bool | None] = field(default_factory=dict)


def _on(mask: np.ndarray, pixel) -> bool:
    u, v = (int(round(float(c))) for c in pixel)
    h, w = mask.shape
    return bool(0 <= v < h and 0 <= u < w and mask[v, u])


def _picks_target(object_mask: np.ndarray, roi_mask: np.ndarray | None, box: tuple[int, int, int, int]) -> bool:
    """Without pointing: whether the object the decision singled out (its ROI mask) is mostly the target."""
    from pipeline.decide import paste_mask

    if roi_mask is None:
        return False
    h, w = object_mask.shape
    full = paste_mask(roi_mask, box, (w, h))
    return full is not None and bool((full & object_mask).sum() > 0.5 * full.sum())


class Runtime:
    """What deciding needs, built once per process: the bank, feature backends, and per-method configs.

    Args:
        bank: path of the affordance memory bank.
        backend: the default feature backend name (None = the runtime's default).
        weights: backend name → local weights path, for model backends.
        candidate_config: overrides of the grasp candidate sampler's :class:`~pipeline.candidates.CandidateConfig`
            (default none: what is evaluated is what the runtime runs).
        embedder: the image-ranking backend of every row (the paper ranks with CLIP whatever transfers);
            None = each row's own (:attr:`pipeline.decide.DecideConfig.embedder_name`).
        where: SQL predicate on the bank's ``bank`` view: the methods retrieve from those triplets only (a
            slice of the bank, e.g. for a bank-size sweep); the funnel still names every triplet's part.
        decide_overrides: :class:`pipeline.decide.DecideConfig` fields every row decides with (e.g.
            ``{"transfer_radius": None}``); a method's own settings win.
    """

    def __init__(self, bank, backend: str | None = None, weights: dict[str, str] | None = None,
                 candidate_config: dict | None = None, min_lift: float = 0.10, where: str | None = None,
                 embedder: str | None = None, decide_overrides: dict | None = None) -> None:
        from membank.bank import Bank

        self.bank = Bank.open(bank)
        self.backend = backend
        self.weights = dict(weights or {})
        self.candidate_config = dict(candidate_config or {})
        self.min_lift = min_lift
        self.where = where
        self.embedder = embedder
        self.decide_overrides = dict(decide_overrides or {})
        self._categories: dict[str, str] | None = None
        self._parts: dict[str, tuple[str | None, str | None]] | None = None

    def triplet_part(self, triplet_id: str) -> tuple[str | None, str | None]:
        """``(category, part)`` of a bank triplet (for the funnel; the decision never sees it)."""
        if self._parts is None:
            table = self.bank.select(("triplet_id", "category", "part"))
            ids, cats, parts = (table.column(c).to_pylist() for c in ("triplet_id", "category", "part"))
            self._parts = {t: (c, p) for t, c, p in zip(ids, cats, parts, strict=True)}
        return self._parts.get(triplet_id, (None, None))

    def of_target_part(self, prep: PreparedEpisode, triplet_id: str | None) -> bool:
        """Whether the triplet is of the task's category and part (module docstring)."""
        if triplet_id is None:
            return False
        from pipeline.sim.catalog import category

        task = prep.task
        cat, part = self.triplet_part(triplet_id)
        labels = {task.part}
        labels.update(p.hoi4d_label for p in category(task.category).parts if p.part == task.part)
        return cat is not None and cat == self.bank_category(task.category) and part in labels

    def bank_category(self, category: str) -> str | None:
        """The bank's category name for a synthetic-world category (its HOI4D name), if the bank has it."""
        if self._categories is None:
            from pipeline.sim.catalog import categories

            present = set(self.bank.select(("category",)).column("category").to_pylist())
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
        settings = dict(
            pointing=method.pointing, grasp_gesture=method.grasp_gesture, transfer=method.transfer,
            rotation=method.rotation, generator=method.generator, retrieval=retrieval, category=category,
            where=self.where, embedder=self.embedder,
            backend=method.backend or self.backend or DecideConfig.backend, weights=self.weights,
            tta=method.tta, attention_sigma=ATTENTION_SIGMA,
            candidate_config=self.candidates_config(prep.candidate_seed),
        )
        if method.fuse:
            settings["fuse"] = method.fuse
        if method.whole_object:
            settings["transfer_radius"] = None
        if method.rotation_mapping:
            settings["rotation_mapping"] = method.rotation_mapping
        return DecideConfig(**{**self.decide_overrides, **settings})

    def _pipeline(self, prep: PreparedEpisode, method) -> MethodDecision:
        from pipeline.decide import choose_grasp
        from pipeline.pointing import PointingError

        cfg = self.decide_config(prep, method)
        stages = method_stages(method)
        if method.pointing and prep.pointing.pose is None:
            return MethodDecision(None, None, error=prep.pointing.why, outcome="pointing_failed", stages=stages)
        grasp = prep.grasp.pose if method.grasp_gesture else None
        try:
            d = choose_grasp(self._proposal(prep, cfg), grasp, cfg)
        except PointingError as exc:
            return MethodDecision(None, None, error=str(exc), outcome="pointing_failed", stages=stages)
        except ValueError as exc:  # no triplet passes the filter, no depth under the contact point
            return MethodDecision(None, None, error=str(exc), outcome="no_grasp", stages=stages)
        if d.target_pixel is not None:
            stages["target_on_object"] = _on(prep.object_mask, d.target_pixel)
        else:
            stages["target_on_object"] = _picks_target(prep.object_mask, d.roi_mask, d.roi_box)
        if stages["topk_has_part"] is not None and d.gesture_scores is not None:
            stages["topk_has_part"] = any(self.of_target_part(prep, i) for i in d.retrieved_ids)
        if stages["source_matches_part"] is not None:
            stages["source_matches_part"] = self.of_target_part(prep, d.source_id)
        return MethodDecision(d.contact_pixel, d.grasp, d.alternatives, retrieved=list(d.retrieved_ids[:5]),
                              backend=d.backend, timings=dict(d.timings), decision=d, stages=stages)

    def _proposal(self, prep: PreparedEpisode, cfg):
        """:func:`pipeline.decide.propose` on the episode under ``cfg``, made once for all the episode's methods
        that differ only in the selection (the full pipeline, w/o rotation mapping, the paper's R_h): the
        same proposal, or the same error, as each would have made alone."""
        from pipeline.decide import proposal_key, propose
        from pipeline.pointing import PointingError

        key = proposal_key(cfg)
        if key not in prep.proposals:
            pointing = prep.pointing.pose if cfg.pointing else None
            grasp = prep.grasp.pose if cfg.grasp_gesture else None
            try:
                prep.proposals[key] = propose(prep.observation, pointing, grasp, self.bank, cfg)
            except (PointingError, ValueError) as exc:
                prep.proposals[key] = exc
        made = prep.proposals[key]
        if isinstance(made, Exception):
            raise made
        return made

    def candidates_config(self, seed: int):
        from dataclasses import replace

        from pipeline.candidates import CandidateConfig

        return replace(CandidateConfig(), seed=seed, **self.candidate_config)

    def _oracle(self, prep: PreparedEpisode) -> MethodDecision:
        """Reference, not a method: the point the person meant and the intended orientation, through the same
        generator as the full pipeline; its candidates ranked by the paper's eq. 4 against the intended
        orientation (λ = :data:`ORACLE_LAMBDA`) with the attention around the true point applied once more.
        Its SR is the ceiling the execution side allows."""
        from pipeline.candidates import generate_candidates
        from pipeline.grasp import nearer_twin, selection_order

        t0 = time.perf_counter()
        pixel = prep.observation.intrinsics.project(prep.target_cam)
        cands = generate_candidates(prep.observation, self.candidates_config(prep.candidate_seed),
                                    attention_center=prep.target_cam, attention_sigma=ATTENTION_SIGMA)
        timings = {"candidates": time.perf_counter() - t0}
        stages = {"target_on_object": True, "topk_has_part": None, "source_matches_part": None}
        if not cands:
            return MethodDecision(pixel, None, backend="none", timings=timings, outcome="no_grasp", stages=stages)
        order = selection_order(cands, prep.R_intended_cam, ORACLE_LAMBDA, attention_center=prep.target_cam,
                                attention_sigma=ATTENTION_SIGMA)
        grasp = nearer_twin(cands[order[0]], prep.R_intended_cam)
        return MethodDecision(pixel, grasp, [cands[i] for i in order[1:]], backend="none", timings=timings,
                              stages=stages)

    def _random_point(self, prep: PreparedEpisode) -> MethodDecision:
        """Baseline: a uniformly random object pixel in the pointed ROI, then the grasp generator around it.

        "Object pixel" = valid depth more than :data:`RANDOM_POINT_MIN_HEIGHT` above the table plane (the
        robot knows its table; without this, most draws land on the table and the baseline is a straw man).
        No gesture: candidates are ranked by score and attention alone.
        """
        from membank.camera import depth_to_points
        from pipeline.candidates import generate_candidates
        from pipeline.grasp import selection_order
        from pipeline.pointing import PointingError, locate_target

        t0 = time.perf_counter()
        obs = prep.observation
        stages = {"target_on_object": False, "topk_has_part": None, "source_matches_part": None}
        if prep.pointing.pose is None:
            return MethodDecision(None, None, error=prep.pointing.why, outcome="pointing_failed", stages=stages)
        try:
            pointed = locate_target(prep.pointing.pose, obs)
        except PointingError as exc:
            return MethodDecision(None, None, error=str(exc), outcome="pointing_failed", stages=stages)
        stages["target_on_object"] = _on(prep.object_mask, pointed.pixel)
        x0, y0, x1, y1 = pointed.roi_box
        h, w = obs.depth.shape
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        pts = depth_to_points(obs.depth, obs.intrinsics)[y0:y1, x0:x1]
        T = obs.T_base_cam
        height = pts @ T[2, :3] + T[2, 3]
        ok = (obs.depth[y0:y1, x0:x1] > 0) & (height > RANDOM_POINT_MIN_HEIGHT)
        vs, us = np.nonzero(ok)
        if len(us) == 0:
            return MethodDecision(None, None, error="no object pixel in the pointed region", outcome="no_grasp",
                                  stages=stages)
        rng = np.random.default_rng([prep.candidate_seed, 1])
        i = int(rng.integers(len(us)))
        pixel = np.array([us[i] + x0, vs[i] + y0], dtype=np.float64)
        point = pts[vs[i], us[i]]
        t1 = time.perf_counter()
        cands = generate_candidates(obs, self.candidates_config(prep.candidate_seed), attention_center=point,
                                    attention_sigma=ATTENTION_SIGMA)
        timings = {"pointing": t1 - t0, "candidates": time.perf_counter() - t1}
        if not cands:
            return MethodDecision(pixel, None, backend="none", timings=timings, outcome="no_grasp", stages=stages)
        order = selection_order(cands, None, 0.0, attention_center=point, attention_sigma=ATTENTION_SIGMA)
        return MethodDecision(pixel, cands[order[0]], [cands[i] for i in order[1:]], backend="none",
                              timings=timings, stages=stages)


RANDOM_POINT_MIN_HEIGHT = 0.005
ATTENTION_SIGMA = 0.03
ORACLE_LAMBDA = 1.0



def run_methods(prep: PreparedEpisode, methods, runtime: Runtime, rrd: str | Path | None = None) -> list[EpisodeRecord]:
    """Every method on one prepared episode, in order; a failing method is recorded and the others go on."""
    records = []
    # Recordings show each method's own world after its grasp, so only runs without them share executions.
    executions: dict | None = {} if rrd is None else None
    for method in methods:
        t = time.perf_counter()
        try:
            decided = runtime.decide(prep, method)
        except Exception as exc:  # one method's failure must not cost the episode's other methods
            decided = MethodDecision(None, None, error=f"{type(exc).__name__}: {exc}", stages=method_stages(method))
        decided.timings.setdefault("decide", time.perf_counter() - t)
        rec = score(prep, method.name, decided, runtime.min_lift, executions)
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
                config: EpisodeConfig | None = None, tasks_csv=None,
                decide_overrides: dict | None = None) -> list[EpisodeRecord]:
    """``membank episode``: prepare one episode, run ``methods`` on it, optionally write rerun recordings."""
    from pipeline.eval.tasks import TASKS_CSV, load_tasks

    table = load_tasks(tasks_csv or TASKS_CSV)
    if task not in table:
        raise ValueError(f"unknown task {task!r}; known: {', '.join(table)}")
    runtime = Runtime(bank, backend, weights, decide_overrides=decide_overrides)
    prep = prepare_episode(table[task], scene, seed, config)
    try:
        return run_methods(prep, methods, runtime, rrd)
    finally:
        prep.close()
