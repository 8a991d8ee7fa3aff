"""Scatter-model rendering: flux, layer weights, PSF moments, occlusion."""

import numpy as np
import pytest

from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.lens import ThinLens
from dfdcal.simulate.render import layer_weight, render_depth, render_scene
from dfdcal.simulate.scenes import step_scene

LENS = ThinLens(CAM, sigma_px=0.6)


def test_blur_conserves_flux_of_a_uniform_region():
    rad = np.full((160, 160), 0.37)
    out = render_scene(rad, np.full(rad.shape, 0.83), LENS, 1.3)
    np.testing.assert_allclose(out[40:-40, 40:-40], 0.37, rtol=1e-9)
    tex = np.random.default_rng(1).uniform(0.1, 0.9, (200, 200))
    out = render_scene(tex, np.full(tex.shape, 0.83), LENS, 2.0)
    assert out.mean() == pytest.approx(tex.mean(), rel=2e-3)


def test_layer_weights_partition_unity():
    inv = np.sort(1 / np.linspace(0.8, 0.95, 9))
    x = 1 / np.random.default_rng(0).uniform(0.78, 0.97, 1000)
    total = sum(layer_weight(x, inv, k) for k in range(len(inv)))
    np.testing.assert_allclose(total, 1.0, atol=1e-12)


@pytest.mark.parametrize("supersample", [1, 4])
def test_rendered_point_has_the_predicted_second_moment(supersample):
    """A point source images to the pillbox moment R^2/4, plus sigma^2, plus 1/12 for
    the pixel, plus 1/(12 s^2) for the supersampled point's own footprint."""
    d, f, s = 0.86, 2.0, supersample
    n = 41 * s
    rad = np.zeros((n, n))
    rad[n // 2 + s // 2, n // 2 + s // 2] = 1.0  # fine sample at the centre of pixel 20
    img = render_depth(rad, np.full(rad.shape, d), LENS, f, supersample=s)
    y, x = np.mgrid[: img.shape[0], : img.shape[1]]
    cx = (img * x).sum() / img.sum()
    var = (img * (x - cx) ** 2).sum() / img.sum()
    R = abs(CAM.blur_radius_px(d, f))
    expect = R**2 / 4 + 0.6**2 + 1 / 12 + (1 / (12 * s**2) if s > 1 else 0.0)
    assert var == pytest.approx(expect, rel=0.01)


def test_occluder_hides_the_far_plane():
    shape = (120, 200)
    far_rad, far_depth, occ, truth = step_scene(shape, 0.82, 0.93)
    img = render_scene(far_rad, far_depth, LENS, 1.3, occluders=occ)
    alone = render_scene(occ[0][0], np.full(shape, 0.82), LENS, 1.3)
    R = abs(CAM.blur_radius_px(0.82, 1.3))
    right = slice(100 + int(R) + 4, None)
    np.testing.assert_allclose(img[:, right], alone[:, right], atol=1e-9)
    assert np.all(truth[:, :100] == 0.93) and np.all(truth[:, 100:] == 0.82)
