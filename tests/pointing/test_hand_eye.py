import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.hand_eye import (
    calibrate_eye_to_hand,
    chessboard_pose,
    load_T_base_cam,
    pose_from_xyzrpy,
    save_calibration,
)


def _T(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


T_BASE_CAM = _T(Rotation.from_euler("xyz", [-120, 5, 30], degrees=True).as_matrix(), [0.6, -0.4, 0.7])
T_FLANGE_TARGET = _T(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [0.0, 0.03, 0.08])


def _poses(n, rng, t_noise=0.0, r_noise_deg=0.0):
    flanges, targets = [], []
    for _ in range(n):
        rot = Rotation.from_euler("xyz", rng.uniform([-30, -30, -90], [30, 30, 90]), degrees=True)
        A = _T((rot * Rotation.from_euler("x", 180, degrees=True)).as_matrix(), rng.uniform([0.3, -0.3, 0.2],
                                                                                           [0.6, 0.3, 0.5]))
        B = np.linalg.inv(T_BASE_CAM) @ A @ T_FLANGE_TARGET
        noise = _T(Rotation.from_rotvec(rng.normal(0, np.radians(r_noise_deg), 3)).as_matrix(),
                   rng.normal(0, t_noise, 3))
        flanges.append(A)
        targets.append(B @ noise)
    return np.array(flanges), np.array(targets)


def _errors(T):
    t_mm = np.linalg.norm(T[:3, 3] - T_BASE_CAM[:3, 3]) * 1000
    r_deg = np.degrees(Rotation.from_matrix(T[:3, :3].T @ T_BASE_CAM[:3, :3]).magnitude())
    return t_mm, r_deg


def test_exact_poses_recover_T_base_cam():
    A, B = _poses(6, np.random.default_rng(0))
    res = calibrate_eye_to_hand(A, B)
    assert np.allclose(res.T_base_cam, T_BASE_CAM, atol=1e-6)
    assert np.allclose(res.T_flange_target, T_FLANGE_TARGET, atol=1e-6)
    assert res.residual_translation_mm < 1e-3


@pytest.mark.parametrize("method", ["tsai", "park", "horaud", "andreff", "daniilidis"])
def test_noisy_poses_within_2mm_and_0_2_degrees(method):
    # Target detections with 1 mm / 0.1° noise per axis, 20 poses.
    A, B = _poses(20, np.random.default_rng(1), t_noise=0.001, r_noise_deg=0.1)
    res = calibrate_eye_to_hand(A, B, method=method)
    t_mm, r_deg = _errors(res.T_base_cam)
    assert t_mm < 2.0 and r_deg < 0.2, (t_mm, r_deg)
    # The residual reflects the injected noise: about √3 mm of translation disagreement per pose.
    assert 0.5 < res.residual_translation_mm < 5.0
    assert set(res.method_spread) == {"tsai", "park", "horaud", "andreff", "daniilidis"}


def test_refinement_does_not_hurt():
    A, B = _poses(15, np.random.default_rng(2), t_noise=0.002, r_noise_deg=0.2)
    raw = calibrate_eye_to_hand(A, B, refine=False)
    ref = calibrate_eye_to_hand(A, B, refine=True)
    assert ref.residual_translation_mm <= raw.residual_translation_mm + 1e-9


def test_single_axis_motion_is_rejected():
    base = _T(Rotation.from_euler("x", 180, degrees=True).as_matrix(), [0.4, 0.0, 0.3])
    A = np.array([base @ _T(Rotation.from_euler("z", a, degrees=True).as_matrix(), [0.0, 0.0, 0.0])
                  for a in (0, 30, 60, 90)])
    B = np.linalg.inv(T_BASE_CAM) @ A @ T_FLANGE_TARGET
    with pytest.raises(ValueError, match="non-parallel rotation axes"):
        calibrate_eye_to_hand(A, B)


def test_bad_inputs():
    A, B = _poses(4, np.random.default_rng(3))
    with pytest.raises(ValueError, match="at least 3 poses"):
        calibrate_eye_to_hand(A[:2], B[:2])
    with pytest.raises(ValueError, match="pair up"):
        calibrate_eye_to_hand(A, B[:3])
    bad = A.copy()
    bad[1, :3, :3] *= 2
    with pytest.raises(ValueError, match="pose 1 has no proper rotation"):
        calibrate_eye_to_hand(bad, B)
    with pytest.raises(ValueError, match="unknown hand-eye method"):
        calibrate_eye_to_hand(A, B, method="magic")


def test_xcore_pose_convention():
    # R = Rz·Ry·Rx.
    rx, ry, rz = 0.1, -0.4, 0.7
    T = pose_from_xyzrpy([0.1, 0.2, 0.3, rx, ry, rz])
    Rx = Rotation.from_rotvec([rx, 0, 0]).as_matrix()
    Ry = Rotation.from_rotvec([0, ry, 0]).as_matrix()
    Rz = Rotation.from_rotvec([0, 0, rz]).as_matrix()
    assert np.allclose(T[:3, :3], Rz @ Ry @ Rx)
    assert np.allclose(T[:3, 3], [0.1, 0.2, 0.3])


def test_save_and_load(tmp_path):
    A, B = _poses(5, np.random.default_rng(4))
    path = save_calibration(tmp_path / "cam.json", calibrate_eye_to_hand(A, B))
    data = json.loads(path.read_text())
    assert data["num_poses"] == 5 and "convention" in data
    assert np.allclose(load_T_base_cam(path), T_BASE_CAM, atol=1e-6)
    np.save(tmp_path / "T.npy", T_BASE_CAM)
    assert np.allclose(load_T_base_cam(tmp_path / "T.npy"), T_BASE_CAM)
    (tmp_path / "bad.json").write_text('{"T_base_cam": [[1, 0], [0, 1]]}')
    with pytest.raises(ValueError, match=r"bad\.json"):
        load_T_base_cam(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="not found"):
        load_T_base_cam(tmp_path / "missing.json")


def render_chessboard(T_cam_target, K, size, pattern, square):
    """A chessboard of ``pattern`` inner corners seen from ``T_cam_target`` (target frame at the first inner corner)."""
    cols, rows = pattern
    ppm = 2000.0  # board texture pixels per metre
    board = np.full((int((rows + 3) * square * ppm), int((cols + 3) * square * ppm)), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y0, x0 = int((r + 0.5) * square * ppm), int((c + 0.5) * square * ppm)
                board[y0 : y0 + int(square * ppm), x0 : x0 + int(square * ppm)] = 0
    # Board texture pixel (x, y) → target-frame point: the first inner corner lies 1.5 squares in.
    S = np.array([[1 / ppm, 0, -1.5 * square], [0, 1 / ppm, -1.5 * square], [0, 0, 1]])
    H = K @ np.column_stack([T_cam_target[:3, 0], T_cam_target[:3, 1], T_cam_target[:3, 3]]) @ S
    return cv2.warpPerspective(board, H, size, flags=cv2.INTER_AREA, borderValue=200)


def test_chessboard_pose_from_a_rendered_image():
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    T = _T(Rotation.from_euler("xyz", [15, -20, 5], degrees=True).as_matrix(), [-0.08, -0.05, 0.6])
    img = render_chessboard(T, K, (640, 480), (8, 5), 0.03)
    est = chessboard_pose(img, K, (8, 5), 0.03)
    assert est is not None
    assert np.linalg.norm(est[:3, 3] - T[:3, 3]) < 0.002
    assert np.degrees(Rotation.from_matrix(est[:3, :3].T @ T[:3, :3]).magnitude()) < 0.5
    assert chessboard_pose(np.full((480, 640), 128, np.uint8), K, (8, 5), 0.03) is None


def test_calibrate_cli_with_chessboard_images_and_matrices(tmp_path, membank_app):
    """`membank calibrate hand-eye` on a poses file mixing rendered chessboard photos and given matrices."""
    from typer.testing import CliRunner

    app = membank_app
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    (tmp_path / "K.json").write_text(json.dumps({"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5}))
    rng = np.random.default_rng(7)
    entries = []
    for i in range(12):
        tilt = Rotation.from_euler("xyz", rng.uniform([-25, -25, -30], [25, 25, 30]), degrees=True).as_matrix()
        T_cam_target = _T(tilt, [rng.uniform(-0.06, 0.0), rng.uniform(-0.05, 0.0), rng.uniform(0.5, 0.7)])
        A = T_BASE_CAM @ T_cam_target @ np.linalg.inv(T_FLANGE_TARGET)
        if i % 3 == 0:
            xyz_rpy = [*A[:3, 3], *Rotation.from_matrix(A[:3, :3]).as_euler("xyz")]
            entries.append({"flange": xyz_rpy, "target": T_cam_target.tolist()})
        else:
            cv2.imwrite(str(tmp_path / f"board{i}.png"), render_chessboard(T_cam_target, K, (640, 480), (8, 5), 0.03))
            entries.append({"flange": A.tolist(), "image": f"board{i}.png"})
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((480, 640), 128, np.uint8))
    entries.append({"flange": np.eye(4).tolist(), "image": "blank.png"})
    (tmp_path / "poses.json").write_text(json.dumps({"poses": entries}))
    out = tmp_path / "cam.json"
    res = CliRunner().invoke(app, ["calibrate", "hand-eye", "--poses", str(tmp_path / "poses.json"), "--out", str(out),
                                   "--intrinsics", str(tmp_path / "K.json"), "--board", "8x5", "--square", "0.03"])
    assert res.exit_code == 0, res.output
    assert "skipped poses.json entry 12 (blank.png): no chessboard found" in res.output
    assert "from 12 poses" in res.output
    t_mm, r_deg = _errors(load_T_base_cam(out))
    assert t_mm < 2.0 and r_deg < 0.2, (t_mm, r_deg)

    res = CliRunner().invoke(app, ["calibrate", "hand-eye", "--poses", str(tmp_path / "poses.json"), "--out", str(out)])
    assert res.exit_code == 2
    assert "need --intrinsics, --board COLSxROWS and --square" in res.output
