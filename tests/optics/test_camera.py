"""Thin-lens model, eq. (6)-(8), (15)."""

import numpy as np
import pytest

from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE, Camera, OpticsError

CAM = REFERENCE_CAMERA


def test_sensor_distance_obeys_lens_law():
    F, Df, Di = CAM.focal_length_m, CAM.focus_distance_m, CAM.sensor_distance_m
    assert 1 / Di + 1 / Df == pytest.approx(1 / F, rel=1e-12)  # eq. (6)


@pytest.mark.parametrize("f", [2.0, 1.3])
def test_eq7_and_eq8_are_inverses_on_both_sides(f):
    d = np.concatenate([np.linspace(0.6, 0.99, 50), np.linspace(1.01, 5.0, 50)])
    r = CAM.blur_radius_m(d, f)
    np.testing.assert_allclose(CAM.distance_from_blur_m(r, f), d, rtol=1e-12)
    np.testing.assert_allclose(CAM.distance_from_blur_px(CAM.blur_radius_px(d, f), f), d, rtol=1e-12)
    assert np.all(r[d < 1.0] > 0) and np.all(r[d > 1.0] < 0)  # sign = side of focus
    assert CAM.blur_radius_m(1.0, f) == pytest.approx(0.0, abs=1e-15)


def test_blur_is_affine_in_inverse_distance():
    inv = np.linspace(1 / 0.8, 1 / 3.0, 40)
    r = CAM.blur_radius_px(1 / inv, 1.3)
    coef = np.polyfit(inv, r, 1)
    np.testing.assert_allclose(np.polyval(coef, inv), r, atol=1e-9)
    # slope F D_i P / (2 f) from eq. (7)
    assert coef[0] == pytest.approx(CAM.focal_length_m * CAM.sensor_distance_m / (2 * 1.3)
                                    / CAM.pixel_pitch_m, rel=1e-9)


def test_reference_numbers_match_hand_calculation():
    # R at 0.80 m, f/1.3: (F Di + F Do - Di Do) / (2 f Do) with Di = 0.05/0.95 m
    Di = 0.05 / 0.95
    r = (0.05 * Di + 0.05 * 0.8 - Di * 0.8) / (2 * 1.3 * 0.8)
    assert CAM.blur_radius_m(0.8, 1.3) == pytest.approx(r, rel=1e-12)
    assert CAM.blur_radius_px(0.8, 1.3) == pytest.approx(r / 12e-6, rel=1e-12)
    assert 20 < CAM.blur_radius_px(0.8, 1.3) < 22  # the "20 px or more" capture


def test_derivative_matches_finite_difference():
    d, h = 0.87, 1e-6
    fd = (CAM.blur_radius_px(d + h, 2.0) - CAM.blur_radius_px(d - h, 2.0)) / (2 * h)
    assert CAM.dblur_ddistance_px(d, 2.0) == pytest.approx(fd, rel=1e-6)


def test_range_sides_and_straddle_error():
    assert CAM.range_side(*REFERENCE_RANGE) == "near"
    assert CAM.range_side(1.2, 2.0) == "far"
    with pytest.raises(OpticsError, match="ambiguous"):
        CAM.range_side(0.9, 1.1)
    with pytest.raises(OpticsError, match="ambiguous"):
        CAM.range_side(0.9, 1.0)


def test_camera_validation():
    with pytest.raises(OpticsError, match="f_1 > f_2"):
        Camera(0.05, 1.0, 12e-6, (1.3, 2.0))
    with pytest.raises(OpticsError, match="positive"):
        Camera(0.05, 1.0, -1.0)
    with pytest.raises(OpticsError, match="exceed"):
        Camera(0.05, 0.04, 12e-6)
