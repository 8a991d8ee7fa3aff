"""EXIF f-number and focal length of a camera file, checked against the manifest.

Read with exifread, which parses the EXIF block of JPEG, TIFF and the TIFF-based RAW
formats (DNG, CR2, NEF, ARW, ...) alike; a file without EXIF gives no check.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from dfdcal.io.raw import is_raw

#: Warn when EXIF and manifest f-numbers differ by more than half a 1/3 stop, a factor
#: 2^(1/12) = 1.059: cameras write the nominal 1/3-stop marking (f/5.6 for 2^2.5 = 5.66,
#: f/11 for 11.3), which is off by at most ~3%; a larger difference names another stop.
F_NUMBER_TOLERANCE = 2.0 ** (1.0 / 12.0)
#: Warn when focal lengths differ by more than 5% + 0.5 mm: ISO 517 lets a marked focal length
#: be 5% off the true one, and EXIF usually rounds it to whole millimetres.
FOCAL_REL_TOLERANCE = 0.05
FOCAL_ABS_TOLERANCE_MM = 0.5

#: Formats that carry EXIF here (PNG eXIf chunks are rare and exifread only warns on them).
_EXIF_SUFFIXES = (".jpg", ".jpeg", ".tif", ".tiff")
# exifread logs warnings on odd files; without a handler Python would print them to stderr,
# and a library does not print: the caller's logging configuration still receives them.
logging.getLogger("exifread").addHandler(logging.NullHandler())

_TAGS = {"f_number": ("EXIF FNumber", "Image FNumber"),
         "focal_length_mm": ("EXIF FocalLength", "Image FocalLength")}


def _value(tag) -> float | None:
    try:
        v = float(tag.values[0])
    except (AttributeError, IndexError, TypeError, ValueError, ZeroDivisionError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def read_exif(path) -> dict[str, float]:
    """``{'f_number': .., 'focal_length_mm': ..}`` for the tags present (may be empty)."""
    import exifread

    if not (Path(path).suffix.lower() in _EXIF_SUFFIXES or is_raw(path)):
        return {}
    try:
        with open(path, "rb") as fh:
            tags = exifread.process_file(fh, details=False)
    except Exception:  # exifread raises assorted errors on files without a parsable EXIF block
        return {}
    out = {}
    for key, names in _TAGS.items():
        for name in names:
            v = _value(tags.get(name))
            if v is not None:
                out[key] = v
                break
    return out


def exif_warnings(path, f_number: float, focal_length_mm: float) -> list[str]:
    """One line per EXIF value that disagrees with the manifest beyond its tolerance."""
    exif = read_exif(path)
    notes = []
    f = exif.get("f_number")
    if f is not None and max(f / f_number, f_number / f) > F_NUMBER_TOLERANCE:
        notes.append(f"{Path(path)}: EXIF f-number f/{f:g} but the manifest says "
                     f"f/{f_number:g}; check the capture's f_number")
    fl = exif.get("focal_length_mm")
    if fl is not None and abs(fl - focal_length_mm) > (FOCAL_REL_TOLERANCE * focal_length_mm
                                                       + FOCAL_ABS_TOLERANCE_MM):
        notes.append(f"{Path(path)}: EXIF focal length {fl:g} mm but the manifest says "
                     f"{focal_length_mm:g} mm; check camera.focal_length_mm")
    return notes
