"""Stress corpus: chart detection and edge measurement on what real photographs do.

Rendered by dfdcal.simulate (dfdcal.simulate.stress) with lenses outside the fitted families
(bright-rim pillbox; rim + growing Gaussian), a camera unlike the paper's (35 mm, f/4 and
f/2.8, 4.5 um pixels, focused at 2 m) and a 70 x 52.5 mm chart of 2 x 2 rectangles designed
for it: 0 to 3 markers decodable (blur, covered markers), rotation over the full circle,
25 deg tilt, the chart partly out of frame, 2:1 light, noise, 8-bit sRGB JPEG at quality 85,
colour, clutter. Each case: every rectangle fully in view found and its corners within
0.3 px rms of the truth, every clean edge measured to the true MTF -- or one line saying
what is wrong. Never a wrong match.
"""

import cv2
import numpy as np
import pytest

from dfdcal.io.chartspec import load_spec
from dfdcal.measure.capture import CaptureImage, measure_chart_edges
from dfdcal.measure.chart import ChartDesign, write_chart
from dfdcal.measure.detect import ChartNotFound, detect_chart
from dfdcal.optics.camera import Camera
from dfdcal.optics.lens import AberratedLens, RimLens
from dfdcal.simulate.chart import load_chart
from dfdcal.simulate.stress import StressCase, depth_at, stress_capture, true_mtf

CAM = Camera(focal_length_m=0.035, focus_distance_m=2.0, pixel_pitch_m=4.5e-6,
             f_numbers=(4.0, 2.8))
RIM, ABER = RimLens(CAM), AberratedLens(CAM)
SHAPE = (320, 400)
#: Corner accuracy required of a detection (the issue's bar): the edges' strips are placed
#: from these corners, and 0.3 px is well inside their +-(2.25 R + 4) px half-width.
MAX_CORNER_RMS_PX = 0.3
#: MTF error allowed per used edge up to 0.5 cy/px: the slanted-edge method's own error is
#: ~0.02 on blurred edges, up to ~0.05 at 0.4-0.5 cy/px on nearly sharp ones (R < 1 px:
#: aliasing of the 4x bins) (docs/measure-accuracy.md); 8-bit JPEG and 3 % shot noise
#: (2000 e- full well) add about 0.02. A strip disturbed by a neighbouring feature or cut
#: wrongly at the border was off by up to 0.28 (issue 10).
MAX_MTF_ERROR = 0.08
#: Fewest of the in-view rectangles' edges that must be used: the quality flags may reject
#: a few (under 2:1 light the plateaus of a nearly sharp edge tilt within the +-5 px taken
#: as flat, so its ESF does not "settle"), never most.
MIN_USED = 0.75
#: Rendering: the chart raster's resolution, fine samples per pixel along each axis.
DPI, SUPERSAMPLE = 300, 2

C = StressCase
# (lens, case, markers that must decode or None, must the chart be found)
CASES = [
    (RIM, C("3-markers", 1.98, 4.0), 3, True),
    (RIM, C("2-markers-1-covered", 1.98, 4.0, occluded=1), 2, True),
    (RIM, C("1-marker-2-covered", 1.98, 4.0, occluded=2), 1, True),
    (ABER, C("1-marker-blurred-corners", 1.88, 4.0), 1, True),
    (ABER, C("0-markers-blur-R4.4", 1.7, 2.8), 0, True),
    (RIM, C("0-markers-all-covered", 1.98, 4.0, occluded=3), 0, True),
    (ABER, C("rotated-90", 1.8, 4.0, rotation_deg=90.0), None, True),
    (RIM, C("upside-down", 1.8, 2.8, rotation_deg=180.0), None, True),
    (ABER, C("rotated-200", 1.75, 2.8, rotation_deg=200.0), None, True),
    (RIM, C("rotated-323-sharp", 1.98, 4.0, rotation_deg=323.0), None, True),
    (ABER, C("tilt-25-x", 1.8, 4.0, tilt_deg=(25.0, 0.0)), None, True),
    (RIM, C("tilt-25-y-rotated", 1.8, 2.8, tilt_deg=(0.0, -25.0), rotation_deg=30.0), None, True),
    (ABER, C("out-of-frame-right", 1.8, 4.0, offset_px=(120.0, 0.0)), None, True),
    (ABER, C("out-of-frame-corner", 1.7, 2.8, offset_px=(-90.0, -70.0)), None, None),
    (ABER, C("mostly-out-of-frame", 1.8, 4.0, offset_px=(290.0, 0.0)), None, False),
    (ABER, C("light-2-to-1", 1.8, 4.0, light_ratio=2.0), None, True),
    (RIM, C("noise-2000e", 1.8, 2.8, full_well_e=2000.0), None, True),
    (ABER, C("jpeg-q85-srgb", 1.8, 4.0, jpeg_quality=85), None, True),
    (ABER, C("colour", 1.8, 4.0, colour=True), None, True),
    (RIM, C("clutter", 1.8, 4.0, clutter=8), None, True),
    (ABER, C("clutter-upside-down-blur", 1.7, 2.8, clutter=8, rotation_deg=180.0), None, True),
]


@pytest.fixture(scope="module")
def chart(tmp_path_factory):
    d = 1.8
    design = ChartDesign(70.0, 52.5, 7.0, float(CAM.pixel_pitch_m / CAM.magnification(d) * 1e3),
                         d, 5.0, DPI)
    out = tmp_path_factory.mktemp("chart")
    write_chart(out, design)
    spec = load_spec(out / "chart.yaml")
    assert len(spec["rectangles"]) == 4 and len(spec["markers"]) == 3
    return spec, load_chart(out / spec["png"])


def _visible(spec, H):
    """The true corners of the rectangles fully in view."""
    out = {}
    for r in spec["rectangles"]:
        q = cv2.perspectiveTransform(np.asarray(r["corners_mm"], float).reshape(-1, 1, 2),
                                     H).reshape(-1, 2)
        if np.all((q >= 0) & (q <= (SHAPE[1] - 1, SHAPE[0] - 1))):
            out[r["id"]] = (np.asarray(r["corners_mm"], float), q)
    return out


@pytest.mark.parametrize("lens,case,n_markers,must_find", CASES, ids=[c[1].name for c in CASES])
def test_detection_is_right_or_says_why(chart, lens, case, n_markers, must_find):
    spec, raster = chart
    img, H = stress_capture(case, raster, spec, lens, SHAPE, np.random.default_rng(7),
                            n_frames=2, supersample=SUPERSAMPLE)
    visible = _visible(spec, H)
    expect = float(CAM.magnification(case.distance_m) / CAM.pixel_pitch_m * 1e-3)
    try:
        det = detect_chart(img, spec, expect)
    except ChartNotFound as e:
        msg = str(e)
        assert must_find is not True, msg
        assert "\n" not in msg and "markers decoded" in msg and spec["chart_id"] in msg
        return
    assert must_find is not False, "a chart with no rectangle in view must not be accepted"
    if n_markers is not None:
        assert len(det.marker_ids) == n_markers
    assert det.n_rects == len(visible) >= 1
    err = np.concatenate([det.to_px(P) - q for P, q in visible.values()])
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) <= MAX_CORNER_RMS_PX
    _check_edges(spec, lens, case, img, det, visible)


def _check_edges(spec, lens, case, img, det, visible):
    """The edges of the rectangles in view are measured: a rejection says why, and at least
    MIN_USED of them are used (a strip cut by the border or a neighbour is trimmed or
    rejected, not kept). Every used edge's MTF matches the true PSF's at its depth."""
    analyses = measure_chart_edges(CaptureImage(img, None, np.zeros(img.shape, bool), 1), spec, det)
    in_view = [a for e, a in zip(spec["edges"], analyses) if e["rect"] in visible]
    assert all(a.measurement.used or a.measurement.reject_reason for a in in_view)
    assert sum(a.measurement.used for a in in_view) >= MIN_USED * len(in_view)
    for edge, a in zip(spec["edges"], analyses):
        m = a.measurement
        if not m.used:
            continue
        k = m.freq_cy_per_px <= 0.5
        depth = float(depth_at(case, spec, CAM, SHAPE, m.center_xy_px)[0])
        truth = true_mtf(case, lens, depth, m.freq_cy_per_px[k], np.radians(m.angle_deg))
        assert np.max(np.abs(m.mtf[k] - truth)) < MAX_MTF_ERROR, (edge["id"], a.warnings)
