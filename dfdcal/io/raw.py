"""Camera RAW files (DNG, CR2, NEF, ARW, ...) through rawpy (LibRaw) as linear frames.

RAW data are linear in exposure, so no response is undone; black and white levels come
from the file (``black_level_per_channel`` per CFA site, ``white_level``). Measurement never
uses demosaic interpolation, which would mix neighbouring pixels and change the measured
MTF: every channel is taken at the CFA's own sites, half the sensor resolution, so one frame
pixel spans two sensor pixels (``pixel_pitch_factor`` 2).

Channels: ``r``, ``g``, ``b`` -- the sites of that colour in the 2x2 Bayer pattern (``g``:
the mean of both green sites of each 2x2 cell); ``g1`` -- the first green site only;
``luma`` -- Rec. 709 luminance of linear sRGB-primary values from LibRaw's half-size
postprocess (each 2x2 cell becomes one pixel, camera white balance, gamma (1, 1), no
auto-brightening, no auto-scaling).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dfdcal.errors import InputError

#: Extensions read through rawpy (compared lower-case).
RAW_EXTENSIONS = frozenset({".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2",
                            ".orf", ".rw2", ".raf", ".pef", ".srw", ".raw", ".rwl", ".3fr",
                            ".erf", ".kdc", ".mef", ".mos", ".iiq", ".x3f"})
#: One frame pixel of a CFA plane spans this many sensor pixels along each axis.
HALF_RESOLUTION = 2.0


def is_raw(path) -> bool:
    return Path(path).suffix.lower() in RAW_EXTENSIONS


def _open(path):
    import rawpy  # only RAW input needs LibRaw

    try:
        return rawpy.imread(str(path))
    except (rawpy.LibRawError, OSError) as e:
        raise InputError(f"{path}: not a readable RAW file ({e})") from None


def _site_planes(raw, path) -> dict[str, list[np.ndarray]]:
    """Linear [0, 1] planes of each colour site of the 2x2 pattern, plus the clip masks."""
    pattern = np.asarray(raw.raw_pattern)
    if pattern.shape != (2, 2):
        raise InputError(f"{path}: CFA pattern is {pattern.shape[0]}x{pattern.shape[1]}, not a "
                         "2x2 Bayer pattern; use channel luma for this sensor")
    desc = raw.color_desc.decode("ascii", "replace")
    img = np.asarray(raw.raw_image_visible, dtype=np.float64)
    h, w = (img.shape[0] // 2) * 2, (img.shape[1] // 2) * 2
    black = np.asarray(raw.black_level_per_channel, dtype=np.float64)
    white = float(raw.white_level)
    planes: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for dy in (0, 1):
        for dx in (0, 1):
            idx = int(pattern[dy, dx])
            site = img[dy:h:2, dx:w:2]
            lin = (site - black[idx]) / (white - black[idx])
            planes.setdefault(desc[idx].lower(), []).append((lin, site >= white))
    return planes


def _plane(raw, channel: str, path):
    planes = _site_planes(raw, path)
    key = "g" if channel == "g1" else channel
    if key not in planes:
        raise InputError(f"{path}: CFA has no {key.upper()} sites (colours "
                         f"{raw.color_desc.decode('ascii', 'replace')})")
    sites = planes[key][:1] if channel == "g1" else planes[key]
    lin = np.mean([s[0] for s in sites], axis=0)
    clipped = np.any([s[1] for s in sites], axis=0)
    return lin, clipped


def _luma(raw, weights):
    import rawpy

    # read the CFA and its levels first: postprocess rewrites LibRaw's buffers
    black = float(np.mean(raw.black_level_per_channel))
    white = float(raw.white_level)
    cfa = np.array(raw.raw_image_visible)
    h, w = (cfa.shape[0] // 2) * 2, (cfa.shape[1] // 2) * 2
    clipped = cfa[:h, :w].reshape(h // 2, 2, w // 2, 2).max(axis=(1, 3)) >= white
    rgb = raw.postprocess(half_size=True, gamma=(1, 1), no_auto_bright=True, no_auto_scale=True,
                          use_camera_wb=True, output_bps=16, output_color=rawpy.ColorSpace.sRGB,
                          user_flip=0)
    # no_auto_scale: LibRaw subtracts the black level and keeps raw units
    lin = rgb.astype(np.float64) @ np.asarray(weights) / (white - black)
    hh, ww = min(lin.shape[0], clipped.shape[0]), min(lin.shape[1], clipped.shape[1])
    return lin[:hh, :ww], clipped[:hh, :ww]


def read_raw(path, channel: str, weights) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A RAW file -> (linear [0, 1] frame, clipped mask, black level, white level) at half
    resolution (``HALF_RESOLUTION``); black level returned is the mean over the CFA sites."""
    with _open(path) as raw:
        black = float(np.mean(raw.black_level_per_channel))
        white = float(raw.white_level)
        if channel == "luma":
            lin, clipped = _luma(raw, weights)
        else:
            lin, clipped = _plane(raw, channel, path)
        return lin, clipped, black, white
