"""What one grasp episode leaves behind: a flat, JSON-able record (one line of ``episodes.jsonl``).

Kept apart from the episode runner so that the evaluation's report code reads records without importing
the simulator.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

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
        dtm: Robo-ABC DTM of the transferred point against the intended part's mask in the full
            observation image; NaN when the method produced no point.
        point: ``[u, v]`` the method's contact point in the observation image, or None.
        backend: the feature backend the decision used.
        retrieved: triplet ids the decision used (best first).
        timings: seconds per stage.
        error: the message when something failed.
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
        d["dtm"] = None if math.isnan(self.dtm) else self.dtm
        return d

    @classmethod
    def from_json(cls, d: dict) -> EpisodeRecord:
        known = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        if d.get("dtm") is None:
            d["dtm"] = math.nan
        return cls(**d)
