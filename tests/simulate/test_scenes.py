"""The paper's scenes: the slanted sheet's range, the edges scene's bands."""

import numpy as np

from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.lens import ThinLens
from dfdcal.simulate.render import render_scene
from dfdcal.simulate.scenes import edges_scene, slanted_plane_depth

LENS = ThinLens(CAM, sigma_px=0.6)


def test_slanted_plane_spans_the_paper_range():
    d = slanted_plane_depth((10, 50))
    assert d[0, 0] == 0.95 and d[0, -1] == 0.80 and np.all(np.diff(d[0]) < 0)


def test_edges_scene_bands_have_no_seams():
    """Bands composited as occluders: away from the vertical edge and the band borders
    every band is flat at its own right-hand radiance (abutting planes rendered without
    occlusion would add a spurious ridge there)."""
    shape = (240, 200)
    rad, depth, occ, truth, bands = edges_scene(shape)
    img = render_scene(rad, depth, LENS, 1.3, occluders=occ)
    m = int(abs(CAM.blur_radius_px(min(o[2] for o in occ), 1.3))) + 2
    right = {"shadow edge": 0.85, "occlusion edge": 0.85, "printed grey edge": 0.8}
    for name, (rows, _) in bands.items():
        inner = img[rows.start + m:rows.stop - m, 100 + 12 + m:-m]
        np.testing.assert_allclose(inner, right[name], atol=1e-9, err_msg=name)
    assert {d for _, d in bands.values()} <= set(np.unique(truth))
