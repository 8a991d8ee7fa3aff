"""A minimal valid DNG (TIFF/EP with CFA tags) written with tifffile, for the RAW tests.

No PyPI package ships a sample RAW file and rawpy cannot write one, so the tests make their
own: one uncompressed CFA page with the DNG tags LibRaw needs (version, CFA pattern, black
and white level, an identity colour matrix, a neutral as-shot white balance) and, optionally,
the EXIF-style FNumber / FocalLength tags.
"""

from __future__ import annotations

import numpy as np
import tifffile

_COLOUR = {"R": 0, "G": 1, "B": 2}


def mosaic(scene_rgb: np.ndarray, pattern: str = "RGGB") -> np.ndarray:
    """Sample an (h, w, 3) scene at the CFA sites of ``pattern`` (row-major 2x2)."""
    h, w, _ = scene_rgb.shape
    out = np.empty((h, w), dtype=scene_rgb.dtype)
    for k, c in enumerate(pattern):
        dy, dx = divmod(k, 2)
        out[dy::2, dx::2] = scene_rgb[dy::2, dx::2, _COLOUR[c]]
    return out


def write_dng(path, cfa: np.ndarray, black=(0, 0, 0, 0), white: int = 4095, pattern="RGGB",
              f_number: float | None = None, focal_length_mm: float | None = None) -> None:
    """``cfa``: (h, w) uint16 sensor values; ``black``: per site of the 2x2 cell (row-major)."""
    rational = lambda v: (int(round(v * 100)), 100)  # noqa: E731
    tags = [
        (50706, "B", 4, (1, 4, 0, 0), True),                       # DNGVersion
        (50707, "B", 4, (1, 1, 0, 0), True),                       # DNGBackwardVersion
        (50708, "s", 0, "dfdcal test camera", True),               # UniqueCameraModel
        (33421, "H", 2, (2, 2), True),                             # CFARepeatPatternDim
        (33422, "B", 4, tuple(_COLOUR[c] for c in pattern), True),  # CFAPattern
        (50710, "B", 3, (0, 1, 2), True),                          # CFAPlaneColor
        (50711, "H", 1, (1,), True),                               # CFALayout: rectangular
        (50713, "H", 2, (2, 2), True),                             # BlackLevelRepeatDim
        (50714, "H", 4, tuple(int(b) for b in black), True),       # BlackLevel
        (50717, "H", 1, (int(white),), True),                      # WhiteLevel
        (50721, "2i", 9, (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1), True),
        (50778, "H", 1, (21,), True),                              # CalibrationIlluminant1 D65
        (50728, "2I", 3, (1, 1, 1, 1, 1, 1), True),                # AsShotNeutral
    ]
    if f_number is not None:
        tags.append((33437, "2I", 1, rational(f_number), True))   # FNumber
    if focal_length_mm is not None:
        tags.append((37386, "2I", 1, rational(focal_length_mm), True))  # FocalLength
    tifffile.imwrite(path, np.asarray(cfa, dtype=np.uint16), photometric=32803,
                     compression=None, extratags=tags, subfiletype=0, metadata=None)
