"""measurements.h5: the artifact of `dfdcal measure`, read by `dfdcal fit` (docs/measurements-format.md).

Layout (format_version 1.1)::

    /                       attrs: format="dfdcal-measurements", format_version, dfdcal_version,
                                   chart_id, camera (JSON: focal_length_m, focus_distance_m,
                                   pixel_pitch_m, f_numbers, response, black_level, white_level),
                                   content_sha256 (1.1)
    /capture                (1.1) attrs: response, black_level, white_level, channel,
                                   image_width_px, image_height_px (dfdcal.io.settings)
    /captures/<name>        attrs: distance_m, f_number, n_frames, images (JSON list)
    /captures/<name>/edges/<k>
        datasets: x_px, lsf, lsf_sigma, esf, freq_cy_per_px, mtf
        attrs:    angle_deg, center_xy_px, orientation, used, reject_reason

Every dataset is chunked with Fletcher-32 and the root ``content_sha256`` covers every
object (docs/table-format.md sec. 5.1); both are verified on read. Files of format 1.0
(no /capture, no content hash) are still read. This module is the only place that reads
or writes the format.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from dfdcal import __version__
from dfdcal.errors import InputError
from dfdcal.io import camera as camera_codec
from dfdcal.io.atomic import atomic_path
from dfdcal.io.format import check_content, check_version, dataset, seal
from dfdcal.io.settings import CaptureSettings
from dfdcal.optics.camera import Camera

FORMAT = "dfdcal-measurements"
FORMAT_VERSION = "1.1"
_ARRAYS = ("x_px", "lsf", "lsf_sigma", "esf", "freq_cy_per_px", "mtf")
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
    missing or malformed objects)."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except (FileNotFoundError, OSError) as e:
        raise InputError(f"{path}: cannot open as HDF5 ({e.__class__.__name__}); "
                         "pass the file written by `dfdcal measure`") from None
    with f:
        try:
            check_version(path, f.attrs, FORMAT, FORMAT_VERSION, "dfdcal measure")
            digest = check_content(path, f, "dfdcal measure")
            ms = _read(f)
        except InputError:
            raise
        except (KeyError, ValueError, TypeError, OSError, RuntimeError) as e:
            raise InputError(f"{path}: not a valid measurements file ({e.__class__.__name__}: "
                             f"{str(e).splitlines()[0] if str(e) else ''}); pass the file "
                             "written by `dfdcal measure`") from None
    ms.content_sha256 = digest
    return ms


def _read(f) -> MeasurementSet:
    """The MeasurementSet of an open file whose version and content hash were checked."""
    cam = json.loads(f.attrs["camera"])
    cs = (CaptureSettings.from_attrs(f["capture"].attrs) if "capture" in f else
          CaptureSettings(cam.get("response", "linear"), cam.get("black_level", 0.0),
                          cam.get("white_level", 65535.0)))
    ms = MeasurementSet(
        camera=camera_codec.from_dict(cam), response=cs.response,
        black_level=cs.black_level, white_level=cs.white_level,
        chart_id=str(f.attrs.get("chart_id", "")), channel=cs.channel,
        image_size_px=cs.image_size_px)
    for name, g in f["captures"].items():
        cap = CaptureMeasurement(name, float(g.attrs["distance_m"]), float(g.attrs["f_number"]),
                                 int(g.attrs["n_frames"]), json.loads(g.attrs["images"]))
        for k in sorted(g["edges"], key=int):
            eg = g["edges"][k]
            arrays = {n: eg[n][()] for n in _ARRAYS}
            extra = {a: (v.item() if hasattr(v, "item") else v)
                     for a, v in eg.attrs.items() if a not in _EDGE_ATTRS}
            cap.edges.append(EdgeMeasurement(
                **arrays, angle_deg=float(eg.attrs["angle_deg"]),
                center_xy_px=tuple(float(v) for v in eg.attrs["center_xy_px"]),
                orientation=str(eg.attrs["orientation"]), used=bool(eg.attrs["used"]),
                reject_reason=str(eg.attrs["reject_reason"]), extra=extra))
        ms.captures.append(cap)
    return ms
