"""The h3 table format, version 1.1 (normative spec: docs/table-format.md): the writer.

The format is read and validated by the stand-alone depth runtime
(``dfdcal.depth.runtime``: ``check_table`` is the one validator, ``read_table_file`` the
one reader). This module writes it: ``write_table`` writes a ``TableData`` atomically and
checks the file it wrote with the runtime's checker before it takes the target's name.
``validate`` and ``read_table`` are that checker and reader for dfdcal's own tools
(``dfdcal validate``, ``dfdcal inspect``).

Two table classes exist on purpose: ``TableData`` (here) is what the table builder
produces and the writer stores, float32 kernels as written plus everything the file
records (profiles, residuals, regularization, provenance); ``dfdcal.depth.runtime.Table``
is a loaded table as the depth runtime uses it (read-only float64 arrays of what it
computes with, its own ``TableCamera``, no dependence on dfdcal).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from dfdcal import __version__
from dfdcal.depth import runtime
from dfdcal.errors import InputError
from dfdcal.io import camera as camera_codec
from dfdcal.io.atomic import atomic_path
from dfdcal.io.format import seal, utc_now
from dfdcal.io.settings import CaptureSettings
from dfdcal.optics.camera import Camera

FORMAT = runtime.FORMAT
FORMAT_VERSION = runtime.FORMAT_VERSION
#: Largest negative mass of an h3 kernel before ``warnings`` mentions it: a convolution
#: ratio may be negative (sec. 4.3), but much negative mass amplifies noise.
NEGATIVE_MASS_NOTE = 0.05


@dataclass
class TableData:
    """An h3 table to write, or read back by ``read_table`` (arrays as stored; see
    docs/table-format.md for their meanings)."""

    depth_m: np.ndarray             # float64 [K], strictly increasing
    h3: np.ndarray                  # float32 [K, k, k]
    h3_profile: np.ndarray          # float32 [K, k]
    residual: np.ndarray            # float32 [K], eq. (82) for the 2-D kernel
    residual_profile: np.ndarray    # float32 [K], eq. (82) for the 1-D profile
    camera: Camera
    regularization: dict
    provenance: dict
    source_sha256: str
    h1: np.ndarray                  # float32 [K, m, m]
    h2: np.ndarray                  # float32 [K, m, m]
    depth_sigma_m: np.ndarray | None = None
    format_version: str = FORMAT_VERSION
    dfdcal_version: str = __version__
    created_utc: str = ""
    #: the settings of the calibration captures (/capture, format 1.1); None: unknown
    capture: CaptureSettings | None = None
    #: content hash of the source (sec. 5.1); "" = the source has none besides
    #: ``source_sha256`` (a built-in model), which is then written for it
    source_content_sha256: str = ""
    content_sha256: str = ""        # of the file read (read_table); "" before writing

    @property
    def kernel_size(self) -> int:
        return int(self.h3.shape[-1])

    @property
    def table_id(self) -> str:
        """The id of docs/table-format.md sec. 5 (``dfdcal.depth.runtime.table_id``)."""
        return runtime.table_id(self.depth_m, self.h3, self.h1, self.h2)


def _dataset(f, name, data, dtype):
    """A dataset with the spec's storage: chunked by entry, shuffle + gzip + Fletcher-32."""
    data = np.ascontiguousarray(data, dtype=dtype)
    chunks = (1,) + data.shape[1:] if data.ndim > 1 else data.shape
    f.create_dataset(name, data=data, chunks=chunks, compression="gzip", compression_opts=6,
                     shuffle=True, fletcher32=True)


def _write(f, table: TableData) -> None:
    f.attrs.update(format=FORMAT, format_version=FORMAT_VERSION, dfdcal_version=__version__,
                   created_utc=utc_now(), table_id=table.table_id,
                   source_sha256=table.source_sha256,
                   source_content_sha256=table.source_content_sha256 or table.source_sha256)
    _dataset(f, "depth_m", table.depth_m, "<f8")
    for name in ("h3", "h3_profile", "residual", "residual_profile", "h1", "h2"):
        _dataset(f, name, getattr(table, name), "<f4")
    if table.depth_sigma_m is not None:
        _dataset(f, "depth_sigma_m", table.depth_sigma_m, "<f8")
    f.create_group("camera").attrs.update(camera_codec.to_dict(table.camera))
    f.create_group("regularization").attrs.update(_plain(table.regularization))
    f.create_group("provenance").attrs.update(_plain(table.provenance))
    if table.capture is not None:
        f.create_group("capture").attrs.update(table.capture.to_attrs())
    seal(f)


def write_table(path, table: TableData) -> Path:
    """Write ``table`` to ``path`` atomically (temporary file + rename); returns the path.

    The temporary file is checked with the format's validator first: a table that breaks
    the spec raises InputError (listing the violations) and ``path`` is left untouched.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            _write(f, table)
        problems = runtime.check_table(tmp)
        if problems:
            raise InputError(f"{path}: the table to write breaks docs/table-format.md: "
                             + "; ".join(problems))
    return path


def _plain(d: dict) -> dict:
    """Attribute values HDF5 can store: numbers, strings; anything else as JSON text."""
    return {k: v if isinstance(v, (int, float, str, np.integer, np.floating)) else json.dumps(v)
            for k, v in d.items()}


def validate(path) -> list[str]:
    """Every MUST of docs/table-format.md that ``path`` violates (empty list: valid): the
    runtime's ``check_table``, the checks ``load_table`` applies."""
    return runtime.check_table(path)


def warnings(table: TableData, symmetry_tol: float = 1e-5) -> list[str]:
    """SHOULD-level observations (not violations): asymmetric kernels, negative mass."""
    out = []
    h = table.h3.astype(np.float64)
    asym = np.max(np.abs(h - h[:, ::-1, ::-1]))
    if asym > symmetry_tol:
        out.append(f"/h3 is not point-symmetric (max |h - h(-x,-y)| = {asym:.2e})")
    neg = -np.where(h < 0, h, 0).reshape(len(h), -1).sum(axis=1)
    if neg.max() > NEGATIVE_MASS_NOTE:
        out.append(f"/h3 negative mass up to {neg.max():.3f} (entry {int(neg.argmax())})")
    return out


def read_table(path) -> TableData:
    """A table file as ``TableData`` (the runtime's ``read_table_file``, so validated);
    InputError lists what is wrong."""
    try:
        t = runtime.read_table_file(path)
    except runtime.TableError as e:
        raise InputError(f"{path}: not a valid h3 table (docs/table-format.md): "
                         + "; ".join(e.problems)) from None
    d, a = t.data, t.attrs
    return TableData(
        depth_m=d["depth_m"], h3=d["h3"], h3_profile=d["h3_profile"], residual=d["residual"],
        residual_profile=d["residual_profile"], camera=camera_codec.from_dict(t.groups["camera"]),
        regularization=t.groups["regularization"], provenance=t.groups["provenance"],
        source_sha256=a["source_sha256"], h1=d["h1"], h2=d["h2"],
        depth_sigma_m=d.get("depth_sigma_m"), format_version=a["format_version"],
        dfdcal_version=a["dfdcal_version"], created_utc=a["created_utc"],
        capture=CaptureSettings.from_attrs(t.groups["capture"]) if "capture" in t.groups else None,
        source_content_sha256=a.get("source_content_sha256", ""),
        content_sha256=a.get("content_sha256", ""))
