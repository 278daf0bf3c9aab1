import numpy as np
import pytest

from membank.hand import FINGERS, INDEX_DIP, INDEX_MCP, INDEX_PIP, INDEX_TIP, WRIST
from pipeline.observation import HandPose, Observation
from pipeline.pointing import (
    POINTING_JOINTS,
    PointingConfig,
    PointingError,
    crop_with_padding,
    fit_pointing_ray,
    locate_target,
)
from pipeline.testing.pointing_scenes import INTRINSICS, Scene, finger_spheres, observation, pointing_hand, true_hit

BOX = (np.array([-0.05, 0.05, 0.65]), np.array([0.05, 0.2, 0.75]))
BOX2 = (np.array([-0.25, 0.10, 0.70]), np.array([-0.15, 0.22, 0.80]))
SCENE = Scene(boxes=[BOX, BOX2])


def _pointing(wrist, target):
    d = np.asarray(target, float) - wrist
    d /= np.linalg.norm(d)
    return pointing_hand(np.asarray(wrist, float), d), d


def _outlier(kp, joint, rng):
    """``kp`` with one joint replaced by an outlier: 3–8 cm off the index finger's line, anywhere along it."""
    axis = kp[INDEX_TIP] - kp[INDEX_MCP]
    axis /= np.linalg.norm(axis)
    off = rng.normal(size=3)
    off -= (off @ axis) * axis
    out = kp.copy()
    out[joint] += off / np.linalg.norm(off) * rng.uniform(0.03, 0.08) + axis * rng.uniform(-0.03, 0.03)
    return out


def _hand(kp):
    return HandPose(INTRINSICS.project(kp), kp, "right")


@pytest.fixture(scope="module")
def scene_obs():
    # The finger itself is in the depth map, as it is in a real capture.
    kp, _ = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    return observation(SCENE, finger_spheres(kp, (WRIST, *FINGERS["index"])))


@pytest.mark.parametrize(
    ("wrist", "target", "cone_deg"),
    [([0.12, 0.0, 0.35], [0.0, 0.1, 0.65], PointingConfig.cone_deg),  # box front face
     ([0.12, 0.0, 0.35], [-0.2, 0.12, 0.72], PointingConfig.cone_deg),  # second box
     ([0.10, -0.05, 0.30], [0.15, 0.3, 0.9], 0.0)],  # table plane, oblique: the ray's own first hit
)
def test_outliers_on_a_fifth_of_the_finger_keypoints(scene_obs, wrist, target, cone_deg):
    rng = np.random.default_rng(0)
    kp, d = _pointing(wrist, target)
    hit = true_hit(SCENE, np.asarray(wrist, float), d)
    config = PointingConfig(cone_deg=cone_deg)
    # 1 of the 5 finger keypoints (wrist + index chain) = 20 %, every position in turn.
    for joint in (WRIST, *POINTING_JOINTS):
        noisy = _outlier(kp + rng.normal(0, 0.0002, kp.shape), joint, rng)
        res = locate_target(_hand(noisy), scene_obs, config)
        assert np.linalg.norm(res.point - hit) < 0.01, (joint, res.point, hit)
        if joint != WRIST:
            assert not res.inliers[POINTING_JOINTS.index(joint)]
            assert res.inliers.sum() == 3


def _in_box(point, box, tol=0.005):
    lo, hi = box
    return bool(np.all(point >= lo - tol) and np.all(point <= hi + tol))


def test_a_ray_passing_beside_an_object_selects_it(scene_obs):
    # Aimed 2.5 cm right of the box's front face: the exact ray goes past it and out of the view.
    kp, _ = _pointing([0.12, 0.0, 0.35], [0.075, 0.12, 0.65])
    with pytest.raises(PointingError, match="hits nothing"):
        locate_target(_hand(kp), scene_obs, PointingConfig(cone_deg=0))
    res = locate_target(_hand(kp), scene_obs)
    assert res.selected_by == "cone" and _in_box(res.point, BOX), res.point
    centre = INTRINSICS.project(np.array([0.0, 0.1, 0.65]))
    assert res.object_mask[int(centre[1]), int(centre[0])]
    u, v = np.rint(res.pixel).astype(int)
    assert res.object_mask[v, u]


def test_the_object_in_front_wins_a_tie(scene_obs):
    # BOX2 lies behind BOX's left edge as seen from this hand; a ray grazing both picks the nearer.
    hand_at = np.array([0.12, 0.0, 0.35])
    kp, d = _pointing(hand_at, [-0.05, 0.12, 0.65])
    res = locate_target(_hand(kp), scene_obs)
    assert _in_box(res.point, BOX)


def test_pointing_far_from_every_object_is_the_ray_hit(scene_obs):
    kp, d = _pointing([0.12, 0.0, 0.35], [0.45, 0.35, 0.95])  # the table, far right of both boxes
    res = locate_target(_hand(kp), scene_obs)
    assert res.selected_by == "ray"
    assert np.linalg.norm(res.point - true_hit(SCENE, np.array([0.12, 0.0, 0.35]), d)) < 0.01


def test_without_ransac_the_outlier_would_break_it():
    kp, d = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    noisy = kp.copy()
    noisy[INDEX_TIP] += np.array([0.0, 0.05, 0.0])
    pts = noisy[list(POINTING_JOINTS)]
    naive = np.linalg.svd(pts - pts.mean(0))[2][0]
    _, robust, _ = fit_pointing_ray(noisy)
    assert np.degrees(np.arccos(abs(naive @ d))) > 5
    assert np.degrees(np.arccos(robust @ d)) < 0.1


def test_result_fields(scene_obs):
    kp, d = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    res = locate_target(_hand(kp), scene_obs, PointingConfig(roi_size=96))
    assert np.allclose(res.origin, kp[WRIST], atol=1e-9)
    assert np.allclose(res.direction, d, atol=1e-9)
    assert np.allclose(INTRINSICS.project(res.point), res.pixel)
    assert abs(scene_obs.depth[round(res.pixel[1]), round(res.pixel[0])] - res.point[2]) < 1e-3
    x0, y0, x1, y1 = res.roi_box
    assert x1 - x0 == y1 - y0 == 96
    assert abs((x0 + x1) / 2 - res.pixel[0]) <= 1 and abs((y0 + y1) / 2 - res.pixel[1]) <= 1
    # The crop's intrinsics project p* to the same place inside the crop.
    assert np.allclose(res.roi_intrinsics.project(res.point), res.pixel - [x0, y0])
    assert res.roi_intrinsics.size == (96, 96)
    assert res.distance == pytest.approx(np.linalg.norm(res.point - res.origin), abs=0.01)


def test_roi_from_metric_extent(scene_obs):
    kp, _ = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    res = locate_target(_hand(kp), scene_obs, PointingConfig(roi_extent=0.2))
    side = res.roi_box[2] - res.roi_box[0]
    assert side == round(0.2 * 300 / res.point[2])


def test_ray_that_misses_is_a_clear_error(scene_obs):
    kp, _ = _pointing([0.12, 0.0, 0.35], [0.6, -0.6, 0.5])  # up and away, over the table
    with pytest.raises(PointingError, match="hits nothing"):
        locate_target(_hand(kp), scene_obs)


def test_target_beyond_range_is_a_miss(scene_obs):
    kp, _ = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    with pytest.raises(PointingError, match="hits nothing"):
        locate_target(_hand(kp), scene_obs, PointingConfig(max_range=0.1))


def test_finger_surface_is_not_the_target(scene_obs):
    # Without the margin beyond the fingertip, the finger's own depth points would be "hit" first.
    kp, d = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    res = locate_target(_hand(kp), scene_obs)
    assert res.point[2] > 0.6


def test_no_hand_is_a_clear_error(scene_obs):
    with pytest.raises(PointingError, match="no pointing hand"):
        locate_target(None, scene_obs)


def test_finger_turned_away_from_the_hand_is_a_clear_error(scene_obs):
    kp, d = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    side = np.cross(d, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    turned = kp.copy()
    for j, s in zip((INDEX_PIP, INDEX_DIP, INDEX_TIP), (0.04, 0.065, 0.085), strict=True):
        turned[j] = kp[INDEX_MCP] + s * side  # the finger points at right angles to the hand
    with pytest.raises(PointingError, match="too bent"):
        locate_target(_hand(turned), scene_obs)


def test_two_joints_on_a_line_still_point(scene_obs):
    """Sensed joints are centimetres off: two of the four on the finger's line (and the wrist near it) are
    enough, the others may be anywhere."""
    kp, d = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    noisy = kp.copy()
    up = np.cross(d, np.cross([0.0, 1.0, 0.0], d))
    noisy[INDEX_PIP] += 0.025 * up / np.linalg.norm(up)
    noisy[INDEX_DIP] -= 0.02 * up / np.linalg.norm(up)
    res = locate_target(_hand(noisy), scene_obs)
    assert res.inliers.tolist() == [True, False, False, True]
    assert np.degrees(np.arccos(np.clip(res.direction @ d, -1, 1))) < 2.0


def test_short_finger_is_a_clear_error(scene_obs):
    kp, d = _pointing([0.12, 0.0, 0.35], [0.0, 0.1, 0.65])
    short = kp.copy()
    for j, s in zip((INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP), (0.01, 0.018, 0.026, 0.034), strict=True):
        short[j] = kp[WRIST] + s * d
    with pytest.raises(PointingError, match="too short"):
        locate_target(_hand(short), scene_obs)


def test_pointing_error_is_a_value_error():
    assert issubclass(PointingError, ValueError)


def test_crop_with_padding():
    img = np.arange(5 * 6 * 3, dtype=np.uint8).reshape(5, 6, 3)
    out = crop_with_padding(img, (-2, 3, 4, 7), fill=9)
    assert out.shape == (4, 6, 3)
    assert (out[:2, 2:] == img[3:5, 0:4]).all()
    assert (out[:, :2] == 9).all() and (out[2:] == 9).all()
    assert crop_with_padding(img[..., 0], (10, 10, 12, 12)).shape == (2, 2)


@pytest.mark.parametrize("pixel", [(160, 150), (95, 160), (220, 200)])
def test_parametric_hand_points_near_what_the_finger_aims_at(scene_obs, pixel):
    """The synthetic world's pointing hand (the evaluation's person, finger aimed at the target): the
    runtime's line through wrist and index joints is not the finger's own line, but lands near its target.
    (Robustness to outlier joints is tested above on hands whose wrist lies on the finger's line: a real
    hand's wrist does not, and one corrupted joint then moves the hit by up to the wrist's offset.)"""
    pytest.importorskip("pybullet")  # the simulated user places its hand among PyBullet objects
    from pipeline.eval.user import EXACT, Person, pointing_gesture
    from pipeline.sim.hand_model import HandModel

    target = true_hit(SCENE, np.zeros(3), INTRINSICS.deproject(np.array(pixel, float), 1.0))
    shoulder = target + 0.5 * np.array([0.45, -0.35, -0.6]) / np.linalg.norm([0.45, -0.35, -0.6])
    person = Person(HandModel(), "right", shoulder, shoulder, (1.0, 1.0, 1.0, 1.0))
    kp = pointing_gesture(person, target, np.random.default_rng(0), EXACT)
    res = locate_target(HandPose(INTRINSICS.project(kp), kp, "right"), scene_obs)
    assert np.linalg.norm(res.point - target) < 0.05


def test_noisy_depth_with_flying_pixels(scene_obs):
    """Sensor-like depth: 2 mm noise at 0.6 m (growing with z²), 2 % of pixels flying at random depths."""
    rng = np.random.default_rng(4)
    depth = scene_obs.depth.astype(np.float64)
    noisy = depth + rng.normal(0, 1, depth.shape) * 0.002 * (depth / 0.6) ** 2
    flying = rng.random(depth.shape) < 0.02
    noisy[flying] = rng.uniform(0.2, 1.2, flying.sum())
    obs = Observation(scene_obs.color, np.where(depth > 0, noisy, 0).astype(np.float32), INTRINSICS)
    # The box by cone selection (the flying pixels are no object), the table by the ray's own first hit.
    for wrist, target, cone_deg in (([0.12, 0.0, 0.35], [0.0, 0.1, 0.65], PointingConfig.cone_deg),
                                    ([0.10, -0.05, 0.30], [0.15, 0.3, 0.9], 0.0)):
        kp, d = _pointing(wrist, target)
        hit = true_hit(SCENE, np.asarray(wrist, float), d)
        res = locate_target(_hand(kp), obs, PointingConfig(cone_deg=cone_deg))
        assert np.linalg.norm(res.point - hit) < 0.01, (res.point, hit)
