import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from membank.camera import Intrinsics
from pipeline.grasp import (
    Grasp,
    contact_point_3d,
    direct_grasp,
    frobenius_deviation,
    gaussian_attention,
    select_grasp,
    selection_order,
    selection_scores,
)

R_H = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])


def _candidates(n=30, seed=0):
    rng = np.random.default_rng(seed)
    Rs = Rotation.random(n, random_state=seed).as_matrix()
    return [Grasp(rng.normal(0, 0.05, 3) + [0, 0, 0.5], R, 0.05, score=float(s))
            for R, s in zip(Rs, rng.uniform(0.2, 1.0, n), strict=True)]


def test_lambda_zero_picks_the_best_score():
    cands = _candidates()
    i, g = select_grasp(cands, R_H, lam=0.0)
    assert i == int(np.argmax([c.score for c in cands]))
    assert np.allclose(g.t, cands[i].t)


def test_the_selection_order_ranks_every_candidate_best_first_ties_to_the_earlier():
    cands = _candidates()
    cands.append(Grasp(cands[3].t, cands[3].R, 0.05, score=cands[3].score))  # a tie with candidate 3
    order = selection_order(cands, R_H, 0.5)
    s = selection_scores(cands, R_H, 0.5)
    assert sorted(order.tolist()) == list(range(len(cands)))
    assert np.all(np.diff(s[order]) <= 0)
    assert order.tolist().index(3) == order.tolist().index(len(cands) - 1) - 1
    assert order[0] == select_grasp(cands, R_H, 0.5)[0]


def test_large_lambda_picks_the_closest_orientation_counting_the_twin():
    cands = _candidates()
    near = Grasp([0, 0, 0.5], R_H @ Rotation.from_rotvec([0.05, 0, 0]).as_matrix(), 0.05, score=0.0)
    twin_of_exact = Grasp([0, 0, 0.5], R_H, 0.05, score=0.0).twin()
    i, g = select_grasp([*cands, near], R_H, lam=100.0)
    assert i == len(cands)
    i, g = select_grasp([*cands, near, twin_of_exact], R_H, lam=100.0)
    assert i == len(cands) + 1
    np.testing.assert_allclose(g.R, R_H, atol=1e-9)  # handed back as the variant closer to R_h
    assert frobenius_deviation(R_H, twin_of_exact.R) == pytest.approx(0.0, abs=1e-7)


def test_selection_formula():
    cands = _candidates(5)
    s = selection_scores(cands, R_H, lam=0.7)
    expected = [c.score - 0.7 * np.linalg.norm(np.eye(3) - R_H.T @ c.R) for c in cands]
    twins = [c.score - 0.7 * np.linalg.norm(np.eye(3) - R_H.T @ c.twin().R) for c in cands]
    np.testing.assert_allclose(s, np.maximum(expected, twins), atol=1e-9)
    np.testing.assert_allclose(selection_scores(cands, None, lam=5.0), [c.score for c in cands])


def test_gaussian_attention_prefers_candidates_near_the_contact_point():
    c = np.array([0.02, 0.0, 0.5])
    far = Grasp([0.2, 0, 0.5], R_H, 0.05, score=0.9)
    near = Grasp([0.025, 0, 0.5], R_H, 0.05, score=0.5)
    assert select_grasp([far, near], R_H, lam=0.0)[0] == 0
    assert select_grasp([far, near], R_H, lam=0.0, attention_center=c, attention_sigma=0.03)[0] == 1
    w = gaussian_attention(np.array([[0.02, 0, 0.5], [0.05, 0, 0.5]]), c, 0.03)
    np.testing.assert_allclose(w, [1.0, np.exp(-0.5)])
    grid = gaussian_attention(Intrinsics(100, 100, 5, 5, 10, 10).pixel_grid(), np.array([5.0, 5.0]), 2.0)
    assert grid.shape == (10, 10) and grid[5, 5] == 1.0
    with pytest.raises(ValueError, match="sigma"):
        gaussian_attention(w[:, None], np.zeros(1), 0.0)
    with pytest.raises(ValueError, match="no candidate"):
        select_grasp([], R_H)


def test_direct_grasp_and_lifting():
    K = Intrinsics(500.0, 500.0, 32.0, 24.0, 64, 48)
    depth = np.full((48, 64), 0.5, np.float32)
    depth[20:23, 40:43] = 0  # a hole at the contact pixel: the window median fills it
    p = contact_point_3d(np.array([41.0, 21.0]), depth, K)
    np.testing.assert_allclose(p, K.deproject(np.array([41.0, 21.0]), 0.5))
    g = direct_grasp(p, R_H, width=0.08, inset=0.01)
    np.testing.assert_allclose(g.t, p + [0, 0, 0.01])
    np.testing.assert_allclose(g.R, R_H)
    assert g.width == 0.08
    with pytest.raises(ValueError, match="outside"):
        contact_point_3d(np.array([70.0, 1.0]), depth, K)
    with pytest.raises(ValueError, match="no valid depth"):
        contact_point_3d(np.array([3.0, 3.0]), np.zeros((48, 64)), K)


def test_a_contact_on_an_objects_edge_takes_the_objects_depth_not_the_background():
    K = Intrinsics(fx=60.0, fy=60.0, cx=32.0, cy=24.0, width=64, height=48)
    depth = np.full((48, 64), 0.8)  # the table behind
    obj = np.zeros((48, 64), bool)
    obj[20:, 30:] = True  # an object's corner, 0.45 m away
    depth[obj] = 0.45
    pixel = np.array([30.0, 20.0])  # its very corner: most of the window is the table
    assert contact_point_3d(pixel, depth, K)[2] == pytest.approx(0.45)  # the pixel's own surface
    assert contact_point_3d(pixel, depth, K, mask=obj)[2] == pytest.approx(0.45)
    # Where the pixel has no reading, the object's pixels of the window count, not the table's.
    depth[20, 30] = 0.0
    assert contact_point_3d(pixel, depth, K)[2] == pytest.approx(0.8)
    assert contact_point_3d(pixel, depth, K, mask=obj)[2] == pytest.approx(0.45)
    # A mask without valid depth in the window changes nothing.
    assert contact_point_3d(pixel, depth, K, mask=np.zeros_like(obj))[2] == pytest.approx(0.8)


def test_a_contact_on_a_knob_takes_the_knobs_depth_not_the_lid_around_it():
    K = Intrinsics(fx=60.0, fy=60.0, cx=32.0, cy=24.0, width=64, height=48)
    depth = np.full((48, 64), 0.8)
    obj = np.zeros((48, 64), bool)
    obj[10:40, 10:50] = True  # a kettle's lid, 0.50 m away, with a knob 3 cm nearer
    depth[obj] = 0.50
    depth[23:26, 31:34] = 0.47
    knob = np.array([32.0, 24.0])
    assert contact_point_3d(knob, depth, K, mask=obj)[2] == pytest.approx(0.47)
    assert contact_point_3d(np.array([20.0, 20.0]), depth, K, mask=obj)[2] == pytest.approx(0.50)


def test_a_closing_axis_ranks_by_how_far_the_jaws_turn_from_it():
    from pipeline.grasp import closing_deviation

    turned = [Rotation.from_rotvec([a, 0.0, 0.0]).as_matrix() for a in (0.0, np.pi / 3, np.pi / 2)]
    grasps = [Grasp([0, 0, 0.5], R, 0.05, score=s) for R, s in zip(turned, (0.5, 0.6, 0.9), strict=True)]
    c = np.array([0.0, 1.0, 0.0])  # the closing axis of the unturned grasp (column 1)
    np.testing.assert_allclose(closing_deviation(c, np.stack(turned)), [0.0, 0.5, 1.0], atol=1e-12)
    assert select_grasp(grasps, None, 1.0, closing=c)[0] == 0  # 0.5 − 0 beats 0.6 − 0.5 and 0.9 − 1
    assert select_grasp(grasps, None, 0.1, closing=-c)[0] == 2  # the sign is arbitrary; a small λ_c yields
    with pytest.raises(ValueError, match="not both"):
        select_grasp(grasps, turned[0], 1.0, closing=c)
