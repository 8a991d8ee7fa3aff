"""`dfdcal report DIR`: one self-contained HTML page of a calibration folder.

The folder holds ``measurements.h5`` (required) and, when present, fits (``psf*.h5``),
tables (``table*.h5``) and depth maps (``**/depth*.tiff`` with a ``depth_true.tiff``
beside them for the check) -- the layout `dfdcal demo` writes. The page has one section
per input found: the captures (their figures, and an annotated overlay per capture whose
frames are still readable), per fit the model comparison, the LSF fits and blur radius vs
distance with their posterior bands, per table its summary and kernel montage, and the
depth check. Every figure is drawn by the existing functions of :mod:`dfdcal.plots`
(measure, fit, table, depth) and embedded as a base64 PNG: the page references no other
file and shows the same in any browser, offline.
"""

from __future__ import annotations

import base64
import html
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dfdcal import __version__
from dfdcal.errors import InputError
from dfdcal.io import raw as raw_io
from dfdcal.io.atomic import atomic_path
from dfdcal.io.depthmaps import read_map
from dfdcal.io.measurements import MeasurementSet, read_measurements
from dfdcal.io.psffile import read_psf_file
from dfdcal.io.table import read_table
from dfdcal.measure.capture import load_capture
from dfdcal.measure.sharpness import FIGURES
from dfdcal.plots import depth as depth_plots
from dfdcal.plots import fit as fit_plots
from dfdcal.plots import measure as measure_plots
from dfdcal.plots import table as table_plots
from dfdcal.progress import Progress, report

#: The page's file name inside the folder (default of `dfdcal report`).
REPORT_NAME = "report.html"
#: Overlay thumbnails are drawn at this fraction of the frame size (a page of 20-odd
#: captures stays a few MB; the full-size overlays come from `measure --overlays`).
THUMBNAIL_SCALE = 0.5
#: The true depth map a depth map is checked against, looked for in the map's folder.
TRUTH_NAME = "depth_true.tiff"
#: The scores `dfdcal demo` writes (shown in the depth check when present).
RESULTS_NAME = "results.txt"
STYLE = ("body{font-family:sans-serif;margin:2em;max-width:1400px}"
         "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #bbb;"
         "padding:2px 6px;text-align:right}th{background:#eee}img{max-width:100%}"
         ".grid{display:flex;flex-wrap:wrap;gap:8px}.grid figure{margin:0}"
         "figcaption{font-size:80%}.note{color:#a00}pre{background:#f6f6f6;padding:6px}")


@dataclass
class Section:
    title: str
    body: list[str] = field(default_factory=list)     # HTML fragments


@dataclass
class ReportPage:
    """The page: its sections in order; ``html()`` is the whole document."""

    title: str
    sections: list[Section] = field(default_factory=list)
    path: Path | None = None          # where write_report put it

    def html(self) -> str:
        toc = "".join(f'<li><a href="#s{i}">{html.escape(s.title)}</a></li>'
                      for i, s in enumerate(self.sections))
        body = "".join(f'<h2 id="s{i}">{html.escape(s.title)}</h2>' + "".join(s.body)
                       for i, s in enumerate(self.sections))
        return (f'<!DOCTYPE html><html><head><meta charset="utf-8"><title>{html.escape(self.title)}'
                f'</title><style>{STYLE}</style></head><body><h1>{html.escape(self.title)}</h1>'
                f"<p>dfdcal {__version__}</p><ul>{toc}</ul>{body}</body></html>\n")


def _png(draw) -> str:
    """``draw(path)`` writes a PNG; returns it as an embedded <img>."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "figure.png"
        draw(path)
        data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img src="data:image/png;base64,{data}">'


def _table(header, rows) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    tr = "".join("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in r) + "</tr>"
                 for r in rows)
    return f"<table><tr>{th}</tr>{tr}</table>"


def _fmt(v, digits=4) -> str:
    return f"{v:.{digits}g}" if isinstance(v, (float, np.floating)) else str(v)


def _note(text) -> str:
    return f'<p class="note">{html.escape(text)}</p>'


def _median_figures(cap, pitch) -> dict:
    used = [measure_plots.edge_figures(e, pitch) for e in cap.edges if e.used]
    return {k: float(np.median([g[k] for g in used])) if used else float("nan") for k in FIGURES}


def _overlay(ms: MeasurementSet, cap, directory: Path):
    """(embedded overlay thumbnail of ``cap``, None), or (None, why not): its frames found as
    recorded or relative to ``directory``, read again with the file's settings (RAW files
    with their own levels, as `dfdcal measure` read them)."""
    if not cap.images:
        return None, "no frame files recorded"
    files = [Path(p) if Path(p).exists() else directory / p for p in cap.images]
    raw = any(raw_io.is_raw(f) for f in files)
    levels = (None, None) if raw else (ms.black_level, ms.white_level)
    try:
        img = load_capture(files, ms.response, *levels, ms.channel or "luma").mean
    except InputError as e:
        return None, str(e)
    return _png(lambda p: measure_plots.plot_overlay(p, img, cap, ms.camera.pixel_pitch_m,
                                                     scale=THUMBNAIL_SCALE)), None


def _captures(ms: MeasurementSet, directory: Path, progress) -> Section:
    """Per capture its figures (medians over used edges) and an overlay thumbnail drawn
    from its frames (read again with the file's settings), when they can still be read."""
    pitch = ms.camera.pixel_pitch_m
    cam = ms.camera
    sec = Section("Captures")
    sec.body.append(f"<p>chart {html.escape(ms.chart_id or '(ROI mode)')}; camera "
                    f"{cam.focal_length_m * 1e3:g} mm, focus {cam.focus_distance_m:g} m, pixel "
                    f"{pitch * 1e6:g} um, f-numbers {', '.join(f'f/{f:g}' for f in cam.f_numbers)}"
                    f"; response {html.escape(ms.response)}, channel {html.escape(ms.channel or '?')}"
                    "</p>")
    rows = []
    for cap in ms.captures:
        g = _median_figures(cap, pitch)
        rows.append([cap.name, f"{cap.distance_m:.4f}", f"{cap.f_number:g}",
                     sum(e.used for e in cap.edges), sum(not e.used for e in cap.edges),
                     *(_fmt(g[k]) for k in FIGURES)])
    sec.body.append(_table(["capture", "D [m]", "f", "used", "rejected",
                            *(f"{k} [{u}]" for k, u in FIGURES.items())], rows))
    sec.body.append("<p>medians over the used edges; MTF50P: 50 % of the MTF peak (ISO 12233, "
                    "Burns 2000)</p>")
    thumbs, missing = [], []
    report(progress, 0, len(ms.captures))
    for i, cap in enumerate(ms.captures, 1):
        fig, why = _overlay(ms, cap, directory)
        if fig is None:
            missing.append(f"{cap.name}: {why}")
        else:
            thumbs.append(f"<figure>{fig}<figcaption>{html.escape(cap.name)}</figcaption></figure>")
        report(progress, i, len(ms.captures), cap.name)
    if thumbs:
        sec.body.append(f'<div class="grid">{"".join(thumbs)}</div>')
    sec.body += [_note(f"no overlay: {m}") for m in missing]
    return sec


def _fit(ms: MeasurementSet, psf, source: str) -> Section:
    """Model comparison, and for a parametric fit its LSF fits and blur vs distance."""
    from dfdcal.fit.replay import replay_fit

    path = psf.path
    sec = Section(f"Fit {path.name}: {psf.family} ({psf.chosen_by or 'user'})")
    sec.body.append("<h3>Model comparison</h3>")
    keys = [k for k in ("n_params", "log_likelihood", "bic", "delta_bic", "waic")
            if psf.comparison and k in psf.comparison[0]]
    sec.body.append(_table(["family", *keys], [[r["family"], *(_fmt(r[k], 6) for k in keys)]
                                               for r in psf.comparison]))
    sec.body.append(_table(["parameter", "MAP"], [[n, _fmt(float(v), 6)] for n, v in
                                                 zip(psf.param_names, psf.map_theta)]))
    sec.body += [_note(f"warning: {w}") for w in psf.warnings]
    try:
        out = replay_fit(ms, psf, source)
    except InputError as e:
        sec.body.append(_note(f"no LSF or blur plots: {e}"))
        return sec
    sec.body.append("<h3>LSF fits (mean measured LSF per setting, MAP, 95 % bands)</h3>")
    sec.body.append(_png(lambda p: fit_plots.plot_lsfs(out, p)))
    sec.body.append("<h3>Blur radius vs distance (eq. 7), posterior bands 68 / 95 %</h3>")
    sec.body.append(_png(lambda p: fit_plots.plot_blur(out, p)))
    return sec


def _table_section(table, path: Path) -> Section:
    from dfdcal.table.summary import summarize

    sec = Section(f"Table {path.name}")
    sec.body.append(f"<pre>{html.escape(summarize(table))}</pre>")
    sec.body.append(_png(lambda p: table_plots.plot_montage(table, p)))
    return sec


def _depth(directory: Path, maps: dict, tables: dict) -> Section:
    """Every depth map of the folder (``maps``: path -> (depth, metadata, truth or None))
    with its preview; checked against the true depth beside it (rms error in % of the range
    of the table that made it, or of the true depth's span; and in % of distance,
    dfdcal.depth.evaluate)."""
    from dfdcal.depth.evaluate import depth_error

    sec = Section("Depth check")
    rows, figs = [], []
    for path, (depth, meta, truth) in maps.items():
        title = str(path.relative_to(directory))
        if depth.ndim == 3:              # a stack (`dfdcal depth --video`): its first frame
            title += f" (frame 0 of {len(depth)})"
            depth = depth[0]
        err = ("", "", "")
        if truth is not None and truth.shape == depth.shape:
            near, far = tables.get(meta.get("table_id"), (np.nanmin(truth), np.nanmax(truth)))
            e = depth_error(depth, truth, near, far)
            err = (f"{e.rms_range_pct:.2f}", f"{e.rms_distance_pct:.2f}", f"{e.coverage:.1%}")
        rows.append([title, *err])
        figs.append(f"<figure>{_png(lambda p, d=depth, t=title: depth_plots.write_preview(p, d, t))}"
                    f"<figcaption>{html.escape(title)}</figcaption></figure>")
    sec.body.append("<p>rms error against the true depth over every pixel with an estimate "
                    "(dfdcal.depth.evaluate; a results.txt beside scores the paper's chosen "
                    "points)</p>")
    sec.body.append(_table(["depth map", "rms error [% range]", "rms error [% distance]",
                            "coverage"], rows))
    results = directory / RESULTS_NAME
    if results.is_file():
        sec.body.append(f"<h3>{RESULTS_NAME}</h3><pre>{html.escape(results.read_text())}</pre>")
    sec.body.append(f'<div class="grid">{"".join(figs)}</div>')
    return sec


def _read_map(path: Path):
    try:
        return read_map(path)
    except Exception as e:  # noqa: BLE001 - tifffile raises many types for a damaged file
        raise InputError(f"{path}: cannot read the depth map ({type(e).__name__}: {e}); "
                         "remove it or write it again with `dfdcal depth`") from None


def build_report(directory, progress: Progress | None = None) -> ReportPage:
    """The page of the calibration folder ``directory`` (see the module docstring).
    InputError (one line) when the folder or its measurements.h5 is missing, or any input
    file found is unreadable. ``progress`` gets the captures as their overlays are drawn."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"{directory}: not a folder; pass the calibration folder (the one "
                         "holding measurements.h5)")
    mpath = directory / "measurements.h5"
    if not mpath.is_file():
        raise InputError(f"{directory}: no measurements.h5; run `dfdcal measure MANIFEST -o "
                         f"{mpath}` first")
    # every input read (and refused) before any drawing
    ms = read_measurements(mpath)
    psfs = [read_psf_file(p) for p in sorted(directory.glob("psf*.h5"))]
    tables = {p: read_table(p) for p in sorted(directory.glob("table*.h5"))}
    maps = {}
    for p in sorted(p for p in directory.rglob("depth*.tiff") if p.name != TRUTH_NAME):
        truth = p.parent / TRUTH_NAME
        maps[p] = (*_read_map(p), _read_map(truth)[0] if truth.is_file() else None)
    page = ReportPage(f"dfdcal calibration report: {directory.resolve().name}")
    page.sections.append(_captures(ms, directory, progress))
    page.sections += [_fit(ms, psf, str(mpath)) for psf in psfs]
    page.sections += [_table_section(t, p) for p, t in tables.items()]
    if maps:
        ranges = {t.table_id: (float(t.depth_m[0]), float(t.depth_m[-1]))
                  for t in tables.values()}
        page.sections.append(_depth(directory, maps, ranges))
    return page


def write_report(directory, output=None, progress: Progress | None = None) -> ReportPage:
    """Build the page of ``directory`` and write it (atomically) to ``output``, by default
    ``directory/report.html``; returns the page with ``path`` set."""
    page = build_report(directory, progress)
    page.path = Path(output) if output is not None else Path(directory) / REPORT_NAME
    with atomic_path(page.path) as tmp:
        Path(tmp).write_text(page.html(), encoding="utf-8")
    return page
