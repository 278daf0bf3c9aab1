"""What one grasp episode leaves behind: a flat, JSON-able record (one line of ``episodes.jsonl``).

Kept apart from the episode runner so that the evaluation's report code reads records without importing
the simulator.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

RECORDS_FILE = "episodes.jsonl"
# The stage funnel of a record, in order (pipeline.eval.methods and pipeline.eval.episode.score fill it).
FUNNEL = ("target_on_object", "topk_has_part", "source_matches_part", "contact_on_part", "executed", "success")

# Outcome codes, after the VGN/burg taxonomy (robot-and-grasping.md §3.3) plus the decision's own failures.
OUTCOMES = (
    "success",  # lifted and held, fingers on the intended part
    "wrong_part",  # lifted and held, but the fingers touch another part (or another object)
    "slipped",  # closed on something, lost it during the lift
    "no_contact",  # closed on nothing
    "unreachable",  # the arm refused the grasp (reach, workspace, IK)
    "collision",  # the approach hit the scene before closing
    "no_grasp",  # the decision produced no grasp (no candidates)
    "pointing_failed",  # the pointing gesture did not define a target
    "error",  # anything else; the message is in ``error``
)


@dataclass
class EpisodeRecord:
    """One (episode, method) result.

    Attributes:
        task, scene, seed: the episode (same triple → same scene, gestures and noise).
        method: the evaluated method (pipeline variant or baseline).
        split: the task's category split, 'seen' | 'unseen'.
        outcome: one of :data:`OUTCOMES`.
        success: the paper's SR criterion: object lifted and held AND fingers on the intended part.
        lifted: the target object was raised and held, whatever the fingers touched.
        part_contact: a finger touched the intended part at the end of the lift.
        dtm: Robo-ABC DTM of the method's contact point against the intended part's mask in the full
            observation image; NaN when the method produced no point.
        dtm_crop: the same in the target crop (the paper's scale; :func:`pipeline.eval.episode.target_crop`).
        point: ``[u, v]`` the method's contact point in the observation image, or None.
        backend: the feature backend the decision used.
        retrieved: triplet ids the decision used (best first).
        timings: seconds per stage.
        error: the message when something failed.
        funnel: stage → reached (bool) or None where the method has no such stage: ``target_on_object``,
            ``topk_has_part``, ``source_matches_part``, ``contact_on_part``, ``executed``, ``success``
            (:mod:`pipeline.eval.methods`).
        objects: objects in the scene (chance of picking the target without pointing is 1 / objects).
        gesture_error_mm: ``{'pointing', 'grasp'}`` → mean 3-D joint error of the sensed gesture, mm
            (None where no hand was sensed); the same for every method of an episode.
        plan_rank: which of the decision's grasps, in selection order, the arm carried out (0: the chosen
            one; more when the arm could not carry out those before it); None when none was executed.
    """

    task: str
    scene: str
    seed: int
    method: str
    split: str = "seen"
    outcome: str = "error"
    success: bool = False
    lifted: bool = False
    part_contact: bool = False
    dtm: float = math.nan
    point: list[float] | None = None
    backend: str = ""
    retrieved: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    error: str | None = None
    dtm_crop: float = math.nan
    funnel: dict[str, bool | None] = field(default_factory=dict)
    objects: int = 0
    gesture_error_mm: dict[str, float | None] = field(default_factory=dict)
    plan_rank: int | None = None

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise ValueError(f"unknown episode outcome {self.outcome!r}; expected one of {OUTCOMES}")

    @property
    def episode(self) -> str:
        """The episode's key, shared by every method run on it."""
        return f"{self.task}/{self.scene}/{self.seed}"

    @property
    def key(self) -> tuple[str, str]:
        return self.method, self.episode

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("dtm", "dtm_crop"):
            d[k] = None if math.isnan(getattr(self, k)) else getattr(self, k)
        return d

    @classmethod
    def from_json(cls, d: dict) -> EpisodeRecord:
        known = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        for k in ("dtm", "dtm_crop"):
            if d.get(k) is None:
                d[k] = math.nan
        return cls(**d)


class RecordStore:
    """Append-only JSONL of :class:`EpisodeRecord` under ``OUT/episodes.jsonl``; the resume state."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.path = self.out / RECORDS_FILE

    def load(self) -> list[EpisodeRecord]:
        """Every readable record; a torn or foreign line is skipped (the latest record of a key wins)."""
        if not self.path.exists():
            return []
        by_key: dict[tuple[str, str], EpisodeRecord] = {}
        with self.path.open() as f:
            for line in f:
                try:
                    rec = EpisodeRecord.from_json(json.loads(line))
                except (json.JSONDecodeError, TypeError, ValueError):
                    continue
                by_key[rec.key] = rec
        return list(by_key.values())

    def done(self) -> set[tuple[str, str]]:
        return {r.key for r in self.load()}

    def append(self, records: Iterable[EpisodeRecord]) -> None:
        lines = "".join(json.dumps(r.to_json(), sort_keys=True) + "\n" for r in records)
        if not lines:
            return
        with self.path.open("a") as f:
            # A previous crash may have left a torn line without its newline; start on a fresh line.
            if f.tell() > 0:
                with self.path.open("rb") as r:
                    r.seek(-1, os.SEEK_END)
                    if r.read(1) != b"\n":
                        f.write("\n")
            f.write(lines)
            f.flush()
            os.fsync(f.fileno())
