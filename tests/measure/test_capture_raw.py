"""The measure stage on camera files: RAW frames measured on one CFA plane at half
resolution (pixel pitch factor recorded), levels from the files, EXIF checked."""

import cv2
import numpy as np
import pytest
from _dng import write_dng

from dfdcal.io.manifest import CaptureSpec, dump_manifest
from dfdcal.measure.capture import load_capture, measure_manifest
from dfdcal.optics.camera import Camera
from dfdcal.optics.psf import pillbox_gauss
from dfdcal.simulate import Sensor, expose
from dfdcal.simulate.edges import edge_image

#: Not the paper's camera: 35 mm, f/4 and f/2.8, 4.3 um pixels, focused at 2 m.
CAM = Camera(0.035, 2.0, 4.3e-6, (4.0, 2.8))
SHAPE = (240, 320)
CENTRE = (160.4, 120.7)
ROI = (60, 50, 200, 140)           # sensor pixels; the CFA plane sees it at half size
BLUR_RADIUS_PX = 6.0


def _captures(folder, kind):
    """Two captures of one slanted edge (normal 95 deg) at both f-numbers; ``kind`` 'png'
    (16-bit grey, full resolution) or 'dng' (the same sensor values on every CFA site,
    EXIF f/2.8 on all frames)."""
    psf = pillbox_gauss(BLUR_RADIUS_PX, 0.5)
    irr = np.clip(edge_image(SHAPE, psf, 95.0, CENTRE, 0.05, 0.85), 0, None)
    roi = ROI if kind == "png" else tuple(v // 2 for v in ROI)
    caps = []
    for f, name in ((4.0, "a"), (2.8, "b")):
        for i, fr in enumerate(expose(irr, 2.0, Sensor(), np.random.default_rng(3), 3)):
            if kind == "png":
                cv2.imwrite(str(folder / f"{name}_{i}.png"), fr)
            else:
                write_dng(folder / f"{name}_{i}.dng", fr, white=65535, f_number=2.8,
                          focal_length_mm=35)
        caps.append(CaptureSpec(name, (f"{name}_*.{kind}",), 2.5, f, roi))
    levels = {} if kind == "png" else {"black_level": None, "white_level": None}
    dump_manifest(folder / "m.yaml", CAM, caps, **levels)
    return folder / "m.yaml"


def test_raw_captures_measure_on_a_half_resolution_plane_with_the_pitch_recorded(tmp_path):
    """The g1 plane samples every other sensor pixel, so its LSF is half as wide in its own
    pixels, and the recorded pixel pitch doubles to keep the blur in metres the same.
    Tolerance 3%: the sensor's pixel box (1/12 px^2 of ~9 px^2) and noise on 3 frames."""
    (tmp_path / "png").mkdir()
    (tmp_path / "dng").mkdir()
    full = measure_manifest(_captures(tmp_path / "png", "png"))
    lines = []
    half = measure_manifest(_captures(tmp_path / "dng", "dng"), channel="g1", log=lines.append)
    ms = half.measurements
    assert ms.camera.pixel_pitch_m == pytest.approx(2 * CAM.pixel_pitch_m)
    assert ms.white_level == 65535 and ms.black_level == 0 and ms.channel == "g1"
    assert ms.image_size_px == (SHAPE[1] // 2, SHAPE[0] // 2)
    for cf, ch in zip(full.measurements.captures, ms.captures):
        (ef,), (eh,) = cf.edges, ch.edges
        assert ef.used and eh.used, eh.reject_reason
        assert eh.extra["rms_width_px"] == pytest.approx(ef.extra["rms_width_px"] / 2, rel=0.03)
    # EXIF says f/2.8 on every frame: the three f/4 frames warn, the f/2.8 ones do not
    exif = [line for line in lines if "EXIF f-number" in line]
    assert len(exif) == 3 and all("a_" in line and "f/4" in line for line in exif)
    assert any("pixel pitch factor 2" in line for line in lines)


def test_an_8_bit_capture_gets_white_level_255_and_its_clipping(tmp_path):
    img = np.full((20, 30), 120, np.uint8)
    img[3, 4] = 255
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), img)
    cap = load_capture([tmp_path / "f0.png", tmp_path / "f1.png"])
    assert cap.white_level == 255 and cap.pixel_pitch_factor == 1
    assert np.argwhere(cap.clipped).tolist() == [[3, 4]]
    np.testing.assert_allclose(cap.mean[0, 0], 120 / 255, rtol=1e-12)


def test_measure_refuses_a_multi_page_tiff_capture_with_one_line(tmp_path, capsys):
    """`dfdcal -q measure` on a capture of two-page TIFFs (preview first): exit 2, one line
    naming the file and the page count, nothing written."""
    import tifffile

    from dfdcal.cli import main

    for name in ("a", "b"):
        with tifffile.TiffWriter(tmp_path / f"{name}.tif") as tif:
            tif.write(np.zeros((10, 15), np.uint16), subfiletype=1)
            tif.write(np.full((20, 30), 1000, np.uint16))
    caps = [CaptureSpec(n, (f"{n}.tif",), 2.5, f, (2, 2, 20, 10))
            for n, f in (("a", 4.0), ("b", 2.8))]
    dump_manifest(tmp_path / "m.yaml", CAM, caps)
    with pytest.raises(SystemExit) as e:
        main(["-q", "measure", str(tmp_path / "m.yaml"), "-o", str(tmp_path / "out.h5")])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and not (tmp_path / "out.h5").exists()
    assert len(err) == 1 and "a.tif" in err[0] and "2 pages" in err[0], err
