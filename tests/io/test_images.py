"""Camera files in: per-channel linearization before luminance, white level from the bit
depth and clipping at it, multi-page TIFFs only at a named page, RAW through rawpy, EXIF."""

import io

import cv2
import numpy as np
import pytest
import tifffile
from _dng import mosaic, write_dng

from dfdcal.errors import InputError
from dfdcal.io.exif import F_NUMBER_TOLERANCE, exif_warnings, read_exif
from dfdcal.io.images import LUMA, read_linear
from dfdcal.io.response import linearize


def _png(path, rgb):
    cv2.imwrite(str(path), np.ascontiguousarray(np.asarray(rgb)[..., ::-1]))  # OpenCV wants BGR
    return path


# --------------------------------------------------------------------------- linear luminance


@pytest.mark.parametrize("colour,weight", [((255, 0, 0), LUMA[0]), ((0, 255, 0), LUMA[1]),
                                           ((0, 0, 255), LUMA[2])])
def test_a_pure_primary_has_its_rec709_luminance(tmp_path, colour, weight):
    """sRGB (255, 0, 0) is linear red 1.0, so its luminance is exactly 0.2126; luma of the
    encoded values, linearized afterwards, gave 0.2126^2.4-ish (5.7x too dark for red)."""
    path = _png(tmp_path / "p.png", np.full((4, 5, 3), colour, np.uint8))
    fr = read_linear(path, "srgb")
    np.testing.assert_allclose(fr.linear, weight, rtol=1e-12)
    bgr = cv2.imread(str(path)).astype(float)
    old = linearize(bgr @ np.array(LUMA[::-1]), "srgb", 0, 255)   # luma of encoded values
    if colour == (255, 0, 0):
        assert fr.linear.mean() / old.mean() == pytest.approx(5.7, abs=0.1)


@pytest.mark.parametrize("response", ["srgb", "gamma:2.2", "linear"])
def test_a_grey_ramp_reads_as_before(tmp_path, response):
    """Equal R, G, B: the weights sum to 1, so linearize-then-combine equals the old
    combine-then-linearize, and a grey file reads the same as its colour copy."""
    ramp = np.tile(np.arange(256, dtype=np.uint8), (3, 1))
    colour = _png(tmp_path / "c.png", np.repeat(ramp[..., None], 3, axis=2))
    grey = tmp_path / "g.png"
    cv2.imwrite(str(grey), ramp)
    expected = linearize(ramp.astype(float), response, 0, 255)
    np.testing.assert_allclose(read_linear(colour, response).linear, expected, atol=1e-12)
    np.testing.assert_allclose(read_linear(grey, response).linear, expected, atol=1e-12)


# --------------------------------------------------------------------------- levels and clipping


def test_white_level_is_the_bit_depths_max_code_and_clipping_is_per_channel(tmp_path):
    img = np.full((3, 4, 3), 100, np.uint8)
    img[0, 0, 0] = 255                         # red clipped only
    fr = read_linear(_png(tmp_path / "a.png", img), "srgb")
    assert fr.white_level == 255 and fr.black_level == 0
    assert np.argwhere(fr.clipped).tolist() == [[0, 0]]          # luma: any channel clipped
    assert not read_linear(tmp_path / "a.png", "srgb", channel="g").clipped.any()
    told = read_linear(tmp_path / "a.png", "srgb", black_level=10, white_level=100)
    # told: clipped at or above the given level, the file's own full scale still known
    assert told.white_level == 100 and told.full_scale == 255 and told.clipped.all()
    assert told.linear[1, 1] == pytest.approx(1.0, abs=1e-12)  # (100 - 10) / (100 - 10)
    wide = np.full((3, 4), 40000, np.uint16)
    wide[2, 3] = 65535
    cv2.imwrite(str(tmp_path / "w.png"), wide)
    fr16 = read_linear(tmp_path / "w.png")
    assert fr16.white_level == 65535 and np.argwhere(fr16.clipped).tolist() == [[2, 3]]
    np.testing.assert_allclose(fr16.linear[0, 0], 40000 / 65535, rtol=1e-12)


# --------------------------------------------------------------------------- TIFF pages


def _two_page_tiff(path):
    full = np.full((8, 12), 30000, np.uint16)
    with tifffile.TiffWriter(path) as tif:
        tif.write(full[::2, ::2] // 2, subfiletype=1)   # a reduced-resolution preview first
        tif.write(full)
    return path


def test_a_multi_page_tiff_is_read_at_a_named_page_or_refused(tmp_path):
    path = _two_page_tiff(tmp_path / "m.tif")
    with pytest.raises(InputError) as e:
        read_linear(path)
    msg = str(e.value)
    assert str(path) in msg and "2 pages" in msg and "page" in msg and "\n" not in msg
    full = read_linear(path, page=1)
    assert full.linear.shape == (8, 12)
    assert full.linear[0, 0] == pytest.approx(30000 / 65535, rel=1e-12)
    assert read_linear(path, page=0).linear.shape == (4, 6)    # named: the caller's choice
    with pytest.raises(InputError, match="page 2 does not exist"):
        read_linear(path, page=2)
    with pytest.raises(InputError, match="only TIFF files have pages"):
        read_linear(_png(tmp_path / "p.png", np.zeros((2, 2, 3), np.uint8)), page=1)


def test_a_tiff_whose_only_page_is_a_preview_is_refused(tmp_path):
    path = tmp_path / "preview.tif"
    tifffile.imwrite(path, np.full((4, 6), 100, np.uint16), subfiletype=1)
    with pytest.raises(InputError, match="reduced-resolution preview"):
        read_linear(path)
    assert read_linear(path, page=0).linear.shape == (4, 6)


def test_a_colour_tiff_is_rgb_not_bgr(tmp_path):
    path = tmp_path / "c.tif"
    tifffile.imwrite(path, np.full((3, 3, 3), (65535, 0, 0), np.uint16), photometric="rgb")
    np.testing.assert_allclose(read_linear(path, channel="r").linear, 1.0)
    np.testing.assert_allclose(read_linear(path).linear, LUMA[0], rtol=1e-12)


# --------------------------------------------------------------------------- RAW (DNG)

BLACK = (60, 64, 66, 70)   # per site of the 2x2 cell, row-major: R G / G B
WHITE = 4000


@pytest.fixture()
def dng(tmp_path):
    """A 40x60 RGGB DNG: R sites 1000, first green 2000, second green 2200, B 3000 DN, one
    B site at the white level. The values differ per site so each channel is identifiable."""
    cfa = np.empty((40, 60), np.uint16)
    cfa[0::2, 0::2], cfa[0::2, 1::2], cfa[1::2, 0::2], cfa[1::2, 1::2] = 1000, 2000, 2200, 3000
    cfa[5, 7] = WHITE
    path = tmp_path / "frame.dng"
    write_dng(path, cfa, BLACK, WHITE, f_number=2.8, focal_length_mm=35)
    return path


@pytest.mark.parametrize("channel,expected", [
    ("r", (1000 - 60) / (WHITE - 60)), ("g1", (2000 - 64) / (WHITE - 64)),
    ("g", ((2000 - 64) / (WHITE - 64) + (2200 - 66) / (WHITE - 66)) / 2),
    ("b", (3000 - 70) / (WHITE - 70))])
def test_raw_channels_are_cfa_planes_with_the_files_levels(dng, channel, expected):
    """Each channel at its own CFA sites (no demosaic), black level per site from the file:
    exact, as the DN are integers and the arithmetic is float64."""
    fr = read_linear(dng, channel=channel)
    assert fr.linear.shape == (20, 30) and fr.pixel_pitch_factor == 2
    assert fr.white_level == WHITE and fr.black_level == pytest.approx(np.mean(BLACK))
    clipped = np.argwhere(fr.clipped).tolist()
    assert clipped == ([[2, 3]] if channel == "b" else [])    # sensor (5, 7) is a B site
    unclipped = np.delete(fr.linear.ravel(), 2 * 30 + 3) if channel == "b" else fr.linear
    np.testing.assert_allclose(unclipped, expected, rtol=1e-12)


def test_raw_luminance_of_a_grey_scene_is_its_linear_level(tmp_path):
    """A uniform grey (every site 2000 DN) through LibRaw's linear half-size conversion:
    luminance (v - black) / (white - black) to 1% -- the black levels spread 10 DN around
    their mean (0.25% of the range) and LibRaw rounds to integer DN."""
    path = tmp_path / "grey.dng"
    cfa = mosaic(np.full((40, 60, 3), 2000, np.uint16))
    cfa[10, 20] = WHITE
    write_dng(path, cfa, BLACK, WHITE)
    fr = read_linear(path)
    assert fr.linear.shape == (20, 30) and fr.pixel_pitch_factor == 2
    level = (2000 - np.mean(BLACK)) / (WHITE - np.mean(BLACK))
    ok = ~fr.clipped
    np.testing.assert_allclose(fr.linear[ok], level, rtol=0.01)
    assert np.argwhere(fr.clipped).tolist() == [[5, 10]]


def test_raw_refuses_levels_and_responses_it_does_not_need(dng, tmp_path):
    with pytest.raises(InputError, match="RAW data are linear"):
        read_linear(dng, "srgb")
    with pytest.raises(InputError, match="carry their own black and white levels"):
        read_linear(dng, white_level=65535)
    bad = tmp_path / "broken.nef"
    bad.write_bytes(b"not a raw file at all" * 10)
    with pytest.raises(InputError, match="broken.nef: not a readable RAW file"):
        read_linear(bad)
    with pytest.raises(InputError, match="g1 needs a RAW file"):
        read_linear(_png(tmp_path / "c.png", np.zeros((2, 2, 3), np.uint8)), channel="g1")


# --------------------------------------------------------------------------- EXIF


def _jpeg_with_exif(path, f_number, focal_mm):
    """An OpenCV JPEG with an APP1 EXIF block (a TIFF structure written by tifffile)."""
    buf = io.BytesIO()
    tifffile.imwrite(buf, np.zeros((1, 1), np.uint8), metadata=None, extratags=[
        (33437, "2I", 1, (int(f_number * 10), 10), True),
        (37386, "2I", 1, (int(focal_mm), 1), True)])
    app1 = b"Exif\x00\x00" + buf.getvalue()
    jpeg = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))[1].tobytes()
    path.write_bytes(jpeg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpeg[2:])
    return path


def test_exif_is_read_from_jpeg_tiff_and_dng(dng, tmp_path):
    jpg = _jpeg_with_exif(tmp_path / "e.jpg", 5.6, 85)
    assert read_exif(jpg) == {"f_number": pytest.approx(5.6), "focal_length_mm": 85}
    assert read_linear(jpg).linear.shape == (8, 8)              # still a readable JPEG
    assert read_exif(dng) == {"f_number": pytest.approx(2.8), "focal_length_mm": 35}
    tif = tmp_path / "e.tif"
    tifffile.imwrite(tif, np.zeros((2, 2), np.uint16),
                     extratags=[(33437, "2I", 1, (4, 1), True)])
    assert read_exif(tif) == {"f_number": 4.0}
    assert read_exif(_png(tmp_path / "n.png", np.zeros((2, 2, 3), np.uint8))) == {}


def test_exif_mismatch_warns_beyond_a_third_stop_rounding(tmp_path):
    """EXIF says f/5.6 for the true 2^2.5 = 5.657 (the nominal 1/3-stop marking): no warning;
    f/5.6 against a manifest f/4 (a full stop) or f/5.0 (a third stop): one line naming the
    file and both values. Focal length 85 mm EXIF vs 84 mm manifest is marking tolerance."""
    jpg = _jpeg_with_exif(tmp_path / "e.jpg", 5.6, 85)
    assert exif_warnings(jpg, 2 ** 2.5, 84.0) == []
    assert 5.6 / 5.0 > F_NUMBER_TOLERANCE
    for manifest_f in (4.0, 5.0):
        (note,) = exif_warnings(jpg, manifest_f, 85.0)
        assert str(jpg) in note and "f/5.6" in note and f"f/{manifest_f:g}" in note
    (note,) = exif_warnings(jpg, 2 ** 2.5, 50.0)
    assert str(jpg) in note and "85 mm" in note and "50 mm" in note
