"""The plan: blur radii, depth resolution and recommendations over a range (eq. 7, 15, 72)."""

import numpy as np
import pytest

from dfdcal.optics.camera import REFERENCE_CAMERA, inverse_spaced
from dfdcal.optics.plan import plan_range

CAM = REFERENCE_CAMERA


def test_plan_recommendations_follow_the_blur():
    p = plan_range(CAM, 0.80, 0.95, steps=7)
    r2max = max(r.radius2_px for r in p.rows)
    dmax = max(r.blur_difference_px for r in p.rows)
    assert p.kernel_size % 2 == 1 and p.kernel_size >= 2 * 1.5 * dmax
    assert p.window_size % 2 == 1 and p.window_size >= p.kernel_size + 2 * r2max
    cal = np.array(p.calibration_distances_m)
    assert len(cal) == 11 and cal.min() < 0.80 and cal.max() > 0.95 and cal.max() < 1.0
    # uniform in 1/D
    np.testing.assert_allclose(np.diff(1 / cal), np.diff(1 / cal)[0], rtol=1e-9)
    # depth resolution: 0.1 px of blur-difference change, from eq. (7) derivatives
    row = p.rows[0]
    slope = abs(CAM.dblur_ddistance_px(row.distance_m, 1.3) - CAM.dblur_ddistance_px(row.distance_m, 2.0))
    assert row.mm_per_0p1px == pytest.approx(100 / slope, rel=1e-9)
    np.testing.assert_allclose(inverse_spaced(0.8, 0.95, 7), [r.distance_m for r in p.rows])
