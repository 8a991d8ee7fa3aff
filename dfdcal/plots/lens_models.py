"""Figure of benchmarks/lens_models.py: depth bias against true depth, per lens variant."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from dfdcal.io.atomic import atomic_path


def write_bias_plot(path, curves: dict, title: str = "") -> None:
    """One panel per scene; ``curves[scene][label] = (true depth m, median error mm)``."""
    path = Path(path)
    fig, axes = plt.subplots(1, len(curves), figsize=(5.0 * len(curves), 3.8), dpi=100,
                             squeeze=False)
    for ax, (scene, lines) in zip(axes[0], curves.items()):
        for label, (depth, bias) in lines.items():
            ax.plot(depth, bias, marker="o", ms=3, label=label)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel("true depth [m]")
        ax.set_ylabel("median depth error [mm]")
        ax.set_title(scene, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, ncol=2)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)

