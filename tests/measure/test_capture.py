"""Captures: simulated chart captures detected and measured, ROI mode, bad input, the
measurements file and plots through the CLI, progress and log callbacks."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from _paths import CHART_YAML as CHART

from dfdcal.cli import main
from dfdcal.io.chartspec import load_spec
from dfdcal.io.manifest import CaptureSpec, dump_manifest
from dfdcal.io.measurements import read_measurements
from dfdcal.errors import InputError
from dfdcal.measure.capture import CaptureImage, load_capture, measure_capture, measure_manifest
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.lens import GaussianLens, RimLens, ThinLens
from dfdcal.optics.psf import pillbox_gauss
from dfdcal.simulate import Sensor, chart_pose, expose, render_chart, simulate_calibration
from dfdcal.simulate.edges import edge_image

SENSOR = Sensor()
SHAPE = (300, 400)
CENTRE = (200.3, 150.6)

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
    return man, lens, measure_manifest(man)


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
    res = measure_manifest(tmp_path / "m.yaml")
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


def test_manifest_reports_progress_per_capture_and_logs_notes_keeps_images_on_request(tmp_path):
    """progress(done, total, name) from 0 to every capture; the log gets each capture's notes;
    the averaged frames are kept only with keep_images (the plots need them)."""
    psf = pillbox_gauss(3.0, 0.5)
    irr = np.clip(edge_image(SHAPE, psf, 26.0, CENTRE, 0.05, 0.85), 0, None)  # slant warning
    caps = []
    for f, name in ((2.0, "a"), (1.3, "b")):
        _write_capture(tmp_path, name, expose(irr, f, SENSOR, np.random.default_rng(1), 2))
        caps.append(CaptureSpec(name, (f"{name}_*.png",), 0.9, f, (100, 70, 200, 160)))
    dump_manifest(tmp_path / "m.yaml", CAM, caps)
    calls, lines = [], []
    res = measure_manifest(tmp_path / "m.yaml", progress=lambda *a: calls.append(a),
                           log=lines.append)
    assert calls == [(0, 2, ""), (1, 2, "a"), (2, 2, "b")]
    assert res.images == {}
    assert lines and all(line.split(":")[0] in ("a", "b") for line in lines)
    assert any("26.6" in line for line in lines)
    kept = measure_manifest(tmp_path / "m.yaml", keep_images=True)
    assert set(kept.images) == {"a", "b"} and kept.images["a"].shape == SHAPE


# --------------------------------------------------------------------------- frames (issue 13)


def _chart_frames(sensor, seed, n, d=0.9, f=1.3):
    irr, _ = render_chart(CHART.parent / "chart.png", (100.0, 75.0), ThinLens(CAM, sigma_px=0.5),
                          d, f)
    return np.array(expose(irr, f, sensor, np.random.default_rng(seed), n))


def test_one_over_exposed_frame_is_left_out_not_the_whole_capture(tmp_path):
    """Three good frames and one exposed 1.3 x (its white clips): the capture is measured
    from the three good frames alone, exactly as if the fourth did not exist, and the
    note (in the report and the file) names the frame and the reason."""
    good = _chart_frames(SENSOR, 1, 3)
    bad = _chart_frames(Sensor(white_fraction=1.3), 2, 1)
    assert (bad >= SENSOR.white_level_dn).sum() > 1000      # the bad frame really clips
    files = []
    for i, fr in enumerate([*good, *bad]):
        files.append(tmp_path / f"f{i}.png")
        cv2.imwrite(str(files[-1]), fr.astype(np.uint16))
    top = SENSOR.white_level_dn
    four = load_capture(files, white_level=top)
    three = load_capture(files[:3], white_level=top)
    assert four.n_frames == 3 and np.array_equal(four.mean, three.mean)
    assert np.array_equal(four.var, three.var) and not four.clipped.any()
    assert len(four.notes) == 1 and "f3.png" in four.notes[0] and "white level" in four.notes[0]
    cm, report, _ = measure_capture(CaptureSpec("c", tuple(files), 0.9, 1.3), four,
                                    load_spec(CHART), CAM)
    assert report.n_used == 8 and report.notes[0] == four.notes[0] and cm.notes == four.notes


def test_noise_near_saturation_drops_no_frame(tmp_path):
    """Frames of one exposure that clip at random (the scene itself is near the white level)
    are all kept, their clipped pixels flagged: dropping is only for an outlier frame."""
    frames = _chart_frames(Sensor(white_fraction=1.0), 3, 4)
    top = SENSOR.white_level_dn
    files = []
    for i, fr in enumerate(frames):
        files.append(tmp_path / f"f{i}.png")
        cv2.imwrite(str(files[-1]), fr.astype(np.uint16))
    image = load_capture(files, white_level=top)
    assert image.n_frames == 4 and image.notes == []
    assert image.clipped.sum() == (frames >= top).any(axis=0).sum() > 0


def test_8_bit_frame_with_a_16_bit_white_level_is_refused(tmp_path):
    """An 8-bit file can never reach white_level 65535: clipping would go undetected, so
    the error names the file and the value to set."""
    path = tmp_path / "frame.jpg"
    cv2.imwrite(str(path), (np.arange(64 * 64).reshape(64, 64) % 200 + 20).astype(np.uint8))
    with pytest.raises(InputError, match=r"frame.jpg: 8-bit image .* set white_level: 255"):
        load_capture([path], white_level=65535.0)
    assert load_capture([path], white_level=255.0).n_frames == 1
