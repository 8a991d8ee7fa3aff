"""`dfdcal depth` as a library call: files in, a depth result and its artifacts out.

Loads the table (dfdcal.depth.runtime.load_table), reads and linearizes both frames
(dfdcal.io.images, dfdcal.io.response), runs the table runtime or the inverse-filtering
baseline, and writes the depth / confidence maps and a colour-mapped preview.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dfdcal.io.atomic import atomic_path
from dfdcal.errors import InputError

METHODS = ("ratio", "equalize", "inverse-filter")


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
    """Depth map from two frames. Errors (bad table, sizes, window) raise InputError."""
    from dfdcal.depth import runtime
    from dfdcal.io.images import read_frame
    from dfdcal.io.response import linearize

    method = method or runtime.DEFAULT_METHOD
    if method not in METHODS:
        raise InputError(f"--method {method!r} is not one of {', '.join(METHODS)}")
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


def write_preview(path, depth: np.ndarray, title: str = "") -> None:
    """Colour-mapped depth (grey = no estimate) with a colour bar in metres, PNG, atomic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    h, w = depth.shape
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * h / w + 0.6), dpi=100)
    cmap = plt.get_cmap("viridis_r").with_extremes(bad="0.6")
    finite = depth[np.isfinite(depth)]
    lo, hi = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
    im = ax.imshow(np.ma.masked_invalid(depth), cmap=cmap, vmin=lo, vmax=hi)
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).set_label("depth [m]")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
