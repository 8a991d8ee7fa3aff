"""Reading camera frames (8/16-bit PNG, TIFF, JPEG through OpenCV) and writing integer images
(float maps: dfdcal.io.depthmaps)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dfdcal.io.atomic import atomic_path
from dfdcal.errors import InputError
from dfdcal.io.inputs import check_regular

#: Rec. 709 luma weights, applied to linear-ish DN of colour frames.
LUMA = (0.2126, 0.7152, 0.0722)
CHANNELS = ("luma", "r", "g", "b")


def read_frame(path, channel: str = "luma") -> np.ndarray:
    """One frame as float64 DN (no scaling), 2-D. Colour -> luma or one channel."""
    return read_frame_dn(path, channel)[0]


def read_frame_dn(path, channel: str = "luma") -> tuple[np.ndarray, float | None]:
    """``read_frame`` and the file's full scale: the largest DN its integer type can hold
    (255 for 8-bit, 65535 for 16-bit files), None for floating-point files."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: image file not found")
    check_regular(path, "PNG, TIFF or JPEG image")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise InputError(f"{path}: not a readable image (PNG, TIFF or JPEG expected)")
    full = float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else None
    return to_grey(img, channel, path), full


def to_grey(img: np.ndarray, channel: str = "luma", source="image") -> np.ndarray:
    """An OpenCV image (grey or BGR(A)) as float64 DN, 2-D: colour -> luma or one channel."""
    img = img.astype(np.float64)
    if img.ndim == 3:
        if channel not in CHANNELS:
            raise InputError(f"{source}: channel {channel!r} is not one of {', '.join(CHANNELS)}")
        b, g, r = img[..., 0], img[..., 1], img[..., 2]  # OpenCV stores BGR(A)
        img = {"luma": LUMA[0] * r + LUMA[1] * g + LUMA[2] * b, "r": r, "g": g, "b": b}[channel]
    return img


def write_image(path, img: np.ndarray) -> None:
    """Write an integer image (uint8/uint16) atomically, format from the extension."""
    path = Path(path)
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(path.suffix or ".png", img)
        if not ok:
            raise InputError(f"{path}: cannot encode an image with this extension")
        tmp.write_bytes(buf.tobytes())

