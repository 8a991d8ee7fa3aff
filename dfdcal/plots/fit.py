"""Plots of a `dfdcal fit`: LSFs with the model and its posterior band, blur radius vs
distance with bands for both f-numbers, and the corner plot of the posterior."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dfdcal.fit.run import FitOutput
from dfdcal.io.atomic import output_dir
from dfdcal.optics.families import blur_radius_px

#: Posterior draws behind the LSF bands (and twice as many behind the blur bands).
BAND_DRAWS = 200


def _setting_data(lik, s):
    """Mean of a setting's edges (each centred by its fitted offset) on the first edge's grid,
    and the standard deviation of that mean from the measured lsf_sigma."""
    edges = np.flatnonzero(lik.setting_of_edge == s)
    x = lik.edges.x[edges[0]]
    ys = [np.interp(x, lik.edges.x[e] - lik.shifts[e], lik.edges.y[e]) for e in edges]
    var = [np.interp(x, lik.edges.x[e] - lik.shifts[e], lik.edges.sigma[e] ** 2) for e in edges]
    return x, np.mean(ys, axis=0), edges, np.sqrt(np.sum(var, axis=0)) / len(edges)


def _grid_row(lik, L, s):
    """Model LSF of setting s (its first group) from a model_grid row: (x, lsf)."""
    g = int(np.flatnonzero(lik.g_setting == s)[0])
    n = int(lik.s_n[s])
    x = (np.arange(n) - n // 2) * lik.h
    return x, L[..., lik.g_offset[g]:lik.g_offset[g] + n]


def _draws(out: FitOutput, m=BAND_DRAWS):
    """``m`` posterior samples (seeded, without replacement), or None without a posterior."""
    if out.posterior is None or len(out.record.samples) == 0:
        return None
    rng = np.random.default_rng(0)
    idx = rng.choice(len(out.record.samples), size=min(m, len(out.record.samples)), replace=False)
    return out.record.samples[idx]


def plot_lsfs(out: FitOutput, path):
    """Per setting the mean measured LSF, the MAP model and its 95 % posterior bands."""
    lik = out.likelihood
    n_s = len(lik.s_distance)
    cols = min(6, n_s)
    rows = math.ceil(n_s / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.1 * rows), squeeze=False)
    L_map = lik.model_grid(out.map.theta)[0]
    draws = _draws(out)
    L_post = lik.model_grid(draws) if draws is not None else None
    R = lik.radii(out.map.theta[None])[0]
    noise = out.record.noise_scale
    for s, ax in zip(range(n_s), axes.ravel()):
        x, y, edges, sd = _setting_data(lik, s)
        ax.plot(x, y, ".", ms=2, color="0.3", label=f"data (mean of {len(edges)})")
        xm, m = _grid_row(lik, L_map, s)
        if L_post is not None:
            # posterior predictive of the plotted mean: model draws plus its noise (s x sd)
            _, band = _grid_row(lik, L_post, s)
            rng = np.random.default_rng(s)
            sd_m = noise * np.interp(xm, x, sd)
            pred = band + sd_m * rng.normal(size=band.shape)
            lo, hi = np.percentile(pred, [2.5, 97.5], axis=0)
            ax.fill_between(xm, lo, hi, color="tab:orange", alpha=0.35, lw=0,
                            label="95 % posterior predictive")
            lo, hi = np.percentile(band, [2.5, 97.5], axis=0)
            ax.fill_between(xm, lo, hi, color="tab:red", alpha=0.5, lw=0, label="95 % model band")
        ax.plot(xm, m, color="tab:red", lw=1, label=f"{lik.family.name} MAP")
        f = lik.edges.camera.f_numbers[lik.s_f_index[s]]
        ax.set_title(f"{lik.s_distance[s]:.3f} m, f/{f:g}, R={abs(R[s]):.1f} px", fontsize=8)
        ax.set_xlim(-(2 * abs(R[s]) + 4), 2 * abs(R[s]) + 4)
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[n_s:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=5)
    fig.supxlabel("x along the edge normal [px]", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_blur(out: FitOutput, path):
    """Blur radius vs distance (eq. 7) with 68 / 95 % bands; points: pillbox-equivalent radius
    2 sqrt(var - 1/12) of each setting's mean measured LSF (independent of the family)."""
    lik = out.likelihood
    cam = lik.edges.camera
    d = np.linspace(lik.s_distance.min() * 0.98, lik.s_distance.max() * 1.02, 200)
    fig, ax = plt.subplots(figsize=(6, 4))
    draws = _draws(out, 2 * BAND_DRAWS)
    for i, color in ((0, "tab:blue"), (1, "tab:green")):
        f_map = out.map.theta[2 + i]
        ax.plot(d, np.abs(blur_radius_px(out.map.theta[0], out.map.theta[1], f_map, d,
                                         cam.pixel_pitch_m)), color=color,
                label=f"f/{cam.f_numbers[i]:g} (effective {f_map:.3g}) MAP")
        if draws is not None:
            r = np.abs(blur_radius_px(draws[:, :1], draws[:, 1:2], draws[:, 2 + i:3 + i], d,
                                      cam.pixel_pitch_m))
            for q, alpha in (((2.5, 97.5), 0.2), ((16, 84), 0.4)):
                lo, hi = np.percentile(r, q, axis=0)
                ax.fill_between(d, lo, hi, color=color, alpha=alpha, lw=0)
        for s in np.flatnonzero(lik.s_f_index == i):
            x, y, _, _ = _setting_data(lik, s)
            dx = np.gradient(x)
            mean = np.sum(x * y * dx) / np.sum(y * dx)
            var = np.sum((x - mean) ** 2 * y * dx) / np.sum(y * dx)
            ax.plot(lik.s_distance[s], 2 * math.sqrt(max(var - 1 / 12, 0)), "o", color=color, ms=3)
    ax.set_xlabel("object distance D_o [m]")
    ax.set_ylabel("|blur radius| [px]")
    ax.set_title("blur radius, eq. (7); bands 68 / 95 %; dots: 2 sqrt(var - 1/12) of the LSFs",
                 fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_corner(out: FitOutput, path):
    """Corner plot of the posterior samples (Foreman-Mackey 2016, `corner`) with the MAP."""
    import corner

    rec = out.record
    data = np.column_stack([rec.samples, rec.sample_noise_scale])
    labels = list(rec.param_names) + ["noise_scale"]
    fig = corner.corner(data, labels=labels, truths=list(rec.map_theta) + [rec.noise_scale],
                        quantiles=(0.16, 0.5, 0.84), label_kwargs={"fontsize": 7})
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_plots(out: FitOutput, directory) -> list[Path]:
    """All fit plots into ``directory``; returns the paths written."""
    directory = output_dir(directory)
    paths = [directory / "lsf_fits.png", directory / "blur_vs_distance.png"]
    plot_lsfs(out, paths[0])
    plot_blur(out, paths[1])
    if out.posterior is not None and len(out.record.samples) > len(out.record.param_names) + 1:
        paths.append(directory / "corner.png")
        plot_corner(out, paths[-1])
    return paths
