"""ESF, LSF and MTF of every measured edge as CSV (`dfdcal measure --csv DIR`), for
spreadsheets and other MTF tools.

One file per edge, ``<capture>_edge<k>.csv``, each written atomically::

    # dfdcal <version> edge measurement (docs/measurements-format.md)
    # capture: d0.9000_f2      <- '#' lines: the capture and the edge's attributes
    # ...
    x_px [px],esf [1],lsf [1/px],lsf_sigma [1/px],freq [cycles/px],freq [lp/mm],mtf [1]
    -12.875,0.0003,...

The first four columns sample the edge normal (0 at the fitted edge, positive towards the
light side, 1/4 px apart), the last three the MTF frequency grid; the shorter set of
columns is left empty in the rows beyond its length. lp/mm = (cycles/px) / (pixel pitch
in mm). An edge that could not be measured has its header (with the reason) and no rows.
"""

from __future__ import annotations

import csv
import json

import numpy as np

from dfdcal import __version__
from dfdcal.io.atomic import atomic_path, output_dir
from dfdcal.io.measurements import CaptureMeasurement, EdgeMeasurement, MeasurementSet

COLUMNS = ("x_px [px]", "esf [1]", "lsf [1/px]", "lsf_sigma [1/px]", "freq [cycles/px]",
           "freq [lp/mm]", "mtf [1]")
#: Significant digits written: finer than any measured value is known (float64 round-trips
#: to 1e-12 relative), fixed so that the same measurement gives the same file.
DIGITS = 12


def _num(v) -> str:
    return "" if v is None else f"{float(v):.{DIGITS}g}"


def _header(cap: CaptureMeasurement, k: int, e: EdgeMeasurement) -> list[str]:
    lines = [f"dfdcal {__version__} edge measurement (docs/measurements-format.md)",
             f"capture: {cap.name}", f"distance_m: {cap.distance_m:g}",
             f"f_number: {cap.f_number:g}", f"edge: {k}", f"angle_deg: {e.angle_deg:.6g}",
             f"orientation: {e.orientation}", f"used: {str(bool(e.used)).lower()}",
             f"reject_reason: {e.reject_reason}"]
    for name, value in sorted(e.extra.items()):
        if isinstance(value, (float, int, np.floating, np.integer)) and not isinstance(value, bool):
            lines.append(f"{name}: {_num(value)}")
    return lines


def edge_rows(e: EdgeMeasurement, pixel_pitch_m: float) -> list[list[str]]:
    """The data rows of one edge (strings, the shorter column set padded with '')."""
    per_mm = 1e-3 / pixel_pitch_m
    esf = list(zip(e.x_px, e.esf, e.lsf, e.lsf_sigma))
    mtf = list(zip(e.freq_cy_per_px, e.freq_cy_per_px * per_mm, e.mtf))
    n = max(len(esf), len(mtf))
    pad = lambda rows, i, w: rows[i] if i < len(rows) else (None,) * w  # noqa: E731
    return [[_num(v) for v in (*pad(esf, i, 4), *pad(mtf, i, 3))] for i in range(n)]


def write_edge_csvs(directory, ms: MeasurementSet) -> list:
    """``<capture>_edge<k>.csv`` for every edge of every capture of ``ms`` into
    ``directory`` (created if only its last component is missing); returns the paths."""
    out = output_dir(directory)
    paths = []
    for cap in ms.captures:
        for k, e in enumerate(cap.edges):
            path = out / f"{cap.name}_edge{k}.csv"
            with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
                fh.writelines(f"# {line}\n" for line in _header(cap, k, e))
                fh.write(f"# pixel_pitch_m: {_num(ms.camera.pixel_pitch_m)}\n")
                fh.write(f"# warnings: {e.extra.get('warnings', json.dumps([]))}\n")
                w = csv.writer(fh, lineterminator="\n")
                w.writerow(COLUMNS)
                w.writerows(edge_rows(e, ms.camera.pixel_pitch_m))
            paths.append(path)
    return paths


def read_edge_csv(path) -> tuple[dict, dict]:
    """(header fields, columns as float arrays without their empty tail) of a file written by
    :func:`write_edge_csvs`; the header values are strings."""
    header, rows = {}, []
    with open(path, newline="") as fh:
        for line in fh:
            if line.startswith("# ") and ": " in line:
                key, value = line[2:].rstrip("\n").split(": ", 1)
                header[key] = value
            elif not line.startswith("#"):
                rows.append(line)
    table = list(csv.reader(rows))
    cols = {}
    for j, name in enumerate(table[0]):
        vals = [r[j] for r in table[1:] if r[j] != ""]
        cols[name] = np.array([float(v) for v in vals]) if vals else np.zeros(0)
    return header, cols

