"""The oracle table: built from a pupil lens's own 2-D PSFs, it recovers the depth of a
plane rendered through that lens (camera unlike the paper's: 25 mm, f/2.8-f/1.8, 5 um)."""

import numpy as np
import pytest

from dfdcal.depth import runtime
from dfdcal.io.table import write_table
from dfdcal.optics.camera import Camera
from dfdcal.simulate import Sensor, simulate_pair, text_texture
from dfdcal.simulate.pupil import PupilLens
from dfdcal.table.oracle import ORACLE_PREFIX, true_psf_table

CAM = Camera(0.025, 0.6, 5e-6, (2.8, 1.8))
NEAR, FAR = 0.45, 0.55


def test_true_psf_table_holds_the_lens_psfs_and_recovers_depth(tmp_path):
    lens = PupilLens(CAM, w040_waves=-1.0, family="sa-1.0")
    data = true_psf_table(lens, NEAR, FAR, entries=6)
    assert data.provenance["family"] == ORACLE_PREFIX + "sa-1.0"
    m = data.h1.shape[-1]
    for i in (0, 5):
        want = lens.psf(data.depth_m[i], CAM.f_numbers[1]).kernel(m)
        np.testing.assert_allclose(data.h2[i], want / want.sum(), atol=1e-6)  # float32 storage
    path = write_table(tmp_path / "oracle.h5", data)
    assert runtime.check_table(path) == []
    table = runtime.load_table(path)
    d = float(data.depth_m[2])
    tex = text_texture((200, 200), seed=3)
    i1, i2 = simulate_pair(tex, np.full(tex.shape, d), lens, Sensor(), np.random.default_rng(0))
    index = np.nanmedian(runtime.estimate_depth(table, i1, i2).index)
    # the plane sits on entry 2: the minimum is there; the runtime's sub-entry interpolation
    # of a table this coarse (6 entries) is off by ~0.15 entry for any lens (a thin-lens
    # table on thin-lens images does the same), so allow 0.3 entry
    assert index == pytest.approx(2.0, abs=0.3)
