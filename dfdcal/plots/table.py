"""Plot of an h3 table (`dfdcal inspect --plot`): a montage of kernels across the range."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from dfdcal.io.atomic import atomic_path
from dfdcal.io.table import TableData

#: Kernels shown by default: enough to see the change across the range, small enough to read.
MONTAGE_KERNELS = 8


def plot_montage(table: TableData, png_path, n: int = MONTAGE_KERNELS) -> None:
    """PNG montage of ``n`` h3 kernels across the range (diverging colours: negative lobes
    blue), each titled with its depth and eq. (82) residual, with their 1-D profiles below."""
    idx = np.unique(np.linspace(0, len(table.depth_m) - 1, n).round().astype(int))
    fig, ax = plt.subplots(2, len(idx), figsize=(2.0 * len(idx), 4.2), squeeze=False)
    x = np.arange(table.kernel_size) - table.kernel_size // 2
    for j, i in enumerate(idx):
        h = table.h3[i]
        v = np.abs(h).max()
        ax[0, j].imshow(h, cmap="RdBu_r", vmin=-v, vmax=v)
        ax[0, j].set_title(f"{table.depth_m[i]:.4f} m\nres {table.residual[i]:.3f}", fontsize=8)
        ax[0, j].axis("off")
        ax[1, j].plot(x, table.h3_profile[i], lw=1)
        ax[1, j].axhline(0, color="k", lw=0.5)
        ax[1, j].tick_params(labelsize=6)
    fig.suptitle(f"h3 kernels (k = {table.kernel_size}) and 1-D profiles", fontsize=9)
    fig.tight_layout()
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
