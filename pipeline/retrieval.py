"""Hierarchical retrieval from the memory bank (paper §III-B, Alg. 1): gesture top-K, then image top-1.

Stage 1, :class:`GestureIndex`: cosine similarity between the query's canonical gesture
(:func:`membank.hand.canonicalize`, a flattened ``(63,)`` vector) and every stored gesture, exact top-K by
one float32 matrix–vector product. Stage 2, :class:`ImageRanker`: among those K, the source crop whose
global image embedding is closest (cosine) to the target ROI crop's.

Chirality: a stored ``gesture`` is already canonical, with left hands mirrored into right-hand form
(membank.hand's single mirroring rule). With ``mirror=True`` (default) a query of either hand is compared
with every stored gesture; with ``mirror=False`` only with stored gestures of the query's own hand, as in
Alg. 1 where chirality ◇ is fixed.

Which triplets take part is decided by a SQL predicate on the bank's ``bank`` view (curation applied),
evaluated by DuckDB when the index is built, e.g. ``where="category IN ('Mug', 'Kettle')"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from membank import hand, schema
from membank.hand import HAND_SIDES, HandSide

if TYPE_CHECKING:
    from membank.bank import Bank
    from pipeline.features import ImageEmbedder

GESTURE_DIM = hand.NUM_JOINTS * 3

# Columns of a memory entry that transfer needs, read only for the few retrieved rows.
ENTRY_COLUMNS = ("triplet_id", "hand_side", "category", "gesture", "image", "object_mask", "contact_points")


def _unit_rows(x: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    if (norms <= 0).any():
        raise ValueError(f"{int((norms <= 0).sum())} gesture vectors are all zero; not canonical gestures")
    return (x / norms).astype(np.float32)


class GestureIndex:
    """Exact cosine top-K over canonical gestures (Alg. 1, step 2).

    Holds a contiguous ``(N, 63)`` float32 matrix of unit rows, sorted by hand side so that each side is one
    slice (``mirror=False`` searches a slice, never a copy).
    """

    def __init__(self, ids: Sequence[str], gestures: np.ndarray, sides: Sequence[str], mirror: bool = True):
        """
        Args:
            ids: ``(N,)`` triplet ids.
            gestures: ``(N, 21, 3)`` or ``(N, 63)`` canonical gestures (the bank's ``gesture`` column).
            sides: ``(N,)`` 'right' | 'left', the hand each gesture was recorded with.
            mirror: compare queries with both hands' gestures (see the module docs).
        """
        g = np.asarray(gestures, dtype=np.float32)
        g = g.reshape(len(g), -1) if len(g) else g.reshape(0, GESTURE_DIM)
        if g.shape[1] != GESTURE_DIM:
            raise ValueError(f"canonical gestures have {GESTURE_DIM} values (21 × 3), got {g.shape[1]}")
        ids_arr = np.asarray(ids, dtype=object)
        side_arr = np.asarray(sides, dtype=object)
        if not len(ids_arr) == len(side_arr) == len(g):
            raise ValueError(f"{len(ids_arr)} ids, {len(side_arr)} sides and {len(g)} gestures differ in number")
        unknown = set(side_arr.tolist()) - set(HAND_SIDES)
        if unknown:
            raise ValueError(f"hand_side must be 'right' or 'left', got {sorted(map(str, unknown))}")
        if not np.isfinite(g).all():
            raise ValueError("gesture vectors contain NaN or infinity")
        order = np.argsort(side_arr == "left", kind="stable")
        self.ids = ids_arr[order]
        self.sides = side_arr[order]
        self.vectors = np.ascontiguousarray(_unit_rows(g[order]))
        self.mirror = mirror
        n_right = int((self.sides == "right").sum())
        self._slices = {"right": slice(0, n_right), "left": slice(n_right, len(self.ids))}

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def from_keypoints(
        cls, ids: Sequence[str], keypoints_3d: np.ndarray, sides: Sequence[str], mirror: bool = True
    ) -> GestureIndex:
        """From raw ``(N, 21, 3)`` joints (any metric frame); canonicalised here."""
        return cls(ids, hand.canonicalize_batch(keypoints_3d, np.asarray(sides, dtype=object)), sides, mirror)

    @classmethod
    def from_table(cls, table: pa.Table, mirror: bool = True) -> GestureIndex:
        """From an Arrow table with ``triplet_id``, ``hand_side`` and ``gesture`` columns."""
        return cls(
            table.column("triplet_id").to_pylist(),
            schema.gestures(table),
            table.column("hand_side").to_pylist(),
            mirror,
        )

    @classmethod
    def from_bank(cls, bank: Bank, where: str | None = None, mirror: bool = True) -> GestureIndex:
        """From a bank's ``bank`` view (rejected triplets excluded), filtered by the SQL ``where`` in DuckDB."""
        return cls.from_table(bank.select(("triplet_id", "hand_side", "gesture"), where), mirror)

    def query_vector(self, query_keypoints: np.ndarray, side: HandSide) -> np.ndarray:
        """``(63,)`` float32 unit canonical vector of a query hand ``(21, 3)``."""
        return _unit_rows(hand.canonicalize(query_keypoints, side).reshape(1, -1))[0]

    def topk(self, query_keypoints: np.ndarray, side: HandSide, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """The K stored gestures most similar to a query hand.

        Args:
            query_keypoints: ``(21, 3)`` joints of the grasp gesture, camera frame (any rigid frame, any scale).
            side: the query hand, 'right' | 'left'.
            k: how many to return (fewer when the searched set is smaller).

        Returns:
            ``ids`` ``(k,)`` object array of triplet ids and ``scores`` ``(k,)`` float32 cosine similarities,
            best first; equal scores in stored order.
        """
        return self.topk_vector(self.query_vector(query_keypoints, side), side, k)

    def topk_vector(self, query: np.ndarray, side: HandSide, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`topk` for an already canonical, unit ``(63,)`` query vector."""
        if side not in HAND_SIDES:
            raise ValueError(f"hand side must be 'right' or 'left', got {side!r}")
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        rows = slice(0, len(self.ids)) if self.mirror else self._slices[side]
        scores = self.vectors[rows] @ np.asarray(query, dtype=np.float32)
        k = min(k, len(scores))
        if k == 0:
            return np.empty(0, dtype=object), np.empty(0, dtype=np.float32)
        top = np.argpartition(-scores, k - 1)[:k] if k < len(scores) else np.arange(len(scores))
        top = top[np.lexsort((top, -scores[top]))]
        return self.ids[rows][top], scores[top]


@dataclass
class MemoryEntry:
    """One retrieved triplet, decoded: what transfer needs.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB source crop I^S.
        mask: ``(H, W)`` bool object mask in that crop.
        contact_points: ``(k, 2)`` float32 (u, v) C^S in crop pixels.
        gesture: ``(21, 3)`` float32 canonical gesture.
    """

    triplet_id: str
    image: np.ndarray
    mask: np.ndarray
    contact_points: np.ndarray
    gesture: np.ndarray
    hand_side: str = "right"
    category: str | None = None


def entries_from_table(table: pa.Table) -> list[MemoryEntry]:
    """Decode the rows of an Arrow table with :data:`ENTRY_COLUMNS` into entries."""
    gestures = schema.gestures(table)
    points = schema.contact_points(table)
    cols = {c: table.column(c).to_pylist() for c in ("triplet_id", "hand_side", "category", "image", "object_mask")}
    return [
        MemoryEntry(
            triplet_id=cols["triplet_id"][i],
            image=schema.decode_image(cols["image"][i]),
            mask=schema.decode_mask(cols["object_mask"][i]),
            contact_points=points[i],
            gesture=gestures[i],
            hand_side=cols["hand_side"][i],
            category=cols["category"][i],
        )
        for i in range(table.num_rows)
    ]


class Memory:
    """The memory bank as retrieval sees it: a gesture index, entries by id, and image embeddings.

    Built from a :class:`membank.bank.Bank` (entries and precomputed embeddings are read through its
    when asked for) or from in-memory :class:`MemoryEntry` objects (tests, notebooks).
    """

    def __init__(self, index: GestureIndex, bank: Bank | None = None, entries: Sequence[MemoryEntry] = (),
                 table: pa.Table | None = None):
        """``table``: the bank rows (:data:`ENTRY_COLUMNS`) behind ``index``, still encoded; entries are
        decoded from it when first asked for, so a decision reads nothing from disk."""
        self.index = index
        self.bank = bank
        self._entries = {e.triplet_id: e for e in entries}
        self._table = table
        self._rows = {} if table is None else {t: i for i, t in enumerate(table.column("triplet_id").to_pylist())}
        self._embeddings: dict[str, dict[str, np.ndarray]] = {}

    @classmethod
    def from_bank(cls, bank: Bank, where: str | None = None, mirror: bool = True) -> Memory:
        """The filtered ``bank`` view read once: gestures indexed, crops and masks kept encoded."""
        table = bank.select(ENTRY_COLUMNS, where)
        return cls(GestureIndex.from_table(table, mirror), bank=bank, table=table)

    @classmethod
    def from_entries(cls, entries: Sequence[MemoryEntry], mirror: bool = True) -> Memory:
        index = GestureIndex(
            [e.triplet_id for e in entries], np.stack([e.gesture for e in entries]), [e.hand_side for e in entries],
            mirror,
        )
        return cls(index, entries=entries)

    @property
    def ids(self) -> np.ndarray:
        """Every triplet id that takes part in retrieval (after the filter)."""
        return self.index.ids

    def entries(self, ids: Sequence[str]) -> list[MemoryEntry]:
        """The decoded entries, in the order of ``ids``."""
        held = [self._rows[i] for i in ids if i not in self._entries and i in self._rows]
        if held:
            # Row slices, not ``take``: building its index array makes pyarrow import pandas (~0.5 s cold).
            for e in entries_from_table(pa.concat_tables([self._table.slice(i, 1) for i in held])):
                self._entries[e.triplet_id] = e
        missing = [i for i in ids if i not in self._entries]
        if missing:
            if self.bank is None:
                raise KeyError(f"triplets not in memory: {missing[:5]}")
            for e in entries_from_table(self.bank.select(ENTRY_COLUMNS, ids=missing)):
                self._entries[e.triplet_id] = e
            still = [i for i in missing if i not in self._entries]
            if still:
                raise KeyError(f"triplets not in bank {self.bank.root}: {still[:5]}")
        return [self._entries[i] for i in ids]

    def embeddings(self, ids: Sequence[str], embedder: ImageEmbedder) -> np.ndarray:
        """``(len(ids), D)`` float32 unit image embeddings of the source crops.

        Read from ``BANK/embeddings/<embedder.name>/`` where precomputed (``membank embed``; all of the
        memory's at the first call), otherwise computed now and kept for the next call.
        """
        cache = self._embeddings.get(embedder.name)
        if cache is None:
            cache = self._embeddings[embedder.name] = {}
            if self.bank is not None and embedder.name in self.bank.embedding_models():
                # Every stored vector of the memory in one read, on the first use of this embedder.
                stored_ids, vectors = self.bank.embeddings(embedder.name, ids=list(self.ids))
                cache.update(zip(stored_ids, vectors, strict=True))
        todo = [i for i in ids if i not in cache]
        if todo:
            entries = self.entries(todo)
            vectors = embedder.embed([e.image for e in entries], [e.mask for e in entries])
            cache.update(zip(todo, vectors, strict=True))
        out = np.stack([cache[i] for i in ids]) if ids else np.zeros((0, 0), np.float32)
        return out.astype(np.float32)


class ImageRanker:
    """Stage 2 of the hierarchy: order candidate source crops by cosine similarity to the target ROI crop."""

    def __init__(self, embedder: ImageEmbedder, memory: Memory):
        self.embedder = embedder
        self.memory = memory

    def rank(
        self, ids: Sequence[str], target_image: np.ndarray, target_mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``ids`` reordered best first, with their ``(n,)`` float32 cosine similarities to the target crop."""
        ids = list(ids)
        if not ids:
            return np.empty(0, dtype=object), np.empty(0, dtype=np.float32)
        target = self.embedder.embed([target_image], [target_mask])[0]
        sources = self.memory.embeddings(ids, self.embedder)
        if sources.shape[1] != target.shape[0]:
            raise ValueError(
                f"stored {self.embedder.name!r} embeddings have {sources.shape[1]} dims but the backend gives "
                f"{target.shape[0]}; recompute them with `membank embed BANK --model {self.embedder.name}`"
            )
        scores = sources @ target
        order = np.argsort(-scores, kind="stable")
        return np.asarray(ids, dtype=object)[order], scores[order].astype(np.float32)
