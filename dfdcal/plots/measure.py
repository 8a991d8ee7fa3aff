"""Plots of a `dfdcal measure`: per capture, the image with its numbered edges and the
ESF, LSF and MTF of every edge (rejected edges faint); and the annotated overlay of a
capture (analysed regions, fitted edges, MTF50 per edge, rejected edges with their reason)."""

from __future__ import annotations

import textwrap

import numpy as np
from matplotlib.figure import Figure

from dfdcal.io.atomic import atomic_path, output_dir
from dfdcal.measure.capture import MeasureResult
from dfdcal.measure.sharpness import sharpness_figures

#: Colours of the overlay: used edges, rejected edges, fitted edge lines.
USED_COLOUR, REJECTED_COLOUR, LINE_COLOUR = "#00e5ff", "#ff3030", "#39ff14"
#: Display gamma of the linear frame under the overlay (sRGB-like, so dark plateaus show).
DISPLAY_GAMMA = 2.2
#: Characters per line of a rejection reason written on the overlay.
REASON_WRAP = 48
#: Overlay text size relative to the image height (points per pixel row at OVERLAY_DPI).
OVERLAY_DPI = 100
TEXT_PT_PER_ROW = 0.018
#: A used edge's label sits this many text heights from its fitted line, on the dark side.
LABEL_OFFSET_LINES = 0.9
LABEL_BOX = {"facecolor": "black", "alpha": 0.55, "lw": 0, "pad": 1.0}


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



def edge_figures(e, pixel_pitch_m) -> dict:
    """The MTF figures of an edge: stored (format 1.2) or computed from its MTF (older files)."""
    if "mtf50p_cy_per_px" in e.extra:
        return e.extra
    return sharpness_figures(e.freq_cy_per_px, e.mtf, pixel_pitch_m)


def _along(normal_deg: float) -> float:
    """Text rotation (degrees counter-clockwise on screen, within +-90 so it reads upright)
    along an edge whose normal is at ``normal_deg`` in image coordinates (y down)."""
    if not np.isfinite(normal_deg):
        return 0.0
    return float((-(normal_deg + 90.0) + 90.0) % 180.0 - 90.0)


def plot_overlay(path, img, cm, pixel_pitch_m=None, scale: float = 1.0) -> None:
    """``path`` (PNG, atomic, the frame's size times ``scale``): the capture ``img``
    (linear, 1 = white level, shown with DISPLAY_GAMMA) with, per edge of ``cm`` (a
    CaptureMeasurement), its analysed region, the fitted edge line and MTF50 in cycles/px
    (and lp/mm with ``pixel_pitch_m``); rejected edges in REJECTED_COLOUR with their reason."""
    h, w = img.shape
    fig = Figure(figsize=(w / OVERLAY_DPI, h / OVERLAY_DPI), dpi=OVERLAY_DPI)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(np.clip(img, 0, 1) ** (1 / DISPLAY_GAMMA), cmap="gray", vmin=0, vmax=1,
              interpolation="nearest")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.axis("off")
    size = max(5.0, TEXT_PT_PER_ROW * h)
    for k, e in enumerate(cm.edges):
        colour = USED_COLOUR if e.used else REJECTED_COLOUR
        roi = e.extra.get("roi_corners_px")           # x0, y0, ..., x3, y3
        if roi is not None:
            ring = np.reshape(roi, (-1, 2))[[0, 1, 2, 3, 0]]
            ax.plot(ring[:, 0], ring[:, 1], color=colour, lw=1.0)
        ends = e.extra.get("edge_ends_xy_px")         # x0, y0, x1, y1
        if ends is not None:
            ends = np.reshape(ends, (-1, 2))
            ax.plot(ends[:, 0], ends[:, 1], color=LINE_COLOUR if e.used else colour, lw=1.2)
        if e.used:
            g = edge_figures(e, pixel_pitch_m)
            text = f"{k}: {g['mtf50_cy_per_px']:.3f} cy/px"
            if np.isfinite(g["mtf50_lp_per_mm"]):
                text += f", {g['mtf50_lp_per_mm']:.1f} lp/mm"
        else:
            text = f"{k}: rejected\n" + textwrap.fill(e.reject_reason, REASON_WRAP)
        at = np.asarray(e.center_xy_px, float)
        if e.used:     # beside the fitted line, on the dark side, so the line stays visible
            normal = np.radians(e.angle_deg)
            at = at - LABEL_OFFSET_LINES * size * OVERLAY_DPI / 72 * np.array(
                [np.cos(normal), np.sin(normal)])
        ax.text(*at, text, color=colour, fontsize=size, ha="center", va="center",
                rotation=_along(e.angle_deg) if e.used else 0.0, rotation_mode="anchor",
                bbox=LABEL_BOX)
    ax.text(0.01, 0.99, "MTF50 per edge", transform=ax.transAxes, color=USED_COLOUR,
            fontsize=size, ha="left", va="top", bbox=LABEL_BOX)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=OVERLAY_DPI * scale)


def plot_overlays(directory, result: MeasureResult) -> list:
    """<directory>/<capture>_overlay.png (:func:`plot_overlay`) for every capture of
    ``result`` measured with ``keep_images=True``; returns the paths."""
    out = output_dir(directory)
    pitch = result.measurements.camera.pixel_pitch_m
    paths = []
    for cm in result.measurements.captures:
        paths.append(out / f"{cm.name}_overlay.png")
        plot_overlay(paths[-1], result.images[cm.name], cm, pitch)
    return paths
