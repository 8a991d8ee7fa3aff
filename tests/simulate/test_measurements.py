"""Synthetic measurement sets (dfdcal.simulate.measurements): what `dfdcal fit` is tested on."""

import numpy as np

from dfdcal.optics.camera import REFERENCE_CAMERA, inverse_spaced
from dfdcal.optics.lens import ThinLens
from dfdcal.simulate.measurements import simulate_measurements


def test_every_setting_has_its_edges_with_the_stated_noise():
    d = inverse_spaced(0.8, 0.95, 3)
    ms = simulate_measurements(ThinLens(REFERENCE_CAMERA), d, edges_per_capture=4, seed=1)
    assert len(ms.captures) == 2 * len(d) and all(len(c.edges) == 4 for c in ms.captures)
    for c in ms.captures:
        for e in c.edges:
            np.testing.assert_allclose(e.lsf_sigma, 0.002 * np.sqrt(0.5 + np.clip(e.esf, 0, 1)))
            assert np.all(np.isfinite(e.lsf)) and abs(np.sum(e.lsf) * 0.25 - 1) < 0.02  # unit area
    again = simulate_measurements(ThinLens(REFERENCE_CAMERA), d, edges_per_capture=4, seed=1)
    np.testing.assert_array_equal(again.captures[0].edges[0].lsf, ms.captures[0].edges[0].lsf)
