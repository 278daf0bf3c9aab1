"""The synthetic world's data tables (``pipeline/sim/tables/*.csv``): categories, parts, HOI4D ids, palette.

``categories()`` and ``parts(category)`` read the tables once. See ``pipeline/sim/tables/README.md`` for
what each column means and where the HOI4D ids and palette indices come from.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

TABLES_DIR = Path(__file__).resolve().parent / "tables"
CATEGORIES_CSV = "categories.csv"
PARTS_CSV = "parts.csv"

RIGHT_HAND_INDEX = 2  # HOI4D: palette index 2 is always the right hand.


@dataclass(frozen=True)
class PartInfo:
    """One row of ``parts.csv``."""

    category: str
    part: str
    palette_index: int
    hoi4d_label: str
    density: float  # kg/m³, effective (solid primitives stand for hollow objects)
    lateral_friction: float


@dataclass(frozen=True)
class CategoryInfo:
    """One row of ``categories.csv`` plus its parts in table order (the first part is the base link)."""

    name: str
    split: str  # 'seen' | 'unseen'
    hoi4d_id: str  # 'C2' …
    hoi4d_status: str  # 'official' | 'inferred' | 'none'
    hoi4d_name: str
    objpose_label: str
    left_hand_index: int | None
    task_id: str
    task: str
    parts: tuple[PartInfo, ...]

    def part(self, name: str) -> PartInfo:
        for info in self.parts:
            if info.part == name:
                return info
        raise ValueError(f"category {self.name!r} has no part {name!r}; parts: {[q.part for q in self.parts]}")


def _read(name: str) -> list[dict[str, str]]:
    path = TABLES_DIR / name
    if not path.is_file():
        raise FileNotFoundError(
            f"synthetic-world table {path} is missing: the installed package lacks its data files "
            "(reinstall membank; the tables ship as package data of pipeline.sim.tables)"
        )
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@lru_cache(maxsize=1)
def categories() -> dict[str, CategoryInfo]:
    """All categories by name, in table order."""
    part_rows: dict[str, list[PartInfo]] = {}
    for row in _read(PARTS_CSV):
        part_rows.setdefault(row["category"], []).append(
            PartInfo(
                row["category"],
                row["part"],
                int(row["palette_index"]),
                row["hoi4d_label"],
                float(row["density_kg_m3"]),
                float(row["lateral_friction"]),
            )
        )
    out = {}
    for row in _read(CATEGORIES_CSV):
        name = row["category"]
        if name not in part_rows:
            raise ValueError(f"{TABLES_DIR / CATEGORIES_CSV}: category {name!r} has no rows in {PARTS_CSV}")
        out[name] = CategoryInfo(
            name=name,
            split=row["split"],
            hoi4d_id=row["hoi4d_id"],
            hoi4d_status=row["hoi4d_status"],
            hoi4d_name=row["hoi4d_name"],
            objpose_label=row["objpose_label"],
            left_hand_index=int(row["left_hand_index"]) if row["left_hand_index"] else None,
            task_id=row["task_id"],
            task=row["task"],
            parts=tuple(part_rows[name]),
        )
    return out


def category(name: str) -> CategoryInfo:
    """One category; ``ValueError`` naming the known ones otherwise."""
    table = categories()
    if name not in table:
        raise ValueError(f"unknown synthetic category {name!r}; known: {', '.join(table)}")
    return table[name]


def seen_categories() -> list[str]:
    return [c.name for c in categories().values() if c.split == "seen"]


def unseen_categories() -> list[str]:
    return [c.name for c in categories().values() if c.split == "unseen"]
