import json

import cv2
import numpy as np
import pytest

from pipeline.capture import CaptureError, load_color, load_depth, load_intrinsics, load_observation


@pytest.fixture
def capture(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth_m = rng.uniform(0.3, 1.5, (48, 64)).astype(np.float32)
    depth_m[0, 0] = 0.0
    cv2.imwrite(str(tmp_path / "color.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "depth.png"), np.rint(depth_m * 1000).astype(np.uint16))
    np.save(tmp_path / "depth.npy", depth_m)
    (tmp_path / "K.json").write_text(json.dumps({"fx": 50.0, "fy": 51.0, "cx": 31.5, "cy": 23.5}))
    np.save(tmp_path / "K.npy", np.array([[50.0, 0, 31.5], [0, 51.0, 23.5], [0, 0, 1]]))
    return tmp_path, rgb, depth_m


def test_png_capture(capture):
    d, rgb, depth_m = capture
    obs = load_observation(d / "color.png", d / "depth.png", d / "K.json")
    assert (obs.color == rgb).all()  # BGR on disk → RGB in memory
    assert np.abs(obs.depth - depth_m).max() <= 0.0005 + 1e-6
    assert obs.depth[0, 0] == 0
    assert obs.intrinsics.size == (64, 48) and obs.intrinsics.fy == 51.0
    assert obs.T_base_cam is None


def test_npy_depth_in_metres_and_npy_intrinsics(capture):
    d, _, depth_m = capture
    obs = load_observation(d / "color.png", d / "depth.npy", d / "K.npy")
    assert np.array_equal(obs.depth, depth_m)
    assert obs.intrinsics.cx == 31.5


def test_depth_scale(capture):
    d, _, depth_m = capture
    cv2.imwrite(str(d / "quarter_mm.png"), np.rint(depth_m * 4000).astype(np.uint16))
    assert np.abs(load_depth(d / "quarter_mm.png", 4000) - depth_m).max() < 2e-4
    with pytest.raises(CaptureError, match="did you mean 1000"):
        load_depth(d / "depth.png", 0.001)


def test_jpg_and_gray(capture):
    d, rgb, _ = capture
    cv2.imwrite(str(d / "c.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert load_color(d / "c.jpg").shape == (48, 64, 3)
    cv2.imwrite(str(d / "g.png"), rgb[..., 0])
    g = load_color(d / "g.png")
    assert g.shape == (48, 64, 3) and (g[..., 0] == g[..., 2]).all()


def test_intrinsics_json_with_size_and_matrix(capture):
    d, _, _ = capture
    (d / "K2.json").write_text(json.dumps({"K": [[50, 0, 31.5], [0, 50, 23.5], [0, 0, 1]], "width": 64, "height": 48}))
    assert load_intrinsics(d / "K2.json").size == (64, 48)
    with pytest.raises(CaptureError, match="intrinsics are for 64×48 but the image is 640×480"):
        load_intrinsics(d / "K2.json", 640, 480)
    with pytest.raises(CaptureError, match="carry no image size"):
        load_intrinsics(d / "K.json")


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [("K.json", '{"fx": 1, "fy": 1}', "lacks cx, cy"),
     ("K.json", "[1, 2", "cannot read intrinsics"),
     ("K.yaml", "fx: 1", "must be .json, .npy or .txt"),
     ("K.txt", "1 0 0\n0 1 0", "must be 3×3")],
)
def test_intrinsics_errors_name_the_file(tmp_path, name, content, message):
    (tmp_path / name).write_text(content)
    with pytest.raises(CaptureError, match=message) as info:
        load_intrinsics(tmp_path / name, 64, 48)
    assert name in str(info.value)


def test_depth_errors(capture):
    d, rgb, _ = capture
    with pytest.raises(CaptureError, match="must be 16-bit"):
        load_depth(d / "color.png")
    with pytest.raises(CaptureError, match="not found"):
        load_depth(d / "nope.png")
    (d / "depth.exr").write_bytes(b"x")
    with pytest.raises(CaptureError, match="16-bit .png or a .npy"):
        load_depth(d / "depth.exr")
    np.save(d / "small.npy", np.ones((10, 10), np.float32))
    with pytest.raises(CaptureError, match="registered"):
        load_observation(d / "color.png", d / "small.npy", d / "K.json")
    with pytest.raises(CaptureError, match="is this the depth image"):
        load_color(d / "depth.png")


def test_T_base_cam(capture):
    d, _, _ = capture
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    (d / "cam.json").write_text(json.dumps({"T_base_cam": T.tolist()}))
    obs = load_observation(d / "color.png", d / "depth.png", d / "K.json", T_base_cam=d / "cam.json")
    assert np.allclose(obs.T_base_cam, T)
    (d / "bad.json").write_text(json.dumps({"T_base_cam": (2 * T).tolist()}))
    with pytest.raises(CaptureError, match="bad.json"):
        load_observation(d / "color.png", d / "depth.png", d / "K.json", T_base_cam=d / "bad.json")
