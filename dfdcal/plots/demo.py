"""The demo's summary figure: depth across the slanted sheet against the expected depth."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dfdcal.io.atomic import atomic_path


def plot_depth_vs_expected(report, path, label) -> None:
    """Depth across the slanted sheet vs the expected depth (the paper's Figs. 6-8): per
    image column the median estimate and its 10-90 % band, the expected depth dashed.

    ``report`` is a :class:`dfdcal.demo.DemoReport`; ``label(table, method, family)`` names
    each curve as the results table does.
    """
    truth = report.truth["slanted"][0]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100)
    cols = np.arange(truth.size)
    for (scene, tab, method), depth in report.maps.items():
        if scene != "slanted":
            continue
        with warnings.catch_warnings():  # all-NaN columns (outside the windows) are expected
            warnings.simplefilter("ignore", RuntimeWarning)
            q10, q50, q90 = np.nanpercentile(depth, [10, 50, 90], axis=0)
        line, = ax.plot(cols, q50, lw=1.2, label=label(tab, method, report.family))
        ax.fill_between(cols, q10, q90, color=line.get_color(), alpha=0.15, lw=0)
    ax.plot(cols, truth, "k--", lw=1.5, label="expected depth")
    ax.set_xlabel("image column [px] (sheet slants from far at the left to near at the right)")
    ax.set_ylabel("depth [m]")
    ax.set_title("slanted alphabet sheet: median depth per column, 10-90 % band")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
