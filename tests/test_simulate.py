"""Simulator physics: flux, PSF moments, exposure ratio, noise, occlusion, manifest round trip."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from dfdcal.optics.lens import GaussianLens, ThinLens
from dfdcal.io.manifest import load_manifest
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.simulate import (Sensor, expose, layer_weight, render_chart, render_depth, render_scene,
                             simulate_calibration, slanted_plane_depth, step_scene, edges_scene)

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


def test_exposure_ratio_is_f_number_ratio_squared():
    sensor = Sensor(read_noise_e=0.0)
    rng = np.random.default_rng(2)
    irr = np.full((200, 200), 0.5)
    i1 = expose(irr, 2.0, sensor, rng)[0].astype(float)
    i2 = expose(irr, 1.3, sensor, rng)[0].astype(float)
    assert i2.mean() / i1.mean() == pytest.approx((2.0 / 1.3) ** 2, rel=2e-3)


def test_noise_matches_shot_plus_read_noise():
    sensor = Sensor(full_well_e=20000, read_noise_e=12.0, bit_depth=16)
    rng = np.random.default_rng(3)
    irr = np.full((300, 300), 0.3)
    frame = expose(irr, 1.3, sensor, rng)[0].astype(float)
    gain = sensor.white_level_dn / sensor.full_well_e  # DN per electron
    mean_e = 0.3 * sensor.white_fraction * sensor.full_well_e
    expected_var = (mean_e + 12.0**2) * gain**2 + 1 / 12  # + quantization
    assert frame.mean() == pytest.approx(mean_e * gain, rel=1e-3)
    assert frame.var() == pytest.approx(expected_var, rel=0.03)  # 90k samples: ~0.5 % sd


def test_8bit_clips_at_white_level():
    frame = expose(np.full((10, 10), 3.0), 1.3, Sensor(bit_depth=8), np.random.default_rng(0))[0]
    assert frame.dtype == np.uint8 and frame.max() == 255


def test_occluder_hides_the_far_plane():
    shape = (120, 200)
    far_rad, far_depth, occ, truth = step_scene(shape, 0.82, 0.93)
    img = render_scene(far_rad, far_depth, LENS, 1.3, occluders=occ)
    alone = render_scene(occ[0][0], np.full(shape, 0.82), LENS, 1.3)
    R = abs(CAM.blur_radius_px(0.82, 1.3))
    right = slice(100 + int(R) + 4, None)
    np.testing.assert_allclose(img[:, right], alone[:, right], atol=1e-9)
    assert np.all(truth[:, :100] == 0.93) and np.all(truth[:, 100:] == 0.82)


def test_slanted_plane_spans_the_paper_range():
    d = slanted_plane_depth((10, 50))
    assert d[0, 0] == 0.95 and d[0, -1] == 0.80 and np.all(np.diff(d[0]) < 0)


SHIPPED_CHART = Path(__file__).resolve().parents[1] / "targets" / "reference-100x75" / "chart.yaml"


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


def test_calibration_manifest_parses_back(tmp_path):
    m = simulate_calibration(tmp_path / "cal", SHIPPED_CHART, LENS, [0.82, 0.9], n_frames=2,
                             image_shape=(96, 128), supersample=2)
    man = load_manifest(m)
    assert len(man.captures) == 4
    assert sorted({c.distance_m for c in man.captures}) == [0.82, 0.9]
    assert man.f_numbers == (2.0, 1.3)
    assert all(len(c.images) == 2 for c in man.captures)
    assert man.camera.focal_length_m == pytest.approx(CAM.focal_length_m)
    assert man.camera.pixel_pitch_m == pytest.approx(CAM.pixel_pitch_m)
    assert man.white_level == 65535 and man.target.name == "chart.yaml"
    frame = cv2.imread(str(man.captures[0].images[0]), cv2.IMREAD_UNCHANGED)
    assert frame.shape == (96, 128) and frame.dtype == np.uint16


def test_edges_scene_bands_have_no_seams():
    """Bands composited as occluders: away from the vertical edge and the band borders
    every band is flat at its own right-hand radiance (abutting planes rendered without
    occlusion would add a spurious ridge there)."""
    shape = (240, 200)
    rad, depth, occ, truth, bands = edges_scene(shape)
    img = render_scene(rad, depth, LENS, 1.3, occluders=occ)
    m = int(abs(CAM.blur_radius_px(min(o[2] for o in occ), 1.3))) + 2
    right = {"shadow edge": 0.85, "occlusion edge": 0.85, "printed grey edge": 0.8}
    for name, (rows, _) in bands.items():
        inner = img[rows.start + m:rows.stop - m, 100 + 12 + m:-m]
        np.testing.assert_allclose(inner, right[name], atol=1e-9, err_msg=name)
    assert {d for _, d in bands.values()} <= set(np.unique(truth))


def test_atomic_write_leaves_no_temporary_and_normal_permissions(tmp_path):
    import os

    from dfdcal.io.atomic import atomic_path

    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"whole")
    umask = os.umask(0)
    os.umask(umask)
    assert target.read_bytes() == b"whole" and (target.stat().st_mode & 0o777) == 0o666 & ~umask
