"""Slanted-edge measurement: accuracy against exact edges and simulated captures, flags, CLI."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from dfdcal.cli import main
from dfdcal.optics.lens import GaussianLens, RimLens, ThinLens
from dfdcal.io.manifest import CaptureSpec, dump_manifest
from dfdcal.io.measurements import read_measurements
from dfdcal.measure.edge import (BIN_PX, MTF_STEP, CaptureImage, edge_image, measure_capture,
                            measure_edge, measure_manifest, tukey)
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.psf import Gaussian, Mixture, Pillbox, Ring, pillbox_gauss
from dfdcal.simulate import Sensor, chart_pose, expose, render_chart, simulate_calibration
from dfdcal.measure.chart import load_spec

CHART = Path(__file__).resolve().parents[1] / "targets" / "reference-100x75" / "chart.yaml"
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


# --------------------------------------------------------------------------- simulated captures


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """The shipped chart at both ends of the reference range, both f-numbers (the most
    defocused capture: 0.80 m at f/1.3, R = 21 px), with vignetting (23 % corner fall-off
    at f/1.3): the plateau lines keep the brightness gradient out of the LSF."""
    out = tmp_path_factory.mktemp("sim")
    lens = ThinLens(CAM, sigma_px=0.5)
    man = simulate_calibration(out, CHART, lens, [0.80, 0.95], n_frames=4, seed=2,
                               vignetting=0.1)
    return man, lens, measure_manifest(man, progress=False)


def raster_variance_px2(distance_m, dpi=300):
    """Extra edge variance of a chart raster drawn through the simulator: the antialiased
    dot (box, d^2/12) resampled bilinearly (triangle, d^2/6), d = dot size in pixels."""
    dot_px = 25.4 / dpi / (CAM.pixel_pitch_m * 1e3 / float(CAM.magnification(distance_m)))
    return dot_px**2 / 4


def test_simulated_captures_all_edges_measured_to_2pc(simulated):
    _, lens, res = simulated
    assert [r.n_used for r in res.reports] == [8] * 4
    for cm in res.measurements.captures:
        psf = lens.psf(cm.distance_m, cm.f_number)
        truth = np.sqrt(psf.lsf_variance_px2() + raster_variance_px2(cm.distance_m))
        for e in cm.edges:
            assert e.extra["rms_width_px"] == pytest.approx(truth, rel=0.02), cm.name
            k = e.freq_cy_per_px <= 0.5
            true_mtf = psf.mtf(e.freq_cy_per_px[k], np.radians(e.angle_deg))
            assert np.max(np.abs(e.mtf[k] - true_mtf)) < 0.02
        assert {e.orientation for e in cm.edges} == {"vertical", "horizontal"}
    worst = max(res.reports, key=lambda r: r.rms_width_px)
    assert abs(CAM.blur_radius_px(worst.distance_m, worst.f_number)) > 20


def test_measurements_file_round_trip(simulated, tmp_path):
    man = simulated[0]
    out = tmp_path / "m.h5"
    assert main(["measure", str(man), "-o", str(out), "--plots", str(tmp_path / "plots")]) is None
    ms = read_measurements(out)
    assert ms.chart_id.startswith("dfdcal-100x75mm") and len(ms.captures) == 4
    cap = ms.captures[0]
    assert cap.n_frames == 4 and len(cap.images) == 4
    e = cap.edges[0]
    assert e.x_px.shape == e.lsf.shape == e.lsf_sigma.shape == e.esf.shape
    assert e.freq_cy_per_px.shape == e.mtf.shape and e.mtf[0] == pytest.approx(1.0)
    assert e.orientation in ("vertical", "horizontal") and e.used and e.reject_reason == ""
    assert e.extra["rms_width_px"] > 0 and e.extra["window_end_px"] > e.extra["window_flat_px"]
    assert json.loads(e.extra["warnings"]) == []
    assert len(list((tmp_path / "plots").glob("*.png"))) == 4


@pytest.mark.parametrize("lens,kw", [
    (GaussianLens(CAM), {}),
    (RimLens(CAM), {}),
    (ThinLens(CAM, sigma_px=0.5), {"rotation_deg": 2.0, "tilt_deg": (3.0, -4.0)}),
], ids=["gaussian-lens", "rim-lens", "rotated-tilted"])
def test_other_lenses_and_a_rotated_tilted_chart(lens, kw):
    """One capture (0.86 m, f/1.3) of the shipped chart, detected and measured. On the tilted
    chart the depth, hence the blur, changes along each edge (by ~1.5 px at R = 13): the
    truth is the mean of the row PSFs (variances and transfer functions average). (The
    tilted chart is not combined with the rim PSF: the simulator blends blur layers 0.25 px
    apart, which for a thin ring lowers the MTF above 0.3 cy/px by up to 0.03.)"""
    d, f = 0.86, 1.3
    irr, H = render_chart(CHART.parent / "chart.png", (100.0, 75.0), lens, d, f, **kw)
    frames = np.array(expose(irr, f, SENSOR, np.random.default_rng(4), 4), float)
    lin = frames / SENSOR.white_level_dn
    clipped = frames.max(0) >= SENSOR.white_level_dn
    image = CaptureImage(lin.mean(0), lin.var(0, ddof=1) / 4, clipped, 4)
    spec = load_spec(CHART)
    cm, report, _ = measure_capture(CaptureSpec("c", (Path("c.png"),), d, f), image, spec, CAM)
    assert report.n_used == 8, report.notes
    for e, edge in zip(cm.edges, spec["edges"]):
        ends = cv2.perspectiveTransform(np.array([[edge["roi_p0_mm"], edge["roi_p1_mm"]]]), H)[0]
        pts = ends[0] + np.linspace(0, 1, 9)[:, None] * (ends[1] - ends[0])
        psfs = [lens.psf(_depth(p, lens.camera, d, kw) if kw else d, f) for p in pts]
        dist = _depth(pts[4], lens.camera, d, kw) if kw else d
        var = np.mean([p.lsf_variance_px2() for p in psfs]) + raster_variance_px2(dist)
        assert e.extra["rms_width_px"] == pytest.approx(np.sqrt(var), rel=0.02)
        k = e.freq_cy_per_px <= 0.5
        fx, fy = (e.freq_cy_per_px[k] * t(np.radians(e.angle_deg)) for t in (np.cos, np.sin))
        true_mtf = np.abs(np.mean([p.transfer(fx, fy) for p in psfs], axis=0))
        assert np.max(np.abs(e.mtf[k] - true_mtf)) < 0.02


def test_overexposed_capture_is_flagged_not_measured():
    """A chart capture whose white saturates: every edge rejected as clipped, with the reason."""
    d, f = 0.9, 1.3
    sensor = Sensor(white_fraction=1.3)
    irr, _ = render_chart(CHART.parent / "chart.png", (100.0, 75.0), ThinLens(CAM, sigma_px=0.5),
                          d, f)
    frames = np.array(expose(irr, f, sensor, np.random.default_rng(0), 2), float)
    top = sensor.white_level_dn
    image = CaptureImage(frames.mean(0) / top, frames.var(0, ddof=1) / 2 / top**2,
                         frames.max(0) >= top, 2)
    cm, report, _ = measure_capture(CaptureSpec("c", (Path("c.png"),), d, f), image,
                                    load_spec(CHART), CAM)
    assert report.n_used == 0 and report.n_rejected == 8
    assert all("clipped" in e.reject_reason for e in cm.edges)


def _depth(xy, camera, d, kw):
    """Depth of the tilted chart plane along the ray through image point ``xy``."""
    _, normal, centre = chart_pose(camera, (100.0, 75.0), d, (480, 640), kw["rotation_deg"],
                                   kw["tilt_deg"])
    k = camera.sensor_distance_m / camera.pixel_pitch_m
    ray = np.array([(xy[0] - 319.5) / k, (xy[1] - 239.5) / k, 1.0])
    return float(normal @ centre / (normal @ ray))


# --------------------------------------------------------------------------- ROI mode and bad input


def _write_capture(folder, name, frames):
    for i, fr in enumerate(frames):
        cv2.imwrite(str(folder / f"{name}_{i}.png"), fr)


@pytest.mark.parametrize("normal_deg,roi,orientation", [
    (95.0, (80, 90, 240, 120), "horizontal"), (-174.0, (150, 30, 100, 240), "vertical")])
def test_roi_mode_knife_edge_without_a_chart(tmp_path, normal_deg, roi, orientation):
    """A capture with `roi` and no chart: one edge (e.g. a razor blade) measured in the box."""
    psf = pillbox_gauss(5.0, 0.5)
    irr = np.clip(edge_image(SHAPE, psf, normal_deg, CENTRE, 0.05, 0.85), 0, None)
    caps = []
    for f, name in ((2.0, "a"), (1.3, "b")):
        frames = expose(irr, f, SENSOR, np.random.default_rng(1), 3)
        _write_capture(tmp_path, name, frames)
        caps.append(CaptureSpec(name, (f"{name}_*.png",), 0.9, f, roi))
    dump_manifest(tmp_path / "m.yaml", CAM, caps)
    res = measure_manifest(tmp_path / "m.yaml", progress=False)
    for cm in res.measurements.captures:
        (e,) = cm.edges
        assert e.used and e.orientation == orientation, e.reject_reason
        assert e.extra["rms_width_px"] == pytest.approx(np.sqrt(psf.lsf_variance_px2()), rel=0.02)


@pytest.fixture(scope="module")
def pristine_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pristine")
    simulate_calibration(folder, CHART, ThinLens(CAM, sigma_px=0.5), [0.9], n_frames=2, seed=7)
    return folder


@pytest.fixture()
def small_set(pristine_set, tmp_path):
    """Two captures of the shipped chart, copied so a test can break them."""
    shutil.copytree(pristine_set, tmp_path / "set")
    return tmp_path / "set", tmp_path / "set" / "manifest.yaml"


def _run(man, out, *extra):
    with pytest.raises(SystemExit) as e:
        main(["measure", str(man), "-o", str(out), *extra])
    return e.value.code


@pytest.mark.parametrize("damage", ["missing", "unreadable", "size", "black", "spec"])
def test_bad_input_exits_2_naming_the_file_and_writes_nothing(small_set, damage, capsys):
    folder, man = small_set
    frame = sorted((folder / "cal").glob("*f2_01.png"))[0]
    if damage == "missing":
        frame.unlink()
        (folder / "cal" / "d0.9000_f2_00.png").unlink()
    elif damage == "unreadable":
        frame.write_bytes(b"not a png")
    elif damage == "size":
        cv2.imwrite(str(frame), np.zeros((100, 120), np.uint16) + 1000)
    elif damage == "black":
        cv2.imwrite(str(frame), np.zeros((480, 640), np.uint16))
    elif damage == "spec":
        from dfdcal.measure.chart import design_for_camera, write_chart
        write_chart(folder / "other", design_for_camera(CAM, 0.8, 0.95, 150, 110, dpi=100))
        text = man.read_text().replace(str(CHART.resolve()), str(folder / "other" / "chart.yaml"))
        man.write_text(text)
    out = folder / "m.h5"
    assert _run(man, out) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("dfdcal: error:")
    if damage != "spec":
        assert "d0.9000_f2" in err
    assert not out.exists()
    if damage in ("size", "black"):        # --skip-bad reports the capture and goes on
        main(["measure", str(man), "-o", str(out), "--skip-bad"])
        assert "skipped d0.9000_f2" in capsys.readouterr().err
        assert [c.name for c in read_measurements(out).captures] == ["d0.9000_f1.3"]
    if damage == "spec":                    # every capture bad: nothing to write
        assert _run(man, out, "--skip-bad") == 2 and not out.exists()
