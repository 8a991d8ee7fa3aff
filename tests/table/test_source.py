"""Where a table's PSFs come from: the built-in reference lens (psf.h5 sources: tests/io)."""

from dfdcal.optics.camera import REFERENCE_CAMERA
from dfdcal.optics.lens import ThinLens
from dfdcal.table.source import REFERENCE_SIGMA_PX, REFERENCE_SOURCE, describe_sha256, open_source


def test_the_reference_source_is_the_thin_lens_of_the_reference_camera():
    src = open_source(REFERENCE_SOURCE)
    assert src.lens == ThinLens(REFERENCE_CAMERA, REFERENCE_SIGMA_PX)
    assert src.family == src.lens.family and src.posterior is None
    assert src.source_sha256 == describe_sha256(src.lens) == open_source("reference").source_sha256
    assert len(src.source_sha256) == 64
    assert describe_sha256(ThinLens(REFERENCE_CAMERA, 0.6)) != src.source_sha256
