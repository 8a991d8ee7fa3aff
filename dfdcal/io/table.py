"""The h3 table format, version 1.0 (normative spec: docs/table-format.md).

This module is the only place in dfdcal that writes, reads or validates the format.
``write_table`` writes atomically, ``read_table`` refuses files that break a MUST of the
spec, ``validate`` lists every violation (one line each) without raising.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from dfdcal import __version__
from dfdcal.io.atomic import atomic_path
from dfdcal.errors import InputError
from dfdcal.optics.camera import Camera

FORMAT = "dfdcal-h3-table"
FORMAT_VERSION = "1.0"
#: |sum - 1| allowed for a stored float32 kernel (float32 rounding of up to ~4000 values).
SUM_TOLERANCE = 1e-4
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_UTC = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?Z$")
_CAMERA_ATTRS = ("focal_length_m", "focus_distance_m", "pixel_pitch_m", "f_number_1", "f_number_2")
_REG_ATTRS = ("lambda_smooth", "lambda_tail", "smooth_operator", "tail_operator", "kernel_size")
_PROV_ATTRS = ("family", "command_line", "parameters")
_REQUIRED = ("depth_m", "h3", "h3_profile", "h1", "h2", "residual", "residual_profile")


@dataclass
class Table:
    """An h3 table in memory (arrays as stored; see docs/table-format.md for meanings)."""

    depth_m: np.ndarray             # float64 [K], strictly increasing
    h3: np.ndarray                  # float32 [K, k, k]
    h3_profile: np.ndarray          # float32 [K, k]
    residual: np.ndarray            # float32 [K], eq. (82) for the 2-D kernel
    residual_profile: np.ndarray    # float32 [K], eq. (82) for the 1-D profile
    camera: Camera
    regularization: dict
    provenance: dict
    source_sha256: str
    h1: np.ndarray | None = None    # float32 [K, m, m], required when writing
    h2: np.ndarray | None = None
    depth_sigma_m: np.ndarray | None = None
    format_version: str = FORMAT_VERSION
    dfdcal_version: str = __version__
    created_utc: str = ""
    extra_attrs: dict = field(default_factory=dict)

    @property
    def kernel_size(self) -> int:
        return int(self.h3.shape[-1])

    @property
    def table_id(self) -> str:
        return table_id(self.depth_m, self.h3, self.h1, self.h2)


def table_id(depth_m, h3, h1=None, h2=None) -> str:
    """sha256 (hex) of the little-endian bytes of /depth_m (float64), then /h3, /h1, /h2
    (float32, C order): equal kernels and depths give equal ids."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(depth_m, dtype="<f8").tobytes())
    for a in (h3, h1, h2):
        if a is not None:
            h.update(np.ascontiguousarray(a, dtype="<f4").tobytes())
    return h.hexdigest()


def _dataset(f, name, data, dtype):
    data = np.ascontiguousarray(data, dtype=dtype)
    chunks = (1,) + data.shape[1:] if data.ndim > 1 else data.shape
    f.create_dataset(name, data=data, chunks=chunks, compression="gzip", compression_opts=6,
                     shuffle=True, fletcher32=True)


def write_table(path, table: Table) -> Path:
    """Write ``table`` to ``path`` atomically (temporary file + rename); returns the path."""
    path = Path(path)
    cam = table.camera
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(format=FORMAT, format_version=FORMAT_VERSION, dfdcal_version=__version__,
                       created_utc=datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                       table_id=table.table_id, source_sha256=table.source_sha256)
        _dataset(f, "depth_m", table.depth_m, "<f8")
        _dataset(f, "h3", table.h3, "<f4")
        _dataset(f, "h3_profile", table.h3_profile, "<f4")
        _dataset(f, "residual", table.residual, "<f4")
        _dataset(f, "residual_profile", table.residual_profile, "<f4")
        for name in ("h1", "h2"):
            if getattr(table, name) is None:
                raise ValueError(f"table.{name} is required by format {FORMAT_VERSION}")
            _dataset(f, name, getattr(table, name), "<f4")
        if table.depth_sigma_m is not None:
            _dataset(f, "depth_sigma_m", table.depth_sigma_m, "<f8")
        g = f.create_group("camera")
        g.attrs.update(focal_length_m=float(cam.focal_length_m),
                       focus_distance_m=float(cam.focus_distance_m),
                       pixel_pitch_m=float(cam.pixel_pitch_m),
                       f_number_1=float(cam.f_numbers[0]), f_number_2=float(cam.f_numbers[1]))
        f.create_group("regularization").attrs.update(_plain(table.regularization))
        f.create_group("provenance").attrs.update(_plain(table.provenance))
    return path


def _plain(d: dict) -> dict:
    """Attribute values HDF5 can store: numbers, strings; anything else as JSON text."""
    return {k: v if isinstance(v, (int, float, str, np.integer, np.floating)) else json.dumps(v)
            for k, v in d.items()}


def _str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _major(version) -> int | None:
    m = re.fullmatch(r"(\d+)\.(\d+)", _str(version))
    return int(m.group(1)) if m else None


def _check_version(f) -> list[str]:
    """The two checks that decide whether the rest of the file can be interpreted at all."""
    if _str(f.attrs.get("format", "")) != FORMAT:
        return [f"root attribute format is {f.attrs.get('format')!r}, expected {FORMAT!r} "
                "(not an h3 table; build one with `dfdcal build-table`)"]
    v = f.attrs.get("format_version")
    major = _major(v) if v is not None else None
    if major is None:
        return [f"root attribute format_version is {v!r}, expected 'MAJOR.MINOR' like {FORMAT_VERSION!r}"]
    ours = _major(FORMAT_VERSION)
    if major > ours:
        return [f"format_version {_str(v)} is newer than this reader ({FORMAT_VERSION}): "
                "upgrade dfdcal to read it"]
    if major < ours:
        return [f"format_version {_str(v)} is older than any version this reader knows ({FORMAT_VERSION})"]
    return []


def _read_all(f, problems) -> dict:
    """Every dataset's data, reading each fully so HDF5 verifies its Fletcher-32 checksums."""
    data = {}
    for name, obj in f.items():
        if isinstance(obj, h5py.Dataset):
            try:
                data[name] = obj[()]
            except OSError as e:
                problems.append(f"/{name}: cannot be read, its Fletcher-32 checksum or compressed "
                                f"data is corrupted ({str(e).splitlines()[0]}); rebuild the table")
    return data


def _check_filters(f, problems):
    for name, obj in f.items():
        if isinstance(obj, h5py.Dataset):
            if not (obj.compression == "gzip" and obj.shuffle and obj.fletcher32):
                problems.append(f"/{name}: MUST be stored with gzip + shuffle + fletcher32 "
                                f"(has compression={obj.compression}, shuffle={obj.shuffle}, "
                                f"fletcher32={obj.fletcher32})")


def _check_kernels(name, a, expect_dtype, ndim, problems, size=None) -> bool:
    if a is None:
        problems.append(f"/{name}: required dataset is missing")
        return False
    if a.dtype != np.dtype(expect_dtype):
        problems.append(f"/{name}: dtype is {a.dtype}, MUST be {np.dtype(expect_dtype).name}")
    if a.ndim != ndim:
        problems.append(f"/{name}: has {a.ndim} dimensions, MUST have {ndim}")
        return False
    if not np.all(np.isfinite(a)):
        problems.append(f"/{name}: contains NaN or infinite values")
        return False
    if ndim == 3 and (a.shape[1] != a.shape[2] or a.shape[1] % 2 == 0):
        problems.append(f"/{name}: kernels are {a.shape[1]} x {a.shape[2]}, MUST be square with odd size")
        return False
    if size is not None and a.shape[-1] != size:
        problems.append(f"/{name}: last dimension is {a.shape[-1]}, MUST equal the kernel size {size}")
        return False
    if ndim >= 2:
        sums = a.reshape(a.shape[0], -1).astype(np.float64).sum(axis=1)
        bad = np.flatnonzero(np.abs(sums - 1.0) > SUM_TOLERANCE)
        if bad.size:
            problems.append(f"/{name}: entries {bad[:5].tolist()}{'...' if bad.size > 5 else ''} "
                            f"do not sum to 1 (e.g. {sums[bad[0]]:.6f}; tolerance {SUM_TOLERANCE:g})")
    return True


def _check_attrs(f, group, names, problems):
    if group not in f or not isinstance(f[group], h5py.Group):
        problems.append(f"/{group}: required group is missing")
        return {}
    attrs = dict(f[group].attrs)
    for n in names:
        if n not in attrs:
            problems.append(f"/{group}: required attribute {n} is missing")
    return attrs


def _check_root(f, problems):
    """Checklist item 3: root attributes (format and version are checked first)."""
    for a in ("dfdcal_version", "created_utc", "table_id", "source_sha256"):
        if a not in f.attrs:
            problems.append(f"root attribute {a} is missing")
    if "created_utc" in f.attrs and not _UTC.match(_str(f.attrs["created_utc"])):
        problems.append(f"root attribute created_utc {_str(f.attrs['created_utc'])!r} is not "
                        "ISO 8601 UTC (YYYY-MM-DDTHH:MM:SSZ)")
    for a in ("table_id", "source_sha256"):
        if a in f.attrs and not _HEX64.match(_str(f.attrs[a])):
            problems.append(f"root attribute {a} is not 64 lowercase hex digits")


def _check_depth(depth, problems) -> int | None:
    """Checklist item 7; returns K when /depth_m is usable."""
    if depth is None:
        problems.append("/depth_m: required dataset is missing or unreadable")
    elif depth.dtype != np.float64 or depth.ndim != 1 or depth.size < 2:
        problems.append(f"/depth_m: MUST be float64 with shape [K], K >= 2 "
                        f"(has {depth.dtype} {depth.shape})")
    elif not (np.all(np.isfinite(depth)) and np.all(depth > 0) and np.all(np.diff(depth) > 0)):
        problems.append("/depth_m: MUST be finite, positive and strictly increasing")
    else:
        return depth.size
    return None


def _check_datasets(f, d, problems) -> int | None:
    """Checklist items 6-9 on the data read (``d``); returns the h3 kernel size k."""
    problems += [f"/{n}: MUST be a dataset" for n in _REQUIRED
                 if n in f and not isinstance(f[n], h5py.Dataset)]
    K = _check_depth(d.get("depth_m"), problems)
    k = None
    if "h3" in d and _check_kernels("h3", d["h3"], "<f4", 3, problems):
        k = d["h3"].shape[1]
    elif "h3" not in f:
        problems.append("/h3: required dataset is missing")
    if "h3_profile" in d or "h3_profile" not in f:
        _check_kernels("h3_profile", d.get("h3_profile"), "<f4", 2, problems, size=k)
    for name in ("residual", "residual_profile"):
        if name in d or name not in f:
            _check_kernels(name, d.get(name), "<f4", 1, problems)
            if name in d and d[name].size and np.any(d[name] < 0):
                problems.append(f"/{name}: residuals MUST be >= 0")
    problems += [f"/{n}: required dataset is missing" for n in ("h1", "h2") if n not in f]
    ok = [n in d and _check_kernels(n, d[n], "<f4", 3, problems) for n in ("h1", "h2")]
    if all(ok) and d["h1"].shape != d["h2"].shape:
        problems.append("/h1 and /h2 MUST have the same shape")
    if "depth_sigma_m" in d:
        s = d["depth_sigma_m"]
        if s.dtype != np.float64 or s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s < 0):
            problems.append("/depth_sigma_m: MUST be float64 [K], finite and >= 0")
    if K is not None:
        for n in ("h3", "h3_profile", "residual", "residual_profile", "h1", "h2", "depth_sigma_m"):
            if n in d and d[n].shape[:1] != (K,):
                problems.append(f"/{n}: first dimension is {d[n].shape[:1]}, MUST equal K = {K}")
    return k


def _check_groups(f, k, problems):
    """Checklist item 10: /camera, /regularization, /provenance."""
    cam = _check_attrs(f, "camera", _CAMERA_ATTRS, problems)
    if all(n in cam for n in _CAMERA_ATTRS):
        vals = {n: float(cam[n]) for n in _CAMERA_ATTRS}
        if not all(v > 0 for v in vals.values()):
            problems.append("/camera: attributes MUST be positive")
        elif not vals["f_number_1"] > vals["f_number_2"]:
            problems.append("/camera: f_number_1 (image 1, the smaller aperture) MUST exceed "
                            "f_number_2")
    reg = _check_attrs(f, "regularization", _REG_ATTRS, problems)
    if "kernel_size" in reg and k is not None and int(reg["kernel_size"]) != k:
        problems.append(f"/regularization: kernel_size {int(reg['kernel_size'])} != /h3 "
                        f"kernel size {k}")
    for n in ("lambda_smooth", "lambda_tail"):
        if n in reg and not float(reg[n]) >= 0:
            problems.append(f"/regularization: {n} MUST be >= 0")
    _check_attrs(f, "provenance", _PROV_ATTRS, problems)


def _validate_open(f) -> list[str]:
    """The checklist of docs/table-format.md section 8, in order."""
    problems = _check_version(f)
    if problems:
        return problems
    _check_root(f, problems)
    _check_filters(f, problems)
    d = _read_all(f, problems)
    k = _check_datasets(f, d, problems)
    _check_groups(f, k, problems)
    if not problems and _str(f.attrs["table_id"]) != table_id(d["depth_m"], d["h3"], d["h1"],
                                                              d["h2"]):
        problems.append("root attribute table_id does not match the sha256 of /depth_m, /h3, "
                        "/h1, /h2 (data changed after writing)")
    return problems


def validate(path) -> list[str]:
    """Every MUST of docs/table-format.md that ``path`` violates (empty list: valid)."""
    try:
        f = h5py.File(path, "r")
    except (FileNotFoundError, OSError) as e:
        return [f"cannot open as HDF5: {e.__class__.__name__}: {str(e).splitlines()[0]}"]
    with f:
        return _validate_open(f)


def warnings(table: Table, symmetry_tol: float = 1e-5) -> list[str]:
    """SHOULD-level observations (not violations): asymmetric kernels, negative mass."""
    out = []
    h = table.h3.astype(np.float64)
    asym = np.max(np.abs(h - h[:, ::-1, ::-1]))
    if asym > symmetry_tol:
        out.append(f"/h3 is not point-symmetric (max |h - h(-x,-y)| = {asym:.2e})")
    neg = -np.where(h < 0, h, 0).reshape(len(h), -1).sum(axis=1)
    if neg.max() > 0.05:
        out.append(f"/h3 negative mass up to {neg.max():.3f} (entry {int(neg.argmax())})")
    return out


def read_table(path) -> Table:
    """Read and validate a table; InputError lists what is wrong and what to do."""
    path = Path(path)
    problems = validate(path)
    if problems:
        raise InputError(f"{path}: not a valid h3 table (docs/table-format.md): " + "; ".join(problems))
    with h5py.File(path, "r") as f:
        d = {n: f[n][()] for n in f if isinstance(f[n], h5py.Dataset)}
        cam = f["camera"].attrs
        camera = Camera(float(cam["focal_length_m"]), float(cam["focus_distance_m"]),
                        float(cam["pixel_pitch_m"]), (float(cam["f_number_1"]), float(cam["f_number_2"])))
        attrs = {n: _str(v) for n, v in f.attrs.items()}
        return Table(
            depth_m=d["depth_m"], h3=d["h3"], h3_profile=d["h3_profile"], residual=d["residual"],
            residual_profile=d["residual_profile"], camera=camera,
            regularization={n: _attr(v) for n, v in f["regularization"].attrs.items()},
            provenance={n: _attr(v) for n, v in f["provenance"].attrs.items()},
            source_sha256=attrs["source_sha256"], h1=d.get("h1"), h2=d.get("h2"),
            depth_sigma_m=d.get("depth_sigma_m"), format_version=attrs["format_version"],
            dfdcal_version=attrs["dfdcal_version"], created_utc=attrs["created_utc"],
            extra_attrs={n: v for n, v in attrs.items() if n not in
                         ("format", "format_version", "dfdcal_version", "created_utc",
                          "table_id", "source_sha256")})


def _attr(v):
    if isinstance(v, (bytes, str)):
        return _str(v)
    return v.item() if isinstance(v, np.generic) else v
