"""Curating a bank: the append-only curation log, dedupe, splits, and stats/outlier queries.

Every decision is a row of the curation log, ``BANK/curation/*.parquet``, one file per command, written
atomically (a temp file renamed into place), so concurrent commands never lose each other's rows and a
crashed command leaves nothing half-written. The bank's DuckDB ``bank`` view applies the log: a triplet
is rejected when its latest flag/unflag is 'flag'; 'relabel' rows overwrite one string field (for
splits, the field 'split'). Nothing here edits triplet shards.

Log columns: triplet_id, action ('flag' | 'unflag' | 'relabel'), field, value (null unless relabel),
reason, time (timestamp[us, UTC]), author.
"""

from __future__ import annotations

import getpass
import os
import re
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from membank import hand, schema
from membank.bank import CURATION_DIR, CURATION_SCHEMA, Bank
from membank.storage import Location

# One file per command; the UTC stamp first so a directory listing reads as the history.
CURATION_FILE = "{stamp}_{command}_{uid}.parquet"
ACTIONS: tuple[str, ...] = ("flag", "unflag", "relabel")
SPLIT_FIELD = "split"
RELABEL_FIELDS: tuple[str, ...] = (*schema.RELABEL_FIELDS, SPLIT_FIELD)

@dataclass(frozen=True)
class Decision:
    """One curation decision about one triplet."""

    triplet_id: str
    action: str
    reason: str = ""
    field: str | None = None
    value: str | None = None

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ValueError(f"curation action must be one of {ACTIONS}, got {self.action!r}")
        if self.action == "relabel":
            if self.field not in RELABEL_FIELDS:
                raise ValueError(f"relabel field must be one of {RELABEL_FIELDS}, got {self.field!r}")
            if self.value is None:
                raise ValueError(f"relabel of {self.triplet_id} needs a value")
        elif self.field is not None or self.value is not None:
            raise ValueError(f"'{self.action}' takes no field/value (only 'relabel' does)")


def default_author() -> str:
    """``$MEMBANK_AUTHOR``, else the login name."""
    env = os.environ.get("MEMBANK_AUTHOR")
    if env:
        return env
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "unknown"


def curation_dir(bank: Bank) -> Location:
    """``BANK/curation/`` (local folder or any pyarrow filesystem)."""
    return bank.location / CURATION_DIR


def existing_ids(bank: Bank, ids: Iterable[str], view: str = "triplets") -> set[str]:
    """The subset of ``ids`` present in ``view``."""
    ids = list(dict.fromkeys(ids))
    if not ids:
        return set()
    con = bank.connect()
    try:
        con.register("_wanted", pa.table({"triplet_id": pa.array(ids, pa.string())}))
        rows = con.execute(f"select w.triplet_id from _wanted w join {view} t using (triplet_id)").fetchall()
    finally:
        con.close()
    return {r[0] for r in rows}


def record(
    bank: Bank,
    decisions: Sequence[Decision],
    command: str,
    author: str | None = None,
    time: datetime | None = None,
    check_ids: bool = True,
) -> Location | None:
    """Append ``decisions`` to the log as one new file; returns where (``None`` when there is nothing to
    record).

    Unknown triplet ids are an error naming them, and then nothing is written.
    """
    if not decisions:
        return None
    if check_ids:
        known = existing_ids(bank, (d.triplet_id for d in decisions))
        unknown = sorted({d.triplet_id for d in decisions} - known)
        if unknown:
            shown = ", ".join(unknown[:5]) + (" …" if len(unknown) > 5 else "")
            raise ValueError(f"{len(unknown)} triplet id(s) not in bank {bank.root}: {shown}")
    when = time or datetime.now(UTC)
    who = author or default_author()
    table = pa.table(
        {
            "triplet_id": [d.triplet_id for d in decisions],
            "action": [d.action for d in decisions],
            "field": [d.field for d in decisions],
            "value": [d.value for d in decisions],
            "reason": [d.reason for d in decisions],
            "time": [when] * len(decisions),
            "author": [who] * len(decisions),
        },
        schema=CURATION_SCHEMA,
    )
    safe_command = re.sub(r"[^A-Za-z0-9-]+", "-", command).strip("-") or "curate"
    stamp = when.strftime("%Y%m%dT%H%M%S%fZ")
    name = CURATION_FILE.format(stamp=stamp, command=safe_command, uid=uuid.uuid4().hex[:12])
    target = curation_dir(bank) / name
    if not target.is_local:
        # Object stores: one PUT is atomic by itself; nothing is visible until it completes.
        target.write_atomic(lambda out: pq.write_table(table, out))
        return target
    final = target.local_path()
    final.parent.mkdir(parents=True, exist_ok=True)
    # The temp name does not end in .parquet: DuckDB's glob (the curation view) matches hidden files too.
    tmp = final.with_name(f".{name}.{os.getpid()}.tmp")
    try:
        pq.write_table(table, tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def flag(bank: Bank, ids: Sequence[str], reason: str, author: str | None = None) -> Location | None:
    """Reject triplets (the ``bank`` view drops them) and say why."""
    return record(bank, [Decision(i, "flag", reason) for i in dict.fromkeys(ids)], "flag", author)


def unflag(bank: Bank, ids: Sequence[str], reason: str = "", author: str | None = None) -> Location | None:
    """Undo a flag: the triplets return to the ``bank`` view."""
    return record(bank, [Decision(i, "unflag", reason) for i in dict.fromkeys(ids)], "unflag", author)


def relabel(
    bank: Bank, ids: Sequence[str], field_name: str, value: str, reason: str = "", author: str | None = None
) -> Location | None:
    """Overwrite one string field (e.g. 'category') of triplets in the ``bank`` view."""
    decisions = [Decision(i, "relabel", reason, field_name, value) for i in dict.fromkeys(ids)]
    return record(bank, decisions, f"relabel-{field_name}", author)


def read_log(bank: Bank, triplet_id: str | None = None) -> pa.Table:
    """The whole curation log (or one triplet's history), oldest first."""
    files = curation_dir(bank).glob("*.parquet")
    if not files:
        return CURATION_SCHEMA.empty_table()
    table = pa.concat_tables([pq.read_table(f.path, filesystem=f.fs, schema=CURATION_SCHEMA) for f in files])
    if triplet_id is not None:
        table = table.filter(pc.equal(table.column("triplet_id"), triplet_id))
    return table.sort_by([("time", "ascending")])


# --- dedupe ---------------------------------------------------------------------------------------------

IMAGE_DESCRIPTOR = "thumbnail16"
_THUMB_SIZE = 16


def image_descriptor(png: bytes) -> np.ndarray:
    """membank's own cheap image descriptor: ``(768,)`` float32, unit norm.

    The crop resized (area average) to 16×16 RGB, each channel minus its mean, L2-normalised: the cosine of
    two descriptors is the normalised cross-correlation of the thumbnails, 1 for the same picture at any
    size or brightness offset. Used when the bank has no embeddings/<model>/ folder.
    """
    import cv2

    img = schema.decode_image(png).astype(np.float32)
    thumb = cv2.resize(img, (_THUMB_SIZE, _THUMB_SIZE), interpolation=cv2.INTER_AREA)
    thumb -= thumb.mean(axis=(0, 1), keepdims=True)
    vec = thumb.reshape(-1)
    norm = float(np.linalg.norm(vec))
    return vec / norm if norm > 0 else vec


def gesture_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """RMS joint distance between canonical gestures ``(..., 21, 3)``, in canonical units (index-MCP lengths)."""
    return np.sqrt(((np.asarray(a) - np.asarray(b)) ** 2).sum(axis=-1).mean(axis=-1))


# Stored crops are resampled from the source frame (points scaled, masks nearest-neighbour), so a contact
# on the object's rim can land a pixel off its mask; points this close (px) still count as on it.
CONTACT_TOLERANCE_PX = 1.5


def contacts_on_mask(points: np.ndarray, mask: np.ndarray, tolerance: float = CONTACT_TOLERANCE_PX) -> int:
    """How many ``(k, 2)`` (u, v) crop-pixel points lie within ``tolerance`` px of the ``(H, W)`` bool mask."""
    import cv2

    if len(points) == 0 or not mask.any():
        return 0
    # Exact Euclidean distance of every pixel to the nearest mask pixel (0 on the mask).
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    cols = np.rint(points[:, 0]).astype(int)
    rows = np.rint(points[:, 1]).astype(int)
    inside = (cols >= 0) & (cols < mask.shape[1]) & (rows >= 0) & (rows < mask.shape[0])
    return int((dist[rows[inside], cols[inside]] <= tolerance).sum())


@dataclass
class DuplicateGroup:
    """Near-duplicate triplets: ``keep`` is the best, ``drop`` the rest."""

    keep: str
    drop: list[str]
    quality: dict[str, tuple[int, int]] = field(default_factory=dict)


def _embeddings_for(bank: Bank, model: str, ids: list[str]) -> dict[str, np.ndarray]:
    con = bank.connect()
    try:
        con.register("_wanted", pa.table({"triplet_id": pa.array(ids, pa.string())}))
        view = "embeddings_" + re.sub(r"\W", "_", model)
        sql = f'select e.triplet_id, e.vector from "{view}" e join _wanted using (triplet_id)'
        table = con.sql(sql).to_arrow_table()
    finally:
        con.close()
    vectors = {}
    for tid, vec in zip(table.column("triplet_id").to_pylist(), table.column("vector").to_pylist(), strict=True):
        v = np.asarray(vec, np.float32)
        vectors[tid] = v / max(float(np.linalg.norm(v)), 1e-12)
    return vectors


def find_duplicates(
    bank: Bank,
    gesture_threshold: float = 0.05,
    image_threshold: float = 0.95,
    embedding: str | None = None,
) -> tuple[list[DuplicateGroup], str]:
    """Groups of near-duplicate triplets in the ``bank`` view, and the name of the image descriptor used.

    Two triplets are near-duplicates when their canonical gestures are within ``gesture_threshold``
    (:func:`gesture_distance`, RMS per joint in index-MCP lengths) AND the cosine similarity of their
    image descriptors is at least ``image_threshold``; groups are the connected components of that
    relation. Image descriptor: ``embeddings/<embedding>/`` when given, else the bank's only embedding
    model when it has exactly one, else :func:`image_descriptor`. The best of a group, the one kept, has
    the most contact points on its object mask, then the largest crop, then the smallest id.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    model = _descriptor_name(bank, embedding)
    con = bank.connect()
    try:
        base = con.sql("select triplet_id, gesture from bank order by triplet_id").to_arrow_table()
    finally:
        con.close()
    ids = base.column("triplet_id").to_pylist()
    if len(ids) < 2:
        return [], model
    gest = schema.fixed_array(base, "gesture", (hand.NUM_JOINTS * 3,)).astype(np.float32)
    # RMS over 21 joints ≤ t  ⇔  squared L2 of the flat 63-vector ≤ t²·21.
    radius2 = gesture_threshold**2 * hand.NUM_JOINTS
    close_any = np.zeros(len(ids), bool)
    for block, d2 in _blocked_sq_distances(gest, gest):
        close = d2 <= radius2
        close[np.arange(len(block)), block] = False
        close_any[block] = close.any(axis=1)
    involved = np.flatnonzero(close_any)
    if len(involved) == 0:
        return [], model
    inv_ids = [ids[i] for i in involved]
    thumbnails = model == IMAGE_DESCRIPTOR
    desc = _thumbnail_matrix(bank, inv_ids) if thumbnails else _embedding_matrix(bank, model, inv_ids)
    g_inv = gest[involved]
    edges_i, edges_j = [], []
    for block, d2 in _blocked_sq_distances(g_inv, g_inv):
        both = (d2 <= radius2) & (desc[block] @ desc.T >= image_threshold)
        both &= np.arange(len(inv_ids))[None, :] > block[:, None]  # each pair once, never with itself
        bi, bj = np.nonzero(both)
        edges_i.append(block[bi])
        edges_j.append(bj)
    ii, jj = np.concatenate(edges_i), np.concatenate(edges_j)
    if len(ii) == 0:
        return [], model
    graph = coo_matrix((np.ones(len(ii)), (ii, jj)), shape=(len(inv_ids), len(inv_ids)))
    _, labels = connected_components(graph, directed=False)
    members: dict[int, list[str]] = {}
    for idx in np.unique(np.concatenate([ii, jj])):
        members.setdefault(int(labels[idx]), []).append(inv_ids[idx])
    grouped = sorted(t for group in members.values() for t in group)
    columns = ("triplet_id", "object_mask", "contact_points", "image_width", "image_height")
    quality = {r["triplet_id"]: _quality(r) for r in _rows(bank, grouped, columns)}
    groups = []
    for group in members.values():
        ranked = sorted(group, key=lambda t: (-quality[t][0], -quality[t][1], t))
        groups.append(DuplicateGroup(ranked[0], ranked[1:], {t: quality[t] for t in ranked}))
    groups.sort(key=lambda g: g.keep)
    return groups, model


_BLOCK = 1024


def _blocked_sq_distances(a: np.ndarray, b: np.ndarray):
    """Yield (row indices of ``a``, their squared distances to every row of ``b``), ``_BLOCK`` rows at a time:
    all pairs in bounded memory."""
    sq_b = (b**2).sum(axis=1)
    for start in range(0, len(a), _BLOCK):
        rows = np.arange(start, min(start + _BLOCK, len(a)))
        blk = a[rows]
        yield rows, np.maximum((blk**2).sum(axis=1)[:, None] + sq_b[None, :] - 2.0 * blk @ b.T, 0.0)


def _thumbnail_matrix(bank: Bank, ids: list[str], batch_size: int = 256) -> np.ndarray:
    """``(len(ids), 768)`` :func:`image_descriptor` of each triplet, in ``ids`` order; crops are read a batch
    at a time, so memory holds descriptors, not images."""
    position = {t: i for i, t in enumerate(ids)}
    out = np.zeros((len(ids), 3 * _THUMB_SIZE**2), np.float32)
    con = bank.connect()
    try:
        con.register("_wanted", pa.table({"triplet_id": pa.array(ids, pa.string())}))
        reader = con.sql("select b.triplet_id, b.image from bank b join _wanted using (triplet_id)").to_arrow_reader(
            batch_size
        )
        for batch in reader:
            for tid, png in zip(batch.column(0).to_pylist(), batch.column(1).to_pylist(), strict=True):
                out[position[tid]] = image_descriptor(png)
    finally:
        con.close()
    return out


def _embedding_matrix(bank: Bank, model: str, ids: list[str]) -> np.ndarray:
    """``(len(ids), D)`` float32 unit vectors of ``embeddings/<model>/``, in ``ids`` order."""
    vectors = _embeddings_for(bank, model, ids)
    lacking = [t for t in ids if t not in vectors]
    if lacking:
        raise ValueError(f"embeddings/{model}/ has no vector for {len(lacking)} triplet(s), e.g. {lacking[0]}")
    return np.stack([vectors[t] for t in ids]).astype(np.float32)


def _quality(row: dict) -> tuple[int, int]:
    """(contact points on the mask, crop area): the larger, the better the triplet."""
    points = np.asarray(row["contact_points"], np.float32).reshape(-1, 2)
    return contacts_on_mask(points, schema.decode_mask(row["object_mask"])), row["image_width"] * row["image_height"]


def _descriptor_name(bank: Bank, embedding: str | None) -> str:
    models = bank.embedding_models()
    if embedding is not None:
        if embedding not in models:
            raise ValueError(f"bank {bank.root} has no embeddings/{embedding}/ (has: {', '.join(models) or 'none'})")
        return embedding
    return models[0] if len(models) == 1 else IMAGE_DESCRIPTOR


def dedupe(
    bank: Bank,
    gesture_threshold: float = 0.05,
    image_threshold: float = 0.95,
    embedding: str | None = None,
    dry_run: bool = False,
    author: str | None = None,
) -> tuple[list[DuplicateGroup], str, Location | None]:
    """Flag every near-duplicate but the best of its group, reason 'duplicate of <kept id>'.

    Returns the groups, the image descriptor used and the log file written (``None`` on a dry run or when
    nothing is duplicated). Running it again finds nothing new: flagged triplets are out of the view.
    """
    groups, model = find_duplicates(bank, gesture_threshold, image_threshold, embedding)
    decisions = [Decision(tid, "flag", f"duplicate of {g.keep}") for g in groups for tid in g.drop]
    path = None if dry_run else record(bank, decisions, "dedupe", author, check_ids=False)
    return groups, model, path


def _rows(bank: Bank, ids: list[str], columns: Sequence[str], view: str = "bank") -> list[dict]:
    con = bank.connect()
    try:
        con.register("_wanted", pa.table({"triplet_id": pa.array(ids, pa.string())}))
        cols = ", ".join(f"t.{c}" for c in columns)
        table = con.sql(f"select {cols} from {view} t join _wanted using (triplet_id)").to_arrow_table()
    finally:
        con.close()
    return table.to_pylist()


# --- splits ---------------------------------------------------------------------------------------------

SPLIT_KEYS: tuple[str, ...] = ("clip", "instance", "category")
_CATEGORY_PART = re.compile(r"^C\d+$")
_INSTANCE_PART = re.compile(r"^N\d+$")


def instance_key(clip: str, category_id: str | None = None) -> str:
    """The object instance a clip shows: HOI4D's ``C<k>/N<n>`` path parts; the whole clip when it has none.

    HOI4D clip paths read ``<camera>/H<h>/C<category>/N<instance>/S<scene>/s<setup>/T<task>``; one
    instance appears in many clips (other scenes, tasks, cameras), which is what a leak-free split must
    keep together.
    """
    parts = [p for p in clip.strip("/").split("/") if p]
    cat = next((p for p in parts if _CATEGORY_PART.match(p)), category_id or "")
    inst = next((p for p in parts if _INSTANCE_PART.match(p)), None)
    return f"{cat}/{inst}" if inst is not None else clip


def assign_splits(
    group_sizes: dict[str, int], ratios: Sequence[float], names: Sequence[str], seed: int = 0
) -> dict[str, str]:
    """Group key → split name, whole groups only, triplet counts as close to ``ratios`` as groups allow.

    Groups are visited largest first (ties in a seeded random order), each going to the split furthest
    below its target share: deterministic for a seed and independent of row order.
    """
    if len(ratios) != len(names):
        raise ValueError(f"{len(ratios)} ratios for {len(names)} split names")
    if len(set(names)) != len(names):
        raise ValueError(f"split names repeat: {list(names)}")
    r = np.asarray(ratios, dtype=float)
    if (r < 0).any() or r.sum() <= 0:
        raise ValueError(f"split ratios must be non-negative and not all zero, got {list(ratios)}")
    r = r / r.sum()
    keys = sorted(group_sizes)
    order = np.random.default_rng(seed).permutation(len(keys))
    visit = sorted((keys[i] for i in order), key=lambda k: -group_sizes[k])
    total = sum(group_sizes.values())
    counts = np.zeros(len(names))
    out = {}
    for key in visit:
        deficit = r * total - counts
        pick = int(np.argmax(np.where(r > 0, deficit, -np.inf)))
        out[key] = names[pick]
        counts[pick] += group_sizes[key]
    return out


def split(
    bank: Bank,
    by: str = "instance",
    ratios: Sequence[float] = (0.8, 0.1, 0.1),
    names: Sequence[str] = ("train", "val", "test"),
    seed: int = 0,
    dry_run: bool = False,
    author: str | None = None,
) -> tuple[dict[str, str], Location | None]:
    """Assign every triplet of the ``bank`` view to a split, keeping each ``by`` group in one split.

    Recorded as 'relabel' decisions of the field 'split' (the ``bank`` view's ``split`` column). Returns
    triplet id → split, and the log file written.
    """
    if by not in SPLIT_KEYS:
        raise ValueError(f"split --by must be one of {SPLIT_KEYS}, got {by!r}")
    con = bank.connect()
    try:
        rows = con.execute("select triplet_id, clip, category, category_id from bank order by triplet_id").fetchall()
    finally:
        con.close()
    group_of = {}
    for tid, clip, category, category_id in rows:
        if by == "clip":
            group_of[tid] = clip
        elif by == "category":
            group_of[tid] = category or category_id or ""
        else:
            group_of[tid] = instance_key(clip, category_id)
    sizes: dict[str, int] = {}
    for g in group_of.values():
        sizes[g] = sizes.get(g, 0) + 1
    to_split = assign_splits(sizes, ratios, names, seed)
    assignment = {tid: to_split[g] for tid, g in group_of.items()}
    reason = f"split by {by}, ratios {','.join(f'{x:g}' for x in ratios)}, seed {seed}"
    decisions = [Decision(tid, "relabel", reason, SPLIT_FIELD, s) for tid, s in assignment.items()]
    path = None if dry_run else record(bank, decisions, f"split-{by}", author, check_ids=False)
    return assignment, path


# --- stats and outliers ---------------------------------------------------------------------------------

# Each outlier check is a query over the bank view (SQL where it can be, Python where pixels are needed);
# `membank curate stats --outlier NAME` prints the ids, `--flag` records them.
MIN_CROP_SIDE = 32
# Plausible adult-hand bone lengths (metres): the shortest phalanx is ~1 cm, the longest metacarpal ~9 cm.
MIN_BONE_M = 0.004
MAX_BONE_M = 0.12

OUTLIER_SQL: dict[str, str] = {
    "tiny-crop": f"select triplet_id, format('{{}}x{{}} px', image_width, image_height) as detail from bank "
    f"where least(image_width, image_height) < {MIN_CROP_SIDE}",
    "no-contacts": "select triplet_id, 'no contact points' as detail from bank where len(contact_points) = 0",
    "contacts-outside-crop": "select triplet_id, 'contact point outside the crop' as detail from bank "
    "where len(list_filter(contact_points, lambda p: p[1] < 0 or p[2] < 0 "
    "or p[1] > image_width - 1 or p[2] > image_height - 1)) > 0",
}
OUTLIERS: tuple[str, ...] = (*OUTLIER_SQL, "contacts-off-mask", "bone-lengths")


@dataclass
class Outlier:
    triplet_id: str
    check: str
    detail: str


def find_outliers(bank: Bank, checks: Sequence[str] = OUTLIERS) -> list[Outlier]:
    """Triplets failing each check in ``checks`` (names in :data:`OUTLIERS`)."""
    unknown = sorted(set(checks) - set(OUTLIERS))
    if unknown:
        raise ValueError(f"unknown outlier check(s) {unknown}; choose from {OUTLIERS}")
    found: list[Outlier] = []
    con = bank.connect()
    try:
        for name in checks:
            if name in OUTLIER_SQL:
                found += [Outlier(tid, name, d) for tid, d in con.execute(OUTLIER_SQL[name]).fetchall()]
        if "bone-lengths" in checks:
            t = con.sql("select triplet_id, keypoints_3d from bank order by triplet_id").to_arrow_table()
            if t.num_rows:
                bones = hand.bone_lengths(schema.keypoints_3d(t))
                bad = (bones < MIN_BONE_M) | (bones > MAX_BONE_M)
                for tid, row, flags in zip(t.column("triplet_id").to_pylist(), bones, bad, strict=True):
                    if flags.any():
                        b = int(np.argmax(np.maximum(MIN_BONE_M / np.maximum(row, 1e-12), row / MAX_BONE_M)))
                        parent, child = hand.BONES[b]
                        found.append(
                            Outlier(tid, "bone-lengths", f"{hand.JOINT_NAMES[parent]}–{hand.JOINT_NAMES[child]} "
                                    f"{row[b] * 1000:.1f} mm outside [{MIN_BONE_M * 1000:g}, {MAX_BONE_M * 1000:g}]")
                        )
        if "contacts-off-mask" in checks:
            cur = con.execute("select triplet_id, contact_points, object_mask from bank order by triplet_id")
            while batch := cur.fetchmany(256):
                for tid, pts, mask_png in batch:
                    p = np.asarray(pts, np.float32).reshape(-1, 2)
                    on = contacts_on_mask(p, schema.decode_mask(mask_png))
                    if on < len(p):
                        found.append(Outlier(tid, "contacts-off-mask", f"{len(p) - on}/{len(p)} off the mask"))
    finally:
        con.close()
    return found


def stats(bank: Bank) -> dict[str, list[tuple]]:
    """Counts of the ``bank`` view by category, event, hand side and split, plus rejected/total counts."""
    con = bank.connect()
    try:
        out = {
            key: con.execute(
                f"select coalesce(cast({key} as varchar), '(none)') as k, count(*) as n from bank "
                "group by k order by n desc, k"
            ).fetchall()
            for key in ("category", "event", "hand_side", "source", SPLIT_FIELD)
            if key in _columns(con, "bank")
        }
        total = con.execute("select count(*) from triplets").fetchall()[0][0]
        kept = con.execute("select count(*) from bank").fetchall()[0][0]
    finally:
        con.close()
    out["bank"] = [("triplets", total), ("in bank view", kept), ("rejected", total - kept)]
    return out


def _columns(con, view: str) -> set[str]:
    return {r[0] for r in con.execute(f"describe {view}").fetchall()}
