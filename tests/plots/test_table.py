"""The kernel montage of `dfdcal inspect --plot`."""

from dfdcal.optics.camera import REFERENCE_CAMERA
from dfdcal.optics.lens import ThinLens
from dfdcal.plots.table import plot_montage
from dfdcal.table.build import build_table


def test_montage_is_a_png_and_copes_with_fewer_entries_than_panels(tmp_path):
    t = build_table(ThinLens(REFERENCE_CAMERA, 0.5), 0.90, 0.95, entries=3, kernel_size=11)
    png = tmp_path / "sub" / "m.png"
    png.parent.mkdir()
    plot_montage(t, png, n=8)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in png.parent.iterdir()] == ["m.png"]     # written atomically
