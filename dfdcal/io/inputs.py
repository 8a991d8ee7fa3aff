"""Input files other than HDF5 (manifests, chart specs, frames): only regular files are
opened (a FIFO blocks the reader, a device never ends), text of a bounded size."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from dfdcal.errors import InputError

#: Largest manifest or chart spec read (a 1000-capture manifest is ~200 KiB).
MAX_TEXT_BYTES = 16 << 20


def check_regular(path, what: str) -> None:
    """InputError when ``path`` exists but is not a regular file (missing files are left to
    the caller's own message)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as e:
        raise InputError(f"{path}: cannot be read ({e.strerror}); pass a {what}") from None
    if not stat.S_ISREG(mode):
        raise InputError(f"{path}: is not a regular file (a folder, FIFO or device); pass a {what}")


def read_text(path, what: str) -> str:
    """The UTF-8 text of a regular file of at most ``MAX_TEXT_BYTES``; FileNotFoundError
    when it does not exist, InputError naming the file for anything else."""
    path = Path(path)
    check_regular(path, what)
    if path.exists() and path.stat().st_size > MAX_TEXT_BYTES:
        raise InputError(f"{path}: {path.stat().st_size} bytes, more than a {what} can be "
                         f"({MAX_TEXT_BYTES >> 20} MiB)")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not UTF-8 text (byte {e.start}); pass a {what}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder; pass a {what}") from None
