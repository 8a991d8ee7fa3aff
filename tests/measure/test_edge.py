"""Slanted-edge method on exact edges: accuracy against known PSFs and the quality flags."""

import numpy as np
import pytest

from dfdcal.measure.edge import BIN_PX, MTF_STEP, measure_edge, tukey
from dfdcal.optics.psf import Gaussian, Mixture, Pillbox, Ring, pillbox_gauss
from dfdcal.simulate import Sensor, expose
from dfdcal.simulate.edges import edge_image

SENSOR = Sensor()
SHAPE = (300, 400)
CENTRE = (200.3, 150.6)


def noisy_edge(psf, normal_deg, seed=0, n_frames=4, lo=0.02, hi=0.9, f_number=2.0, sensor=SENSOR):
    """An exact edge exposed by the simulator's sensor: (mean linear image, var, clipped)."""
    irr = np.clip(edge_image(SHAPE, psf, normal_deg, CENTRE, lo, hi), 0, None)
    frames = expose(irr, f_number, sensor, np.random.default_rng(seed), n_frames)
    top = sensor.white_level_dn
    lin = np.array([f / top for f in frames], float)
    var = lin.var(axis=0, ddof=1) / n_frames if n_frames > 1 else None
    return lin.mean(axis=0), var, np.any(np.array(frames) >= top, axis=0)


def segment(normal_deg, length=240):
    th = np.radians(normal_deg)
    u = np.array([-np.sin(th), np.cos(th)])
    c = np.asarray(CENTRE)
    return c - u * length / 2, c + u * length / 2


def check_accuracy(psf, normal_deg, res, rms_tol=0.02, mtf_tol=0.02):
    m = res.measurement
    assert m.used, m.reject_reason
    truth = np.sqrt(psf.lsf_variance_px2())
    assert res.rms_width_px == pytest.approx(truth, rel=rms_tol)
    k = m.freq_cy_per_px <= 0.5
    true_mtf = psf.mtf(m.freq_cy_per_px[k], np.radians(m.angle_deg))
    assert np.max(np.abs(m.mtf[k] - true_mtf)) < mtf_tol
    # the reported normal points from dark to light: the rendered edge's normal
    assert np.cos(np.radians(m.angle_deg - normal_deg)) > 0.999


@pytest.mark.parametrize("R", [1.0, 3.0, 8.0, 20.0, 24.0])
@pytest.mark.parametrize("normal_deg", [5.0, 95.0, -172.0])
def test_pillbox_gauss_edges_rms_within_2pc_and_mtf_within_0p02(R, normal_deg):
    """Exact slanted edges (pillbox x pixel x Gaussian, eq. 2) with shot + read noise,
    4 frames: rms width within 2 % of sqrt(R^2/4 + s^2 + 1/12), MTF within 0.02 to 0.5 cy/px."""
    psf = pillbox_gauss(R, 0.5)
    img, var, clip = noisy_edge(psf, normal_deg, seed=int(R * 10 + abs(normal_deg)))
    p0, p1 = segment(normal_deg)
    res = measure_edge(img, var, clip, p0, p1, 2.25 * max(R, 2) + 4)
    check_accuracy(psf, normal_deg, res)


@pytest.mark.parametrize("psf", [Gaussian(1.0), Gaussian(8.0),
                                 Mixture((Pillbox(6.0), Ring(6.0)), (0.6, 0.4)),
                                 Mixture((Pillbox(18.0), Ring(18.0)), (0.6, 0.4))],
                         ids=["gauss1", "gauss8", "rim6", "rim18"])
def test_psfs_outside_the_fitted_families(psf):
    """Gaussian-only (Pentland) and bright-rim PSFs are measured as accurately."""
    for normal_deg in (5.0, 95.0):
        img, var, clip = noisy_edge(psf, normal_deg, seed=3)
        p0, p1 = segment(normal_deg)
        R = psf.support_px() / (2.5 if isinstance(psf, Gaussian) else 1.0)
        res = measure_edge(img, var, clip, p0, p1, 2.25 * max(R, 2) + 4)
        check_accuracy(psf, normal_deg, res)


def test_lsf_sigma_matches_the_scatter_over_noise_realizations():
    """lsf_sigma (propagated from the frame-to-frame variance, or for one frame from the
    flat regions) predicts the actual scatter of the LSF samples within 25 %."""
    psf = pillbox_gauss(6.0, 0.5)
    p0, p1 = segment(5.0)
    for n_frames in (4, 1):
        runs = [measure_edge(*noisy_edge(psf, 5.0, seed=s, n_frames=n_frames), p0, p1, 17.5)
                for s in range(12)]
        lsf = np.array([r.measurement.lsf for r in runs])
        sig = np.mean([r.measurement.lsf_sigma for r in runs], axis=0)
        x = runs[0].measurement.x_px
        for side in (x < -10, x > 10):  # flat dark / light tails, and through the edge
            scatter = np.sqrt(np.mean(lsf[:, side].var(axis=0, ddof=1)))
            ratio = scatter / np.sqrt(np.mean(sig[side] ** 2))
            assert ratio == pytest.approx(1.0, abs=0.25), (n_frames, ratio)


def test_mtf_grid_resolves_the_lobes_of_a_20px_blur():
    """The grid step is <= 1/64 cy/px and the first zero of a 20-px pillbox (0.61/R cy/px)
    and its MTF50 are found within 3 %."""
    psf = Pillbox(20.0)
    img, var, clip = noisy_edge(psf, 5.0, seed=5)
    res = measure_edge(img, var, clip, *segment(5.0), 49.0)
    m = res.measurement
    assert np.diff(m.freq_cy_per_px).max() <= MTF_STEP <= 1 / 64
    first_min = m.freq_cy_per_px[np.argmin(np.where(m.freq_cy_per_px < 0.04, m.mtf, 9))]
    assert first_min == pytest.approx(0.6098 / 20.0, rel=0.03 + MTF_STEP * 20 / 0.61)
    f = np.linspace(0, 0.1, 20001)
    true50 = f[np.argmax(psf.mtf(f, np.radians(5.0)) < 0.5)]
    assert res.mtf50 == pytest.approx(true50, rel=0.03)


def test_lsf_is_unit_area_and_centred_on_the_edge():
    psf = pillbox_gauss(4.0, 0.5)
    res = measure_edge(*noisy_edge(psf, 5.0), *segment(5.0), 13.0)
    m = res.measurement
    w = tukey(m.x_px, m.extra["window_flat_px"], m.extra["window_end_px"])
    assert np.sum(w * m.lsf) * BIN_PX == pytest.approx(1.0, abs=1e-9)
    assert abs(np.sum(w * m.lsf * m.x_px) * BIN_PX) < 0.05
    assert m.esf[0] == pytest.approx(0.0, abs=0.01) and m.esf[-1] == pytest.approx(1.0, abs=0.01)


def test_clipped_region_is_flagged_not_measured():
    psf = pillbox_gauss(3.0, 0.5)
    img, var, clip = noisy_edge(psf, 5.0, hi=1.4, f_number=1.3)   # light side above full well
    res = measure_edge(img, var, clip, *segment(5.0), 11.0)
    assert not res.measurement.used and "clipped" in res.measurement.reject_reason


def test_low_contrast_short_region_bad_angle_are_flagged():
    psf = pillbox_gauss(3.0, 0.5)
    low = measure_edge(*noisy_edge(psf, 5.0, lo=0.30, hi=0.302), *segment(5.0), 11.0)
    assert not low.measurement.used and "contrast too low" in low.measurement.reject_reason
    big = pillbox_gauss(15.0, 0.5)
    short = measure_edge(*noisy_edge(big, 5.0), *segment(5.0), 12.0)
    assert not short.measurement.used
    assert "too short for the blur" in short.measurement.reject_reason
    flat = measure_edge(*noisy_edge(psf, 0.4), *segment(0.4), 11.0)
    assert not flat.measurement.used and "edge angle" in flat.measurement.reject_reason
    warned = measure_edge(*noisy_edge(psf, 26.0), *segment(26.0, 160), 11.0)
    assert any("26.6" in w for w in warned.warnings)


def test_curved_edge_gets_a_quadratic_fit_and_a_wavy_one_is_rejected():
    psf = pillbox_gauss(3.0, 0.5)
    th = np.radians(5.0)
    y, x = np.mgrid[:SHAPE[0], :SHAPE[1]]
    base = (x - CENTRE[0]) * np.cos(th) + (y - CENTRE[1]) * np.sin(th)
    u = np.linspace(-30, 30, 3841)
    cdf = np.cumsum(psf.lsf(u, th)) * (u[1] - u[0])
    for bend, expect_used in ((2.5e-4 * (y - CENTRE[1]) ** 2, True),      # 3.6 px sagitta
                              (1.5 * np.sin(y / 6.0), False)):            # 1.5 px waviness
        irr = 0.02 + 0.88 * np.interp(base - bend, u, cdf / cdf[-1])
        frames = expose(irr, 2.0, SENSOR, np.random.default_rng(0), 4)
        lin = np.array(frames, float) / SENSOR.white_level_dn
        res = measure_edge(lin.mean(0), lin.var(0, ddof=1) / 4, None, *segment(5.0), 11.0)
        assert res.measurement.used == expect_used, res.measurement.reject_reason
        if expect_used:
            assert res.measurement.extra["edge_poly_degree"] == 2
            assert res.rms_width_px == pytest.approx(np.sqrt(psf.lsf_variance_px2()), rel=0.02)
        else:
            assert "straightness" in res.measurement.reject_reason



def test_a_strip_cut_by_a_neighbour_is_trimmed_or_rejected_with_the_reason():
    """Rows whose strip touches a blocked pixel (here a 'marker' over the upper part of the
    edge, and the image border below a cropped frame) are dropped: the rest measures the
    true MTF; too few clean rows reject the edge naming what cut it."""
    psf = pillbox_gauss(4.0, 0.5)
    img, var, clipped = noisy_edge(psf, 5.0)
    p0, p1 = segment(5.0)
    blocked = np.zeros(SHAPE, np.uint8)
    blocked[:int(CENTRE[1]) - 40, :] = 3                       # a marker's blur above
    res = measure_edge(img, var, clipped, p0, p1, 2.25 * 4 + 4, blocked=blocked)
    assert any("cut by a marker" in w for w in res.warnings)
    assert res.measurement.extra["n_rows"] < 240 - 70
    check_accuracy(psf, 5.0, res)
    # a frame cropped just below the edge's first rows, and the marker above: < MIN_ROWS left
    crop = int(CENTRE[1]) - 30
    res = measure_edge(img[:crop], var[:crop], clipped[:crop], p0, p1, 2.25 * 4 + 4,
                       blocked=blocked[:crop])
    m = res.measurement
    assert not m.used and m.reject_reason.startswith("strip cut by the image border")
    assert "a marker" in m.reject_reason
