"""`dfdcal depth` as a library call: files in, a depth result out.

Loads the table (dfdcal.depth.runtime.load_table), reads and linearizes both frames
(dfdcal.io.images, dfdcal.io.response), runs the table runtime or the inverse-filtering
baseline, and returns the result (the CLI writes the maps; dfdcal.plots.depth the preview).

A table of format 1.1 carries the settings of its calibration captures (/capture:
response, black and white level, channel, image size): the frames are read and linearized
with them unless told otherwise (with a warning when told a different value), and frames
of another size are refused, since the table's PSFs were measured at that resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dfdcal.depth import runtime
from dfdcal.errors import InputError

#: The `dfdcal depth --method` choices: the runtime's cost criteria (table search, eq. 72
#: and blur equalization) and the paper's inverse-filtering baseline (eq. 41-62).
DEPTH_METHODS = (*runtime.COST_METHODS, "inverse-filter")


@dataclass(frozen=True)
class DepthRun:
    result: object            # dfdcal.depth.runtime.DepthResult
    table: object             # dfdcal.depth.runtime.Table
    warnings: tuple[str, ...]


def white_level(*images) -> float:
    """255 for 8-bit data (every value <= 255), else 65535."""
    return 255.0 if max(float(np.max(i)) for i in images) <= 255 else 65535.0


#: Linearization defaults for a table without /capture (format 1.0): linear response,
#: no black level, white level from the data (``white_level``).
_DEFAULTS = {"response": "linear", "black_level": 0.0, "white_level": None}


def _linearization(table, given: dict, notes: list) -> dict:
    """response, black_level, white_level: the ones ``given`` (not None), else the table's
    /capture, else _DEFAULTS; a note for every given value the table contradicts."""
    cap = table.capture or {}
    out = {}
    for key, default in _DEFAULTS.items():
        value, stored = given[key], cap.get(key)
        if value is not None and stored is not None and value != stored:
            notes.append(f"--{key.replace('_', '-')} {value} differs from {stored}, the setting "
                         f"of the calibration captures ({table.path} /capture); using {value}")
        out[key] = value if value is not None else stored if stored is not None else default
    return out


def _check_size(table, dn, image_path, allow: bool, notes: list) -> None:
    """InputError (a note with ``allow``) when the frames are not the calibration's size."""
    cap = table.capture or {}
    if "image_width_px" not in cap:
        return
    want = (int(cap["image_width_px"]), int(cap["image_height_px"]))
    if (dn.shape[1], dn.shape[0]) != want:
        msg = (f"{image_path} is {dn.shape[1]}x{dn.shape[0]} pixels but the table was "
               f"calibrated at {want[0]}x{want[1]} ({table.path} /capture)")
        if not allow:
            raise InputError(f"{msg}; pass frames of that size, or --allow-size-mismatch")
        notes.append(msg)


def run_depth(table_path, image1_path, image2_path, method: str | None = None, window=None,
              response: str | None = None, black_level: float | None = None, white=None,
              progress=None, allow_size_mismatch: bool = False) -> DepthRun:
    """Depth map from two frames. Errors (bad table, sizes, window) raise InputError.

    ``method`` is one of DEPTH_METHODS (default: the runtime's DEFAULT_COST_METHOD);
    ``response``, ``black_level``, ``white`` (white level) default to the table's /capture
    settings (module docstring); ``allow_size_mismatch`` turns the size check into a
    warning. ``progress(done, total, what)`` is called as tiles (or rows of windows) finish.
    """
    from dfdcal.io.images import read_frame
    from dfdcal.io.response import linearize

    method = method or runtime.DEFAULT_COST_METHOD
    if method not in DEPTH_METHODS:
        raise InputError(f"--method {method!r} is not one of {', '.join(DEPTH_METHODS)}")
    try:
        table = runtime.load_table(table_path)
    except runtime.TableError as e:
        raise InputError(str(e)) from None
    notes = []
    lin = _linearization(table, {"response": response, "black_level": black_level,
                                 "white_level": white}, notes)
    channel = (table.capture or {}).get("channel") or "luma"
    dn1, dn2 = read_frame(image1_path, channel), read_frame(image2_path, channel)
    if dn1.shape != dn2.shape:
        raise InputError(f"{image1_path} is {dn1.shape[1]}x{dn1.shape[0]} but {image2_path} is "
                         f"{dn2.shape[1]}x{dn2.shape[0]} pixels: the two frames must have the same size")
    _check_size(table, dn1, image1_path, allow_size_mismatch, notes)
    wl = lin["white_level"] if lin["white_level"] is not None else white_level(dn1, dn2)
    i1 = linearize(dn1, lin["response"], lin["black_level"], wl)
    i2 = linearize(dn2, lin["response"], lin["black_level"], wl)
    msg = runtime.brightness_warning(table, i1, i2)
    if msg:
        notes.append(f"{image1_path}, {image2_path}: {msg}")
    try:
        if method == "inverse-filter":
            from dfdcal.depth.baselines import inverse_filter_depth
            res = inverse_filter_depth(table, i1, i2, window=window or 64, progress=progress)
        else:
            res = runtime.estimate_depth(table, i1, i2, window=window, method=method,
                                         progress=progress)
    except ValueError as e:
        raise InputError(f"{table_path} with {image1_path}: {e}") from None
    return DepthRun(res, table, tuple(notes))
