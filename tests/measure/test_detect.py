"""Chart detection under heavy blur, rotation and tilt; a blank image and a wrong spec."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from _paths import CHART_YAML

from dfdcal.io.chartspec import load_spec
from dfdcal.measure.chart import design_for_camera, write_chart
from dfdcal.measure.detect import ChartNotFound, detect_chart
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.camera import REFERENCE_RANGE
from dfdcal.optics.lens import ThinLens
from dfdcal.simulate import Sensor, expose, render_chart

SHIPPED = CHART_YAML.parent
LENS = ThinLens(CAM, sigma_px=0.5)


def _capture(d, f, seed=0, **kw):
    irr, H = render_chart(SHIPPED / "chart.png", (100.0, 75.0), LENS, d, f, **kw)
    frames = expose(irr, f, Sensor(), np.random.default_rng(seed), 4)
    return np.mean(frames, axis=0) / 65535.0, H


def _max_px_error(det, H):
    grid = np.stack(np.meshgrid(np.linspace(0, 100, 6), np.linspace(0, 75, 6)), -1).reshape(-1, 2)
    truth = cv2.perspectiveTransform(grid.reshape(-1, 1, 2), H).reshape(-1, 2)
    return np.abs(det.to_px(grid) - truth).max()


@pytest.fixture(scope="module")
def spec():
    return load_spec(SHIPPED / "chart.yaml")


@pytest.mark.parametrize("d,f,kw", [
    (0.80, 1.3, {}),                                           # most defocused: R = 21 px
    (0.80, 1.3, {"rotation_deg": 180.0}),                      # upside down, markers unreadable
    (0.95, 2.0, {}),                                           # sharpest: markers decode
    (0.85, 1.3, {"rotation_deg": 3.0, "tilt_deg": (4.0, -3.0)}),
], ids=["R21", "R21-upside-down", "R3", "rotated-tilted"])
def test_detection_locates_the_chart_to_a_fraction_of_a_pixel(spec, d, f, kw):
    img, H = _capture(d, f, **kw)
    expect = float(CAM.magnification(d) / CAM.pixel_pitch_m * 1e-3)
    det = detect_chart(img, spec, expect)
    assert det.n_rects == 2
    assert _max_px_error(det, H) < 0.3
    if abs(CAM.blur_radius_px(d, f)) > 20:
        assert det.marker_ids == [] and det.method == "rectangles+template"
    if abs(CAM.blur_radius_px(d, f)) < 4:
        assert det.marker_ids and det.method == "markers+rectangles"


def test_detection_rejects_a_blank_image_and_a_wrong_spec(spec, tmp_path):
    with pytest.raises(ChartNotFound):
        blank = np.full((480, 640), 0.6) + np.random.default_rng(0).normal(0, 0.01, (480, 640))
        detect_chart(blank, spec)
    img, _ = _capture(0.85, 2.0)
    other = load_spec(Path(write_chart(tmp_path, design_for_camera(
        CAM, *REFERENCE_RANGE, 130, 90, dpi=100)) and tmp_path / "chart.yaml"))
    with pytest.raises(ChartNotFound):
        detect_chart(img, other, float(CAM.magnification(0.85) / CAM.pixel_pitch_m * 1e-3))


def test_a_marker_with_blurred_corners_does_not_block_the_rectangles(spec, monkeypatch):
    """Issue 10: one marker decoded in a blurred capture, its corners pulled inwards (a
    blurred square's decoded corners sit inside it) and skewed by 2 px: its homography
    misses the rectangles, which must then be tried on their own. The markers-first
    detection failed here with 'found 2 dark rectangle(s) but they do not match'."""
    from dfdcal.measure import detect

    img, H = _capture(0.80, 1.3)
    m = spec["markers"][2]
    true = cv2.perspectiveTransform(np.asarray(m["corners_mm"], float).reshape(-1, 1, 2),
                                    H).reshape(-1, 2)
    blurred = true.mean(0) + 0.92 * (true - true.mean(0)) + [[2.0, -2.0], [0, 0], [0, 0], [0, 0]]
    monkeypatch.setattr(detect, "_decode_markers", lambda im: {m["id"]: blurred})
    det = detect_chart(img, spec, float(CAM.magnification(0.80) / CAM.pixel_pitch_m * 1e-3))
    assert det.n_rects == 2 and det.marker_ids == [m["id"]]
    assert _max_px_error(det, H) < 0.3


def test_a_marker_decoded_where_no_pose_puts_it_is_reported(spec, monkeypatch):
    """A decoded marker that contradicts every pose the rectangles allow (here: a marker id
    of the chart placed in the empty corner) is not overruled silently: detection fails
    with one line naming what was found."""
    from dfdcal.measure import detect

    img, H = _capture(0.80, 1.3)
    W, Hh = spec["width_mm"], spec["height_mm"]
    tl = np.asarray(spec["markers"][0]["corners_mm"], float)
    empty = np.array([W, Hh]) - tl[[2, 3, 0, 1]]
    where = cv2.perspectiveTransform(empty.reshape(-1, 1, 2), H).reshape(-1, 2)
    monkeypatch.setattr(detect, "_decode_markers", lambda im: {spec["markers"][0]["id"]: where})
    with pytest.raises(ChartNotFound, match=r"1 of 3 markers decoded \(ids \[\d+\]\)"):
        detect_chart(img, spec)
