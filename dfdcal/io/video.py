"""Pairs of frames from two videos (OpenCV VideoCapture), read one frame at a time."""

from __future__ import annotations

from pathlib import Path

import cv2

from dfdcal.errors import InputError

#: Digits of the frame number in the per-frame output names (frame_000123).
FRAME_DIGITS = 6


def _open(path) -> cv2.VideoCapture:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: video file not found")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise InputError(f"{path}: not a video OpenCV can read (try .avi/.mp4/.mkv)")
    return cap


def frame_count(path) -> int | None:
    """The container's frame count (None when it does not say)."""
    cap = _open(path)
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return n if n > 0 else None


def paired_frame_count(path1, path2) -> int | None:
    """Frames of two videos that are used together; InputError when the counts differ."""
    n1, n2 = frame_count(path1), frame_count(path2)
    if n1 is not None and n2 is not None and n1 != n2:
        raise InputError(f"{path1} has {n1} frames but {path2} has {n2}: the two videos must be "
                         "recorded together, frame by frame (trim them to the same frames)")
    return n1 if n1 is not None else n2


def frame_pairs(path1, path2):
    """Yield (frame number, image 1, image 2) as decoded (OpenCV BGR or grey, in DN), until
    either video ends; they are linearized like image files by
    :func:`dfdcal.io.images.linear_frame` (the response undone per channel before the
    channels are combined)."""
    caps = _open(path1), _open(path2)
    try:
        number = 0
        while True:
            frames = [cap.read() for cap in caps]
            if not all(ok for ok, _ in frames):
                return
            yield number, *(f for _, f in frames)
            number += 1
    finally:
        for cap in caps:
            cap.release()


def frame_name(number: int) -> str:
    return f"frame_{number:0{FRAME_DIGITS}d}"
