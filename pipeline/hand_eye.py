"""Hand-eye calibration of a static camera (eye-to-hand): flange poses + target detections → ``T_base_cam``.

A calibration target (chessboard) is fixed to the flange and the arm moves it through N poses. For each
pose we know ``T_base_flange`` from the robot and ``T_cam_target`` from the image, and

    T_base_flange_i · T_flange_target = T_base_cam · T_cam_target_i      (both unknowns constant).

``cv2.calibrateHandEye`` solves the eye-in-hand AX = XB; fed the *inverse* flange poses (base → flange)
in place of flange → base, it returns camera → base, i.e. ``T_base_cam`` (robot-and-grasping.md §6).
The linear solution is then refined over both unknowns by least squares on the equation above, and
the spread of the per-pose ``T_flange_target`` is reported as the calibration's residual.

Robot poses in xCore's ``[x, y, z, rx, ry, rz]`` use R = Rz·Ry·Rx (scipy ``from_euler('xyz')``).

The JSON written by :func:`save_calibration` (``{"T_base_cam": 4×4, ...}``) is what the robot side and
``membank grasp --T-base-cam`` read, with :func:`load_T_base_cam`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

METHODS: dict[str, int] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
# Rotation residuals are weighted as if each radian were this many metres (a target ~10 cm across).
_ROTATION_LENGTH = 0.1
# Relative motions whose rotation axes are within this angle count as parallel (degenerate for AX = XB).
_MIN_AXIS_ANGLE_DEG = 5.0


@dataclass
class HandEyeResult:
    """Calibration result.

    Attributes:
        T_base_cam: ``(4, 4)`` camera frame (OpenCV, metres) → robot base frame.
        T_flange_target: ``(4, 4)`` target frame → flange frame (the mount, estimated alongside).
        method: cv2 method of the linear solution; ``refined`` whether least squares refined it.
        residual_translation_mm, residual_rotation_deg: RMS disagreement over poses of
            ``T_base_flange_i · T_flange_target`` with ``T_base_cam · T_cam_target_i``.
        method_spread: for each cv2 method, how far its solution lies from the final one
            (``{"translation_mm": …, "rotation_deg": …}``): a cross-check, not an error bar.
    """

    T_base_cam: np.ndarray
    T_flange_target: np.ndarray
    method: str
    refined: bool
    num_poses: int
    residual_translation_mm: float
    residual_rotation_deg: float
    method_spread: dict[str, dict[str, float]] = field(default_factory=dict)


def calibrate_eye_to_hand(
    T_base_flange: np.ndarray, T_cam_target: np.ndarray, method: str = "tsai", refine: bool = True
) -> HandEyeResult:
    """``T_base_cam`` of a static camera from ``(N, 4, 4)`` flange poses and ``(N, 4, 4)`` target poses.

    Raises:
        ValueError: fewer than 3 poses, mismatched counts, non-rigid transforms, or motions whose
            rotation axes are all parallel (AX = XB then has no unique solution).
    """
    if method not in METHODS:
        raise ValueError(f"unknown hand-eye method {method!r}; choose one of {', '.join(METHODS)}")
    A = _rigid_stack(T_base_flange, "T_base_flange")
    B = _rigid_stack(T_cam_target, "T_cam_target")
    if len(A) != len(B):
        raise ValueError(f"{len(A)} flange poses but {len(B)} target detections; they must pair up")
    if len(A) < 3:
        raise ValueError(f"hand-eye calibration needs at least 3 poses (2 motions), got {len(A)}")
    _check_rotation_diversity(A)
    solutions = {name: _solve(A, B, m) for name, m in METHODS.items()}
    X = solutions[method]
    Y = _mean_transform(np.linalg.inv(A) @ X @ B)
    if refine:
        X, Y = _refine(A, B, X, Y)
    dt, dr = _residuals(A, B, X, Y)
    spread = {}
    for name, S in solutions.items():
        t_mm, r_deg = _transform_difference(S, X)
        spread[name] = {"translation_mm": t_mm, "rotation_deg": r_deg}
    return HandEyeResult(
        T_base_cam=X,
        T_flange_target=Y,
        method=method,
        refined=refine,
        num_poses=len(A),
        residual_translation_mm=float(np.sqrt(np.mean(dt**2)) * 1000),
        residual_rotation_deg=float(np.degrees(np.sqrt(np.mean(dr**2)))),
        method_spread=spread,
    )


def pose_from_xyzrpy(pose: np.ndarray) -> np.ndarray:
    """xCore ``[x, y, z, rx, ry, rz]`` (metres, radians, R = Rz·Ry·Rx) → ``(4, 4)``."""
    p = np.asarray(pose, dtype=np.float64).reshape(6)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", p[3:]).as_matrix()
    T[:3, 3] = p[:3]
    return T


def chessboard_pose(
    image: np.ndarray, K: np.ndarray, pattern: tuple[int, int], square: float, dist: np.ndarray | None = None
) -> np.ndarray | None:
    """``T_cam_target`` ``(4, 4)`` of a chessboard, or None when it is not found.

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` uint8.
        pattern: inner corners (columns, rows), as ``cv2.findChessboardCorners`` counts them; make one even
            and one odd, or the board looks the same turned 180° and the corner order may flip.
        square: square side, metres. The target frame has its origin at the first inner corner, x along
            the columns, y along the rows, z into the board.
    """
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    cols, rows = pattern
    grid = np.zeros((rows * cols, 3), np.float64)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    ok, rvec, tvec = cv2.solvePnP(grid, corners.reshape(-1, 2).astype(np.float64), K, dist)
    if not ok:
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.reshape(3)
    return T


@dataclass
class PosePairs:
    """Flange poses ``(N, 4, 4)`` and target detections ``(N, 4, 4)`` read from a poses file, and the
    entries skipped with why."""

    T_base_flange: np.ndarray
    T_cam_target: np.ndarray
    skipped: list[tuple[str, str]] = field(default_factory=list)


def read_pose_pairs(
    path: str | Path,
    intrinsics: str | Path | None = None,
    board: str | None = None,
    square: float | None = None,
) -> PosePairs:
    """The pose pairs of a ``membank calibrate hand-eye`` poses file.

    Each entry has ``flange`` (4×4 T_base_flange, or xCore ``[x, y, z, rx, ry, rz]``) and either ``target``
    (4×4 T_cam_target) or ``image`` (a chessboard photo, path relative to the file; needs ``intrinsics``,
    ``board`` as ``"COLSxROWS"`` inner corners, and ``square`` in metres). Entries whose board is not
    found are skipped and listed; a malformed entry is an error naming it.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: poses file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a JSON poses file ({e})") from None
    entries = data.get("poses") if isinstance(data, dict) else data
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ValueError(f"{path}: expected a list of {{'flange': ..., 'target' | 'image': ...}} objects")
    camera = None
    flanges, targets, skipped = [], [], []
    for i, entry in enumerate(entries):
        name = f"{path.name} entry {i}"
        if "flange" not in entry or ("target" not in entry) == ("image" not in entry):
            raise ValueError(f"{path}: entry {i} needs 'flange' and exactly one of 'target' or 'image'")
        flange = np.asarray(entry["flange"], dtype=np.float64)
        A = pose_from_xyzrpy(flange) if flange.shape == (6,) else flange
        if "target" in entry:
            B = np.asarray(entry["target"], dtype=np.float64)
        else:
            if camera is None:
                camera = _board_camera(path, intrinsics, board, square)
            image_path = path.parent / entry["image"]
            image = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise ValueError(f"{path}: entry {i}: cannot read image {image_path}")
            B = chessboard_pose(image, *camera)
            if B is None:
                skipped.append((f"{name} ({entry['image']})", "no chessboard found"))
                continue
        for what, T in (("flange", A), ("target", B)):
            if T.shape != (4, 4):
                raise ValueError(f"{path}: entry {i}: '{what}' must be 4×4 (or [x, y, z, rx, ry, rz]), got {T.shape}")
        flanges.append(A)
        targets.append(B)
    if not flanges:
        raise ValueError(f"{path}: no usable pose pairs")
    return PosePairs(np.array(flanges), np.array(targets), skipped)


def _board_camera(
    path: Path, intrinsics: str | Path | None, board: str | None, square: float | None
) -> tuple[np.ndarray, tuple[int, int], float]:
    if intrinsics is None or board is None or square is None:
        raise ValueError(f"{path}: entries with images need --intrinsics, --board COLSxROWS and --square")
    try:
        cols, rows = (int(v) for v in board.lower().split("x"))
    except ValueError:
        raise ValueError(f"board must be COLSxROWS inner corners like 8x5, got {board!r}") from None
    K = _camera_matrix(Path(intrinsics))
    return K, (cols, rows), float(square)


def _camera_matrix(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".json":
        try:
            d = json.loads(path.read_text())
            K = d.get("K") or d.get("camera_matrix") or [[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1]]
        except (OSError, KeyError, json.JSONDecodeError, AttributeError) as e:
            raise ValueError(f"{path}: cannot read intrinsics ({type(e).__name__}: {e})") from None
    else:
        try:
            K = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: cannot read intrinsics ({e})") from None
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{path}: camera matrix must be 3×3, got {K.shape}")
    return K


def save_calibration(path: str | Path, result: HandEyeResult) -> Path:
    """Write the result as JSON (matrices as nested lists; the robot side reads ``T_base_cam``)."""
    path = Path(path)
    data = asdict(result)
    data["T_base_cam"] = result.T_base_cam.tolist()
    data["T_flange_target"] = result.T_flange_target.tolist()
    data["convention"] = "T_base_cam maps camera-frame points (OpenCV: x right, y down, z forward; metres) to the base"
    data["created"] = datetime.now(UTC).isoformat(timespec="seconds")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)
    return path


def load_T_base_cam(path: str | Path) -> np.ndarray:
    """``(4, 4)`` camera → robot base from a calibration JSON (key ``T_base_cam``), a bare 4×4 JSON, or a .npy.

    Raises:
        ValueError: naming the file, when it is missing or not a rigid 4×4 transform.
    """
    path = Path(path)
    try:
        if path.suffix.lower() == ".npy":
            T = np.load(path, allow_pickle=False)
        else:
            data = json.loads(path.read_text())
            T = data["T_base_cam"] if isinstance(data, dict) else data
        T = np.asarray(T, dtype=np.float64)
    except FileNotFoundError:
        raise ValueError(f"{path}: camera pose file not found") from None
    except (KeyError, json.JSONDecodeError, UnicodeDecodeError, ValueError, OSError, TypeError) as e:
        raise ValueError(f"{path}: cannot read T_base_cam ({type(e).__name__}: {e})") from None
    try:
        return _rigid_stack(T[None], "T_base_cam")[0]
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def _solve(A: np.ndarray, B: np.ndarray, method: int) -> np.ndarray:
    inv = np.linalg.inv(A)
    R, t = cv2.calibrateHandEye(
        list(inv[:, :3, :3]), list(inv[:, :3, 3]), list(B[:, :3, :3]), list(B[:, :3, 3]), method=method
    )
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = np.asarray(t).reshape(3)
    return X


def _refine(A: np.ndarray, B: np.ndarray, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _from_vec(p[:6]), _from_vec(p[6:])

    def residual(p: np.ndarray) -> np.ndarray:
        Xp, Yp = unpack(p)
        lhs, rhs = A @ Yp, Xp @ B
        dt = lhs[:, :3, 3] - rhs[:, :3, 3]
        dr = Rotation.from_matrix(np.swapaxes(rhs[:, :3, :3], 1, 2) @ lhs[:, :3, :3]).as_rotvec()
        return np.concatenate([dt, _ROTATION_LENGTH * dr], axis=1).ravel()

    sol = least_squares(residual, np.concatenate([_to_vec(X), _to_vec(Y)]), method="lm")
    return unpack(sol.x)


def _residuals(A: np.ndarray, B: np.ndarray, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lhs, rhs = A @ Y, X @ B
    dt = np.linalg.norm(lhs[:, :3, 3] - rhs[:, :3, 3], axis=1)
    dr = Rotation.from_matrix(np.swapaxes(rhs[:, :3, :3], 1, 2) @ lhs[:, :3, :3]).magnitude()
    return dt, dr


def _transform_difference(S: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    t_mm = float(np.linalg.norm(S[:3, 3] - T[:3, 3]) * 1000)
    r_deg = float(np.degrees(Rotation.from_matrix(S[:3, :3].T @ T[:3, :3]).magnitude()))
    return t_mm, r_deg


def _mean_transform(Ts: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = Rotation.from_matrix(Ts[:, :3, :3]).mean().as_matrix()
    M[:3, 3] = Ts[:, :3, 3].mean(axis=0)
    return M


def _to_vec(T: np.ndarray) -> np.ndarray:
    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


def _from_vec(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(p[:3]).as_matrix()
    T[:3, 3] = p[3:]
    return T


def _rigid_stack(Ts: np.ndarray, name: str) -> np.ndarray:
    try:
        T = np.asarray(Ts, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric (N, 4, 4) transforms") from None
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be (N, 4, 4) transforms, got shape {T.shape}")
    if not np.isfinite(T).all() or not np.allclose(T[:, 3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{name}: not homogeneous rigid transforms (last row must be 0 0 0 1)")
    R = T[:, :3, :3]
    bad = ~np.isclose(np.linalg.det(R), 1.0, atol=1e-3) | ~np.all(
        np.isclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-3), axis=(1, 2)
    )
    if bad.any():
        raise ValueError(f"{name}: pose {int(np.nonzero(bad)[0][0])} has no proper rotation matrix")
    return T


def _check_rotation_diversity(A: np.ndarray) -> None:
    rel = Rotation.from_matrix(np.swapaxes(A[:-1, :3, :3], 1, 2) @ A[1:, :3, :3]).as_rotvec()
    angles = np.linalg.norm(rel, axis=1)
    axes = rel[angles > np.radians(1.0)] / angles[angles > np.radians(1.0), None]
    if len(axes) >= 2:
        cos = np.abs(axes @ axes.T)
        if cos.min() < np.cos(np.radians(_MIN_AXIS_ANGLE_DEG)):
            return
    raise ValueError(
        "the flange poses rotate about a single axis (or hardly rotate): hand-eye calibration needs at least "
        "two motions with non-parallel rotation axes; add poses tilted about different axes"
    )
