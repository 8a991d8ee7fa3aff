"""The h3 table builder: depth grid, default kernel size, residual level, identity."""

import numpy as np
import pytest

from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE, OpticsError
from dfdcal.optics.lens import ThinLens
from dfdcal.table.build import build_table, default_kernel_size, depth_grid
from dfdcal.table.regularization import Regularization

LENS = ThinLens(REFERENCE_CAMERA, 0.5)
NEAR, FAR = REFERENCE_RANGE
#: eq. (82) residual level of the default regularization over the reference range, measured
#: with `dfdcal inspect tables/reference.h5` (2-D: median 0.24, max 0.296 at 0.80 m; 1-D:
#: max 0.128; k = 37). A compact h3 cannot reproduce a pillbox ratio; this guards the level.
MAX_RESIDUAL_2D = 0.305
MAX_RESIDUAL_1D = 0.135


@pytest.fixture(scope="module")
def small_table():
    return build_table(LENS, NEAR, FAR, entries=6)


def test_default_residuals_over_the_reference_range_stay_at_the_measured_level(small_table):
    t = small_table
    assert t.kernel_size == default_kernel_size(LENS, NEAR, FAR)
    assert np.all(t.residual < MAX_RESIDUAL_2D), t.residual
    assert np.all(t.residual_profile < MAX_RESIDUAL_1D), t.residual_profile
    sums = t.h3.astype(np.float64).sum(axis=(1, 2))
    assert np.all(np.abs(sums - 1) < 1e-5)
    for name in ("h1", "h2"):
        assert np.all(np.abs(getattr(t, name).astype(np.float64).sum(axis=(1, 2)) - 1) < 1e-5)
    # the stored profile is the projection of the stored 2-D kernel (eq. 77)
    assert np.allclose(t.h3.sum(axis=1), t.h3_profile, atol=1e-6)


def test_range_across_focus_is_refused():
    with pytest.raises(OpticsError, match="ambiguous"):
        build_table(LENS, 0.95, 1.05, entries=4)


def test_identical_inputs_give_identical_table_id(small_table):
    again = build_table(LENS, NEAR, FAR, entries=6)
    assert again.table_id == small_table.table_id
    other = build_table(LENS, NEAR, FAR, entries=6, reg=Regularization(lambda_smooth=0.5))
    assert other.table_id != small_table.table_id


def test_depth_grids_are_increasing_and_uniform_in_their_spacing():
    inv = depth_grid(NEAR, FAR, 5, "inverse")
    lin = depth_grid(NEAR, FAR, 5, "linear")
    for d in (inv, lin):
        assert d[0] == pytest.approx(NEAR) and d[-1] == pytest.approx(FAR) and np.all(np.diff(d) > 0)
    assert np.allclose(np.diff(1 / inv), np.diff(1 / inv)[0]) and np.allclose(np.diff(lin), 0.0375)
    with pytest.raises(ValueError, match="at least 2 entries"):
        depth_grid(NEAR, FAR, 1, "inverse")
    with pytest.raises(ValueError, match="'inverse' or 'linear'"):
        depth_grid(NEAR, FAR, 5, "log")


def test_progress_is_reported_once_per_entry_and_nothing_is_printed(capsys):
    calls = []
    build_table(LENS, 0.90, 0.95, entries=4, kernel_size=11,
                progress=lambda done, total, what: calls.append((done, total, what)))
    assert [c[:2] for c in calls] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert calls[0][2] == "0.9000 m"
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
