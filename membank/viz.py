"""rerun views of a bank: one triplet per step of the ``triplet`` timeline, and gesture neighbourhoods.

Entity tree of one triplet (``prefix`` prepended for side-by-side views)::

    crop/image             the stored RGB crop (PNG as stored)
    crop/object_mask       segmentation image, class 1 = object
    crop/contact_points    (u, v) contact points in crop pixels
    hand/keypoints_3d      21 joints, camera frame, metres (Points3D with joint labels + LineStrips3D bones)
    hand/canonical         the canonical gesture (paper Alg. 1), index-MCP lengths, same drawing
    source/frame           the unoccluded source frame (only when the clip is at hand)
    source/crop_box        where the crop was cut from it
    metadata               a markdown document of the row's fields

Timelines: ``triplet`` (row number of the view) and, when the clip is at hand, ``frame`` (the source frame).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from membank import hand, schema
from membank.bank import Bank

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

APPLICATION_ID = "membank"
TRIPLET_TIMELINE = "triplet"
FRAME_TIMELINE = "frame"
TRIPLET_ENTITIES: tuple[str, ...] = (
    "crop/image",
    "crop/object_mask",
    "crop/contact_points",
    "hand/keypoints_3d",
    "hand/canonical",
    "metadata",
)
SOURCE_ENTITIES: tuple[str, ...] = ("source/frame", "source/crop_box")

# Columns a view reads (the bank view's, including curation relabels and the split).
VIEW_COLUMNS: tuple[str, ...] = (
    "triplet_id", "source", "clip", "category", "category_id", "task", "task_id", "event", "part", "hand_side",
    "contact_frame", "source_frame", "keypoints_3d", "gesture", "image", "image_width", "image_height",
    "crop_box", "contact_points", "object_mask", "frame_width", "frame_height",
)

OBJECT_CLASS = 1
FINGER_COLOURS: dict[str, tuple[int, int, int]] = {
    "thumb": (230, 80, 60),
    "index": (240, 170, 40),
    "middle": (90, 190, 90),
    "ring": (60, 140, 230),
    "pinky": (170, 90, 220),
}
CONTACT_COLOUR = (255, 40, 200)

# A bank-view row → its source frame, (H, W, 3) uint8 RGB, or None when the clip is not at hand.
FrameLoader = Callable[[dict], "np.ndarray | None"]


def _rr():
    try:
        import rerun as rr
    except ImportError as exc:  # pragma: no cover - rerun-sdk is a core dependency
        raise ImportError("membank view needs rerun-sdk: pip install 'rerun-sdk>=0.41,<0.42'") from exc
    return rr


def skeleton_strips(keypoints: np.ndarray) -> list[np.ndarray]:
    """One polyline per finger, wrist → tip: five ``(5, 3)`` arrays from ``(21, 3)`` keypoints."""
    return [keypoints[[hand.WRIST, *chain]] for chain in hand.FINGERS.values()]


def log_annotations(rec: rr.RecordingStream, prefix: str = "") -> None:
    """Static class descriptions: the mask's object class and the hand's labelled keypoints and bones."""
    rr = _rr()
    rec.log(
        _path(prefix, "crop"),
        rr.AnnotationContext(
            [
                rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0)),
                rr.AnnotationInfo(id=OBJECT_CLASS, label="object", color=(40, 200, 255, 140)),
            ]
        ),
        static=True,
    )
    rec.log(
        _path(prefix, "hand"),
        rr.AnnotationContext(
            [
                rr.ClassDescription(
                    info=rr.AnnotationInfo(id=0, label="hand"),
                    keypoint_annotations=[rr.AnnotationInfo(id=j, label=n) for j, n in enumerate(hand.JOINT_NAMES)],
                    keypoint_connections=list(hand.BONES),
                )
            ]
        ),
        static=True,
    )
    rec.log(_path(prefix, "hand/keypoints_3d"), rr.ViewCoordinates.RDF, static=True)


def log_skeleton(rec: rr.RecordingStream, path: str, keypoints: np.ndarray, radius: float) -> None:
    """``(21, 3)`` joints as labelled points plus one coloured line strip per finger."""
    rr = _rr()
    joint_colours = np.array([(250, 250, 250)] + [FINGER_COLOURS[f] for f in hand.FINGERS for _ in range(4)], np.uint8)
    rec.log(
        path,
        rr.Points3D(
            keypoints,
            radii=radius,
            colors=joint_colours,
            labels=list(hand.JOINT_NAMES),
            show_labels=False,
            class_ids=0,
            keypoint_ids=np.arange(hand.NUM_JOINTS),
        ),
        rr.LineStrips3D(skeleton_strips(keypoints), colors=list(FINGER_COLOURS.values()), radii=radius * 0.5),
    )


def metadata_markdown(row: dict) -> str:
    """The row's scalar fields as a markdown table."""
    points = np.asarray(row["contact_points"], np.float32).reshape(-1, 2)
    fields = [
        ("triplet_id", row["triplet_id"]),
        ("source", row.get("source")),
        ("clip", row.get("clip")),
        ("category", _with_id(row.get("category"), row.get("category_id"))),
        ("task", _with_id(row.get("task"), row.get("task_id"))),
        ("event", row.get("event")),
        ("part", row.get("part")),
        ("hand", row.get("hand_side")),
        ("contact frame", row.get("contact_frame")),
        ("source frame", row.get("source_frame")),
        ("crop", f"{row['image_width']}×{row['image_height']} px, box {list(row['crop_box'])}"),
        ("contact points", "; ".join(f"({u:.1f}, {v:.1f})" for u, v in points) or "none"),
    ]
    if row.get("split") is not None:
        fields.append(("split", row["split"]))
    if row.get("similarity") is not None:
        fields.append(("gesture similarity", f"{row['similarity']:.4f}"))
    lines = ["| field | value |", "|---|---|", *(f"| {k} | {'' if v is None else v} |" for k, v in fields)]
    return "\n".join(lines)


def _with_id(name: str | None, ident: str | None) -> str:
    """'Mug (C2)'; the name alone where there is no id (a capture's category)."""
    return f"{name} ({ident})" if ident else f"{name or ''}"


def log_triplet(rec: rr.RecordingStream, row: dict, prefix: str = "", frame: np.ndarray | None = None) -> None:
    """Log one triplet row (a dict of bank-view columns) under ``prefix`` at the stream's current time."""
    rr = _rr()
    rec.log(_path(prefix, "crop/image"), rr.EncodedImage(contents=row["image"], media_type="image/png"))
    mask = schema.decode_mask(row["object_mask"]).astype(np.uint8) * OBJECT_CLASS
    rec.log(_path(prefix, "crop/object_mask"), rr.SegmentationImage(mask))
    points = np.asarray(row["contact_points"], np.float32).reshape(-1, 2)
    rec.log(
        _path(prefix, "crop/contact_points"),
        # Labels (the point's index) show on hover: drawn, five of them hide the part they touch.
        rr.Points2D(points, radii=2.5, colors=CONTACT_COLOUR, labels=[str(i) for i in range(len(points))],
                    show_labels=False),
    )
    kp3 = np.asarray(row["keypoints_3d"], np.float32).reshape(hand.NUM_JOINTS, 3)
    log_skeleton(rec, _path(prefix, "hand/keypoints_3d"), kp3, radius=0.003)
    gesture = np.asarray(row["gesture"], np.float32).reshape(hand.NUM_JOINTS, 3)
    log_skeleton(rec, _path(prefix, "hand/canonical"), gesture, radius=0.04)
    rec.log(_path(prefix, "metadata"), rr.TextDocument(metadata_markdown(row), media_type=rr.MediaType.MARKDOWN))
    if frame is not None:
        rec.log(_path(prefix, "source/frame"), rr.Image(frame))
        rec.log(
            _path(prefix, "source/crop_box"),
            rr.Boxes2D(array=np.asarray(row["crop_box"]), array_format=rr.Box2DFormat.XYXY, labels=row.get("category")),
        )


def triplet_view(prefix: str = "", with_source: bool = False, name: str | None = None) -> rrb.Container:
    """Blueprint of one triplet: crop (image + mask + contacts) and metadata | hand in 3D | canonical gesture."""
    import rerun.blueprint as rrb

    left = [rrb.Spatial2DView(origin=_path(prefix, "crop"), name="crop + mask + contact points")]
    if with_source:
        left.append(rrb.Spatial2DView(origin=_path(prefix, "source"), name="source frame + crop box"))
    return rrb.Horizontal(
        rrb.Vertical(*left, rrb.TextDocumentView(origin=_path(prefix, "metadata"), name="metadata")),
        rrb.Vertical(
            rrb.Spatial3DView(origin=_path(prefix, "hand/keypoints_3d"), name="hand (camera frame, m)"),
            rrb.Spatial3DView(origin=_path(prefix, "hand/canonical"), name="canonical gesture"),
        ),
        column_shares=[3, 2],
        name=name,
    )


def bank_blueprint(with_source: bool = False) -> rrb.Blueprint:
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        triplet_view(with_source=with_source),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),  # the compact bar: scrub the triplet timeline, keep the room for views
    )


def neighbours_blueprint(prefixes: Sequence[str], titles: Sequence[str]) -> rrb.Blueprint:
    """Query and neighbours side by side (crop, canonical gesture, metadata each), plus all gestures overlaid."""
    import rerun.blueprint as rrb

    columns = [
        rrb.Vertical(
            rrb.Spatial2DView(origin=_path(p, "crop"), name=f"{t}: crop"),
            rrb.Spatial3DView(origin=_path(p, "hand/canonical"), name=f"{t}: gesture"),
            rrb.TextDocumentView(origin=_path(p, "metadata"), name=f"{t}: metadata"),
            row_shares=[3, 3, 2],
        )
        for p, t in zip(prefixes, titles, strict=True)
    ]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*columns),
            rrb.Spatial3DView(origin="overlay", name="canonical gestures overlaid"),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def _view_sql(con, where: str | None, limit: int | None, order_by: str = "triplet_id") -> str:
    available = {r[0] for r in con.execute("describe bank").fetchall()}
    cols = [c for c in (*VIEW_COLUMNS, "split") if c in available]
    sql = f"select {', '.join(cols)} from bank"
    if where:
        sql += f" where {where}"
    sql += f" order by {order_by}"
    if limit is not None:
        sql += f" limit {int(limit)}"
    return sql


def _bad_where(bank: Bank, exc: Exception) -> ValueError:
    return ValueError(f"bad --where for bank {bank.root}: {exc}")


def query_rows(
    bank: Bank, where: str | None = None, limit: int | None = None, order_by: str = "triplet_id"
) -> pa.Table:
    """Rows of the ``bank`` view for viewing, as one table: ``where`` is a DuckDB SQL condition over its columns.
    For whole banks use :func:`iter_rows`, which holds one batch in memory at a time."""
    con = bank.connect()
    try:
        try:
            return con.sql(_view_sql(con, where, limit, order_by)).to_arrow_table()
        except Exception as exc:  # duckdb raises several error classes; all mean the same to the user here
            raise _bad_where(bank, exc) from exc
    finally:
        con.close()


def count_rows(bank: Bank, where: str | None = None, limit: int | None = None) -> int:
    """How many rows :func:`iter_rows` would give (``ValueError`` for a bad ``where``)."""
    con = bank.connect()
    try:
        try:
            return con.execute(f"select count(*) from ({_view_sql(con, where, limit)})").fetchall()[0][0]
        except Exception as exc:  # duckdb's parser/binder errors
            raise _bad_where(bank, exc) from exc
    finally:
        con.close()


def iter_rows(bank: Bank, where: str | None = None, limit: int | None = None, batch_size: int = 128) -> Iterator[dict]:
    """The rows of :func:`query_rows` one by one, read ``batch_size`` at a time (crops make rows big)."""
    con = bank.connect()
    try:
        try:
            reader = con.sql(_view_sql(con, where, limit)).to_arrow_reader(batch_size)
        except Exception as exc:  # duckdb's parser/binder errors
            raise _bad_where(bank, exc) from exc
        for batch in reader:
            yield from batch.to_pylist()
    finally:
        con.close()


def gesture_neighbours(bank: Bank, triplet_id: str, k: int = 5) -> list[tuple[str, float]]:
    """Top-``k`` triplets of the ``bank`` view by cosine similarity of canonical gestures to ``triplet_id``.

    The query may itself be flagged (it is looked up in ``triplets``); it is never its own neighbour.
    Computed in DuckDB over the ``gesture`` column (the runtime's retrieval uses the same measure).
    """
    con = bank.connect()
    try:
        found = con.execute("select count(*) from triplets where triplet_id = ?", [triplet_id]).fetchall()[0][0]
        if not found:
            raise ValueError(f"triplet {triplet_id} is not in bank {bank.root}")
        rows = con.execute(
            "with q as (select gesture::FLOAT[63] as g from triplets where triplet_id = $id limit 1) "
            "select b.triplet_id, array_cosine_similarity(b.gesture::FLOAT[63], q.g) as s from bank b, q "
            "where b.triplet_id <> $id order by s desc, b.triplet_id limit $k",
            {"id": triplet_id, "k": int(k)},
        ).fetchall()
    finally:
        con.close()
    return [(tid, float(s)) for tid, s in rows]


def new_recording(name: str = APPLICATION_ID) -> rr.RecordingStream:
    return _rr().RecordingStream(name)


def log_bank(
    rec: rr.RecordingStream,
    rows: Iterable[dict],
    frame_loader: FrameLoader | None = None,
    total: int | None = None,
    progress: bool = False,
) -> tuple[int, int]:
    """Log each row (bank-view columns) as one step of the ``triplet`` timeline.

    Returns (rows logged, rows whose source frame was found).
    """
    log_annotations(rec)
    frames = logged = 0
    if progress:
        from tqdm import tqdm

        rows = tqdm(rows, total=total, desc="logging triplets", unit="triplet")
    for i, row in enumerate(rows):
        rec.set_time(TRIPLET_TIMELINE, sequence=i)
        frame = frame_loader(row) if frame_loader is not None else None
        if frame is not None:
            rec.set_time(FRAME_TIMELINE, sequence=int(row["source_frame"]))
            frames += 1
        else:
            rec.disable_timeline(FRAME_TIMELINE)
        log_triplet(rec, row, frame=frame)
        logged += 1
    return logged, frames


def neighbour_panels(neighbours: Sequence[tuple[str, float]]) -> tuple[list[str], list[str]]:
    """Entity prefixes and titles of the query and each ranked neighbour."""
    prefixes = ["neighbours/query", *(f"neighbours/{rank}" for rank in range(1, len(neighbours) + 1))]
    titles = ["query", *(f"#{rank} ({sim:.3f})" for rank, (_, sim) in enumerate(neighbours, 1))]
    return prefixes, titles


def log_neighbours(
    rec: rr.RecordingStream, bank: Bank, triplet_id: str, neighbours: Sequence[tuple[str, float]]
) -> None:
    """Log the query triplet and its ``neighbours`` (from :func:`gesture_neighbours`) side by side."""
    rr = _rr()
    ids = [triplet_id, *(tid for tid, _ in neighbours)]
    by_id = _lookup(bank, ids)
    if triplet_id not in by_id:
        raise ValueError(f"triplet {triplet_id} is not in bank {bank.root}")
    members = [(by_id[triplet_id], None)] + [(by_id[tid], sim) for tid, sim in neighbours]
    rec.set_time(TRIPLET_TIMELINE, sequence=0)
    for rank, ((row, sim), prefix, title) in enumerate(zip(members, *neighbour_panels(neighbours), strict=True)):
        log_annotations(rec, prefix)
        log_triplet(rec, {**row, "similarity": sim}, prefix=prefix)
        gesture = np.asarray(row["gesture"], np.float32).reshape(hand.NUM_JOINTS, 3)
        colour = (255, 255, 255) if rank == 0 else FINGER_COLOURS[list(FINGER_COLOURS)[(rank - 1) % 5]]
        rec.log(f"overlay/{rank}", rr.LineStrips3D(skeleton_strips(gesture), colors=colour, radii=0.02, labels=title))


def save_view(
    bank: Bank,
    path: str | Path,
    where: str | None = None,
    limit: int | None = None,
    frame_loader: FrameLoader | None = None,
) -> int:
    """Write the ``.rrd`` of the bank view (filtered by ``where``); returns the number of triplets logged."""
    count_rows(bank, where, limit)  # a bad --where fails here, before the file is created
    rec = new_recording()
    rec.save(str(path), default_blueprint=bank_blueprint(with_source=frame_loader is not None))
    logged, _ = log_bank(rec, iter_rows(bank, where, limit), frame_loader)
    rec.flush()
    rec.disconnect()
    return logged


def clip_frame_loader(clips_root: str | Path) -> FrameLoader:
    """A :data:`FrameLoader` reading source frames from HOI4D clips under ``clips_root`` (merged or split
    archive layout, video or decoded frames). Rows whose clip is not there, is not a HOI4D clip id, or
    whose video cannot be decoded (a warning names it) give None: one bad clip never stops a view."""
    from membank.ingest.hoi4d.paths import RGB_FRAME, RGB_VIDEO, ClipId, Hoi4dRoots
    from membank.ingest.hoi4d.video import read_image_rgb, read_video_frames

    try:
        roots = Hoi4dRoots.discover(clips_root)
    except FileNotFoundError as exc:
        raise ValueError(str(exc)) from exc

    def load(row: dict) -> np.ndarray | None:
        try:
            clip = ClipId.parse(row["clip"])
        except ValueError:
            return None
        frame = int(row["source_frame"])
        still = roots.clip_file("rgb", clip, RGB_FRAME.format(frame=frame))
        video = roots.clip_file("rgb", clip, RGB_VIDEO)
        try:
            if still is not None:
                return read_image_rgb(still)
            return read_video_frames(video, [frame]).get(frame) if video is not None else None
        except ValueError as exc:
            warnings.warn(f"no source frame for triplet {row['triplet_id']}: {exc}", stacklevel=2)
            return None

    return load


def _lookup(bank: Bank, ids: Sequence[str]) -> dict[str, dict]:
    """Rows by id: from the ``bank`` view (relabels applied), else from ``triplets`` (flagged since)."""
    found = {r["triplet_id"]: r for r in query_rows(bank, where=_id_list(ids)).to_pylist()}
    missing = [i for i in ids if i not in found]
    if missing:
        con = bank.connect()
        try:
            available = {r[0] for r in con.execute("describe triplets").fetchall()}
            cols = ", ".join(c for c in VIEW_COLUMNS if c in available)
            rows = con.sql(f"select {cols} from triplets where {_id_list(missing)}").to_arrow_table().to_pylist()
        finally:
            con.close()
        found.update({r["triplet_id"]: r for r in rows})
    return found


def _id_list(ids: Sequence[str]) -> str:
    quoted = ", ".join("'" + i.replace("'", "''") + "'" for i in ids)
    return f"triplet_id in ({quoted})"


def _path(prefix: str, path: str) -> str:
    return f"{prefix.rstrip('/')}/{path}" if prefix else path
