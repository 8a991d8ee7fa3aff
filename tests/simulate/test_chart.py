"""Chart geometry: thin-lens magnification and the homography."""

import numpy as np
import pytest

from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.lens import GaussianLens
from dfdcal.simulate.chart import render_chart


def test_chart_lands_at_the_thin_lens_magnification():
    png = np.full((300, 400), 255, np.uint8)
    png[75:225, 100:300] = 0  # a 50 x 37.5 mm dark square in a 100 x 75 mm chart
    img, H = render_chart(png, (100.0, 75.0),
                          GaussianLens(CAM, 0.05), 0.9, 2.0, image_shape=(480, 640),
                          background=1.0)
    # dark square: 50 mm wide at 0.9 m -> 50e-3 * D_i / 0.9 / 12e-6 px
    width = 50e-3 * CAM.sensor_distance_m / 0.9 / CAM.pixel_pitch_m
    row = img[240]
    dark = np.sum(row < 0.5)  # the black-to-white edges cross 0.5 at the square's border
    assert dark == pytest.approx(width, abs=1.5)
    p = H @ np.array([50.0, 37.5, 1.0])
    np.testing.assert_allclose(p[:2] / p[2], [319.5, 239.5], atol=1e-9)
