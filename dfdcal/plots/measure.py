"""Plots of a `dfdcal measure`: per capture, the image with its numbered edges and the
ESF, LSF and MTF of every edge (rejected edges faint)."""

from __future__ import annotations


from matplotlib.figure import Figure

from dfdcal.io.atomic import atomic_path, output_dir
from dfdcal.measure.capture import MeasureResult


def plot_captures(plots_dir, result: MeasureResult) -> None:
    """<plots_dir>/<capture>.png for every capture of ``result`` measured with
    ``keep_images=True`` (see :func:`dfdcal.measure.capture.measure_manifest`)."""
    for cm in result.measurements.captures:
        plot_capture(plots_dir, cm.name, result.images[cm.name], cm)


def plot_capture(plots_dir, name, img, cm) -> None:
    """<plots_dir>/<name>.png: the capture ``img`` with its edges numbered (green used, red
    rejected), and the ESF, LSF and MTF of every edge of ``cm`` (a CaptureMeasurement)."""
    fig = Figure(figsize=(11, 8))
    ax = fig.add_subplot(2, 2, 1)
    ax.imshow(img, cmap="gray")
    ax.set_title(f"{name}: {cm.distance_m:g} m, f/{cm.f_number:g}")
    for k, e in enumerate(cm.edges):
        ax.text(*e.center_xy_px, str(k), color="lime" if e.used else "red", fontsize=9,
                ha="center", va="center")
    axes = [fig.add_subplot(2, 2, i) for i in (2, 3, 4)]
    for k, e in enumerate(cm.edges):
        if not e.x_px.size:
            continue
        style = dict(lw=0.8, alpha=1.0 if e.used else 0.3, label=f"{k}{'' if e.used else ' (rej)'}")
        axes[0].plot(e.x_px, e.esf, **style)
        axes[1].plot(e.x_px, e.lsf, **style)
        axes[2].plot(e.freq_cy_per_px, e.mtf, **style)
    for a, t, xl in zip(axes, ("ESF", "LSF (unit area)", "MTF"),
                        ("px from edge", "px from edge", "cycles/pixel")):
        a.set_title(t)
        a.set_xlabel(xl)
        a.grid(alpha=0.3)
    axes[2].set_xlim(0, 0.5)
    axes[2].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    out = output_dir(plots_dir) / f"{name}.png"
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)

