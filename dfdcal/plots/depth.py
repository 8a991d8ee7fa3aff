"""Plots of a depth map: the colour-mapped preview of `dfdcal depth --preview` and the demo."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dfdcal.io.atomic import atomic_path

#: Grey level of pixels without a depth estimate (NaN), distinct from every colour of the map.
NO_ESTIMATE_GREY = "0.6"


def write_preview(path, depth: np.ndarray, title: str = "") -> None:
    """Colour-mapped depth (grey = no estimate) with a colour bar in metres, PNG, atomic."""
    path = Path(path)
    h, w = depth.shape
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * h / w + 0.6), dpi=100)
    cmap = plt.get_cmap("viridis_r").with_extremes(bad=NO_ESTIMATE_GREY)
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
