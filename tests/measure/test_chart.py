"""Edge charts: layout sized for a blur radius, the three artifacts, the shipped chart."""

import re

import cv2
import numpy as np
import pytest
import yaml
from _paths import CHART_YAML

from dfdcal.cli import main
from dfdcal.errors import InputError
from dfdcal.io.chartspec import load_spec
from dfdcal.measure.chart import (MIN_ROI_LENGTH_PX, ChartDesign, chart_spec, design_for_camera,
                                  marker_bits, rasterize)
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.camera import REFERENCE_RANGE
from dfdcal.simulate import read_chart_spec

SHIPPED = CHART_YAML.parent


def _seg_dist(p, a, b):
    """Distance from points p (N x 2) to segment a-b."""
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _strip_dist(p, a, b, half_width):
    """Distance from points p to the strip {segment a-b} +- half_width (0 inside)."""
    L = np.linalg.norm(b - a)
    u = (b - a) / L
    n = np.array([-u[1], u[0]])
    s, t = (p - (a + b) / 2) @ u, (p - (a + b) / 2) @ n
    return np.hypot(np.clip(np.abs(s) - L / 2, 0, None), np.clip(np.abs(t) - half_width, 0, None))


def _outline(spec):
    """Dense points on every feature boundary: rectangles, markers, chart border."""
    polys = [np.asarray(r["corners_mm"]) for r in spec["rectangles"]]
    polys += [np.asarray(m["corners_mm"]) for m in spec["markers"]]
    W, H = spec["width_mm"], spec["height_mm"]
    polys.append(np.array([[0, 0], [W, 0], [W, H], [0, H]], float))
    pts = []
    for P in polys:
        for k in range(4):
            a, b = P[k], P[(k + 1) % 4]
            pts.append(a + np.linspace(0, 1, 400)[:, None] * (b - a))
    return np.concatenate(pts)


@pytest.mark.parametrize("size,R", [((100, 75), None), ((200, 150), None), ((200, 150), 40.0)])
def test_every_edge_strip_is_clear_of_other_features_by_the_blur(size, R):
    """Within an edge's measured strip (its ROI segment +- roi_half_width) nothing but the
    edge itself comes closer than the blur radius, so the whole ESF is measured; strips are
    wide enough for several blur radii and long enough."""
    d = design_for_camera(CAM, *REFERENCE_RANGE, *size, max_blur_px=R)
    spec = chart_spec(d)
    pts = _outline(spec)
    R_mm, W = d.blur_mm, spec["roi_half_width_mm"]
    assert W >= 2 * R_mm
    for e in spec["edges"]:
        a, b = np.asarray(e["roi_p0_mm"]), np.asarray(e["roi_p1_mm"])
        assert np.linalg.norm(b - a) >= MIN_ROI_LENGTH_PX * d.mm_per_px
        own = _seg_dist(pts, np.asarray(e["p0_mm"]), np.asarray(e["p1_mm"])) < 1e-6
        # no other feature's blur reaches into the strip
        assert np.all(_strip_dist(pts[~own], a, b, W) >= R_mm - 1e-6), e["id"]
        # the edge's own ends (corners) stay a blur radius beyond the strip's ends
        n = np.asarray(e["normal_to_light"])
        u = (b - a) / np.linalg.norm(b - a)
        assert abs(u @ n) < 1e-6 and np.linalg.norm(a - np.asarray(e["p0_mm"])) >= R_mm
    orient = {e["orientation"] for e in spec["edges"]}
    assert orient == {"vertical", "horizontal"}
    for e in spec["edges"]:
        dx, dy = np.subtract(e["p1_mm"], e["p0_mm"])
        a = np.degrees(np.arctan2(dy, dx)) % 90
        assert min(a, 90 - a) == pytest.approx(5.0, abs=1e-4)     # slanted by --slant-deg


def test_too_small_a_chart_for_the_blur_is_an_error():
    with pytest.raises(InputError, match="too small for a blur radius"):
        chart_spec(design_for_camera(CAM, *REFERENCE_RANGE, 40, 30))


@pytest.mark.parametrize("args", [["--width-mm", "-5"], ["--dpi", "0"], ["--slant-deg", "0"],
                                  ["--max-blur-px", "-1"]])
def test_bad_target_options_exit_2(tmp_path, args, capsys):
    base = {"--width-mm": "100", "--height-mm": "75", "--dpi": "100"}
    base.update(dict(zip(args[::2], args[1::2])))
    with pytest.raises(SystemExit) as e:
        main(["target", str(tmp_path / "c"), *sum(map(list, base.items()), [])])
    assert e.value.code == 2 and args[0] in capsys.readouterr().err
    assert not (tmp_path / "c" / "chart.yaml").exists()


def test_raster_dark_area_matches_the_geometry():
    spec = chart_spec(ChartDesign(100, 75, 21.9, 0.181, 0.794, 5.0, 300))
    img = rasterize(spec)
    assert img.shape == (round(75 / 25.4 * 300), round(100 / 25.4 * 300))
    dark = (1 - img / 255.0).sum() * (100 / img.shape[1]) * (75 / img.shape[0])
    rect = sum(cv2.contourArea(np.asarray(r["corners_mm"], np.float32)) for r in spec["rectangles"])
    cells = sum(marker_bits(m["id"]).sum() for m in spec["markers"]) * spec["marker_cell_mm"] ** 2
    assert dark == pytest.approx(rect + cells, rel=2e-3)


def test_target_command_writes_pdf_png_yaml(tmp_path):
    assert main(["target", str(tmp_path), "--width-mm", "120", "--height-mm", "90",
                 "--dpi", "150"]) is None
    spec = yaml.safe_load((tmp_path / "chart.yaml").read_text())
    for key in ("chart_id", "width_mm", "height_mm", "png", "dpi", "aruco_dictionary", "markers",
                "edges", "max_blur_radius_px", "intended_distance_m", "mm_per_px"):
        assert key in spec
    assert all(len(m["corners_mm"]) == 4 for m in spec["markers"])
    assert all({"p0_mm", "p1_mm", "dark_side", "orientation"} <= set(e) for e in spec["edges"])
    png, size, _ = read_chart_spec(tmp_path / "chart.yaml")      # what the simulator reads
    assert size == (120.0, 90.0)
    assert cv2.imread(str(png)).shape[:2] == (round(90 / 25.4 * 150), round(120 / 25.4 * 150))
    pdf = (tmp_path / "chart.pdf").read_bytes()
    box = [float(v) for v in re.search(rb"/MediaBox \[([^\]]+)\]", pdf).group(1).split()]
    pt = 72 / 25.4
    assert box[2] == pytest.approx(120 * pt, abs=0.01)            # 100 % scale, chart width
    assert box[3] > 90 * pt                                        # chart + footer (scale bar)
    assert b"/Subtype /Image" not in pdf                           # vector, no raster
    # max blur: the plan's largest radius over the calibration distances, larger aperture
    assert spec["max_blur_radius_px"] == pytest.approx(21.92, abs=0.01)


def test_target_help_says_it_is_made_for_a_max_blur(capsys):
    try:
        main(["target", "--help"])
    except SystemExit as e:
        assert e.code == 0
    assert "maximum blur radius" in capsys.readouterr().out


def test_shipped_chart_is_what_the_recipe_makes(tmp_path):
    readme = (SHIPPED.parent / "README.md").read_text()
    cmd = re.search(r"dfdcal (target \S+ [^\n]+)", readme).group(1).split()
    cmd[1] = str(tmp_path)
    main(cmd)
    assert (tmp_path / "chart.yaml").read_text() == (SHIPPED / "chart.yaml").read_text()
    assert (tmp_path / "chart.png").read_bytes() == (SHIPPED / "chart.png").read_bytes()


def test_markers_decode_on_the_sharp_chart_at_their_spec_corners():
    spec = load_spec(SHIPPED / "chart.yaml")
    img = cv2.imread(str(SHIPPED / spec["png"]), cv2.IMREAD_GRAYSCALE)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(img)
    assert sorted(ids.ravel()) == [m["id"] for m in spec["markers"]]
    px_per_mm = img.shape[1] / spec["width_mm"]
    for c, i in zip(corners, ids.ravel()):
        want = np.asarray(next(m for m in spec["markers"] if m["id"] == i)["corners_mm"])
        np.testing.assert_allclose(c.reshape(4, 2) + 0.5, want * px_per_mm, atol=1.5)

