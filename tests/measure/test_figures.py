"""Measurement output people compare: one aperture measured (only the fit needs two), the
MTF figures (MTF50, MTF50P, MTF at Nyquist/2, ISO 12233 / Burns 2000) against their
analytic values, the CSV files and the annotated overlays of `dfdcal measure`."""

import math

import cv2
import numpy as np
import pytest
from _cli import run_cli
from scipy.optimize import brentq

from dfdcal.io.edgecsv import COLUMNS, read_edge_csv
from dfdcal.io.manifest import CaptureSpec, dump_manifest
from dfdcal.io.measurements import read_measurements
from dfdcal.measure.sharpness import mtf50, mtf50p, mtf_at
from dfdcal.optics.camera import REFERENCE_CAMERA, Camera
from dfdcal.optics.psf import Gaussian
from dfdcal.simulate import Sensor, expose
from dfdcal.simulate.edges import edge_image

SHAPE = (240, 320)
SIGMA_PX = 2.0
NORMAL_DEG = 95.0                      # a near-horizontal edge, 5 deg slant
ROI = (60, 60, 200, 120)
CENTRE_XY = (160.3, 120.6)
#: one f-number, a camera other than the reference (35 mm, 4.3 um pixels)
CAM = Camera(0.035, 2.0, 4.3e-6, (4.0,))


def _gauss_mtf50(sigma, angle):
    """Root of exp(-2 pi^2 s^2 f^2) sinc(f cos a) sinc(f sin a) = 0.5: the Gaussian's MTF
    times the pixel aperture the measured LSF includes."""
    return brentq(lambda f: math.exp(-2 * math.pi**2 * sigma**2 * f**2)
                  * np.sinc(f * math.cos(angle)) * np.sinc(f * math.sin(angle)) - 0.5, 1e-6, 0.5)


@pytest.fixture(scope="module")
def one_aperture(tmp_path_factory):
    """Two captures of a Gaussian-blurred knife edge at one f-number, measured by the CLI
    with --csv and --overlays."""
    out = tmp_path_factory.mktemp("one_f")
    irr = np.clip(edge_image(SHAPE, Gaussian(SIGMA_PX), NORMAL_DEG, CENTRE_XY, 0.05, 0.85),
                  0, None)
    caps = []
    for i, d in enumerate((1.5, 2.5)):
        frames = expose(irr, 4.0, Sensor(), np.random.default_rng(i), 3)
        for j, fr in enumerate(frames):
            cv2.imwrite(str(out / f"c{i}_{j}.png"), fr)
        caps.append(CaptureSpec(f"c{i}", (f"c{i}_*.png",), d, 4.0, ROI))
    dump_manifest(out / "m.yaml", CAM, caps)
    return out


def _measure(folder, capsys, *extra):
    return run_cli(["measure", folder / "m.yaml", "-o", folder / "m.h5", *extra], capsys)


def test_one_aperture_is_measured_and_fit_refuses_it_in_one_line(one_aperture, capsys):
    code, _, err = _measure(one_aperture, capsys)
    assert code == 0, err
    ms = read_measurements(one_aperture / "m.h5")
    assert ms.camera.f_numbers == (4.0,) and [c.f_number for c in ms.captures] == [4.0, 4.0]
    assert all(e.used for c in ms.captures for e in c.edges)
    code, _, err = run_cli(["fit", one_aperture / "m.h5", "-o", one_aperture / "psf.h5"],
                             capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err
    assert "m.h5" in lines[0] and "one f-number" in lines[0] and "second f-number" in lines[0]
    assert not (one_aperture / "psf.h5").exists()


def test_three_f_numbers_are_refused(one_aperture, tmp_path, capsys):
    caps = [CaptureSpec(f"c{f}", (str(one_aperture / "c0_*.png"),), 1.5, f, ROI)
            for f in (2.0, 2.8, 4.0)]
    dump_manifest(tmp_path / "m.yaml", REFERENCE_CAMERA, caps)
    code, _, err = run_cli(["measure", tmp_path / "m.yaml", "-o", tmp_path / "m.h5"], capsys)
    assert code == 2 and "3 f-numbers" in err and not (tmp_path / "m.h5").exists()


def test_mtf50_of_a_gaussian_edge_is_the_analytic_value_in_both_units(one_aperture, capsys):
    """Measured MTF50 within 3 % (the method's MTF accuracy, docs/measure-accuracy.md) of
    the analytic root; lp/mm = cy/px / pitch[mm] exactly; an unsharpened MTF peaks at 0 so
    MTF50P = MTF50; MTF at Nyquist/2 against exp(-2 pi^2 s^2 f^2) x pixel aperture."""
    assert _measure(one_aperture, capsys)[0] == 0
    for cap in read_measurements(one_aperture / "m.h5").captures:
        (e,) = cap.edges
        a = math.radians(e.angle_deg)
        x = e.extra
        assert x["mtf50_cy_per_px"] == pytest.approx(_gauss_mtf50(SIGMA_PX, a), rel=0.03)
        assert x["mtf50_lp_per_mm"] == pytest.approx(x["mtf50_cy_per_px"] / 4.3e-3, rel=1e-12)
        assert x["mtf50p_cy_per_px"] == pytest.approx(x["mtf50_cy_per_px"], rel=1e-9)
        assert x["half_nyquist_lp_per_mm"] == pytest.approx(0.25 / 4.3e-3)
        f = 0.25
        true = (math.exp(-2 * math.pi**2 * SIGMA_PX**2 * f**2)
                * np.sinc(f * math.cos(a)) * np.sinc(f * math.sin(a)))
        assert x["mtf_half_nyquist"] == pytest.approx(true, abs=0.01)


def test_region_and_fitted_edge_are_stored_where_the_edge_is(one_aperture, capsys):
    """roi_corners_px and edge_ends_xy_px (format 1.2) read back from the file: the fitted
    ends lie on the true edge line (within 0.05 px, the edge-fit precision at this noise)
    and inside the ROI box they were measured in."""
    assert _measure(one_aperture, capsys)[0] == 0
    n = np.array([math.cos(math.radians(NORMAL_DEG)), math.sin(math.radians(NORMAL_DEG))])
    for cap in read_measurements(one_aperture / "m.h5").captures:
        (e,) = cap.edges
        ends = np.reshape(e.extra["edge_ends_xy_px"], (2, 2))
        roi = np.reshape(e.extra["roi_corners_px"], (4, 2))
        np.testing.assert_allclose((ends - CENTRE_XY) @ n, 0, atol=0.05)
        x, y, w, h = ROI
        assert np.all((roi >= (x - 1, y - 1)) & (roi <= (x + w, y + h)))
        assert np.all((ends >= (x, y)) & (ends <= (x + w, y + h)))


def test_mtf50p_of_a_sharpened_curve_is_half_its_peak():
    """M(f) = exp(-a f^2)(1 + b f^2), b > a: peak at f_p^2 = 1/a - 1/b; MTF50P is where M
    falls to half the peak above f_p (root of the analytic curve), MTF50 where it falls to
    0.5; both read off a 1/256-cy/px grid to a fraction of the step."""
    a, b = 40.0, 200.0
    M = lambda f: np.exp(-a * f**2) * (1 + b * f**2)  # noqa: E731
    fp = math.sqrt(1 / a - 1 / b)
    freq = np.arange(257) / 256
    half = brentq(lambda f: M(f) - 0.5 * M(fp), fp, 1.0)
    assert M(fp) > 1.5
    assert mtf50p(freq, M(freq)) == pytest.approx(half, abs=0.1 / 256)
    assert mtf50(freq, M(freq)) == pytest.approx(brentq(lambda f: M(f) - 0.5, fp, 1.0),
                                                 abs=0.1 / 256)
    assert mtf_at(freq, M(freq), 0.25) == pytest.approx(M(0.25), rel=1e-12)


def test_csv_round_trip_per_edge_with_units(one_aperture, capsys):
    csv_dir = one_aperture / "csv"
    assert _measure(one_aperture, capsys, "--csv", csv_dir)[0] == 0
    ms = read_measurements(one_aperture / "m.h5")
    assert sorted(p.name for p in csv_dir.iterdir()) == ["c0_edge0.csv", "c1_edge0.csv"]
    for cap in ms.captures:
        e = cap.edges[0]
        header, cols = read_edge_csv(csv_dir / f"{cap.name}_edge0.csv")
        assert tuple(cols) == COLUMNS and header["capture"] == cap.name
        assert float(header["mtf50_cy_per_px"]) == pytest.approx(e.extra["mtf50_cy_per_px"],
                                                                 rel=1e-11)
        for name, ref in zip(COLUMNS, (e.x_px, e.esf, e.lsf, e.lsf_sigma, e.freq_cy_per_px,
                                       e.freq_cy_per_px / 4.3e-3, e.mtf)):
            np.testing.assert_allclose(cols[name], ref, rtol=1e-11, atol=1e-15)
    assert not list(csv_dir.glob("*.tmp*"))


def test_overlay_png_per_capture_has_the_frame_size(one_aperture, capsys):
    ov = one_aperture / "overlays"
    assert _measure(one_aperture, capsys, "--overlays", ov)[0] == 0
    for name in ("c0", "c1"):
        img = cv2.imread(str(ov / f"{name}_overlay.png"), cv2.IMREAD_COLOR)
        assert img.shape == SHAPE + (3,)
        # the used edge's region (the ROI box) is outlined in the used colour (cyan: high G
        # and B, low R): along most of its bottom side, and nowhere just outside it
        cyan = (img[..., 0] > 200) & (img[..., 1] > 200) & (img[..., 2] < 80)
        x, y, w, h = ROI
        assert cyan[y + h - 2:y + h + 1, x:x + w].any(axis=0).mean() > 0.8
        assert not cyan[y + h + 3:y + h + 8, x:x + w].any()
