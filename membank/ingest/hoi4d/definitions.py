"""HOI4D's official tables: categories, tasks, and what each 2Dseg palette index means per category.

Loaded from package data (``membank/ingest/hoi4d/tables/*.csv``), so an installed membank needs no
download. Palette index 2 is always the right hand; the left hand has a per-category index (C8, C17: 6;
C20: 3); every other non-zero index is an object part.
"""

from __future__ import annotations

import csv
import functools
import io
from dataclasses import dataclass, field
from importlib.resources import files

TABLES_PACKAGE = "membank.ingest.hoi4d.tables"
CATEGORIES_FILE = "categories.csv"
LABELS_FILE = "motion_segmentation_label.csv"
TASKS_FILE = "task_definitions.csv"

RIGHT_HAND_INDEX = 2
BACKGROUND_INDEX = 0
NUM_LABELS = 6  # palette indices 1..6 are defined in the label table
_HAND_LABELS = {"right hand": "right", "left hand": "left"}


@dataclass(frozen=True)
class Category:
    """One HOI4D object category.

    ``name`` is the README's mapping name ('ToyCar'); categories without a public name (C10, C15, C16,
    C19) get their id as name and ``public = False``. ``labels`` maps palette index → part label.
    """

    category_id: str
    name: str
    display_name: str
    public: bool
    articulated: bool | None
    labels: dict[int, str] = field(default_factory=dict)
    tasks: dict[str, str] = field(default_factory=dict)

    @property
    def left_hand_index(self) -> int | None:
        """Palette index of the left hand, or None when the category's masks have no left hand."""
        return next((i for i, lab in self.labels.items() if _HAND_LABELS.get(lab.lower()) == "left"), None)

    def hand_index(self, side: str) -> int | None:
        """Palette index of the ``side`` hand ('right' | 'left'), or None when it is not labelled."""
        return RIGHT_HAND_INDEX if side == "right" else self.left_hand_index

    @property
    def object_indices(self) -> tuple[int, ...]:
        """Palette indices that are object parts (not background, not a hand).

        Categories without a label table treat every index but background and the right hand as object.
        """
        if not self.labels:
            return tuple(i for i in range(1, 10) if i != RIGHT_HAND_INDEX)
        return tuple(i for i, lab in sorted(self.labels.items()) if lab.lower() not in _HAND_LABELS)

    def part_label(self, index: int) -> str:
        """Label of palette ``index`` ('Handle'), or ``'part <index>'`` when the table does not name it."""
        return self.labels.get(index, f"part {index}")

    def task_name(self, task_id: str) -> str:
        """Task name for 'T1'…'T6', or '' when the table has none."""
        return self.tasks.get(task_id, "")


def _read_csv(name: str) -> list[dict[str, str]]:
    text = (files(TABLES_PACKAGE) / name).read_text(encoding="utf-8-sig")
    return list(csv.DictReader(io.StringIO(text)))


@functools.cache
def categories() -> dict[str, Category]:
    """All category ids 'C1'…'C20' → :class:`Category`."""
    labels = {row["Category ID"]: row for row in _read_csv(LABELS_FILE)}
    tasks = {row["Category ID"]: row for row in _read_csv(TASKS_FILE)}
    out = {}
    for row in _read_csv(CATEGORIES_FILE):
        cid = row["category_id"]
        lab_row, task_row = labels.get(cid, {}), tasks.get(cid, {})
        part_labels = {i: lab_row[f"Lable {i}"].strip() for i in range(1, NUM_LABELS + 1) if lab_row.get(f"Lable {i}")}
        task_names = {
            f"T{i}": task_row[f"T{i}"].strip()
            for i in range(1, 7)
            if task_row.get(f"T{i}") and task_row[f"T{i}"].strip() != "N/A"
        }
        public = bool(row["name"])
        out[cid] = Category(
            category_id=cid,
            name=row["name"] or cid,
            display_name=lab_row.get("Category", "") or row["name"] or cid,
            public=public,
            articulated=bool(int(row["articulated"])) if row["articulated"] else None,
            labels=part_labels,
            tasks=task_names,
        )
    return out


def category(category_id: str) -> Category:
    """The :class:`Category` of 'C<n>'; unknown ids are a ``ValueError`` naming the known ones."""
    cats = categories()
    if category_id not in cats:
        raise ValueError(f"unknown HOI4D category id {category_id!r}; known: {', '.join(cats)}")
    return cats[category_id]


def category_ids_for(names_or_ids: list[str]) -> set[str]:
    """Resolve names ('Mug', 'toycar', 'Toy Car') or ids ('C2') to ids; unknown entries are a ``ValueError``."""
    cats = categories()
    by_name = {}
    for c in cats.values():
        for key in (c.category_id, c.name, c.display_name):
            by_name[key.lower().replace(" ", "")] = c.category_id
    out = set()
    for item in names_or_ids:
        key = item.strip().lower().replace(" ", "")
        if key not in by_name:
            raise ValueError(f"unknown HOI4D category {item!r}; known: {', '.join(c.name for c in cats.values())}")
        out.add(by_name[key])
    return out
