"""`dfdcal depth` as a library call: files in, a depth result out.

Loads the table (dfdcal.depth.runtime.load_table), reads and linearizes both frames
(dfdcal.io.images, dfdcal.io.response), runs the table runtime or the inverse-filtering
baseline, and returns the result (the CLI writes the maps; dfdcal.plots.depth the preview).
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


def run_depth(table_path, image1_path, image2_path, method: str | None = None, window=None,
              response: str = "linear", black_level: float = 0.0, white=None,
              progress=None) -> DepthRun:
    """Depth map from two frames. Errors (bad table, sizes, window) raise InputError.

    ``method`` is one of DEPTH_METHODS (default: the runtime's DEFAULT_COST_METHOD);
    ``progress(done, total, what)`` is called as tiles (or rows of windows) finish.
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
    dn1, dn2 = read_frame(image1_path), read_frame(image2_path)
    if dn1.shape != dn2.shape:
        raise InputError(f"{image1_path} is {dn1.shape[1]}x{dn1.shape[0]} but {image2_path} is "
                         f"{dn2.shape[1]}x{dn2.shape[0]} pixels: the two frames must have the same size")
    wl = white if white is not None else white_level(dn1, dn2)
    i1 = linearize(dn1, response, black_level, wl)
    i2 = linearize(dn2, response, black_level, wl)
    notes = []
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
