"""The text `dfdcal inspect` prints for a table."""

import numpy as np

from dfdcal.optics.camera import REFERENCE_CAMERA
from dfdcal.optics.lens import ThinLens
from dfdcal.table.build import build_table
from dfdcal.table.summary import summarize

LENS = ThinLens(REFERENCE_CAMERA, 0.5)


def test_summary_names_the_camera_range_kernels_and_residuals():
    t = build_table(LENS, 0.90, 0.95, entries=4, kernel_size=13)
    text = summarize(t)
    assert text.splitlines()[0] == f"table_id {t.table_id}"
    assert "f/2 (image 1) and f/1.3 (image 2)" in text
    assert "range: 0.9000-0.9500 m, K = 4 entries, h3 k = 13" in text
    assert f"median {np.median(t.residual):.3f}" in text
    assert "method radial, lambda_smooth 0.001" in text
    assert "depth sigma" not in text
