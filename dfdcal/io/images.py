"""Reading camera frames and writing integer images (float maps: dfdcal.io.depthmaps).

``read_linear`` is the measurement path: PNG and JPEG through OpenCV, TIFF through tifffile
(a multi-page TIFF only at a named page), RAW through :mod:`dfdcal.io.raw`. The camera
response is undone per colour channel *before* channels are combined, so luminance is the
Rec. 709 weighted sum of linear values (ITU-R BT.709 / IEC 61966-2-1: luminance is defined on
linear RGB; luma of encoded values makes a saturated red 5.7x too dark). ``linear_frame``
is that path for a frame already decoded (a video frame): files and videos share it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dfdcal.errors import InputError
from dfdcal.io import raw as raw_io
from dfdcal.io.atomic import atomic_path
from dfdcal.io.inputs import check_regular
from dfdcal.io.response import linearize

#: Rec. 709 (= sRGB primaries) luminance weights of linear R, G, B.
LUMA = (0.2126, 0.7152, 0.0722)
#: Frame channels; ``g1`` (one Bayer green site, half resolution) exists for RAW files only.
CHANNELS = ("luma", "r", "g", "b", "g1")
_TIFF = (".tif", ".tiff")
#: TIFF NewSubfileType bit 0: "reduced-resolution version of another image" (a preview).
_REDUCED_RESOLUTION = 1


@dataclass(frozen=True)
class Frame:
    """One frame ready to measure.

    ``linear`` is exposure in [0, 1] of the white level (response undone per channel, black
    level subtracted); ``clipped`` marks pixels where a contributing channel reached
    ``white_level``: ``full_scale``, the highest code the data can hold (max code of the bit
    depth, or the RAW white level), unless the manifest names another. ``pixel_pitch_factor``
    is the frame pixel size over the sensor pixel pitch (2 for a RAW CFA plane at half
    resolution).
    """

    linear: np.ndarray
    clipped: np.ndarray
    black_level: float
    white_level: float
    channel: str
    full_scale: float
    pixel_pitch_factor: float = 1.0


def _reachable_white(img: np.ndarray, bits: int | None = None) -> float:
    """The largest code the file's samples can hold: 255 for 8-bit, 2^bits - 1 for integer
    data of ``bits`` bits, 1.0 for floating-point data."""
    if np.issubdtype(img.dtype, np.floating):
        return 1.0
    bits = bits or 8 * img.dtype.itemsize
    return float(2**bits - 1)


def _read_tiff(path: Path, page: int | None):
    """(pixels as RGB(A) or grey, bits per sample) of one TIFF page; a multi-page TIFF, or one
    whose only page is a reduced-resolution preview, needs ``page``."""
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            pages = tif.pages
            n = len(pages)
            if page is None:
                if n > 1:
                    raise InputError(f"{path}: TIFF has {n} pages; name the full-resolution one "
                                     f"with the manifest key page: 0..{n - 1}")
                if int(pages[0].subfiletype) & _REDUCED_RESOLUTION:
                    raise InputError(f"{path}: the TIFF's page 0 is a reduced-resolution preview; "
                                     "name the page to read with the manifest key page")
                page = 0
            if not 0 <= page < n:
                raise InputError(f"{path}: page {page} does not exist (the TIFF has {n} page(s))")
            p = pages[page]
            return p.asarray(), int(p.bitspersample)
    except tifffile.TiffFileError as e:
        raise InputError(f"{path}: not a readable TIFF ({e})") from None


def _read_pixels(path: Path, page: int | None):
    """(pixels, bits per sample, colour order 'rgb'|'bgr') of a PNG/JPEG/TIFF file."""
    if path.suffix.lower() in _TIFF:
        img, bits = _read_tiff(path, page)
        return img, bits, "rgb"
    if page not in (None, 0):
        raise InputError(f"{path}: page {page} named but only TIFF files have pages")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise InputError(f"{path}: not a readable image (PNG, TIFF, JPEG or RAW expected)")
    return img, None, "bgr"


def _combine(img, channel, order, path, response, black, white):
    """Linearize each colour channel, then pick one or combine to luminance (LUMA)."""
    if img.ndim == 2:
        return linearize(img, response, black, white), img >= white
    if channel not in CHANNELS[:-1]:
        raise InputError(f"{path}: channel {channel!r} is not one of "
                         f"{', '.join(CHANNELS[:-1])} (g1 needs a RAW file)")
    rgb = [img[..., i] for i in ((0, 1, 2) if order == "rgb" else (2, 1, 0))]
    lin = [linearize(c, response, black, white) for c in rgb]
    clip = [c >= white for c in rgb]
    if channel == "luma":
        return sum(w * c for w, c in zip(LUMA, lin)), clip[0] | clip[1] | clip[2]
    i = "rgb".index(channel)
    return lin[i], clip[i]


def read_linear(path, response: str = "linear", black_level: float | None = None,
                white_level: float | None = None, channel: str = "luma",
                page: int | None = None) -> Frame:
    """One frame as linear exposure (``Frame``): the measurement path.

    ``black_level`` None: 0 (RAW: the file's levels); ``white_level`` None: the largest code
    the file can hold (255 for 8-bit, 65535 for 16-bit, the RAW file's white level). RAW
    files are linear; a RAW frame with a non-linear ``response`` is refused.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: image file not found")
    check_regular(path, "PNG, TIFF, JPEG or camera RAW image")
    if channel not in CHANNELS:
        raise InputError(f"{path}: channel {channel!r} is not one of {', '.join(CHANNELS)}")
    if raw_io.is_raw(path):
        return _read_raw(path, response, black_level, white_level, channel)
    img, bits, order = _read_pixels(path, page)
    return linear_frame(img, response, black_level, white_level, channel, path, order, bits)


def linear_frame(img: np.ndarray, response: str = "linear", black_level: float | None = None,
                 white_level: float | None = None, channel: str = "luma", source="frame",
                 order: str = "bgr", bits: int | None = None) -> Frame:
    """A decoded frame (grey, or colour channels in ``order``: OpenCV's "bgr" or "rgb") as
    linear exposure, the response undone per channel before they are combined; the levels
    as in :func:`read_linear` (``white_level`` None: the largest code of the data type, or
    of ``bits``). ``source`` names the frame in errors."""
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    full = _reachable_white(img, bits)
    white = float(white_level) if white_level is not None else full
    black = float(black_level or 0.0)
    lin, clipped = _combine(img.astype(np.float64), channel, order, source, response, black,
                            white)
    return Frame(lin, clipped, black, white, channel, full)


def _read_raw(path, response, black_level, white_level, channel) -> Frame:
    if response != "linear":
        raise InputError(f"{path}: RAW data are linear; set the manifest's response to linear "
                         f"(got {response!r})")
    if black_level is not None or white_level is not None:
        raise InputError(f"{path}: RAW files carry their own black and white levels; remove "
                         "black_level / white_level from the manifest")
    lin, clipped, black, white = raw_io.read_raw(path, channel, LUMA)
    return Frame(lin, clipped, black, white, channel, white, raw_io.HALF_RESOLUTION)


def write_image(path, img: np.ndarray) -> None:
    """Write an integer image (uint8/uint16) atomically, format from the extension."""
    path = Path(path)
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(path.suffix or ".png", img)
        if not ok:
            raise InputError(f"{path}: cannot encode an image with this extension")
        tmp.write_bytes(buf.tobytes())

