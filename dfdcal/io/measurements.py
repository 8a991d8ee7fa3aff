"""measurements.h5: the artifact of `dfdcal measure`, read by `dfdcal fit` (docs/measurements-format.md).

Layout (format_version 1.2)::

    /                       attrs: format="dfdcal-measurements", format_version, dfdcal_version,
                                   chart_id, camera (JSON: focal_length_m, focus_distance_m,
                                   pixel_pitch_m, f_numbers, response, black_level, white_level),
                                   content_sha256 (1.1)
    /capture                (1.1) attrs: response, black_level, white_level, channel,
                                   image_width_px, image_height_px (dfdcal.io.settings)
    /captures/<name>        attrs: distance_m, f_number, n_frames (averaged), images (JSON list),
                                   notes (JSON list, optional: frames left out and why)
    /captures/<name>/edges/<k>
        datasets: x_px, lsf, lsf_sigma, esf, freq_cy_per_px, mtf
        attrs:    angle_deg, center_xy_px, orientation, used, reject_reason, and the
                  measured figures (1.2: MTF50, MTF50P, MTF at Nyquist/2 in cycles/px and
                  lp/mm, dfdcal.measure.sharpness), the analysed region and the fitted
                  edge's ends (1.2: roi_corners_px, edge_ends_xy_px)

Every dataset is chunked with Fletcher-32 and the root ``content_sha256`` covers every
object (docs/table-format.md sec. 5.1); both are verified on read. Files of format 1.0
(no /capture, no content hash) and 1.1 (no figures, regions or edge ends) are still read.
A measurement at one f-number has a one-element ``f_numbers`` (``dfdcal fit`` refuses it).
This module is the only place that reads or writes the format.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from dfdcal import __version__
from dfdcal.io import camera as camera_codec
from dfdcal.io.atomic import atomic_path
from dfdcal.io.format import check_content, check_version, dataset, seal
from dfdcal.io.h5read import H5Reader, Unreadable
from dfdcal.io.settings import CaptureSettings
from dfdcal.optics.camera import Camera

FORMAT = "dfdcal-measurements"
FORMAT_VERSION = "1.2"
_ARRAYS = ("x_px", "lsf", "lsf_sigma", "esf", "freq_cy_per_px", "mtf")
#: |x_px| bound (px): edge strips are 2.25 R + 4 px wide (`dfdcal target`), and a blur radius R
#: of 450 px is beyond any kernel a table may hold (dfdcal.depth.runtime.MAX_KERNEL).
MAX_EDGE_HALF_WIDTH_PX = 1024.0
#: Datasets sampled on one grid: x_px (LSF, ESF) and freq_cy_per_px (MTF).
_SAME_LENGTH = (("x_px", "lsf", "lsf_sigma", "esf"), ("freq_cy_per_px", "mtf"))
_EDGE_ATTRS = ("angle_deg", "center_xy_px", "orientation", "used", "reject_reason")


@dataclass
class EdgeMeasurement:
    """One slanted edge: LSF samples along the edge normal (sensor pixels, 0 at the edge)."""

    x_px: np.ndarray
    lsf: np.ndarray            # unit area
    lsf_sigma: np.ndarray      # 1-sigma uncertainty per sample
    esf: np.ndarray            # on the same x_px grid
    freq_cy_per_px: np.ndarray
    mtf: np.ndarray            # 1 at zero frequency
    angle_deg: float           # edge normal angle from the image x axis
    center_xy_px: tuple[float, float]
    orientation: str           # "vertical" | "horizontal"
    used: bool = True
    reject_reason: str = ""
    #: further scalar/string attrs (rms width, window, levels, ...), stored as HDF5 attrs
    extra: dict = field(default_factory=dict)


@dataclass
class CaptureMeasurement:
    name: str
    distance_m: float
    f_number: float
    n_frames: int
    images: list[str]
    edges: list[EdgeMeasurement] = field(default_factory=list)
    #: what was left out and why (frames over-exposed among good ones); attr "notes" (JSON)
    notes: list[str] = field(default_factory=list)


@dataclass
class MeasurementSet:
    camera: Camera
    response: str = "linear"
    black_level: float = 0.0
    white_level: float = 65535.0
    chart_id: str = ""
    captures: list[CaptureMeasurement] = field(default_factory=list)
    channel: str = ""                             # "" = not recorded (format 1.0)
    image_size_px: tuple[int, int] | None = None  # (width, height); None = not recorded
    #: the content hash of the file read (set by read_measurements; "" before writing)
    content_sha256: str = ""

    @property
    def settings(self) -> CaptureSettings:
        """The capture settings carried on to psf.h5 and the table."""
        return CaptureSettings(self.response, self.black_level, self.white_level,
                               self.channel, self.image_size_px)


def _camera_json(ms: MeasurementSet) -> str:
    return json.dumps(camera_codec.to_dict(ms.camera, f_numbers="list")
                      | {"response": ms.response, "black_level": ms.black_level,
                         "white_level": ms.white_level})


def write_measurements(path, ms: MeasurementSet) -> str:
    """Write ``ms`` atomically (temporary file + rename); returns its content hash."""
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(format=FORMAT, format_version=FORMAT_VERSION, dfdcal_version=__version__,
                       chart_id=ms.chart_id, camera=_camera_json(ms))
        f.create_group("capture").attrs.update(ms.settings.to_attrs())
        caps = f.create_group("captures")
        for cap in ms.captures:
            g = caps.create_group(cap.name)
            g.attrs.update(distance_m=cap.distance_m, f_number=cap.f_number,
                           n_frames=cap.n_frames, images=json.dumps(list(cap.images)))
            if cap.notes:
                g.attrs["notes"] = json.dumps(list(cap.notes))
            edges = g.create_group("edges")
            for k, e in enumerate(cap.edges):
                eg = edges.create_group(str(k))
                for name in _ARRAYS:
                    dataset(eg, name, getattr(e, name), np.float64)
                eg.attrs.update(e.extra)
                eg.attrs.update(angle_deg=float(e.angle_deg),
                                center_xy_px=np.asarray(e.center_xy_px, dtype=np.float64),
                                orientation=e.orientation, used=bool(e.used),
                                reject_reason=e.reject_reason)
        return seal(f)


def read_measurements(path) -> MeasurementSet:
    """Read a measurements file; InputError names the file and what is wrong (one line:
    unreadable, wrong format or version, content hash or Fletcher-32 checksum failing,
    missing or malformed objects). Hostile files are refused from their metadata (links,
    sizes, types: dfdcal.io.h5read)."""
    path = Path(path)
    with H5Reader(path, "pass the file written by `dfdcal measure`") as r:
        f = r.file
        attrs = r.attrs(f)
        check_version(path, attrs, FORMAT, FORMAT_VERSION, "dfdcal measure")
        cam = r.value(attrs, "camera", "/", "json")
        group = r.get(f, "capture", required=False)
        cs = (CaptureSettings.from_attrs(r.attrs(group)) if group is not None else
              CaptureSettings(cam.get("response", "linear"), cam.get("black_level", 0.0),
                              cam.get("white_level", 65535.0)))
        ms = MeasurementSet(
            camera=camera_codec.from_dict(cam), response=cs.response,
            black_level=cs.black_level, white_level=cs.white_level,
            chart_id=r.value(attrs, "chart_id", "/", "text", ""), channel=cs.channel,
            image_size_px=cs.image_size_px)
        captures = r.get(f, "captures")
        for name in r.names(captures):
            ms.captures.append(_read_capture(r, r.get(captures, name)))
        # last: a malformed object is named by the checks above, a changed one by the hash
        ms.content_sha256 = check_content(path, f, "dfdcal measure")
    return ms


def _read_capture(r: H5Reader, g) -> CaptureMeasurement:
    a = r.attrs(g)
    cap = CaptureMeasurement(g.name.rsplit("/", 1)[-1], float(r.value(a, "distance_m", g.name, "number")),
                             float(r.value(a, "f_number", g.name, "number")),
                             int(r.value(a, "n_frames", g.name, "number")),
                             r.value(a, "images", g.name, "json"),
                             notes=r.value(a, "notes", g.name, "json", []))
    edges = r.get(g, "edges")
    names = r.names(edges)
    if not all(k.isdigit() for k in names):
        r.fail(edges.name, "edge groups MUST be named 0, 1, 2, ...")
    for k in sorted(names, key=int):
        eg = r.get(edges, k)
        ea = r.attrs(eg)
        arrays = {n: r.floats(eg, n, ndim=1) for n in _ARRAYS}
        for group in _SAME_LENGTH:
            if len({arrays[n].size for n in group}) > 1:
                r.fail(eg.name, f"datasets {', '.join(group)} MUST have the same length")
        x = arrays["x_px"]
        if not (all(np.all(np.isfinite(v)) for v in arrays.values()) and np.all(np.diff(x) > 0)
                and x.size and np.max(np.abs(x)) <= MAX_EDGE_HALF_WIDTH_PX):
            r.fail(eg.name, "datasets MUST be finite, x_px strictly increasing within "
                   f"+-{MAX_EDGE_HALF_WIDTH_PX:g} px")
        center = ea.get("center_xy_px")
        if not (isinstance(center, np.ndarray) and center.shape == (2,) and center.dtype.kind in "fiu"):
            r.fail(eg.name, "attribute center_xy_px MUST be two numbers")
        extra = {n: v for n, v in ea.items()
                 if n not in _EDGE_ATTRS and not isinstance(v, Unreadable)}
        cap.edges.append(EdgeMeasurement(
            **arrays, angle_deg=float(r.value(ea, "angle_deg", eg.name, "number")),
            center_xy_px=tuple(float(v) for v in center),
            orientation=r.value(ea, "orientation", eg.name, "text"),
            used=bool(r.value(ea, "used", eg.name, "number")),
            reject_reason=r.value(ea, "reject_reason", eg.name, "text"), extra=extra))
    return cap
