"""DTM against hand-computed values on crafted masks; Wilson and bootstrap intervals."""

import math

import numpy as np
import pytest

from pipeline.metrics import (
    bootstrap_mean,
    distance_to_mask,
    dtm_curve,
    mask_value,
    paired_difference,
    success_rate,
    wilson_interval,
)

H, W = 100, 200
DIAG = math.hypot(H, W)


def square(r0=20, r1=40, c0=30, c1=70):
    m = np.zeros((H, W), bool)
    m[r0:r1, c0:c1] = True
    return m


def ring():
    m = square(10, 90, 50, 150)
    m[30:70, 80:120] = False  # hole: rows 30..69, cols 80..119
    return m


def test_inside_is_zero():
    assert distance_to_mask(square(), (50, 30)) == 0.0


def test_outside_distance_over_diagonal():
    # Contour of cols 30..69 runs along pixel centres x = 69; the point at x = 100 is 31 px away.
    assert distance_to_mask(square(), (100, 30)) == pytest.approx(31 / DIAG)
    # Diagonal from the corner pixel (69, 39) to (72, 43): a 3-4-5 triangle.
    assert distance_to_mask(square(), (72, 43)) == pytest.approx(5 / DIAG)


def test_boundary_pixel_is_distance_zero():
    assert distance_to_mask(square(), (30, 25)) == 0.0


def test_hole_parity():
    m = ring()
    assert distance_to_mask(m, (60, 50)) == 0.0  # in the ring's material
    # Centre of the hole: inside the outer and the hole contours (even) → outside. The hole's contour
    # follows the ring pixels around it (x = 79 and x = 120; y = 29 and y = 70): from (100, 50) that is 20.
    assert distance_to_mask(m, (100, 50)) == pytest.approx(20 / DIAG)
    assert distance_to_mask(m, (90, 50)) == pytest.approx(11 / DIAG)


def test_two_components():
    m = square() | square(60, 80, 150, 190)
    assert distance_to_mask(m, (160, 70)) == 0.0
    assert distance_to_mask(m, (140, 70)) == pytest.approx(10 / DIAG)


def test_heatmap_threshold_and_empty_fallback():
    heat = np.zeros((H, W), np.uint8)
    heat[20:40, 30:70] = 100  # below 122
    heat[25:30, 40:45] = 200
    # At 122 only the hot 5×5 square counts.
    assert distance_to_mask(heat, (35, 27)) > 0
    assert distance_to_mask(heat, (42, 27)) == 0.0
    # At a threshold above every value, the fallback is mask == max (the hot square again).
    assert distance_to_mask(heat, (42, 27), threshold=250) == 0.0
    curve = dtm_curve(heat, (35, 27))
    assert curve[0] == 0.0 and curve[-1] > 0  # thresholds 0 and 240
    assert mask_value(heat, (42, 27)) == 200


def test_clamp_to_image():
    m = np.zeros((H, W), bool)
    m[:, W - 1] = True  # last column only
    assert distance_to_mask(m, (W + 50, 10)) == 0.0  # clamped onto the last column


def test_bad_input():
    with pytest.raises(ValueError, match="finite"):
        distance_to_mask(square(), (np.nan, 3))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        distance_to_mask(np.zeros((3, 4, 3)), (1, 1))


def test_wilson_known_values():
    # Reference values (Wilson 1927; e.g. Newcombe 1998 Table I): 81/263 → [0.2553, 0.3662].
    lo, hi = wilson_interval(81, 263)
    assert lo == pytest.approx(0.2553, abs=5e-4) and hi == pytest.approx(0.3662, abs=5e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=5e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=5e-4)
    with pytest.raises(ValueError):
        wilson_interval(5, 3)


def test_success_rate_and_bootstrap():
    r = success_rate([True, False, True, True])
    assert (r.successes, r.n, r.rate) == (3, 4, 0.75) and r.low < 0.75 < r.high
    m = bootstrap_mean([0.1, 0.2, 0.3, np.nan], seed=1)
    assert m.n == 3 and m.mean == pytest.approx(0.2) and m.low <= 0.2 <= m.high
    assert bootstrap_mean([0.1, 0.2, 0.3], seed=1) == bootstrap_mean([0.1, 0.2, 0.3], seed=1)
    d = paired_difference([1, 1, 1, 1, 1, 0] * 5, [0, 0, 1, 0, 0, 0] * 5, seed=0)
    assert d.mean == pytest.approx(4 / 6) and d.low > 0
