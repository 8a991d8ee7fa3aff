"""Plots of a depth map: the matplotlib figure with a colour bar (`dfdcal depth --preview`,
the demo) and the pixel-aligned colour image (`--colour`), one colour scale for both."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dfdcal.io.atomic import atomic_path

#: Grey level of pixels without a depth estimate (NaN), distinct from every colour of the map.
NO_ESTIMATE_GREY = "0.6"
#: Near = bright yellow, far = dark blue (reversed viridis: perceptually uniform, grey-safe).
DEPTH_CMAP = "viridis_r"


def _cmap():
    return plt.get_cmap(DEPTH_CMAP).with_extremes(bad=NO_ESTIMATE_GREY)


def _limits(depth: np.ndarray, limits) -> tuple[float, float]:
    if limits is not None:
        return float(limits[0]), float(limits[1])
    finite = depth[np.isfinite(depth)]
    return (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)


def write_preview(path, depth: np.ndarray, title: str = "", limits=None) -> None:
    """Colour-mapped depth (grey = no estimate) with a colour bar in metres, PNG, atomic.
    ``limits`` (near, far) in metres fixes the colour scale (default: the map's range)."""
    path = Path(path)
    h, w = depth.shape
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * h / w + 0.6), dpi=100)
    lo, hi = _limits(depth, limits)
    im = ax.imshow(np.ma.masked_invalid(depth), cmap=_cmap(), vmin=lo, vmax=hi)
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).set_label("depth [m]")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def colour_image(depth: np.ndarray, limits=None) -> np.ndarray:
    """uint8 RGB [H, W, 3], one pixel per depth pixel: the preview's colour map over
    ``limits`` (near, far) metres, no-estimate grey."""
    lo, hi = _limits(depth, limits)
    norm = plt.Normalize(lo, hi, clip=True)
    rgba = _cmap()(norm(np.ma.masked_invalid(depth)), bytes=True)
    return np.ascontiguousarray(rgba[..., :3])


def write_colour_png(path, depth: np.ndarray, limits=None) -> None:
    """``colour_image`` as an 8-bit RGB PNG of exactly the map's size (no axes), atomic."""
    from dfdcal.io.images import write_image

    write_image(path, np.ascontiguousarray(colour_image(depth, limits)[..., ::-1]))  # BGR
