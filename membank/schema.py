"""The triplet record: its Arrow schema, schema version, validation, and column → numpy helpers.

One row is one affordance triplet of the memory bank (paper §III-B): a grasp gesture (21 hand joints),
an object-centred image crop of an unoccluded source frame, and contact points in that crop.

Flattened arrays are joint-major, row-major: ``keypoints_3d[3 * j + k]`` is coordinate k of joint j
(joint order: :mod:`membank.hand`). Images and masks are PNG bytes.

Columns (``*`` = extra, beyond the cross-area contract):

================== ===================================== ==================================================
column             type                                  meaning
================== ===================================== ==================================================
triplet_id         string                                :func:`triplet_id` of source, clip, contact frame, hand
source             string                                'hoi4d', 'synthetic', 'robo-abc', …
clip               string                                e.g. 'ZY20210800001/H1/C1/N19/S100/s02/T1'
category           string                                category name, e.g. 'Mug'
category_id        string                                'C2'
task               string                                task name from the official table
task_id            string                                'T1'
event              string                                action event of the interaction window, as stored ('Grasp')
hand_side          string                                'right' | 'left'
contact_frame      int32                                 frame index of the first contact
source_frame       int32                                 frame index of the unoccluded frame the crop comes from
keypoints_2d       fixed_size_list<float32>[42]          (21, 2) px at the contact frame, full image
keypoints_3d       fixed_size_list<float32>[63]          (21, 3) m, camera frame of the contact frame
gesture            fixed_size_list<float32>[63]          ``hand.canonicalize(keypoints_3d, hand_side)``
image              binary                                PNG of the RGB crop of the source frame
image_width        int32                                 width of the stored crop
image_height       int32                                 height of the stored crop
crop_box           fixed_size_list<int32>[4]             (x0, y0, x1, y1) source-frame px; may pass the border
contact_points     list<fixed_size_list<float32>[2]>     (u, v) in stored-crop px
object_mask        binary                                PNG, uint8 0/255, crop-sized
intrinsics         fixed_size_list<float64>[9]           full-frame 3×3 K, row-major
frame_width        int32                                 full frame width
frame_height       int32                                 full frame height
camera*            string                                camera id ('ZY20210800001'), '' if unknown
part*              string                                name of the contacted object part (label table)
part_index*        int32                                 its 2Dseg palette index
keypoints_3d_source* string                              'depth' (kps2D lifted with depth) | 'mano'
window_start*      int32                                 first frame of the interaction window
window_end*        int32                                 last frame of the interaction window
run_id*            string                                ingest run that produced the row
================== ===================================== ==================================================
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping

import numpy as np
import pyarrow as pa

from membank import hand

SCHEMA_VERSION = "1.0"

NUM_CONTACT_COORDS = 2

TRIPLET_SCHEMA = pa.schema(
    [
        pa.field("triplet_id", pa.string(), nullable=False),
        pa.field("source", pa.string(), nullable=False),
        pa.field("clip", pa.string(), nullable=False),
        pa.field("category", pa.string()),
        pa.field("category_id", pa.string()),
        pa.field("task", pa.string()),
        pa.field("task_id", pa.string()),
        pa.field("event", pa.string()),
        pa.field("hand_side", pa.string(), nullable=False),
        pa.field("contact_frame", pa.int32(), nullable=False),
        pa.field("source_frame", pa.int32(), nullable=False),
        pa.field("keypoints_2d", pa.list_(pa.float32(), 42), nullable=False),
        pa.field("keypoints_3d", pa.list_(pa.float32(), 63), nullable=False),
        pa.field("gesture", pa.list_(pa.float32(), 63), nullable=False),
        pa.field("image", pa.binary(), nullable=False),
        pa.field("image_width", pa.int32(), nullable=False),
        pa.field("image_height", pa.int32(), nullable=False),
        pa.field("crop_box", pa.list_(pa.int32(), 4), nullable=False),
        pa.field("contact_points", pa.list_(pa.list_(pa.float32(), 2)), nullable=False),
        pa.field("object_mask", pa.binary(), nullable=False),
        pa.field("intrinsics", pa.list_(pa.float64(), 9), nullable=False),
        pa.field("frame_width", pa.int32(), nullable=False),
        pa.field("frame_height", pa.int32(), nullable=False),
        pa.field("camera", pa.string()),
        pa.field("part", pa.string()),
        pa.field("part_index", pa.int32()),
        pa.field("keypoints_3d_source", pa.string()),
        pa.field("window_start", pa.int32()),
        pa.field("window_end", pa.int32()),
        pa.field("run_id", pa.string()),
    ],
    metadata={"membank.schema_version": SCHEMA_VERSION},
)

REQUIRED_COLUMNS: tuple[str, ...] = tuple(TRIPLET_SCHEMA.names[: TRIPLET_SCHEMA.get_field_index("frame_height") + 1])

# String columns a curation 'relabel' may change (the bank view applies them).
RELABEL_FIELDS: tuple[str, ...] = ("category", "category_id", "task", "task_id", "event", "part")


def triplet_id(source: str, clip: str, contact_frame: int, hand_side: str) -> str:
    """Stable id: the same source, clip, contact frame and hand always give the same 20-hex-digit id."""
    key = f"{source}\x1f{clip.strip().strip('/')}\x1f{int(contact_frame)}\x1f{hand_side}"
    return hashlib.sha1(key.encode()).hexdigest()[:20]


def empty_table() -> pa.Table:
    """A zero-row table with :data:`TRIPLET_SCHEMA`."""
    return TRIPLET_SCHEMA.empty_table()


def rows_to_table(rows: Iterable[Mapping[str, object]]) -> pa.Table:
    """Rows (dicts; numpy arrays allowed, any shape that flattens to the column's size) → validated table.

    Missing extra columns become null; missing required columns are an error.
    """
    rows = list(rows)
    columns: dict[str, list] = {}
    for field in TRIPLET_SCHEMA:
        values = []
        for i, row in enumerate(rows):
            if field.name not in row:
                if field.name in REQUIRED_COLUMNS:
                    raise ValueError(f"triplet row {i} has no column '{field.name}'")
                values.append(None)
                continue
            values.append(_to_python(row[field.name], field.name))
        columns[field.name] = values
    return validate_table(pa.table(columns, schema=TRIPLET_SCHEMA))


def _to_python(value: object, name: str) -> object:
    if name == "contact_points":
        pts = np.asarray(value, dtype=np.float32).reshape(-1, NUM_CONTACT_COORDS)
        return pts.tolist()
    if isinstance(value, np.ndarray):
        return value.reshape(-1).tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def validate_table(table: pa.Table) -> pa.Table:
    """Return ``table`` cast to :data:`TRIPLET_SCHEMA` (extra columns kept), or raise ``ValueError``.

    Checks: required columns present and non-null, hand sides valid, keypoints and gestures finite,
    triplet ids unique, ``gesture`` consistent with ``keypoints_3d`` and ``hand_side``.
    """
    missing = [name for name in REQUIRED_COLUMNS if name not in table.column_names]
    if missing:
        raise ValueError(f"triplet table lacks required columns: {', '.join(missing)}")
    arrays, fields = [], []
    for field in TRIPLET_SCHEMA:
        if field.name in table.column_names:
            try:
                arrays.append(table.column(field.name).cast(field.type))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise ValueError(f"column '{field.name}' cannot be cast to {field.type}: {exc}") from exc
        else:
            arrays.append(pa.nulls(table.num_rows, field.type))
        fields.append(field)
    extra = [name for name in table.column_names if name not in TRIPLET_SCHEMA.names]
    for name in extra:
        arrays.append(table.column(name))
        fields.append(table.schema.field(name))
    out = pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=TRIPLET_SCHEMA.metadata))
    for name in REQUIRED_COLUMNS:
        if out.column(name).null_count:
            raise ValueError(f"column '{name}' has {out.column(name).null_count} null value(s)")
    if out.num_rows == 0:
        return out
    sides = set(out.column("hand_side").to_pylist())
    if not sides <= set(hand.HAND_SIDES):
        raise ValueError(f"hand_side must be 'right' or 'left', got {sorted(sides - set(hand.HAND_SIDES))}")
    ids = out.column("triplet_id").to_pylist()
    if len(set(ids)) != len(ids):
        raise ValueError("triplet_id values are not unique within the table")
    kp3 = keypoints_3d(out)
    gest = gestures(out)
    if not (np.isfinite(kp3).all() and np.isfinite(gest).all() and np.isfinite(keypoints_2d(out)).all()):
        raise ValueError("keypoints_2d, keypoints_3d and gesture must be finite")
    expected = hand.canonicalize_batch(kp3, np.asarray(out.column("hand_side").to_pylist(), dtype=object))
    if not np.allclose(expected, gest, atol=1e-4):
        raise ValueError("gesture does not equal hand.canonicalize(keypoints_3d, hand_side)")
    return out


def fixed_array(table: pa.Table, column: str, shape: tuple[int, ...], dtype: type = np.float32) -> np.ndarray:
    """A fixed-size-list column as ``(N, *shape)`` numpy, e.g. ``fixed_array(t, 'keypoints_3d', (21, 3))``."""
    col = table.column(column).combine_chunks()
    return numeric_values(col.flatten()).astype(dtype, copy=False).reshape(len(col), *shape)


def numeric_values(values: pa.Array) -> np.ndarray:
    """A numeric Arrow array as numpy. Without nulls, read straight from its data buffer: pyarrow's
    ``to_numpy`` imports pandas, which alone costs a runtime process ~0.5 s of its cold start."""
    t = values.type
    kind = "f" if pa.types.is_floating(t) else "i" if pa.types.is_signed_integer(t) else \
        "u" if pa.types.is_unsigned_integer(t) else None
    if kind is None or values.null_count:
        return values.to_numpy(zero_copy_only=False)
    dtype = np.dtype(f"{kind}{t.bit_width // 8}")
    return np.frombuffer(values.buffers()[1], dtype=dtype, count=len(values), offset=values.offset * dtype.itemsize)


def keypoints_2d(table: pa.Table) -> np.ndarray:
    """``(N, 21, 2)`` float32 px, contact frame, full image."""
    return fixed_array(table, "keypoints_2d", (hand.NUM_JOINTS, 2))


def keypoints_3d(table: pa.Table) -> np.ndarray:
    """``(N, 21, 3)`` float32 m, camera frame of the contact frame."""
    return fixed_array(table, "keypoints_3d", (hand.NUM_JOINTS, 3))


def gestures(table: pa.Table) -> np.ndarray:
    """``(N, 21, 3)`` float32 canonical gestures (:func:`membank.hand.canonicalize`)."""
    return fixed_array(table, "gesture", (hand.NUM_JOINTS, 3))


def intrinsics_matrices(table: pa.Table) -> np.ndarray:
    """``(N, 3, 3)`` float64 full-frame camera matrices."""
    return fixed_array(table, "intrinsics", (3, 3), np.float64)


def crop_boxes(table: pa.Table) -> np.ndarray:
    """``(N, 4)`` int32 (x0, y0, x1, y1) in source-frame pixels."""
    return fixed_array(table, "crop_box", (4,), np.int32)


def contact_points(table: pa.Table) -> list[np.ndarray]:
    """Per row, ``(k, 2)`` float32 (u, v) in stored-crop pixels."""
    return [np.asarray(pts, dtype=np.float32).reshape(-1, 2) for pts in table.column("contact_points").to_pylist()]


def encode_png(image: np.ndarray) -> bytes:
    """``(H, W, 3)`` uint8 RGB or ``(H, W)`` uint8 → PNG bytes."""
    import cv2

    arr = np.ascontiguousarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"encode_png needs uint8, got {arr.dtype}")
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError(f"could not PNG-encode an array of shape {image.shape}")
    return buf.tobytes()


def decode_image(data: bytes) -> np.ndarray:
    """PNG/JPEG bytes → ``(H, W, 3)`` uint8 RGB."""
    import cv2

    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if arr is None:
        raise ValueError("image bytes are not a decodable image")
    return cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)


def decode_mask(data: bytes) -> np.ndarray:
    """Mask PNG bytes → ``(H, W)`` bool."""
    import cv2

    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if arr is None:
        raise ValueError("mask bytes are not a decodable image")
    return arr > 127
