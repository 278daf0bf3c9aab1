"""Grasp tasks of the episode suite: which part of which category to grasp, how a person would show it.

A task (``pipeline/eval/tasks.csv``) names a category and part of the synthetic world, the grasp type
the person shows with the grasp gesture (a named pose of the parametric hand), and the intended gripper
orientation as two words:

- ``approach``: ``down`` (top-down: approach = −z of the base) or ``side`` (horizontal, from the robot
  towards the part);
- ``closing`` (the finger direction): for ``down``, ``across`` or ``along`` the part's long horizontal
  axis, or ``radial`` (horizontal, from the object's vertical axis towards the target point: a rim pinch);
  for ``side``, ``horizontal`` or ``vertical``.

The words become a rotation in the base frame from the part's own geometry (:func:`intended_rotation`), so
a task means the same thing for every instance, pose and size of its object. Only the oracle reference row
and the scoring use it: the simulated person (:mod:`pipeline.eval.user`) never sees an intended gripper
orientation, they show the hand they would hold the part with.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TASKS_CSV = Path(__file__).resolve().parent / "tasks.csv"

APPROACHES = ("down", "side")
CLOSINGS = {"down": ("across", "along", "radial"), "side": ("horizontal", "vertical")}
SPLITS = ("seen", "unseen")


@dataclass(frozen=True)
class Task:
    """One row of the task table.

    Attributes:
        name: ``'<category>.<part>'``-style id, e.g. ``'mug.handle'``.
        category: synthetic-world category name.
        part: the part (link label) to grasp.
        grasp_type: the hand pose name the person shows (parametric hand).
        approach: ``'down'`` | ``'side'``.
        closing: see the module docstring.
        split: ``'seen'`` (category in the bank) or ``'unseen'`` (held out of ingestion).
        phrase: the verb–noun phrase a language baseline gets.
    """

    name: str
    category: str
    part: str
    grasp_type: str
    approach: str
    closing: str
    split: str
    phrase: str

    def __post_init__(self) -> None:
        if self.approach not in APPROACHES:
            raise ValueError(f"task {self.name!r}: approach must be one of {APPROACHES}, got {self.approach!r}")
        if self.closing not in CLOSINGS[self.approach]:
            raise ValueError(
                f"task {self.name!r}: closing for approach {self.approach!r} must be one of "
                f"{CLOSINGS[self.approach]}, got {self.closing!r}"
            )
        if self.split not in SPLITS:
            raise ValueError(f"task {self.name!r}: split must be one of {SPLITS}, got {self.split!r}")


def load_tasks(path: str | Path = TASKS_CSV) -> dict[str, Task]:
    """The task table, by name. A malformed row is a ``ValueError`` naming the file and row."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"task table not found: {path}")
    tasks: dict[str, Task] = {}
    with path.open(newline="") as f:
        for line, row in enumerate(csv.DictReader(f), start=2):
            try:
                task = Task(
                    name=row["task"],
                    category=row["category"],
                    part=row["part"],
                    grasp_type=row["grasp_type"],
                    approach=row["approach"],
                    closing=row["closing"],
                    split=row["split"],
                    phrase=row["phrase"],
                )
            except (KeyError, TypeError, ValueError) as e:
                raise ValueError(f"{path}:{line}: bad task row {row}: {e}") from e
            if task.name in tasks:
                raise ValueError(f"{path}:{line}: task {task.name!r} is listed twice")
            tasks[task.name] = task
    if not tasks:
        raise ValueError(f"{path}: no tasks")
    return tasks


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def long_horizontal_axis(points_base: np.ndarray) -> np.ndarray:
    """``(3,)`` unit horizontal direction of largest spread of ``(N, 3)`` base-frame points (sign: +x first)."""
    xy = np.asarray(points_base, dtype=np.float64)[:, :2]
    xy = xy - xy.mean(axis=0)
    if len(xy) < 2 or not np.any(xy):
        return np.array([1.0, 0.0, 0.0])
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    axis = np.array([vt[0, 0], vt[0, 1], 0.0])
    if axis[0] < 0 or (axis[0] == 0 and axis[1] < 0):
        axis = -axis
    return axis


def intended_rotation(
    task: Task,
    part_points_base: np.ndarray,
    target_base: np.ndarray | None = None,
    object_axis_base: np.ndarray | None = None,
    base_origin: np.ndarray | None = None,
) -> np.ndarray:
    """The gripper orientation the task asks for, ``(3, 3)`` base frame, GraspNet columns (approach, closing, ×).

    Args:
        task: the task.
        part_points_base: ``(N, 3)`` points on the part in the base frame (z up), metres.
        target_base: ``(3,)`` the point the person means (needed for ``radial``).
        object_axis_base: ``(3,)`` a point on the object's vertical axis (needed for ``radial``).
        base_origin: ``(3,)`` where the robot stands (for ``side`` approaches); default the base origin.
    """
    pts = np.asarray(part_points_base, dtype=np.float64)
    long_axis = long_horizontal_axis(pts)
    up = np.array([0.0, 0.0, 1.0])
    if task.approach == "down":
        approach = -up
        if task.closing == "radial":
            if target_base is None or object_axis_base is None:
                raise ValueError(f"task {task.name!r}: a radial closing needs the target point and the object axis")
            closing = np.asarray(target_base, dtype=np.float64) - np.asarray(object_axis_base, dtype=np.float64)
            closing[2] = 0.0
            if np.linalg.norm(closing) < 1e-6:
                closing = np.cross(up, long_axis)
        else:
            closing = long_axis if task.closing == "along" else np.cross(up, long_axis)
    else:
        origin = np.zeros(3) if base_origin is None else np.asarray(base_origin, dtype=np.float64)
        towards = pts.mean(axis=0) - origin
        towards[2] = 0.0
        if np.linalg.norm(towards) < 1e-6:
            towards = np.array([1.0, 0.0, 0.0])
        approach = _unit(towards)
        closing = up if task.closing == "vertical" else np.cross(up, approach)
    closing = _unit(closing - approach * np.dot(closing, approach))
    return np.column_stack([approach, closing, np.cross(approach, closing)])
