"""Demo scoring helpers: evaluation points, pooling, paper figures, error metrics."""

import numpy as np
import pytest

from dfdcal.demo import EDGE_POINTS, DemoReport, _pool, edge_points
from dfdcal.depth.evaluate import DepthError, depth_error
from dfdcal.simulate import edges_scene


def test_depth_error_metrics_match_their_definitions():
    truth = np.array([0.80, 0.85, 0.90, 0.95])
    est = truth + np.array([0.003, -0.003, 0.003, np.nan])
    e = depth_error(est, truth, 0.80, 0.95)
    assert e.n_points == 3 and e.coverage == pytest.approx(0.75)
    assert e.rms_range_pct == pytest.approx(100 * 0.003 / 0.15)
    rel = 0.003 / truth[:3]
    assert e.rms_distance_pct == pytest.approx(100 * np.sqrt(np.mean(rel**2)))


def test_edge_points_lie_on_the_edges_inside_their_bands():
    shape = (480, 640)
    bands = edges_scene(shape)[4]
    pts = edge_points(shape, bands, window=73)
    for name, mask in pts.items():
        ys, xs = np.nonzero(mask)
        rows = bands[name][0]
        assert len(ys) == EDGE_POINTS and np.all(xs == 320)
        assert ys.min() >= rows.start + 36 and ys.max() <= rows.stop - 37


def test_pooling_is_the_rms_over_all_points():
    a, b = DepthError(2.0, 0.4, 10, 1.0), DepthError(4.0, 0.8, 5, 5 / 11)
    p = _pool([a, b])
    assert p.n_points == 15
    assert p.rms_range_pct == pytest.approx(np.sqrt((4 * 10 + 16 * 5) / 15))
    assert p.coverage == pytest.approx(15 / (2 * EDGE_POINTS))


def test_results_table_quotes_the_paper():
    r = DemoReport(out_dir=".", family="pillbox-gauss")
    r.scores[("alphabet", "alphabet sheet", "measured", "ratio")] = DepthError(5.0, 0.9, 100, 1.0)
    r.scores[("edges", "occlusion edge", "measured", "inverse-filter")] = DepthError(50, 9, 11, 1.0)
    text = r.table()
    assert "7.40, 1.30" in text and "no valid result" in text


def test_results_table_has_true_psf_rows_beside_the_calibrated_ones():
    from dfdcal.demo import METHODS, ORACLE

    # the oracle is scored by both criteria, like the calibrated tables
    assert (ORACLE, "equalize") in METHODS and (ORACLE, "ratio") in METHODS
    r = DemoReport(out_dir=".", family="pillbox-gauss")
    for tab, method in METHODS:
        r.scores[("alphabet", "alphabet sheet", tab, method)] = DepthError(5.0, 0.9, 100, 1.0)
    lines = r.table().splitlines()[1:]
    labels = [line[23:55].strip() for line in lines]
    assert labels == ["table measured, equalize", "table measured, ratio",
                      "table pillbox-gauss, equalize", "table pillbox-gauss, ratio",
                      "table true PSFs, equalize", "table true PSFs, ratio",
                      "inverse filtering (eq. 52, 62)"]
    # the true-PSF rows quote the paper's table-method figure (Table III / sec. III-A)
    assert all(line.endswith("7.40, 1.30") for line in lines[4:6])


def test_demo_lens_option_offers_the_lens_registry():
    from click.testing import CliRunner

    from dfdcal.cli.demo import demo
    from dfdcal.demo import DEMO_LENS
    from dfdcal.simulate.lenses import PUPIL_VARIANTS

    # the default is a pupil (2-D diffraction) lens with both aberrations of issue 11
    assert PUPIL_VARIANTS[DEMO_LENS]["w040_waves"] != 0
    assert PUPIL_VARIANTS[DEMO_LENS]["lca_um_per_100nm"] != 0
    res = CliRunner().invoke(demo, ["--lens", "no-such-lens"])
    assert res.exit_code == 2 and "sa+0.5+lca" in res.output
