"""`dfdcal report DIR`: one self-contained HTML page, a section per input found, embedded
PNGs only, bad inputs refused in one line."""

import base64
import re

import cv2
import numpy as np
import pytest
from _cli import run_cli
from _fit_sets import TRUE_CAM, small_set
from _tables import table_object

from dfdcal.fit.run import fit_file
from dfdcal.io.depthmaps import map_metadata, write_map
from dfdcal.io.manifest import CaptureSpec, dump_manifest
from dfdcal.io.measurements import write_measurements
from dfdcal.io.table import write_table
from dfdcal.optics.camera import REFERENCE_CAMERA
from dfdcal.optics.lens import GaussianLens
from dfdcal.optics.psf import Gaussian
from dfdcal.plots.report import REPORT_NAME, build_report, write_report
from dfdcal.simulate import Sensor, expose
from dfdcal.simulate.edges import edge_image

SHAPE = (160, 200)
#: depth maps off the truth by this much (m): the depth check must report it
OFFSET_M = 0.003


def _images(page_html):
    return re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)">', page_html)


def _assert_self_contained(text):
    """Every image embedded; nothing fetched: no src/href other than data: and #anchors,
    no url(), no <link> or <script>."""
    assert not re.search(r'(src|href)="(?!data:|#)', text)
    assert "url(" not in text and "<link" not in text and "<script" not in text
    assert text.count("<img ") == len(_images(text)) > 0


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """measurements (no frames on disk), a MAP-only gauss fit, a table and a depth map with
    its truth beside it."""
    d = tmp_path_factory.mktemp("cal")
    write_measurements(d / "measurements.h5", small_set(GaussianLens(TRUE_CAM)))
    fit_file(d / "measurements.h5", d / "psf.h5", "gauss", n_steps=0)
    table = table_object()
    write_table(d / "table.h5", table)
    truth = np.linspace(table.depth_m[0], table.depth_m[-1], 24 * 32).reshape(24, 32)
    (d / "scene").mkdir()
    write_map(d / "scene" / "depth_true.tiff", truth, map_metadata("depth", "m"))
    write_map(d / "scene" / "depth.tiff", truth + OFFSET_M,
              map_metadata("depth", "m", table.table_id))
    write_map(d / "depth_stack.tiff", np.stack([truth, truth]), map_metadata("depth", "m"))
    return d, table


def test_page_has_a_section_per_input_with_embedded_figures(calibration, capsys):
    d, table = calibration
    code, _, err = run_cli(["report", d], capsys)
    assert code == 0, err
    text = (d / REPORT_NAME).read_text()
    _assert_self_contained(text)
    titles = re.findall(r'<h2 id="s\d+">([^<]*)</h2>', text)
    assert titles == ["Captures", "Fit psf.h5: gauss (user)", "Table table.h5", "Depth check"]
    fit_sec = text.split("<h2")[2]
    assert "Model comparison" in fit_sec and "LSF fits" in fit_sec and "Blur radius" in fit_sec
    assert len(_images(fit_sec)) == 2                          # LSF fits, blur vs distance
    # the depth error in % of the range of the table the map names: offset / (far - near)
    depth_sec = text.split("<h2")[4]
    span = table.depth_m[-1] - table.depth_m[0]
    assert f"<td>{100 * OFFSET_M / span:.2f}</td>" in depth_sec
    assert "depth_stack.tiff (frame 0 of 2)" in depth_sec      # a video's stack: frame 0
    # no frames on disk: said in the captures section, not failed
    assert "no overlay" in text.split("<h2")[1]
    for png in _images(text):
        assert cv2.imdecode(np.frombuffer(base64.b64decode(png), np.uint8), 1) is not None


def test_overlays_of_measured_captures_and_only_their_section(tmp_path, capsys):
    irr = np.clip(edge_image(SHAPE, Gaussian(1.5), 95.0, (100.3, 80.6), 0.05, 0.85), 0, None)
    caps = []
    for i, f in enumerate((2.0, 1.3)):
        for j, fr in enumerate(expose(irr, f, Sensor(), np.random.default_rng(i), 2)):
            cv2.imwrite(str(tmp_path / f"c{i}_{j}.png"), fr)
        caps.append(CaptureSpec(f"c{i}", (f"c{i}_*.png",), 0.9, f, (30, 40, 140, 80)))
    dump_manifest(tmp_path / "m.yaml", REFERENCE_CAMERA, caps)
    assert run_cli(["measure", tmp_path / "m.yaml", "-o", tmp_path / "measurements.h5"],
                   capsys)[0] == 0
    page = write_report(tmp_path)
    assert [s.title for s in page.sections] == ["Captures"]
    text = page.path.read_text()
    _assert_self_contained(text)
    thumbs = [cv2.imdecode(np.frombuffer(base64.b64decode(p), np.uint8), 1)
              for p in _images(text)]
    assert [t.shape[:2] for t in thumbs] == [(SHAPE[0] // 2, SHAPE[1] // 2)] * 2
    assert page.html() == build_report(tmp_path).html()        # deterministic


@pytest.mark.parametrize("damage", ["no folder", "no measurements", "broken psf"])
def test_missing_or_broken_inputs_are_one_line_and_write_nothing(calibration, tmp_path,
                                                                  capsys, damage):
    d, _ = calibration
    target = tmp_path / "cal"
    if damage != "no folder":
        target.mkdir()
        if damage == "broken psf":
            (target / "measurements.h5").write_bytes((d / "measurements.h5").read_bytes())
            (target / "psf.h5").write_bytes(b"not an HDF5 file")
    code, _, err = run_cli(["report", target], capsys)
    lines = [line for line in err.splitlines() if line.startswith("dfdcal")]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("dfdcal: error: ") and str(target) in lines[0]
    assert not (target / REPORT_NAME).exists()


def test_a_format_1_0_file_gets_its_figures_from_its_mtf(tmp_path):
    """Files older than 1.2 carry no MTF50 attributes: the page computes them from each
    edge's stored MTF (dfdcal.measure.sharpness), the median over the used edges."""
    from _paths import ROOT

    from dfdcal.io.measurements import read_measurements
    from dfdcal.measure.sharpness import mtf50

    src = ROOT / "tests" / "io" / "data" / "measurements-1.0.h5"
    (tmp_path / "measurements.h5").write_bytes(src.read_bytes())
    cap = read_measurements(src).captures[0]
    assert "mtf50_cy_per_px" not in cap.edges[0].extra
    expected = np.median([mtf50(e.freq_cy_per_px, e.mtf) for e in cap.edges if e.used])
    text = build_report(tmp_path).html()
    assert f"<td>{cap.name}</td>" in text and f"<td>{expected:.4g}</td>" in text
