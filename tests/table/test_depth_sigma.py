"""PSF posterior samples propagated to the table's depth uncertainty (/depth_sigma_m)."""

import numpy as np

from dfdcal.optics.camera import REFERENCE_CAMERA, Camera
from dfdcal.optics.lens import ThinLens
from dfdcal.table.build import build_table

LENS = ThinLens(REFERENCE_CAMERA, 0.5)


def test_depth_sigma_follows_a_focus_distance_posterior():
    """Posterior lenses focused at D_f +- delta: eq. (7) R ~ (1/D - 1/D_f), so a point at D
    looks like one at 1/D' = 1/D -+ delta / D_f^2, i.e. |D' - D| = D^2 delta / D_f^2."""
    cams = [Camera(0.05, 1.0 + s, 12e-6, (2.0, 1.3)) for s in (-0.01, 0.01)]
    post = [ThinLens(c, 0.5) for c in cams]
    t = build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=post)
    inner = slice(2, -2)                                   # ends of the table clip the estimate
    expected = t.depth_m**2 * 0.01 / 1.0**2
    assert np.allclose(t.depth_sigma_m[inner], expected[inner], rtol=0.25)
    same = build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=[LENS])
    assert np.all(same.depth_sigma_m == 0)
