"""Writers (and readers) of per-pixel maps: float32 TIFF / .npy with units, nodata and the
table id; the 16-bit millimetre PNG; stacks of maps (one frame per video frame).

A float TIFF carries its meaning twice, so that both general TIFF readers and GIS tools see it:

- ImageDescription (tag 270): a JSON object ``{"format": "dfdcal-map", "quantity": "depth",
  "units": "m", "nodata": "NaN", "table_id": ..., "software": "dfdcal <version>"}``
  (``read_map`` returns it);
- GDAL_NODATA (tag 42113, ASCII ``"nan"``): the nodata convention GDAL / QGIS read.

The 16-bit PNG stores round(depth / 1 mm), 0 = nodata (NaN, and depths beyond 65.535 m
that 16 bits cannot hold); most image viewers and robotics tools read it directly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dfdcal.errors import InputError
from dfdcal.io.atomic import atomic_path

#: ``format`` value of the JSON description, so a reader can tell our maps from others.
MAP_FORMAT = "dfdcal-map"
#: TIFF tag read by GDAL for the nodata value of every band.
GDAL_NODATA_TAG = 42113
FLOAT_EXTS = (".tif", ".tiff", ".npy")
STACK_EXTS = (".tif", ".tiff", ".npz")
#: One unit of the 16-bit depth PNG, metres (millimetres: 65.535 m range, 1 mm steps).
MM = 1e-3
#: The 16-bit PNG value of pixels without depth.
PNG_NODATA = 0


def map_metadata(quantity: str, units: str, table_id: str | None = None, **extra) -> dict:
    """The JSON description of a map: quantity, units, nodata NaN, table id, software."""
    from dfdcal import __version__

    meta = {"format": MAP_FORMAT, "quantity": quantity, "units": units, "nodata": "NaN",
            "table_id": table_id, "software": f"dfdcal {__version__}"}
    meta.update(extra)
    return meta


def _tiff_kwargs(meta: dict | None) -> dict:
    if meta is None:
        return {}
    return {"description": json.dumps(meta, sort_keys=True), "metadata": None,
            "extratags": [(GDAL_NODATA_TAG, "s", 0, "nan", True)]}


def _check_ext(path: Path, exts) -> str:
    ext = path.suffix.lower()
    if ext not in exts:
        raise InputError(f"{path}: the file name must end in {' or '.join(exts)}")
    return ext


def write_map(path, data: np.ndarray, meta: dict | None = None) -> None:
    """float32 map to .tif/.tiff (tifffile, with ``meta`` as described above) or .npy,
    atomically. NaN stays NaN (nodata)."""
    import tifffile

    path = Path(path)
    ext = _check_ext(path, FLOAT_EXTS)
    data = np.asarray(data, dtype=np.float32)
    with atomic_path(path) as tmp:
        if ext == ".npy":
            with open(tmp, "wb") as fh:
                np.save(fh, data)
        else:
            tifffile.imwrite(tmp, data, **_tiff_kwargs(meta))


def read_map(path) -> tuple[np.ndarray, dict]:
    """(float32 data, metadata dict) of a map written by ``write_map`` or ``MapStack``
    (metadata {} for .npy or a TIFF without our JSON description)."""
    import tifffile

    path = Path(path)
    if path.suffix.lower() == ".npy":
        return np.load(path), {}
    if path.suffix.lower() == ".npz":
        with np.load(path) as z:
            return z["maps"], json.loads(str(z["meta"])) if "meta" in z else {}
    with tifffile.TiffFile(path) as tif:
        data = tif.asarray()
        desc = tif.pages[0].description
    try:
        meta = json.loads(desc) if desc else {}
    except json.JSONDecodeError:
        meta = {}
    return data, meta if isinstance(meta, dict) and meta.get("format") == MAP_FORMAT else {}


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """uint16 millimetres, 0 where depth is NaN or not representable (<= 0 or > 65.535 m)."""
    mm = np.rint(np.asarray(depth, dtype=np.float64) / MM)
    ok = np.isfinite(mm) & (mm > PNG_NODATA) & (mm <= np.iinfo(np.uint16).max)
    return np.where(ok, mm, PNG_NODATA).astype(np.uint16)


def write_depth_mm_png(path, depth: np.ndarray) -> None:
    """The 16-bit millimetre PNG (``depth_to_mm``), atomically."""
    from dfdcal.io.images import write_image

    path = Path(path)
    _check_ext(path, (".png",))
    write_image(path, depth_to_mm(depth))


class MapStack:
    """A stack of equally sized float32 maps written frame by frame (video depth):
    .tif/.tiff as a multi-page TIFF streamed to disk (every page with ``meta``), .npz as
    ``maps`` [frames, H, W] plus ``meta`` (held in memory until ``close``). Atomic: the file
    appears only when ``close`` is reached without error (use as a context manager)."""

    def __init__(self, path, meta: dict | None = None):
        self.path = Path(path)
        self.ext = _check_ext(self.path, STACK_EXTS)
        self.meta = meta
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        self._frames: list[np.ndarray] = []
        self._tiff = None
        if self.ext != ".npz":
            import tifffile

            self._tiff = tifffile.TiffWriter(self._tmp)

    def append(self, data: np.ndarray) -> None:
        data = np.asarray(data, dtype=np.float32)
        if self._tiff is not None:
            self._tiff.write(data, contiguous=False, **_tiff_kwargs(self.meta))
        else:
            self._frames.append(data)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if self._tiff is not None:
            self._tiff.close()
        elif exc_type is None:
            with open(self._tmp, "wb") as fh:
                np.savez(fh, maps=np.stack(self._frames) if self._frames else np.zeros((0, 0, 0), np.float32),
                         meta=json.dumps(self.meta or {}))
        return self._atomic.__exit__(exc_type, exc, tb)
