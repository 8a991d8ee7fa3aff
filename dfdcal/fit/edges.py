"""The data of a fit: every used edge of a measurement set, flattened, and the coverage check.

Each used edge contributes its LSF samples y_j at positions x_j (pixels along the edge
normal) with their measured uncertainty sigma_j (docs/measurements-format.md). The thin-lens
blur law, eq. (7), is affine in 1/D_o per f-number, so the edges must span several distances
for each f-number before a fit can identify the focus distance and both slopes;
:func:`check_coverage` refuses data that cannot, saying what to capture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dfdcal.errors import InputError
from dfdcal.io.measurements import MeasurementSet
from dfdcal.optics.camera import Camera

#: Relative tolerance between a capture's f-number and the camera's: the manifest writes
#: f-numbers to a few digits, and the two f-numbers of a DFD pair differ by far more.
F_NUMBER_MATCH = 0.01
#: Fewest usable LSF samples per edge: below this an edge cannot constrain its own centre
#: offset and a width at the same time.
MIN_EDGE_SAMPLES = 8
#: Distances are compared rounded to this many decimals (1 um): captures at one distance
#: written with float noise count as one.
DISTANCE_DECIMALS = 6
#: Fewest distinct distances over all edges: two points fit any line, three test eq. (7).
MIN_DISTANCES = 3
#: Fewest distinct distances per f-number: each blur line needs two points.
MIN_DISTANCES_PER_F = 2
#: Fewest used edges per model parameter.
EDGES_PER_PARAM = 2


@dataclass
class EdgeSet:
    """The used edges of a measurement set, flattened for the likelihood."""

    camera: Camera                     # nominal
    capture: list[str]                 # per edge
    edge_index: list[int]
    distance_m: np.ndarray             # per edge
    f_index: np.ndarray                # per edge: 0 -> f_number_1, 1 -> f_number_2
    angle_rad: np.ndarray
    x: list[np.ndarray]
    y: list[np.ndarray]
    sigma: list[np.ndarray]

    @property
    def n_edges(self):
        return len(self.x)


def collect_edges(ms: MeasurementSet, source: str = "measurements") -> EdgeSet:
    """The used edges of ``ms``; InputError if they cannot constrain a fit (what to capture).

    Parameters
    ----------
    ms : MeasurementSet
        The measured edges (from `dfdcal measure`).
    source : str
        Name of the input in error messages (the measurements file).
    """
    nominal = ms.camera.f_numbers
    if len(nominal) < 2:
        raise InputError(f"{source}: measured at one f-number only (f/{nominal[0]:g}); the fit "
                         "needs two apertures (eq. 7 at both): add captures at a second "
                         "f-number to the manifest and re-run `dfdcal measure`")
    cols = {k: [] for k in ("capture", "edge_index", "distance_m", "f_index", "angle_rad",
                            "x", "y", "sigma")}
    for cap in ms.captures:
        match = [i for i, f in enumerate(nominal) if abs(cap.f_number / f - 1) < F_NUMBER_MATCH]
        if not match:
            raise InputError(
                f"{source}: capture {cap.name}: f_number {cap.f_number:g} matches neither camera "
                f"f-number (f/{nominal[0]:g}, f/{nominal[1]:g}); fix the manifest's f_number or "
                "its camera and re-run `dfdcal measure`")
        for k, e in enumerate(cap.edges):
            if not e.used:
                continue
            x, y, s = (np.asarray(a, float) for a in (e.x_px, e.lsf, e.lsf_sigma))
            ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(s) & (s > 0)
            if ok.sum() < MIN_EDGE_SAMPLES:
                raise InputError(f"{source}: capture {cap.name} edge {k}: fewer than "
                                 f"{MIN_EDGE_SAMPLES} LSF samples with finite values and "
                                 "lsf_sigma > 0; re-run `dfdcal measure`")
            for key, v in (("capture", cap.name), ("edge_index", k), ("distance_m", cap.distance_m),
                           ("f_index", match[0]), ("angle_rad", math.radians(e.angle_deg)),
                           ("x", x[ok]), ("y", y[ok]), ("sigma", s[ok])):
                cols[key].append(v)
    es = EdgeSet(ms.camera, cols["capture"], cols["edge_index"], np.array(cols["distance_m"], float),
                 np.array(cols["f_index"], int), np.array(cols["angle_rad"], float),
                 cols["x"], cols["y"], cols["sigma"])
    check_coverage(es, source, n_params=0)     # the edge count is checked per family
    return es


def check_coverage(es: EdgeSet, source: str, n_params: int) -> None:
    """InputError unless ``es`` spans enough distances per f-number for eq. (7) and has
    :data:`EDGES_PER_PARAM` edges per parameter of an ``n_params``-parameter model."""
    if es.n_edges == 0:
        raise InputError(f"{source}: no used edges (all rejected or none measured); see the "
                         "reject reasons of `dfdcal measure` and capture the chart again")
    dists = np.unique(np.round(es.distance_m, DISTANCE_DECIMALS))
    if dists.size == 1:
        raise InputError(f"{source}: all used edges are at one distance ({dists[0]:g} m); blur vs "
                         f"distance needs captures at {MIN_DISTANCES} or more distances across "
                         "the working range (`dfdcal plan` recommends 11)")
    for i, f in enumerate(es.camera.f_numbers):
        d = np.unique(np.round(es.distance_m[es.f_index == i], DISTANCE_DECIMALS))
        if d.size < MIN_DISTANCES_PER_F:
            raise InputError(f"{source}: f/{f:g} has used edges at {d.size} distance(s); capture "
                             f"f/{f:g} at {MIN_DISTANCES_PER_F} or more distances (better: every "
                             "calibration distance)")
    if dists.size < MIN_DISTANCES:
        raise InputError(f"{source}: used edges at only {dists.size} distances cannot test the "
                         f"thin-lens blur law; capture at {MIN_DISTANCES} or more distances "
                         "across the working range (`dfdcal plan` recommends 11)")
    if es.n_edges < EDGES_PER_PARAM * n_params:
        raise InputError(f"{source}: {es.n_edges} used edges cannot constrain the "
                         f"{n_params}-parameter model; capture at least "
                         f"{EDGES_PER_PARAM * n_params} usable edges in total (more distances "
                         "or more edges per capture)")
