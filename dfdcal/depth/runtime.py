"""Minimal depth-from-defocus runtime for dfdcal h3 tables (Ens & Lawrence 1993, eq. 72).

This module depends on numpy and h5py only (``scipy.fft`` is used when installed, for
speed) and imports nothing else from dfdcal, so it can be copied into another project
alone. It is the reader and THE validator of the table format of docs/table-format.md
(version 1.x; ``check_table`` is what ``dfdcal validate`` and dfdcal's writer run too), and
turns a pair of linear images into a depth map:

    check_table("table.h5")                             # [] or every violated MUST
    table = load_table("table.h5")                      # same checks, TableError
    result = estimate_depth(table, image1, image2)      # image 1 = smaller aperture
    result.depth          # metres, NaN where no confident estimate
    est = DepthEstimator(table, image1.shape)           # many pairs: precomputed once
    result = est.estimate(image1, image2)               # mode="fast" (needs fast.py)

The content hash of every dfdcal file of format 1.1 (``content_sha256``,
docs/table-format.md sec. 5.1) is defined here too, so that this module verifies tables alone.

Cost (``method``), for the window of N x N pixels centred on every output pixel, compared
over the whole window (the convolutions take their kernel support from the image around
it; ``window_bounds``):

``"ratio"``     eq. (72): i1 convolved with the entry's h3, compared with i2.
``"equalize"``  blur equalization: i1 (x) h2 against i2 (x) h1 (the table's /h1, /h2).
                Well posed (no division), exact when the PSFs are; the default
                (``DEFAULT_COST_METHOD``), being the more accurate on simulated scenes.

Near the image border the window is cut to the convolution domain (the pixels whose
kernel support lies inside the image): a *partial* window, flagged in ``DepthResult.partial``,
its confidence scaled by the share of the window it compares. Every pixel gets an estimate.
A partial window measures the depth at the centre of the part it compares, not at its
pixel; the depth map moves it there (``recentre_index``: on a slanted surface the border
pixel's estimate is otherwise off by the slope times up to ~(N + k) / 4 pixels).

Uncertainty: every pixel's 1-sigma depth error from the image data, ``DepthResult.sigma_m``,
comes from the cost's curvature at its minimum, the residual's noise estimated from the
minimum itself and its spectrum from the table's kernels (``_index_sd``, ``residual_noise``).

Brightness: the larger aperture is brighter and vignetting differs between the apertures, so
each window gets its own least-squares gain g between the two sides of the comparison,

    min_g sum (b - g a)^2 = S_bb - S_ab^2 / S_aa,      S_xy = sum over the region of x y,

with a = i1 (x) h3 and b = i2 (ratio) or a = i1 (x) h2 and b = i2 (x) h1 (equalize). The
reported cost is that residual divided by S_bb, ``1 - S_ab^2 / (S_aa S_bb)`` in [0, 1]: for
``ratio`` S_bb does not depend on the entry, so its argmin is exactly that of eq. (72) with
the gain; it is invariant to the brightness of either image.

A gain constant over the window is not enough: the two apertures' vignetting differs, so
their brightness ratio g(x, y) = (f_1/f_2)^2 v_2(x, y) / v_1(x, y) changes across a window
(by ~1.5 % over 67 px at 0.1 corner fall-off), and the cost's residual of that gradient,
comparable with the residual one table step away, biases the depth by up to an entry on a
fronto-parallel plane (docs/runtime-cost-study.md). Before the search image 2 is divided by
a smooth field fitted to the pair (``GainField``): a polynomial of degree
``gain_degree`` in x, y fitted by least squares to the two images' local means (tents of
the blur's size, over which defocus conserves flux: the PSFs have unit sum), so what is
left for the window's gain is ~ constant. The reported gain is the window's times the field.

All window sums come from integral images (cumulative sums, float64), and the convolutions
of a tile with all kernels from one FFT of the tile, so the cost volume (entry, y, x) is
computed at once, never window by window; a partial window reads the integral images at
its clipped bounds. Windows are centred on *every* output pixel (no stride). Images are
processed in tiles with an overlap of N + k - 2 pixels (window and kernel support), so
memory is bounded by the tile size; each output pixel sees exactly the same window data as
untiled, and the result equals the untiled one to floating-point rounding (the argmin is
identical).

``reference_cost`` is the literal, obviously correct per-window implementation of the same
costs (direct valid convolution), for checking this or any other runtime.

``DepthEstimator`` holds everything that does not depend on the images (tiles, kernel
spectra); ``estimate_depth`` is its exact mode for one pair. Its fast mode (the default of
``DepthEstimator``) lives in the numpy-only sibling module fast.py: a weighted low-rank
kernel basis, window sums as quadratic forms of local Gram matrices, windows on a stride
interpolated to every pixel (docs/runtime.md).
"""

from __future__ import annotations

import collections
import hashlib
import importlib
import os
import re
import stat
import struct
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import h5py
import numpy as np

try:  # scipy's FFT is faster (multi-threaded, fast lengths); numpy's gives the same result
    from scipy import fft as _fft

    def _fast_len(n: int) -> int:
        return _fft.next_fast_len(n, real=True)

    _FFT_KW = {"workers": -1}
except ImportError:  # pragma: no cover - exercised only without scipy
    _fft = np.fft

    def _fast_len(n: int) -> int:
        return n

    _FFT_KW = {}

try:  # BLAS on one thread in the fast mode (_OneBlasThread); without it the BLAS default
    import threadpoolctl as _threadpoolctl
except ImportError:  # pragma: no cover - exercised only without threadpoolctl
    _threadpoolctl = None

FORMAT = "dfdcal-h3-table"
#: The format version this module writes and reads (docs/table-format.md); files of any
#: minor version of its major version are read, other major versions refused (sec. 3.1).
FORMAT_VERSION = "1.1"
#: Root attribute holding the content hash (sec. 5.1), required from format_version 1.1.
CONTENT_ATTR = "content_sha256"
#: Root attributes left out of the content hash: the hash itself and the time of writing,
#: the one value that differs between two runs on the same inputs (sec. 5.1).
CONTENT_EXCLUDED = (CONTENT_ATTR, "created_utc")
#: |sum - 1| allowed for a stored float32 kernel, the sum accumulated in float64 (sec. 4):
#: float32 storage rounds at ~1e-7 per value, up to ~4000 values per kernel.
SUM_TOL = 1e-4
#: The cost criteria of ``estimate_depth`` (module docstring).
COST_METHODS = ("ratio", "equalize")
#: Blur equalization was the more accurate criterion on every simulated scene, at every
#: window size (benchmarks/runtime_methods.py, docs/runtime-methods.md).
DEFAULT_COST_METHOD = "equalize"

#: Confidence parameters (see ``estimate_depth``). At the default window the threshold 0.2
#: keeps 96-97 % of the pixels of every benchmark scene (0.15: 98-99 %, 2-3 % higher rms on
#: the slanted sheet; 0.3: 89-91 %, 5 % lower; docs/runtime-accuracy.md, 4 lenses x 3 scenes).
DEFAULT_THRESHOLD = 0.2
DEFAULT_CONTRAST = 0.02
DEFAULT_SHARPNESS = 0.1
#: Entries on each side of the minimum that belong to it (excluded from the runner-up).
UNIQUENESS_GAP = 2
#: Degree of the brightness-ratio field (``GainField``): the ratio of two radial fall-offs
#: (1 - a_2 r^2) / (1 - a_1 r^2) is 1 - (a_2 - a_1) r^2 to first order, a quadratic in x, y
#: (also for an optical centre off the image centre). Measured (docs/runtime-cost-study.md,
#: two lenses x three scenes): the fitted field's rms is within 0.005 % of distance of that
#: with the true ratio divided out. 0 = a constant, the per-window gain alone.
DEFAULT_GAIN_DEGREE = 2
#: Node spacing of the field's fit over the kernel side k: defocus moves light at most k / 2
#: pixels, so a tent of half-width k keeps its light to second order (``GainField.tents``).
GAIN_STEP_PER_KERNEL = 1.0
#: Nodes needed per polynomial term; an image with fewer gets a lower degree.
GAIN_NODES_PER_TERM = 4
#: Rows of the field evaluated at once when its sign is checked (``GainField.positive``):
#: ~2 MB a block for a 1000-px-wide image, whatever the image's height.
GAIN_CHECK_ROWS = 256
#: Base of the linear extrapolation of ``recentre_index`` over the window side N: the
#: estimator already takes the surface as affine over a window. Measured (docs/runtime-cost-
#: study.md, lens sa+0.5, slanted sheet at 93 % coverage): bases of N / 2, N, 2 N gave
#: 0.091 / 0.086 / 0.084 % rms at N = 67; N keeps the extrapolation local.
RECENTRE_BASE_PER_WINDOW = 1.0


class TableError(ValueError):
    """A table file that does not follow docs/table-format.md. The message names the file
    and every violation (``check_table``'s list, also in ``problems``), on one line."""

    def __init__(self, path, problems: list[str]):
        super().__init__(f"{path}: " + "; ".join(problems))
        self.path = str(path)
        self.problems = list(problems)


# --------------------------------------------------------------------------- the table

@dataclass(frozen=True)
class TableCamera:
    """The table's /camera attributes (metres; image 1 = f_number_1 = smaller aperture)."""

    focal_length_m: float
    focus_distance_m: float
    pixel_pitch_m: float
    f_number_1: float
    f_number_2: float

    @property
    def expected_gain(self) -> float:
        """Brightness of image 2 over image 1 from the f-numbers alone: (f_1 / f_2)^2."""
        return (self.f_number_1 / self.f_number_2) ** 2


@dataclass(frozen=True, eq=False)
class Table:
    """A loaded, validated h3 table. Arrays are read-only float64 copies of the file's."""

    path: str
    format_version: str
    table_id: str
    camera: TableCamera
    depth_m: np.ndarray          # [K], strictly monotonic
    h3: np.ndarray               # [K, k, k]
    h1: np.ndarray               # [K, m, m]
    h2: np.ndarray               # [K, m, m]
    residual: np.ndarray         # [K], eq. (82)
    depth_sigma_m: np.ndarray | None
    attrs: dict
    #: the /capture settings of sec. 7 (format 1.1): response, black_level, white_level,
    #: channel, image_width_px, image_height_px as stored; None for a table without them
    capture: dict | None = None

    @property
    def entries(self) -> int:
        return len(self.depth_m)

    def kernels(self, method: str) -> tuple[np.ndarray, np.ndarray | None]:
        """(kernels applied to image 1, kernels applied to image 2 or None) for a method."""
        if method == "ratio":
            return self.h3, None
        if method == "equalize":
            return self.h2, self.h1
        raise ValueError(f"method must be one of {', '.join(COST_METHODS)}, got {method!r}")


@dataclass(frozen=True, eq=False)
class TableFile:
    """A valid table file's contents exactly as stored (``read_table_file``): for tools
    that need every object of the format, not only what ``estimate_depth`` uses."""

    path: str
    attrs: dict                  # root attributes (strings decoded, numbers as Python scalars)
    data: dict                   # the datasets of sec. 4 present, in the file's dtype
    groups: dict                 # the sec. 7 groups' attributes: {"camera": {...}, ...}


_ROOT = ("dfdcal_version", "created_utc", "table_id", "source_sha256")
#: Root attributes required from format_version 1.1 (sec. 3, 5.1).
_ROOT_1_1 = (CONTENT_ATTR, "source_content_sha256")
#: /capture (optional group, format 1.1, sec. 7): required attributes when present, and
#: the optional image size.
_CAPTURE = ("response", "black_level", "white_level")
_CAPTURE_SIZE = ("image_width_px", "image_height_px")
_RESPONSE = re.compile(r"^(linear|srgb|gamma:\d+(\.\d*)?([eE][-+]?\d+)?)$")
_CAMERA = ("focal_length_m", "focus_distance_m", "pixel_pitch_m", "f_number_1", "f_number_2")
_GROUPS = {"camera": _CAMERA,
           "regularization": ("lambda_smooth", "lambda_tail", "smooth_operator",
                              "tail_operator", "kernel_size"),
           "provenance": ("family", "command_line", "parameters")}
#: The group attributes that are strings (sec. 6); the others of _GROUPS are numbers.
_GROUP_STRINGS = {"regularization": ("smooth_operator", "tail_operator"),
                  "provenance": ("family", "command_line", "parameters")}
_REQUIRED = ("depth_m", "h3", "h3_profile", "h1", "h2", "residual", "residual_profile")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_UTC = re.compile(r"[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\.[0-9]+)?Z")


def table_id(depth_m, h3, h1, h2) -> str:
    """sha256 (hex) over the little-endian bytes of /depth_m (float64) then /h3, /h1, /h2
    (float32, C order): identical tables have the same id (docs/table-format.md sec. 5)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(depth_m, "<f8").tobytes())
    for k in (h3, h1, h2):
        h.update(np.ascontiguousarray(k, "<f4").tobytes())
    return h.hexdigest()


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


# --------------------------------------------------------------------------- content hash

class ContentError(ValueError):
    """A file whose objects cannot be put into the content hash of sec. 5.1 (a link, an
    unsupported type, a dataset whose chunks do not match its shape, unreadable data)."""


def _utf8(text) -> bytes:
    return text if isinstance(text, bytes) else str(text).encode("utf-8")


def _field(b: bytes) -> bytes:
    """A length-prefixed byte string: uint64 little-endian length, then the bytes."""
    return struct.pack("<Q", len(b)) + b


def _encode_value(v) -> bytes:
    """A value of sec. 5.1: type tag, item size, rank, dimensions, then the elements
    (numbers as little-endian bytes of their stored size, strings length-prefixed UTF-8)."""
    if isinstance(v, (h5py.Reference, h5py.RegionReference)) or (
            isinstance(v, np.ndarray) and h5py.check_ref_dtype(v.dtype) is not None):
        raise ContentError("an object reference is not a type the format uses")
    a = np.asarray(v)
    kind = a.dtype.kind
    if kind in "OSU":
        tag, size = b"s", 0
        body = b"".join(_field(_utf8(x).rstrip(b"\0")) for x in a.reshape(-1).tolist())
    elif kind in "biuf":
        tag = b"i" if kind == "b" else kind.encode()
        a = a.astype("<i1") if kind == "b" else a.astype(a.dtype.newbyteorder("<"))
        size, body = a.dtype.itemsize, np.ascontiguousarray(a).tobytes()
    else:
        raise ContentError(f"type {a.dtype} is not one the format uses")
    return tag + bytes([size]) + struct.pack(f"<Q{a.ndim}Q", a.ndim, *a.shape) + body


def chunk_problem(ds: h5py.Dataset) -> str | None:
    """Why a chunked dataset's stored chunks do not cover its declared shape (a corrupted
    shape or chunk index), checked from metadata before any data is read; else None."""
    if not ds.chunks:
        return None
    expected = int(np.prod([-(-s // c) for s, c in zip(ds.shape, ds.chunks)]))
    stored = ds.id.get_num_chunks()
    if stored != expected:
        return (f"declares shape {ds.shape} in chunks of {ds.chunks} ({expected} chunks) but "
                f"stores {stored}: its metadata is corrupted")
    return None


def _read(ds: h5py.Dataset, path: str):
    """A dataset's data for the content hash, after the metadata checks that bound what a
    hostile file can make the reader allocate (``dataset_problem``, ``chunk_problem``)."""
    problem = dataset_problem(ds, MAX_READ_BYTES, kinds="fiuS") or chunk_problem(ds)
    if problem:
        raise ContentError(f"{path}: {problem}")
    try:
        return ds[()]
    except OSError as e:
        raise ContentError(f"{path}: cannot be read, its Fletcher-32 checksum or compressed "
                           f"data is corrupted ({str(e).splitlines()[0]})") from None


def _hash_object(h, obj, path: str, known: dict) -> None:
    """Object record, its attribute records, then its members (groups), sec. 5.1."""
    if isinstance(obj, h5py.Datatype):
        raise ContentError(f"{path}: is a named datatype; the format has none")
    if isinstance(obj, h5py.Dataset):
        data = known[path] if path in known else _read(obj, path)
        try:
            h.update(b"D" + _field(_utf8(path)) + _encode_value(data))
        except ContentError as e:
            raise ContentError(f"{path}: {e}") from None
    else:
        h.update(b"G" + _field(_utf8(path)))
    for name in sorted(obj.attrs, key=_utf8):
        if path == "/" and name in CONTENT_EXCLUDED:
            continue
        try:
            value = _encode_value(obj.attrs[name])
        except ContentError as e:
            raise ContentError(f"{path} attribute {name}: {e}") from None
        h.update(b"A" + _field(_utf8(path)) + _field(_utf8(name)) + value)
    if isinstance(obj, h5py.Group):
        for name in sorted(obj, key=_utf8):
            if not isinstance(obj.get(name, getlink=True), h5py.HardLink):
                raise ContentError(f"{path.rstrip('/')}/{name}: is a soft or external link; "
                                   "the format has none")
            _hash_object(h, obj[name], f"{path.rstrip('/')}/{name}", known)


def content_sha256(f: h5py.File, known: dict | None = None) -> str:
    """The content hash of an open dfdcal HDF5 file (docs/table-format.md sec. 5.1): SHA-256
    over every group, dataset and attribute except the root's CONTENT_EXCLUDED, in a
    canonical order and encoding, independent of HDF5's storage layout.

    ``known`` maps dataset paths ("/h3") to data already read, to read them only once.
    Raises ContentError when an object cannot be hashed (link, unsupported type, corrupted
    metadata or checksum)."""
    h = hashlib.sha256()
    try:
        _hash_object(h, f, "/", known or {})
    except (OSError, KeyError, RuntimeError) as e:   # metadata HDF5 cannot follow
        raise ContentError(f"an object cannot be read ({str(e).splitlines()[0]})") from None
    return h.hexdigest()


def content_problem(f: h5py.File, known: dict | None = None) -> str | None:
    """None when the root attribute content_sha256 matches ``content_sha256(f)``, or when a
    format_version 1.0 file has none (sec. 3.1); else the reason, one line."""
    stored = f.attrs.get(CONTENT_ATTR)
    if stored is None:
        v = re.fullmatch(r"\d+\.(\d+)", _text(f.attrs.get("format_version", "")))
        if v is not None and int(v.group(1)) == 0:
            return None
        return f"root attribute {CONTENT_ATTR} is missing (required from format_version 1.1)"
    if not isinstance(stored, (str, bytes)) or not _HEX64.match(_text(stored)):
        return f"root attribute {CONTENT_ATTR} is not 64 lowercase hex digits"
    try:
        actual = content_sha256(f, known)
    except ContentError as e:
        return str(e)
    if actual != _text(stored):
        return (f"root attribute {CONTENT_ATTR} does not match the file's content (changed or "
                "corrupted after writing)")
    return None


def _attr(v):
    """An HDF5 attribute value as Python: strings decoded, numpy scalars unwrapped."""
    if isinstance(v, (bytes, str)):
        return _text(v)
    return v.item() if isinstance(v, np.generic) else v


# --------------------------------------------------------------------------- hostile files
# Every reader of a dfdcal HDF5 file (this module's and dfdcal.io's) opens it with
# ``open_hdf5``, reaches objects with ``member`` and checks ``dataset_problem`` and
# ``safe_attrs`` before reading anything, so that no file can make it allocate more than the
# caps below, follow a link, or read an attribute of an unexpected type (docs/hardening.md).

#: Caps on what a table may declare (docs/table-format.md sec. 2.3). Entries: the default is
#: 64 and 1/D-uniform entries finer than 1/4096 of the range are below any depth resolution.
MAX_ENTRIES = 4096
#: Kernel sizes k and m: a 1023 px kernel is a blur diameter of ~1000 px, five times the
#: largest kernel `dfdcal plan` recommends for any range it accepts.
MAX_KERNEL = 1023
#: Bytes of all datasets a reader reads (declared shape x item size): 2 GiB is 8 x the
#: largest table of the caps above that has a sensible shape (K = 256, k = m = 511).
MAX_READ_BYTES = 2 << 30
#: Links in one group and attributes on one object: the formats have fewer than 40 of each.
MAX_MEMBERS = 4096
MAX_ATTRS = 256
#: One attribute's declared bytes (command lines and JSON parameters are < 10 KiB).
MAX_ATTR_BYTES = 1 << 20


class Unreadable(str):
    """The value ``safe_attrs`` gives an attribute it refused to read: a string saying why,
    so that a check of the attribute's type or format fails naming the reason."""

    def __repr__(self):
        return f"<{self}>"


def open_hdf5(path):
    """(h5py.File open for reading, None) or (None, the reason it cannot be opened). Only a
    regular file is opened: a FIFO or device would block or never end."""
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        return None, f"cannot be read ({e.strerror or e.__class__.__name__})"
    if not stat.S_ISREG(mode):
        return None, "is not a regular file (a folder, FIFO or device); pass an HDF5 file"
    try:
        f = h5py.File(path, "r")
        problem = _global_heap_problem(path, f.id.get_create_plist().get_sizes()[1])
    except (OSError, ValueError, RuntimeError) as e:
        return None, f"not a readable HDF5 file ({e.__class__.__name__}: {str(e).splitlines()[0]})"
    if problem:
        f.close()
        return None, problem
    return f, None


#: Signature and version of an HDF5 global heap collection (HDF5 file format spec III.E), the
#: storage of variable-length strings; its header is 8 bytes + the collection size.
_GCOL = b"GCOL\x01\x00\x00\x00"
_HEAP_OBJECT_HEADER = 16


def _global_heap_problem(path, length_size: int) -> str | None:
    """Why a global heap collection of the file is corrupt, or None. Walks every collection
    as HDF5 does when it reads a variable-length string, refusing the object sizes on which
    that walk would not advance (HDF5 then loops forever: a bit flip in a size field made
    every attribute read of a table hang) or would leave the collection."""
    import mmap

    with open(path, "rb") as fh:
        if os.fstat(fh.fileno()).st_size < len(_GCOL):
            return None
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as m:
            at = m.find(_GCOL)
            while at >= 0:
                size = int.from_bytes(m[at + 8:at + 8 + length_size], "little")
                start, end = at + 8 + length_size, at + size
                if size < start - at or end > len(m):
                    return f"global heap at byte {at} declares {size} bytes, past the end of the file (corrupt strings)"
                p = start
                while p + _HEAP_OBJECT_HEADER <= end:
                    index = int.from_bytes(m[p:p + 2], "little")
                    n = int.from_bytes(m[p + 8:p + 8 + length_size], "little")
                    need = n if index == 0 else _HEAP_OBJECT_HEADER + -(-n // 8) * 8
                    if need <= 0 or p + need > end:
                        return (f"global heap at byte {at}: object {index} declares {n} bytes, "
                                "which its collection cannot hold (corrupt strings)")
                    p += need
                at = m.find(_GCOL, end)
    return None


def _encoded(name) -> bytes:
    """An HDF5 name as bytes (h5py gives names that are not valid UTF-8 as bytes)."""
    return name if isinstance(name, bytes) else name.encode()


_LINK_KINDS = {h5py.h5l.TYPE_SOFT: "a soft", h5py.h5l.TYPE_EXTERNAL: "an external"}


def member(group, name: str):
    """(object, None) for a hard link ``name`` of ``group``; (None, None) when there is no
    such link; (None, reason) for a soft, external or user-defined link, which is never
    followed (it could point to any file, or to a FIFO that blocks the reader)."""
    try:
        kind = group.id.links.get_info(_encoded(name)).type
    except (KeyError, RuntimeError, ValueError):
        return None, None
    if kind != h5py.h5l.TYPE_HARD:
        return None, (f"is {_LINK_KINDS.get(kind, 'a user-defined')} link; links are refused "
                      "(write the object itself)")
    try:
        return group[name], None
    except (KeyError, OSError, RuntimeError, ValueError, TypeError) as e:
        return None, f"cannot be opened ({e.__class__.__name__}: {str(e).splitlines()[0]})"


def member_names(group) -> tuple[list[str] | None, str | None]:
    """(link names of ``group``, None), or (None, reason) when it has more than
    ``MAX_MEMBERS``; the names are not resolved (no link is followed)."""
    try:
        n = group.id.get_num_objs()
    except (OSError, RuntimeError, ValueError) as e:
        return None, f"its members cannot be listed ({e.__class__.__name__})"
    if n > MAX_MEMBERS:
        return None, f"has {n} members, more than the cap of {MAX_MEMBERS}"
    return list(group.keys()), None


def dataset_problem(ds, max_bytes: int, kinds: str = "fiu") -> str | None:
    """None when ``ds`` may be read: its data are in this file (not virtual, no external
    storage), its numpy kind is in ``kinds`` ("S" for strings) and its declared size and
    chunk size are at most ``max_bytes``; else the reason. Reads metadata only."""
    try:
        if ds.is_virtual or ds.id.get_create_plist().get_external_count():
            return "keeps its data in other files (virtual or external storage); refused"
        dt, shape, chunks = ds.dtype, ds.shape, ds.chunks
    except (OSError, RuntimeError, ValueError, TypeError) as e:
        return f"has an unsupported type or layout ({e.__class__.__name__}: {str(e).splitlines()[0]})"
    string = "S" in kinds and h5py.check_string_dtype(dt) is not None
    if not (string or (dt.kind in kinds and dt.fields is None and dt.itemsize <= 8)):
        return f"has type {dt}, expected {'a string' if kinds == 'S' else 'numbers'}"
    if shape is None:
        return "has no data (null dataspace)"
    size = max(int(np.prod(shape, dtype=object)), int(np.prod(chunks or (), dtype=object)))
    if size * dt.itemsize > max_bytes:
        return (f"declares {' x '.join(map(str, shape)) or 'scalar'} {dt} values "
                f"({size * dt.itemsize / 2**20:.0f} MiB), above the reader's cap of "
                f"{max_bytes / 2**20:.0f} MiB")
    return None


def _attr_problem(aid) -> str | None:
    """Why an attribute (low-level h5py AttrID) is not a plain string, number or small
    numeric array, from its metadata; None when it may be read."""
    dt, shape = aid.dtype, aid.shape
    if h5py.check_string_dtype(dt) is None and not (dt.kind in "fiub" and dt.fields is None):
        return f"has type {dt}, not a string or number"
    if shape is None or len(shape) > 1:
        return f"has shape {shape}, not a scalar or a list"
    if int(np.prod(shape)) * dt.itemsize > MAX_ATTR_BYTES:
        return f"declares more than {MAX_ATTR_BYTES} bytes"
    return None


def safe_attrs(obj) -> tuple[dict, str | None]:
    """({name: value}, None) for an object's attributes, each checked by its metadata before
    it is read: strings decoded, numbers as Python scalars, small lists as arrays; an
    attribute of another type or shape, or that cannot be read, is an ``Unreadable``.
    (``{}``, reason) when the object has more than ``MAX_ATTRS`` attributes."""
    try:
        n = len(obj.attrs)
    except (OSError, RuntimeError, ValueError) as e:
        return {}, f"its attributes cannot be listed ({e.__class__.__name__})"
    if n > MAX_ATTRS:
        return {}, f"has {n} attributes, more than the cap of {MAX_ATTRS}"
    out = {}
    for name in obj.attrs.keys():
        try:
            problem = _attr_problem(h5py.h5a.open(obj.id, _encoded(name)))
            out[name] = Unreadable(problem) if problem else _attr(obj.attrs[name])
        except (OSError, RuntimeError, ValueError, TypeError, KeyError) as e:
            out[name] = Unreadable(f"cannot be read ({e.__class__.__name__})")
    return out, None


def _number(v) -> float | None:
    """A number attribute as float (sec. 2.1), None when it is not a number."""
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) \
            and np.isfinite(v):
        return float(v)
    return None


def version_problem(attrs, name: str = FORMAT, version: str = FORMAT_VERSION,
                    hint: str = "not an h3 table; build one with `dfdcal build-table`") -> str | None:
    """The format name and major version of a dfdcal file (docs/table-format.md sec. 3.1,
    the rule of every dfdcal HDF5 format): None when a reader of ``version`` can read it
    (any minor version of its major), else the reason. ``hint`` says what to pass instead."""
    fmt = attrs.get("format")
    if fmt is None or _text(fmt) != name:
        shown = _text(fmt) if isinstance(fmt, bytes) else fmt
        return f"root attribute format is {shown!r}, expected {name!r} ({hint})"
    v = attrs.get("format_version")
    m = (re.fullmatch(r"([0-9]+)\.([0-9]+)", _text(v)) if isinstance(v, (str, bytes))
         else None)                                 # a string (sec. 3.1), ASCII digits
    if m is None:
        return f"root attribute format_version is {v!r}, expected 'MAJOR.MINOR' like {version!r}"
    major, ours = int(m.group(1)), int(version.split(".")[0])
    if major > ours:
        return f"format_version {_text(v)} is newer than this reader ({version}): upgrade dfdcal to read it"
    if major < ours:
        return f"format_version {_text(v)} is older than any version this reader knows ({version})"
    return None


def _minor(attrs: dict) -> int:
    """The minor version of a file whose format and major version were checked."""
    return int(_text(attrs["format_version"]).split(".")[1])


def _utc_ok(v) -> bool:
    """created_utc: a string YYYY-MM-DDTHH:MM:SS[.f]Z naming a real date and time."""
    import datetime

    text = _text(v) if isinstance(v, (str, bytes)) else None
    if text is None or not _UTC.fullmatch(text):
        return False
    try:
        datetime.datetime.strptime(text[:19], "%Y-%m-%dT%H:%M:%S")
    except ValueError:
        return False
    return True


def _root_problems(attrs: dict) -> list[str]:
    """Checklist item 3: root attributes (format and version are checked first)."""
    names = _ROOT + (_ROOT_1_1 if _minor(attrs) >= 1 else ())
    problems = [f"root attribute {a} is missing" for a in names if a not in attrs]
    if "created_utc" in attrs and not _utc_ok(attrs["created_utc"]):
        problems.append(f"root attribute created_utc {_text(attrs['created_utc'])!r} is not "
                        "ISO 8601 UTC (YYYY-MM-DDTHH:MM:SSZ)")
    problems += [f"root attribute {a} is not 64 lowercase hex digits"
                 for a in ("table_id", "source_sha256", "source_content_sha256")
                 if a in attrs and not _HEX64.match(_text(attrs[a]))]
    return problems


_OPTIONAL = ("depth_sigma_m",)


def _shape_problem(name: str, ds) -> str | None:
    """Caps on a table dataset's declared shape (sec. 2.3): rank <= 3, K <= MAX_ENTRIES,
    kernel sides <= MAX_KERNEL; checked before its data are read."""
    shape = ds.shape or ()
    if len(shape) > 3:
        return f"has {len(shape)} dimensions; no table dataset has more than 3"
    if shape and shape[0] > MAX_ENTRIES:
        return f"declares {shape[0]} entries, more than the cap of {MAX_ENTRIES}"
    if any(n > MAX_KERNEL for n in shape[1:]):
        return f"declares kernels of {' x '.join(map(str, shape[1:]))} px, above the cap of {MAX_KERNEL}"
    return None


def _read_dataset(name: str, ds, budget: int, problems) -> np.ndarray | None:
    """One table dataset's data, after its metadata passed the checks of sec. 2.2-2.3;
    None after saying why not. Read fully, so that HDF5 verifies every chunk's Fletcher-32."""
    if not isinstance(ds, h5py.Dataset):
        problems.append(f"/{name}: MUST be a dataset")
        return None
    problem = dataset_problem(ds, budget) or _shape_problem(name, ds) or chunk_problem(ds)
    if problem:
        problems.append(f"/{name}: {problem}")
        return None
    if not (ds.chunks and ds.compression == "gzip" and ds.shuffle and ds.fletcher32):
        problems.append(f"/{name}: MUST be stored with gzip + shuffle + fletcher32 "
                        f"(has compression={ds.compression}, shuffle={ds.shuffle}, "
                        f"fletcher32={ds.fletcher32})")
    try:
        return np.asarray(ds[()])   # scalar datasets too
    except (OSError, RuntimeError, ValueError, TypeError) as e:
        problems.append(f"/{name}: cannot be read, its Fletcher-32 checksum or compressed "
                        f"data is corrupted ({str(e).splitlines()[0]}); rebuild the table")
    return None


def _read_datasets(f, problems) -> dict:
    """Checklist items 4-6: the datasets of sec. 4 (other datasets are ignored, sec. 2),
    each reached without following links, checked by its metadata and then read."""
    data, budget = {}, MAX_READ_BYTES
    for name in (*_REQUIRED, *_OPTIONAL):
        ds, problem = member(f, name)
        if problem:
            problems.append(f"/{name}: {problem}")
        elif ds is None:
            if name in _REQUIRED:
                problems.append(f"/{name}: required dataset is missing")
        else:
            a = _read_dataset(name, ds, budget, problems)
            if a is not None:
                data[name] = a
                budget -= a.nbytes
    return data


def _check_kernels(name, a, ndim, problems, size=None) -> bool:
    """float32 dtype, rank, finiteness, square odd kernels (rank 3), last dimension
    ``size`` and unit sums (rank >= 2); False when the values cannot be used further."""
    if a is None:
        return False
    if a.dtype != np.dtype("<f4"):
        problems.append(f"/{name}: dtype is {a.dtype}, MUST be float32")
        if a.dtype.kind not in "fiu":
            return False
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
        bad = np.flatnonzero(np.abs(sums - 1.0) > SUM_TOL)
        if bad.size:
            problems.append(f"/{name}: entries {bad[:5].tolist()}{'...' if bad.size > 5 else ''} "
                            f"do not sum to 1 (e.g. {sums[bad[0]]:.6f}; tolerance {SUM_TOL:g})")
    return True


def _check_depth(depth, problems) -> int | None:
    """Checklist item 7; returns K when /depth_m is usable."""
    if depth is None:
        return None
    if depth.dtype != np.float64 or depth.ndim != 1 or depth.size < 2:
        problems.append(f"/depth_m: MUST be float64 with shape [K], K >= 2 "
                        f"(has {depth.dtype} {depth.shape})")
    elif not (np.all(np.isfinite(depth)) and np.all(depth > 0) and np.all(np.diff(depth) > 0)):
        problems.append("/depth_m: MUST be finite, positive and strictly increasing")
    else:
        return depth.size
    return None


def _dataset_problems(d: dict, problems) -> int | None:
    """Checklist items 6-9 on the data read (``d``); returns the h3 kernel size k."""
    req = {n: d.get(n) for n in _REQUIRED}
    K = _check_depth(req["depth_m"], problems)
    k = req["h3"].shape[1] if _check_kernels("h3", req["h3"], 3, problems) else None
    _check_kernels("h3_profile", req["h3_profile"], 2, problems, size=k)
    for name in ("residual", "residual_profile"):
        if _check_kernels(name, req[name], 1, problems) and np.any(req[name] < 0):
            problems.append(f"/{name}: residuals MUST be >= 0")
    ok = [_check_kernels(n, req[n], 3, problems) for n in ("h1", "h2")]
    if all(ok) and req["h1"].shape != req["h2"].shape:
        problems.append("/h1 and /h2 MUST have the same shape")
    s = d.get("depth_sigma_m")
    if s is not None and (s.dtype != np.float64 or s.ndim != 1 or not np.all(np.isfinite(s))
                          or np.any(s < 0)):
        problems.append("/depth_sigma_m: MUST be float64 [K], finite and >= 0")
    if K is not None:
        for n in (*_REQUIRED[1:], "depth_sigma_m"):
            if n in d and d[n].shape[:1] != (K,):
                problems.append(f"/{n}: first dimension is {d[n].shape[:1]}, MUST equal K = {K}")
    return k


def _group_problems(f, k, problems) -> dict:
    """Checklist item 10: /camera, /regularization, /provenance and the optional /capture;
    returns their attributes (other groups are ignored, sec. 2)."""
    groups = {}
    for g, names in _GROUPS.items():
        obj, problem = member(f, g)
        if problem is None and obj is not None and not isinstance(obj, h5py.Group):
            problem = "MUST be a group"
        if problem is None and obj is not None:
            groups[g], problem = safe_attrs(obj)
        if problem or obj is None:
            problems.append(f"/{g}: {problem or 'required group is missing'}")
            continue
        problems += [f"/{g}: required attribute {n} is missing"
                     for n in names if n not in groups[g]]
    cam = groups.get("camera", {})
    if all(n in cam for n in _CAMERA):
        vals = {n: _number(cam[n]) for n in _CAMERA}
        if any(v is None for v in vals.values()):
            problems.append("/camera: attributes MUST be finite numbers")
        elif not all(v > 0 for v in vals.values()):
            problems.append("/camera: attributes MUST be positive")
        elif not vals["f_number_1"] > vals["f_number_2"]:
            problems.append("/camera: f_number_1 (image 1, the smaller aperture) MUST exceed "
                            "f_number_2")
    reg = groups.get("regularization", {})
    for n in ("kernel_size", "lambda_smooth", "lambda_tail"):
        if n in reg and _number(reg[n]) is None:
            problems.append(f"/regularization: {n} MUST be a number")
    for g, names in _GROUP_STRINGS.items():
        problems += [f"/{g}: {n} MUST be a string" for n in names
                     if n in groups.get(g, {}) and not isinstance(groups[g][n], (str, bytes))]
    size = _number(reg.get("kernel_size"))
    if size is not None and k is not None and size != k:
        problems.append(f"/regularization: kernel_size {size:g} != /h3 "
                        f"kernel size {k}")
    problems += [f"/regularization: {n} MUST be >= 0" for n in ("lambda_smooth", "lambda_tail")
                 if _number(reg.get(n)) is not None and not _number(reg[n]) >= 0]
    obj, problem = member(f, "capture")           # optional (format 1.1, sec. 7)
    if problem is None and obj is not None and not isinstance(obj, h5py.Group):
        problem = "MUST be a group"
    if problem is None and obj is not None:
        groups["capture"], problem = safe_attrs(obj)
    if problem:
        problems.append(f"/capture: {problem}")
    elif "capture" in groups:
        problems += _capture_problems(groups["capture"])
    return groups


def _capture_problems(cap: dict) -> list[str]:
    """Checklist item 10 for the optional /capture group (format 1.1, sec. 7)."""
    problems = [f"/capture: required attribute {n} is missing" for n in _CAPTURE if n not in cap]
    if "response" in cap and not (isinstance(cap["response"], str)
                                  and _RESPONSE.match(cap["response"])):
        problems.append(f"/capture: response {cap['response']!r} MUST be linear, srgb or "
                        "gamma:<g>")
    levels = [_number(cap.get(n)) for n in ("black_level", "white_level")]
    if all(n in cap for n in ("black_level", "white_level")) and not (
            None not in levels and np.isfinite(levels).all() and levels[0] < levels[1]):
        problems.append("/capture: black_level and white_level MUST be finite numbers with "
                        "black_level < white_level")
    if "channel" in cap and not isinstance(cap["channel"], str):
        problems.append("/capture: channel MUST be a string")
    size = [cap.get(n) for n in _CAPTURE_SIZE]
    if any(v is not None for v in size) and not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in size):
        problems.append("/capture: image_width_px and image_height_px MUST both be positive "
                        "integers when either is present")
    return problems


def _inspect(f, path: str) -> tuple[list[str], TableFile | None]:
    """The checklist of docs/table-format.md sec. 8, in order, on an open file; with the
    contents read on the way."""
    attrs, fatal = safe_attrs(f)
    fatal = fatal and f"root group: {fatal}" or version_problem(attrs)
    if fatal:
        return [fatal], None
    problems = _root_problems(attrs)
    d = _read_datasets(f, problems)
    k = _dataset_problems(d, problems)
    groups = _group_problems(f, k, problems)
    if not problems and _text(attrs["table_id"]) != table_id(d["depth_m"], d["h3"], d["h1"],
                                                             d["h2"]):
        problems.append("root attribute table_id does not match the sha256 of /depth_m, /h3, "
                        "/h1, /h2 (data changed after writing)")
    if not problems:
        content = content_problem(f, {f"/{n}": v for n, v in d.items()})
        problems += [content] if content else []
    return problems, TableFile(path, attrs, d, groups)


#: What h5py and numpy may raise on a file that defeats the checks above (a corrupt B-tree,
#: heap or type message): the validator reports it instead of raising.
_READ_ERRORS = (OSError, RuntimeError, ValueError, TypeError, KeyError, IndexError,
                MemoryError, OverflowError, UnicodeError)


def _checked(f, path: str) -> tuple[list[str], TableFile | None]:
    """``_inspect``, with any reading error reported as a problem (one line)."""
    try:
        return _inspect(f, path)
    except _READ_ERRORS as e:
        return [f"cannot be read ({e.__class__.__name__}: {str(e).splitlines()[0] if str(e) else ''})"], None


def check_table(source) -> list[str]:
    """Every MUST of docs/table-format.md that a table violates (empty list: valid).

    The one validator of the format: ``dfdcal validate``, ``load_table`` and dfdcal's
    writer all run it. Checks, in the order of the checklist (sec. 8): format and major
    version (nothing else when they fail), root attributes, dataset filters, Fletcher-32
    checksums, dataset dtypes/shapes, strictly increasing depths, unit-sum odd square
    kernels, residuals, the /camera (f_number_1 > f_number_2), /regularization,
    /provenance and /capture attributes, the table_id and the content hash (sec. 5.1).
    Never raises for a bad file.

    Parameters
    ----------
    source : path or h5py.File
        A file name, or a file already open for reading.
    """
    if isinstance(source, h5py.File):
        return _checked(source, source.filename)[0]
    f, problem = open_hdf5(source)
    if f is None:
        return [problem]
    with f:
        return _checked(f, str(source))[0]


def read_table_file(path) -> TableFile:
    """The contents of a table file as stored, after ``check_table`` found no problem;
    raises ``TableError`` (naming the file and every problem) otherwise."""
    path = str(path)
    f, problem = open_hdf5(path)
    if f is None:
        raise TableError(path, [problem])
    with f:
        problems, contents = _checked(f, path)
    if problems:
        raise TableError(path, problems)
    return contents


def load_table(path) -> Table:
    """Open and validate a dfdcal h3 table (docs/table-format.md, version 1.x).

    Applies ``check_table``, the checks of ``dfdcal validate``; raises ``TableError`` with
    one line naming the file and every violation.
    """
    t = read_table_file(path)

    def frozen(a):
        if a is None:
            return None
        a = np.array(a, dtype=np.float64)
        a.flags.writeable = False
        return a

    cam = t.groups["camera"]
    return Table(path=t.path, format_version=t.attrs["format_version"],
                 table_id=t.attrs["table_id"],
                 camera=TableCamera(**{n: float(cam[n]) for n in _CAMERA}),
                 depth_m=frozen(t.data["depth_m"]), h3=frozen(t.data["h3"]),
                 h1=frozen(t.data["h1"]), h2=frozen(t.data["h2"]),
                 residual=frozen(t.data["residual"]),
                 depth_sigma_m=frozen(t.data.get("depth_sigma_m")), attrs=t.attrs,
                 capture=t.groups.get("capture"))


# --------------------------------------------------------------------------- cost volume

def window_bounds(size: int, window: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) [size] of every output pixel's compared rows along one axis, in rows of the
    *convolution domain* (image row r + k // 2 for domain row r, r < size - k + 1).

    The compared region of pixel p is its window, rows p - N//2 .. p - N//2 + N - 1,
    intersected with the domain: the rows where a k x k convolution has its whole support
    inside the image. Near the border the window is cut (a partial window; the data beyond
    the image are unknown, so none are invented)."""
    p = np.arange(size) - window // 2 - k // 2
    domain = size - k + 1
    return np.clip(p, 0, domain), np.clip(p + window, 0, domain)


def _box(x: np.ndarray, rows, cols) -> np.ndarray:
    """Sums of x over the regions rows[0][i] .. rows[1][i] - 1, cols[0][j] .. cols[1][j] - 1
    of its last two axes, for every (i, j): integral images (float64 cumulative sums) read
    at the clipped region bounds, so a partial window costs the same as a whole one."""
    out = x
    for axis, (lo, hi) in ((x.ndim - 2, rows), (x.ndim - 1, cols)):
        shape = list(out.shape)
        shape[axis] += 1
        c = np.zeros(shape)
        lead = (slice(None),) * axis
        np.cumsum(out, axis=axis, dtype=np.float64, out=c[lead + (slice(1, None),)])
        out = np.take(c, hi, axis=axis) - np.take(c, lo, axis=axis)
    return out


class _Convolver:
    """Valid 2-D convolution of image blocks with a fixed kernel stack, by FFT.

    The circular convolution of a block (zero-padded to a fast length) with a kernel
    placed at the origin equals the linear one wherever the kernel lies inside the block,
    which is exactly the valid region.

    With ``rank_tol`` the stack is replaced by its truncated SVD, kernels[e] =
    sum_r coef[e, r] basis[r], keeping the fewest terms whose relative Frobenius error is
    <= rank_tol: a block is then convolved with the r basis kernels only, and each entry's
    result is a linear combination of those r images.
    """

    def __init__(self, kernels: np.ndarray, block_shape: tuple[int, int], workers: int,
                 rank_tol: float | None = None):
        K, k = kernels.shape[0], kernels.shape[-1]
        self.k, self.entries = k, K
        # One FFT size for every tile (edge tiles are smaller): kernel spectra computed once.
        self.shape = (_fast_len(block_shape[0]), _fast_len(block_shape[1]))
        self.kw = {"workers": workers} if _FFT_KW else {}
        self.coef = None
        basis = kernels
        if rank_tol is not None:
            u, sv, vt = np.linalg.svd(kernels.reshape(K, -1), full_matrices=False)
            tail = np.sqrt(np.cumsum(sv[::-1] ** 2)[::-1]) / np.linalg.norm(sv)  # error at rank r
            r = int(np.argmax(np.append(tail, 0.0) <= rank_tol))
            if r < K:
                self.coef, basis = u[:, :r] * sv[:r], vt[:r].reshape(r, k, k)
        self.rank = basis.shape[0]
        self.spectra = _fft.rfft2(basis, self.shape, axes=(-2, -1), **self.kw)

    def bind(self, block: np.ndarray):
        """A function sel -> valid convolutions of ``block`` with kernels[sel]
        ([entries, H - k + 1, W - k + 1]); the block's FFT is computed once."""
        H, W = block.shape
        k = self.k
        spec = _fft.rfft2(block, self.shape, **self.kw)

        def conv(spectra):
            out = _fft.irfft2(spectra * spec, self.shape, axes=(-2, -1), **self.kw)
            return out[:, k - 1:H, k - 1:W]

        if self.coef is None:
            return lambda sel: conv(self.spectra[sel])
        images = np.ascontiguousarray(conv(self.spectra)).reshape(self.rank, -1)
        return lambda sel: (self.coef[sel] @ images).reshape(-1, H - k + 1, W - k + 1)


def _cost_block(b1, b2, conv1, conv2, rows, cols, chunk: int = 4):
    """Normalized cost and gain of the compared regions of an image block pair.

    The blocks cover the convolution support of the regions: their valid convolutions
    (the block less k - 1 rows and columns) are the domain rows and columns the region
    bounds ``rows``, ``cols`` (``window_bounds``, relative to the block) index. Returns
    (cost float64 [K, h, w], gain float32 [K, h, w]), h = len(rows[0]). conv2 None = ratio
    (image 2 itself on the same domain). Entries are processed ``chunk`` at a time to bound
    the temporaries. A black region (S_aa S_bb = 0) carries no information: cost 1, gain NaN.
    """
    k = conv1.k
    K = conv1.entries
    h, w = len(rows[0]), len(cols[0])
    cost = np.empty((K, h, w))
    gain = np.empty((K, h, w), np.float32)
    conv_a = conv1.bind(b1)
    if conv2 is None:
        b = b2[k // 2:b2.shape[0] - (k - 1 - k // 2), k // 2:b2.shape[1] - (k - 1 - k // 2)]
        s_bb = _box(b * b, rows, cols)
    else:
        conv_b = conv2.bind(b2)
    for e in range(0, K, chunk):
        sel = slice(e, min(e + chunk, K))
        a = conv_a(sel)
        if conv2 is not None:
            b = conv_b(sel)
            s_bb = _box(b * b, rows, cols)
        s_ab = _box(a * b, rows, cols)
        s_aa = _box(a * a, rows, cols)
        with np.errstate(divide="ignore", invalid="ignore"):
            np.divide(s_ab, s_aa, out=gain[sel], casting="same_kind")
            c = cost[sel]
            np.multiply(s_ab, s_ab, out=c)
            s_aa *= s_bb
            c /= s_aa
        np.subtract(1.0, c, out=c)
        np.clip(c, 0.0, 1.0, out=c)
        black = s_aa == 0               # S_aa S_bb = 0 (NaN above passed through clip)
        c[black] = 1.0
        gain[sel][black] = np.nan
    return cost, gain


def _texture(b2: np.ndarray, k: int, rows, cols) -> np.ndarray:
    """Squared contrast var / mean^2 of image 2 over every compared region (the domain
    pixels of the block ``b2`` that the bounds ``rows``, ``cols`` select), where the cost
    of eq. (72) is summed."""
    c = b2[k // 2:b2.shape[0] - (k - 1 - k // 2), k // 2:b2.shape[1] - (k - 1 - k // 2)]
    count = np.outer(rows[1] - rows[0], cols[1] - cols[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = _box(c, rows, cols) / count
        c2 = np.maximum(_box(c * c, rows, cols) / count - mean**2, 0.0) / mean**2
    return np.where(np.isfinite(c2), c2, 0.0)


@dataclass(frozen=True)
class GainField:
    """Smooth brightness ratio image 2 / image 1 over an image of ``shape`` (H, W):
    g(x, y) = sum_j coef[j] x^p_j y^q_j, p_j + q_j <= degree, in coordinates scaled to
    [-1, 1] over the image (module docstring, "Brightness"). ``at`` evaluates it on any part
    of the image, so tiles of one image (dfdcal.depth.dask) share the whole image's field."""

    coef: np.ndarray
    degree: int
    shape: tuple[int, int]

    @staticmethod
    def terms(degree: int) -> list[tuple[int, int]]:
        return [(p, d - p) for d in range(degree + 1) for p in range(d + 1)]

    @staticmethod
    def tents(size: int, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(node pixels, weights [size, nodes]) of tents max(0, 1 - |x - x_j| / step) on
        nodes x_j every ``step`` pixels whose whole tent lies inside the image.

        Defocus moves light by up to the blur radius R; a sharp-edged block would gain or
        lose a share ~ R / step of its light at its edges, differently for the two blurs. A
        tent's weight is smooth, so the two blurs' means differ only at second order,
        ~ (R / step)^2 (the blur's variance times the weight's curvature)."""
        nodes = np.arange(step, size - step, step)
        x = np.arange(size)[:, None]
        return nodes, np.maximum(0.0, 1.0 - np.abs(x - nodes[None, :]) / step)

    @classmethod
    def node_means(cls, image, step: int):
        """Tent-weighted means of an image ([ny, nx], ``tents`` along both axes); ``image``
        may be any array with ``@`` (a dask array: the result is small)."""
        wy, wx = (cls.tents(n, step)[1] for n in image.shape)
        return (wy.T @ image @ wx) / np.outer(wy.sum(0), wx.sum(0))

    @classmethod
    def fit(cls, means1: np.ndarray, means2: np.ndarray, step: int, shape,
            degree: int = DEFAULT_GAIN_DEGREE) -> "GainField":
        """Least squares over the nodes, min sum (M_2 - g M_1)^2, of the two images'
        ``node_means`` M; the degree is lowered until there are GAIN_NODES_PER_TERM nodes per
        term. No usable fit (too small an image, black nodes): the constant 1 (then the
        per-window gain does it all)."""
        means1, means2 = np.asarray(means1, float), np.asarray(means2, float)
        while degree >= 0 and means1.size < GAIN_NODES_PER_TERM * len(cls.terms(degree)):
            degree -= 1
        shape = tuple(int(v) for v in shape)
        if degree >= 0:
            y, x = (cls._scaled(cls.tents(n, step)[0], n) for n in shape)
            a = (cls._basis(y, x, degree) * means1).reshape(len(cls.terms(degree)), -1).T
            with np.errstate(invalid="ignore"):
                coef = np.linalg.lstsq(a, means2.ravel(), rcond=None)[0]
            field = cls(coef, degree, shape)
            if np.all(np.isfinite(coef)) and field.positive():
                return field
        return cls(np.ones(1), 0, shape)

    def positive(self) -> bool:
        """Whether the field is > 0 on every pixel: at once where the constant term exceeds
        the sum of the other terms' |coef| (every |x^p y^q| < 1 in the scaled coordinates),
        else pixel by pixel, GAIN_CHECK_ROWS rows at a time (the field of a whole image may
        be larger than memory: dfdcal.depth.dask fits it)."""
        if self.coef[0] > np.sum(np.abs(self.coef[1:])):     # terms(): (0, 0) first
            return True
        return all(np.all(self.at(slice(r, r + GAIN_CHECK_ROWS)) > 0)
                   for r in range(0, self.shape[0], GAIN_CHECK_ROWS))

    @staticmethod
    def _scaled(pixel: np.ndarray, size: int) -> np.ndarray:
        return (2.0 * pixel + 1.0) / size - 1.0

    @classmethod
    def _basis(cls, y: np.ndarray, x: np.ndarray, degree: int) -> np.ndarray:
        return np.stack([np.outer(y**q, x**p) for p, q in cls.terms(degree)])

    def at(self, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """The field on image rows ``rows`` and columns ``cols`` (default: all), as the
        separable product Y C X^T of the powers of y and x and the coefficients."""
        y, x = (self._scaled(np.arange(size)[sl].astype(float), size)
                for sl, size in zip((rows, cols), self.shape))
        c = np.zeros((self.degree + 1, self.degree + 1))
        for value, (p, q) in zip(self.coef, self.terms(self.degree)):
            c[q, p] = value
        powers = np.arange(self.degree + 1)
        return (y[:, None] ** powers) @ c @ (x[:, None] ** powers).T


def gain_step(table: Table) -> int:
    """The node spacing of ``GainField`` for a table: GAIN_STEP_PER_KERNEL times the side
    of its PSFs /h1, /h2 (the blur's extent)."""
    return max(1, int(round(GAIN_STEP_PER_KERNEL * table.h1.shape[-1])))


def fit_gain_field(table: Table, image1, image2,
                   degree: int = DEFAULT_GAIN_DEGREE) -> GainField:
    """The ``GainField`` of a pair of whole images (``GainField.fit`` on nodes every
    ``gain_step(table)`` pixels)."""
    step = gain_step(table)
    i1, i2 = (np.asarray(i, dtype=np.float64) for i in (image1, image2))
    return GainField.fit(GainField.node_means(i1, step), GainField.node_means(i2, step),
                         step, i1.shape, degree)


def compared_centre(size: int, window: int, k: int) -> np.ndarray:
    """[size] image row (column) of the centre of each pixel's compared region along one
    axis (``window_bounds``): the pixel itself inside the image (p - 1/2 for an even N,
    whose window is centred half a pixel up-left), inward of it where the border cuts the
    window."""
    lo, hi = window_bounds(size, window, k)
    return (lo + hi - 1) / 2.0 + k // 2


class Recentring:
    """The interpolation of ``recentre_index`` for one image shape, window N and kernel side
    k: along each axis the pixels whose region's centre is not their own (the border bands),
    the two centres each is interpolated (or extrapolated) from, and the weights. It holds
    no image data, so an estimator builds it once and applies it to every map's index and
    index sd.

    Along each axis (the regions are separable) the estimates are values at the centres
    c(p) (``compared_centre``, less the half pixel of an even window's convention, kept),
    linearly interpolated to the pixels between the centres and extrapolated to those
    nearer the border than any centre, along the line through the outermost centre and the
    centre ``base`` N farther in."""

    def __init__(self, shape, window: int, k: int, base: float = RECENTRE_BASE_PER_WINDOW):
        half = (window - 1) / 2.0 - window // 2
        self.axes = [(axis, _resampling(compared_centre(shape[axis], window, k) - half,
                                        base * window)) for axis in (1, 0)]

    def apply(self, values: np.ndarray, sd: bool = False) -> np.ndarray:
        """``values`` [H, W] moved from the centres to the pixels (a new array).

        ``sd=True``: ``values`` are the estimates' standard deviations, carried through the
        same weights w_0, w_1: between neighbouring centres (windows that differ by a row or
        two, their errors alike) as w_0 s_0 + w_1 s_1; extrapolated, from centres ``base`` N
        apart (windows that share few pixels, errors independent) as
        sqrt(w_0^2 s_0^2 + w_1^2 s_1^2)."""
        out = np.array(values, dtype=float)
        for axis, plan in self.axes:
            _resample(out, plan, axis, sd)
        return out


def recentre_index(index: np.ndarray, window: int, k: int,
                   base: float = RECENTRE_BASE_PER_WINDOW, sd: bool = False) -> np.ndarray:
    """The index map moved from the centres of the compared regions to the pixels
    (``Recentring``; ``sd``: ``Recentring.apply``).

    A window compares its region (``window_bounds``) and so measures the depth there,
    weighted evenly: to first order the depth at the region's centre c(p). Inside the image
    c(p) = p; where the border cuts the window c(p) lies inward, moving half a pixel per
    pixel. Identity where the window is whole."""
    return Recentring(np.shape(index), window, k, base).apply(index, sd)


def _resampling(c: np.ndarray, base: float):
    """The plan of ``_resample`` for values given at the non-decreasing positions ``c``:
    (moved pixels, source index j0, j1, weight t of j1, extrapolated?) or None when every
    pixel is its own centre."""
    n = len(c)
    p = np.arange(n, dtype=float)
    moved = np.flatnonzero(c != p)
    if moved.size == 0:
        return None
    q = p[moved]
    j1 = np.clip(np.searchsorted(c, q, side="right"), 1, n - 1)
    j0 = j1 - 1
    first = min(int(np.searchsorted(c, c[0] + base)), n - 1)
    last = max(int(np.searchsorted(c, c[-1] - base, side="right")) - 1, 0)
    j0 = np.where(q < c[0], 0, np.where(q > c[-1], last, j0))
    j1 = np.where(q < c[0], first, np.where(q > c[-1], n - 1, j1))
    span = c[j1] - c[j0]
    t = np.where(span > 0, (q - c[j0]) / np.where(span > 0, span, 1.0), 0.0)
    return moved, j0, j1, t, (q < c[0]) | (q > c[-1])


def _resample(v: np.ndarray, plan, axis: int, sd: bool = False) -> None:
    """Values ``v`` (float) given at the centres of ``plan`` (``_resampling``) along ``axis``
    -> values at the pixels, in place. Only the moved pixels (the border bands) are
    computed (from the values before any is moved); the others stay."""
    if plan is None:
        return
    moved, j0, j1, t, beyond = plan
    src = np.moveaxis(v, axis, 0)
    shape = (-1,) + (1,) * (v.ndim - 1)
    t = t.reshape(shape)
    a, b = src[j0] * (1.0 - t), src[j1] * t
    value = a + b
    if sd:                              # standard deviations (``Recentring.apply``)
        value = np.where(beyond.reshape(shape), np.hypot(a, b), value)
    src[moved] = value


# --------------------------------------------------------------------------- minimum

@dataclass(frozen=True)
class _Minimum:
    entry: np.ndarray       # integer argmin
    index: np.ndarray       # fractional entry index
    cost: np.ndarray
    gain: np.ndarray
    curvature: np.ndarray   # second difference of the cost at the minimum (per entry^2)
    runner_up: np.ndarray   # lowest cost of another local minimum (or the maximum)
    at_end: np.ndarray


def parabola_offset(c_left, c_min, c_right):
    """Sub-entry offset of a minimum: the vertex of the parabola through three equally
    spaced costs, ``0.5 (c_l - c_r) / (c_l - 2 c_0 + c_r)`` entries from the middle one
    (0 where the three are not convex). Vectorized; the one sub-entry rule of dfdcal."""
    c_left, c_min, c_right = (np.asarray(c, dtype=float) for c in (c_left, c_min, c_right))
    den = c_left - 2.0 * c_min + c_right
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, 0.5 * (c_left - c_right) / den, 0.0)


def _minimum(cost: np.ndarray, gain: np.ndarray, outside=None) -> _Minimum:
    """Argmin over entries, refined by a parabola through the minimum and its neighbours.

    ``outside`` (fast mode: ``cost`` holds a window of the entries): (lowest local minimum,
    largest cost) of the entries outside the window, for the runner-up."""
    K = cost.shape[0]
    j = np.argmin(cost, axis=0)
    take = lambda v, i: np.take_along_axis(v, i[None], axis=0)[0]  # noqa: E731
    c0 = take(cost, j)
    cl = take(cost, np.maximum(j - 1, 0))
    cr = take(cost, np.minimum(j + 1, K - 1))
    interior = (j > 0) & (j < K - 1)
    den = cl - 2.0 * c0 + cr
    delta = np.where(interior, parabola_offset(cl, c0, cr), 0.0)
    # At a table end only one neighbour exists: its rise, doubled, stands in for curvature.
    curv = np.where(interior, den, 2.0 * np.where(j == 0, cr, cl) - 2.0 * c0)
    # Runner-up: the lowest other local minimum farther than UNIQUENESS_GAP entries.
    local = np.ones(cost.shape, bool)
    np.less_equal(cost[1:], cost[:-1], out=local[1:])
    local[:-1] &= cost[:-1] <= cost[1:]
    local &= np.abs(np.arange(K).reshape((K,) + (1,) * j.ndim) - j) > UNIQUENESS_GAP
    other, peak = np.where(local, cost, np.inf).min(axis=0), cost.max(axis=0)
    if outside is not None:
        other, peak = np.minimum(other, outside[0]), np.maximum(peak, outside[1])
    runner = np.where(np.isfinite(other), other, peak)
    return _Minimum(j, j + np.clip(delta, -0.5, 0.5), c0, take(gain, j), curv, runner,
                    ~interior)


def _confidence(m: _Minimum, contrast2: np.ndarray, fraction: np.ndarray, K: int,
                contrast: float, sharpness: float) -> np.ndarray:
    """Product of four factors in [0, 1]:

    texture     c^2 / (c^2 + contrast^2), c the contrast (std / mean) of image 2 in the
                compared region of the window: flat regions carry no depth;
    curvature   1 / (1 + (w / sharpness)^2), w = sqrt(cost_min / curvature) / (K - 1) the
                half-width (as a fraction of the table) at which the parabola doubles the
                minimum cost: a flat minimum is imprecise;
    uniqueness  1 - cost_min / runner_up: a second, almost as good minimum is ambiguous;
    window      ``fraction``, the compared region's share of the N x N window: a window cut
                by the image border compares fewer pixels (the variance of the estimate
                grows as their number falls) and, on a slanted surface, measures the depth
                of the part that is left, off-centre.
    """
    tex = contrast2 / (contrast2 + contrast**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.sqrt(m.cost / np.maximum(m.curvature, 0.0)) / (K - 1)
        sharp = np.where(m.curvature > 0, 1.0 / (1.0 + (w / sharpness) ** 2), 0.0)
        sharp = np.where(m.cost == 0, 1.0, sharp)
        unique = np.where(m.runner_up > 0, 1.0 - m.cost / m.runner_up, 0.0)
    return np.clip(tex * np.nan_to_num(sharp) * np.clip(unique, 0.0, 1.0) * fraction, 0.0, 1.0)


def _max_index_sd(K: int) -> float:
    """Largest index sd reported (entries): the table's span. A flat or inverted minimum
    (curvature <= 0) locates nothing within the table; the cap keeps the map finite, so
    the fast mode's node grid can be interpolated."""
    return float(K - 1)


#: Power-law exponent of the scene's power spectrum, |S(f)|^2 ~ f^-2: natural images
#: (Field 1987, JOSA A 4:2379; van der Schaaf & van Hateren 1996, Vision Res. 36:2759).
#: It weights where in frequency the cost is sensitive to depth (``residual_noise``); a
#: whiter scene (text, fine texture) puts that weight where the residual's noise is lower,
#: so the sigma is then conservative (tests/depth/test_sigma.py).
SCENE_SPECTRUM_EXPONENT = 2.0
#: Parameters fitted to each window's residual: the gain and the index (the residual's
#: degrees of freedom are nu - FITTED_PARAMETERS, Numerical Recipes sec. 15.1).
FITTED_PARAMETERS = 2


def residual_noise(h1: np.ndarray, h2: np.ndarray, kern1: np.ndarray,
                   kern2: np.ndarray | None, gain: float) -> tuple[np.ndarray, np.ndarray]:
    """(eta, lam) [K]: the residual's independent samples per compared pixel, and its noise
    power where the cost is sensitive to depth over its mean power.

    Residual of the window, r = i2 (x) k_b - g i1 (x) k_a (k_a = ``kern1`` on image 1, k_b
    = ``kern2`` on image 2, a delta for ``ratio``). With i1 = s (x) h1 + n1 and i2 = g
    s (x) h2 + n2 (h1, h2 the table's PSFs at the entry, s the scene), at the true entry the
    signal cancels and r is filtered noise. With photon (shot) noise each image's variance
    is proportional to its signal, var(n2) = g var(n1) (g = ``gain``, the f-numbers'
    (f_1/f_2)^2), so the residual's power spectrum is, up to a factor,

        P(f) = |K_b(f)|^2 + g |K_a(f)|^2,     autocorrelation rho(tau) = F^-1 P.

    *Degrees of freedom.* R = sum r^2 over M compared pixels has mean M rho(0) and variance
    2 M sum_tau rho(tau)^2; matching R to s^2 chi^2_nu in both (Satterthwaite 1946,
    Biometrics Bull. 2:110; the effective sample size of Bretherton et al. 1999, J. Climate
    12:1990, eq. 31) gives nu = M eta, eta = rho(0)^2 / sum rho^2 = <P>^2 / <P^2> (Parseval;
    <.> the mean over frequency): 1 for white residuals, ~ 1 / (2 pi R^2) for a blur of
    radius R. R_min / M estimates rho(0) with relative sd sqrt(2 / nu).

    *Sensitivity band.* The cost's derivative with respect to the index is the residual's
    Jacobian J = g s (x) (h2 (x) k_b' - h1 (x) k_a') (' = d / d entry, central
    differences of the table's kernels), with spectrum S(f) D(f). The least-squares
    minimizer's variance (the sandwich form of the covariance, Press et al., Numerical
    Recipes 3rd ed., sec. 15.5-15.6, for correlated residuals) is J^T C J / (J^T J)^2 with
    C the residual's covariance: the noise power is weighted by |J(f)|^2, not uniformly.
    lam = <|S D|^2 P> / (<|S D|^2> <P>), the scene spectrum |S|^2 taken as
    SCENE_SPECTRUM_EXPONENT's power law. Where J and the residual noise share their
    spectrum, lam = 1 / eta and the sandwich is the plain 2 s^2 / R'' with s^2 = R_min / nu.
    """
    K, m = h1.shape[0], h1.shape[-1]
    k = kern1.shape[-1]
    n = _fast_len(2 * (m + k))                     # room for every product without wrapping
    fy, fx = np.fft.fftfreq(n)[:, None], np.fft.rfftfreq(n)[None, :]
    f2 = fy ** 2 + fx ** 2
    with np.errstate(divide="ignore"):
        weight = np.where(f2 > 0, f2 ** (-SCENE_SPECTRUM_EXPONENT / 2), 0.0)
    # rfft2 half plane: every column but the first and the Nyquist one stands for two
    mult = np.full(f2.shape, 2.0)
    mult[:, 0] = 1.0
    if n % 2 == 0:
        mult[:, -1] = 1.0
    weight = weight * mult

    def spectrum(kern):
        return np.fft.rfft2(kern, (n, n))

    grads = [None if k_ is None else np.gradient(k_, axis=0) for k_ in (kern1, kern2)]
    eta, lam = np.empty(K), np.empty(K)
    for e in range(K):                          # one entry at a time: bounded memory
        ka, dka = spectrum(kern1[e]), spectrum(grads[0][e])
        power = gain * np.abs(ka) ** 2
        d = -spectrum(h1[e]) * dka
        if kern2 is None:
            power += 1.0
        else:
            power += np.abs(spectrum(kern2[e])) ** 2
            d += spectrum(h2[e]) * spectrum(grads[1][e])
        jw = np.abs(d) ** 2 * weight
        mean_p = np.sum(power * mult) / np.sum(mult)
        eta[e] = mean_p ** 2 / (np.sum(power ** 2 * mult) / np.sum(mult))
        lam[e] = np.sum(jw * power) / np.sum(jw) / mean_p if np.sum(jw) > 0 else 1.0 / eta[e]
    return eta, lam


def _index_sd(m: _Minimum, index: np.ndarray, noise: tuple[np.ndarray, np.ndarray],
              compared: float) -> np.ndarray:
    """1-sigma uncertainty of the fractional index (entries) from the cost near its minimum.

    Linearized least squares (Press et al., Numerical Recipes 3rd ed., sec. 15.5-15.6): the
    minimizer of R(t) = sum r(t)^2 over the M = ``compared`` pixels, with R'' = 2 J^T J,
    has variance J^T C J / (J^T J)^2 = 2 lam rho(0) / R'' (``residual_noise``: lam the
    residual noise power in J's band over its mean rho(0)). The noise level is unknown and
    estimated from the minimum itself (sec. 15.1: the fit's own chi^2 over its degrees of
    freedom), rho(0) = R_min / M x nu / (nu - p), nu = M eta the residual's effective
    samples, p = FITTED_PARAMETERS; it carries any model misfit too (kernels that do not
    match the lens, depth varying in the window): the sd is the scatter the data show, not
    only the sensor's. The error over that estimate is Student's t with nu - p degrees of
    freedom, of variance (nu - p) / (nu - p - 2) (the reported 1-sigma is the error's sd).
    The normalization by S_bb cancels at the minimum (to first order), so with the reported
    cost c and its second difference c'' (per entry^2; at a table end the one-sided stand-in
    of ``_minimum``):

        var(index) = 2 lam c_min / (M c'') x nu / (nu - p - 2),

    c_min the parabola's vertex value c_0 - c'' delta^2 / 2. ``index`` is the absolute
    fractional index (eta, lam are interpolated at it). Capped at ``_max_index_sd``; that
    cap where c'' <= 0 or nu <= p + 2 (too few samples to estimate the noise).
    """
    eta, lam = noise
    K = len(eta)
    grid = np.arange(K)
    nu = compared * np.interp(index, grid, eta)
    c_min = np.maximum(m.cost - 0.5 * m.curvature * (m.index - m.entry) ** 2, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = (2.0 * np.interp(index, grid, lam) * c_min / (compared * m.curvature)
               * nu / (nu - FITTED_PARAMETERS - 2.0))
    cap = _max_index_sd(K)
    ok = (m.curvature > 0) & (nu > FITTED_PARAMETERS + 2.0)
    return np.where(ok, np.minimum(np.sqrt(np.where(ok, var, 0.0)), cap), cap)


def depth_sd(depth_m: np.ndarray, index: np.ndarray, index_sd: np.ndarray) -> np.ndarray:
    """Depth 1-sigma (metres) from the index's: depth is interpolated in 1/D between
    entries (``DepthEstimator._estimate``), D = 1 / u(t), so |dD/dt| = D^2 |du/dt| = |du/dt|
    / u^2 with du/dt the 1/D step of the entry interval holding t. NaN where the index is."""
    u, step, finite = _inverse_depth(1.0 / np.asarray(depth_m, dtype=np.float64), index)
    return _depth_sd(u, step, finite, index_sd, step)


def _inverse_depth(inv: np.ndarray, index: np.ndarray):
    """(u, step, finite): 1/D at the fractional index t, linear in 1/D between the entries
    (``inv`` their 1/D), u = inv[seg] + (t - seg) step, step the 1/D step of the entry
    interval seg holding t; that of t = 0 where t is not ``finite``."""
    finite = np.isfinite(index)
    t = np.where(finite, index, 0.0)
    seg = t.astype(np.intp)                                  # t >= 0: truncation is floor
    np.clip(seg, 0, len(inv) - 2, out=seg)
    step = np.take(inv[1:] - inv[:-1], seg)
    t -= seg
    t *= step
    return np.add(np.take(inv, seg), t, out=t), step, finite


def _depth_sd(u, step, finite, index_sd, out) -> np.ndarray:
    """``depth_sd`` from ``_inverse_depth``: |step| index_sd / u^2 into ``out``."""
    sd = np.abs(step, out=out)
    sd *= index_sd
    sd /= u * u
    sd[~finite] = np.nan
    return sd


#: Pixels per block of the per-pixel output passes (``row_blocks``): a block's float64
#: arrays (256 KB each, a dozen at a time) stay in a core's cache, so a chain of elementwise
#: passes reads and writes main memory once, not once per pass (a batch runs two maps at
#: once, which share the memory bandwidth).
BLOCK_PIXELS = 1 << 15


def row_blocks(shape) -> list[slice]:
    """Slices of the rows of an [H, W] map, BLOCK_PIXELS pixels (at least a row) each."""
    rows = max(1, BLOCK_PIXELS // max(1, shape[1]))
    return [slice(r, r + rows) for r in range(0, shape[0], rows)]


def depth_and_sd(depth_m: np.ndarray, index: np.ndarray, index_sd: np.ndarray,
                 ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth, depth_sd) [H, W] of the fractional index: blur is affine in 1/D (eq. 7), so
    the index interpolates inverse depth (``_inverse_depth``: np.interp's value on the
    entries' grid, the last entry's own 1/D at t = K - 1); depth NaN where not ``ok``. Block
    by block of rows (``row_blocks``), each pass in cache."""
    inv = 1.0 / np.asarray(depth_m, dtype=np.float64)
    depth, sigma = np.empty(index.shape), np.empty(index.shape)
    for rows in row_blocks(index.shape):
        t = index[rows]
        u, step, finite = _inverse_depth(inv, t)
        block = np.divide(1.0, u, out=depth[rows])
        block[t == len(inv) - 1] = 1.0 / inv[-1]
        block[~(ok[rows] & finite)] = np.nan
        _depth_sd(u, step, finite, index_sd[rows], sigma[rows])
    return depth, sigma


def offcentre_error2(depth: np.ndarray, sigma: np.ndarray, k: int,
                     window: int) -> np.ndarray:
    """[H, W] squared depth error of a window whose compared region is off its pixel.

    A partial window (``window_bounds``) compares the part of the window left inside the
    image, whose centroid c lies up to ~N / 2 inward from the pixel p: on a surface that
    is not fronto-parallel it measures the depth at c, off by grad D . (c - p). The gradient
    along each axis is read from the depth map itself, over the centroids of the pixels
    p -+ N (p itself where p -+ N is outside the image): slope = (D(p + N) - D(p - N)) /
    (c(p + N) - c(p - N)), windows that share no pixels, so their errors are independent and their
    variances sigma^2 (the runtime's own, ``sigma``) are subtracted from the squared
    estimate (bias-corrected, clipped at 0). 0 for a whole window (c = p, odd N); where
    either end has no depth (NaN), or both have the same centroid, the axis's term is left
    out."""
    est = np.zeros(depth.shape)
    noise = np.zeros(depth.shape)
    var = sigma * sigma
    for axis, size in enumerate(depth.shape):
        p = np.arange(size)
        c = compared_centre(size, window, k)       # image row of the compared centroid
        a = np.where(p - window >= 0, p - window, p)        # the pixel itself at the edge
        b = np.where(p + window < size, p + window, p)
        # off-centre rows (the border bands) whose p -+ N centroids differ (not where the
        # image is cut on both sides of every window: no slope to read there)
        sel = np.flatnonzero((c != p) & (c[b] != c[a]))
        if not sel.size:
            continue
        scale = (c - p)[sel] / (c[b] - c[a])[sel]
        span = [1, 1]
        span[axis] = sel.size
        scale = scale.reshape(span)
        diff = np.take(depth, b[sel], axis=axis) - np.take(depth, a[sel], axis=axis)
        both = np.take(var, b[sel], axis=axis) + np.take(var, a[sel], axis=axis)
        known = np.isfinite(diff) & np.isfinite(both)
        np.moveaxis(est, axis, 0)[sel] += np.moveaxis(np.where(known, scale * diff, 0.0), axis, 0)
        np.moveaxis(noise, axis, 0)[sel] += np.moveaxis(np.where(known, scale ** 2 * both, 0.0),
                                                         axis, 0)
    return np.maximum(est ** 2 - noise, 0.0)


# --------------------------------------------------------------------------- public API

@dataclass(frozen=True, eq=False)
class DepthResult:
    """Per-pixel outputs, all at the input resolution (H x W).

    depth       metres; NaN where confidence < threshold; from ``index`` moved from the
                centres of the compared regions to the pixels (``recentre_index``,
                which changes partial windows only, and not at a table end)
    confidence  [0, 1]
    cost        minimum normalized cost 1 - S_ab^2 / (S_aa S_bb) (residual of eq. 72 over
                the energy of the compared image), at every pixel
    index       fractional table index of the minimum
    entry       integer argmin of the cost over entries
    gain        least-squares brightness gain at the minimum (~ (f_1/f_2)^2 for ratio)
    at_end      the minimum is at the first or last entry: the true depth may lie
                outside the table's range (depth is then the end entry's)
    partial     the window is cut by the image border (compared region smaller than
                N x N, ``window_bounds``): an estimate from part of a window, its
                confidence scaled by the part's share (``_confidence``)
    sigma_m     metres, the 1-sigma depth uncertainty from the image data at every pixel
                with an index: image noise and misfit in the window (``_index_sd``,
                ``depth_sd``); for a partial window re-centred with its neighbours'
                (``recentre_index``), or, not re-centred, with the surface's slope times
                the offset of its compared region (``offcentre_error2``); not the
                calibration's, which the table's /depth_sigma_m carries
                (dfdcal.depth.maps.sigma_map combines the two). None from a method that
                does not estimate it.
    """

    depth: np.ndarray
    confidence: np.ndarray
    cost: np.ndarray
    index: np.ndarray
    entry: np.ndarray
    gain: np.ndarray
    at_end: np.ndarray
    partial: np.ndarray
    method: str
    window: int
    threshold: float
    sigma_m: np.ndarray | None = None


#: Default window side over the side k of the kernels the method convolves with. The
#: compared region is the whole window (its convolutions take their support from the image
#: around it). On true-PSF tables of four lens variants x three scenes (benchmarks/
#: runtime_accuracy.py, docs/runtime-accuracy.md), with the brightness field divided out and
#: the border windows re-centred, 1.5 k is the most accurate of 1 k, 1.25 k, 1.5 k and 2 k on
#: every scene and lens at every threshold that keeps >= 90 % of the pixels (at threshold
#: 0.2: slanted sheet 0.079-0.081 %, texture 0.129-0.137 %, step 0.016-0.019 %; 1.25 k:
#: 0.083-0.087, 0.139-0.146, 0.017-0.022 %); beyond it the border band grows faster than
#: the windows' error falls.
WINDOW_PER_KERNEL = 1.5


def default_window(table: Table, method: str = "ratio") -> int:
    """``window_side`` of the kernels of size k the method convolves with."""
    return window_side(table.kernels(method)[0].shape[-1])


def window_side(k: int) -> int:
    """WINDOW_PER_KERNEL k rounded to the nearest odd multiple of FAST_MAX_STRIDE, larger
    than k: a window centred on its pixel, and a whole number of the fast mode's cells
    (its region sums then need no partial cells: 800x600, k = 55, 144 ms of CPU a map at
    N = 81 against 196 ms at N = 83)."""
    step = 2 * FAST_MAX_STRIDE
    n = FAST_MAX_STRIDE + step * max(0, int(round((WINDOW_PER_KERNEL * k - FAST_MAX_STRIDE)
                                                  / step)))
    return n if n > k else n + step * (-(-(k + 1 - n) // step))


def _check_images(image1, image2):
    i1 = np.asarray(image1, dtype=np.float64)
    i2 = np.asarray(image2, dtype=np.float64)
    if i1.ndim != 2 or i2.ndim != 2:
        raise ValueError(f"images must be 2-D (grey), got shapes {i1.shape} and {i2.shape}")
    if i1.shape != i2.shape:
        raise ValueError(f"image 1 is {i1.shape[1]}x{i1.shape[0]} but image 2 is "
                         f"{i2.shape[1]}x{i2.shape[0]} pixels; both must have the same size")
    # a finite sum proves every value finite in one pass (no mask); else check each value
    # (a sum of finite values can still overflow)
    with np.errstate(over="ignore", invalid="ignore"):
        finite = all(np.isfinite(i.sum()) or np.all(np.isfinite(i)) for i in (i1, i2))
    if not finite:
        raise ValueError("images contain non-finite values")
    return i1, i2


def _check_window(k: int, window, shape, method: str):
    """N > k (docs/table-format.md sec. 6): then every window, even a corner's, keeps part
    of the convolution domain (N - 1 - N // 2 >= k // 2)."""
    if not int(window) == window or window <= k:
        raise ValueError(f"window {window} must be an integer larger than the table's "
                         f"{k}x{k} kernels for method {method!r} (eq. 72 needs N > k); "
                         f"the default is {window_side(k)}")
    if window > min(shape):
        raise ValueError(f"window {window} is larger than the images ({shape[1]}x{shape[0]})")


def brightness_warning(table: Table, image1, image2, tolerance: float = 1.5) -> str | None:
    """A message when mean(image2) / mean(image1) contradicts (f_1/f_2)^2 by more than
    ``tolerance`` times either way (swapped images, different exposure times), else None.
    Not an error: the runtime's per-window gain absorbs any brightness ratio."""
    m1, m2 = float(np.mean(image1)), float(np.mean(image2))
    expected = table.camera.expected_gain
    if m1 <= 0 or m2 <= 0:
        return f"image means {m1:.4g}, {m2:.4g} are not positive: check --black-level"
    ratio = m2 / m1
    if ratio > expected * tolerance or ratio < expected / tolerance:
        hint = " (are the images swapped?)" if ratio < 1 else ""
        return (f"brightness ratio image2/image1 = {ratio:.3g}, but the table's f-numbers "
                f"f/{table.camera.f_number_1:g} and f/{table.camera.f_number_2:g} predict "
                f"{expected:.3g}{hint}")
    return None


#: Fast mode (``DepthEstimator(mode="fast")``, dfdcal/depth/fast.py): windows every
#: min(FAST_MAX_STRIDE, N // FAST_REGION_PER_STRIDE) pixels (at least 1), interpolated;
#: basis kernels to a weighted relative error FAST_BASIS_TOL. Measured (docs/runtime-speed.md,
#: tests/depth/test_fast.py's slanted sheet): the compared region being the window (69 px by
#: default for the reference table), stride 3 keeps the exact entry at 99.2 % of the pixels
#: and stride 4 at 98.6 %; the basis error is then a minor part of the difference. A wider
#: window does not allow a wider stride: at N = 121, strides 3 / 4 / 5 keep 99.4 / 99.0 /
#: 98.1 % (the interpolated index moves pixels across the rounding boundaries of the
#: entries whatever the window), so the stride is capped at 3.
FAST_REGION_PER_STRIDE = 23
FAST_MAX_STRIDE = 3
FAST_BASIS_TOL = 3e-4
MODES = ("exact", "fast")


class _OneBlasThread:
    """Context: BLAS on one thread while the fast mode runs (threadpoolctl, when installed).

    The fast mode makes many small matrix products from its own threads; a multi-threaded
    BLAS spins up its threads for each of them and, on a loaded machine, spends 4x the CPU
    time of one thread (docs/runtime-speed.md). The limit is process-wide, so concurrent
    callers share one: it is set by the first to enter and restored by the last to leave.
    """

    _lock = threading.Lock()
    _users = 0
    _limit = None
    _controller = None

    def __enter__(self):
        cls = type(self)
        with cls._lock:
            if cls._users == 0 and _threadpoolctl is not None:
                if cls._controller is None:
                    cls._controller = _threadpoolctl.ThreadpoolController()
                cls._limit = cls._controller.limit(limits=1, user_api="blas")
            cls._users += 1
        return self

    def __exit__(self, *exc):
        cls = type(self)
        with cls._lock:
            cls._users -= 1
            if cls._users == 0 and cls._limit is not None:
                cls._limit.restore_original_limits()
                cls._limit = None


def _fft_kw(threads: int | None, overwrite: bool = False) -> dict:
    """scipy.fft keywords of the fast mode: ``threads`` workers (None: all CPUs), and
    ``overwrite_x`` for the inverse transforms of temporary spectra (saves a copy)."""
    if not _FFT_KW:
        return {}
    return {"workers": threads or -1, **({"overwrite_x": True} if overwrite else {})}


def _sibling(module: str, needed_for: str):
    """dfdcal/depth/<module>.py, or <module>.py beside a vendored copy of this file."""
    name = f"{__package__}.{module}" if __package__ else module   # vendored: beside it
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise ImportError(f"{needed_for} needs {module}.py (dfdcal/depth/{module}.py) beside "
                          "this file; copy it too") from e


def _fast_module():
    """dfdcal/depth/fast.py (mode='fast')."""
    return _sibling("fast", "mode='fast'")


class DepthEstimator:
    """Depth maps of image pairs of one size from one table, with everything that does
    not depend on the images computed once (kernel spectra at the FFT size, tiles, bases).

    ``mode="exact"`` computes the cost of eq. (72) at every pixel (module docstring; what
    ``estimate_depth`` returns). ``mode="fast"`` (dfdcal/depth/fast.py) approximates it
    with a low-rank kernel basis and windows every ``stride`` pixels, interpolated: the
    same entry at >= 99 % of the confident pixels (tests/depth/test_fast.py), an order of
    magnitude faster (docs/runtime-speed.md). ``estimate_many`` runs a stream of pairs, a
    pair per thread (the throughput of a batch). Parameters are those of
    ``estimate_depth``, plus

    shape : (H, W)
        The image size every pair must have.
    mode : "fast" | "exact"
    stride, basis_tol : fast mode only; default min(FAST_MAX_STRIDE, N //
        FAST_REGION_PER_STRIDE) (the compared region is the window; at least 1) and
        FAST_BASIS_TOL.
    gain_degree : int
        Degree of the brightness-ratio field fitted to each pair (``GainField``), default
        DEFAULT_GAIN_DEGREE; 0 = the per-window gain alone.
    recentre : bool
        Depth of partial windows moved to their pixels (``recentre_index``); default True.
    place : bool
        Each window's estimate moved from the sensitivity-weighted centre of its region to
        the region's centre (dfdcal/depth/placement.py); default True.
    """

    def __init__(self, table: Table, shape, method: str | None = None, window: int | None = None,
                 mode: str = "fast", *, threshold: float = DEFAULT_THRESHOLD,
                 contrast: float = DEFAULT_CONTRAST, sharpness: float = DEFAULT_SHARPNESS,
                 tile: int | None = None, threads: int | None = None,
                 rank_tol: float | None = None, stride: int | None = None,
                 basis_tol: float | None = None, gain_degree: int = DEFAULT_GAIN_DEGREE,
                 recentre: bool = True, place: bool = True):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        self.table, self.mode = table, mode
        self.method = method or DEFAULT_COST_METHOD
        kern1, kern2 = table.kernels(self.method)
        self.window = n = int(window if window is not None else default_window(table, self.method))
        self.shape = H, W = tuple(int(v) for v in shape)
        _check_window(kern1.shape[-1], n, self.shape, self.method)
        self.threshold, self.contrast, self.sharpness = float(threshold), contrast, sharpness
        self.gain_degree, self.recentre = int(gain_degree), bool(recentre)
        self._k = k = kern1.shape[-1]
        self._bounds = tuple(window_bounds(v, n, k) for v in self.shape)
        self._fraction = self.window_fraction()
        # a partial window's index variance is 1 / share times a whole one's (``_estimate``)
        self._sd_scale = 1.0 / np.sqrt(self._fraction)
        self._recentring = Recentring(self.shape, n, k) if self.recentre else None
        self.place = bool(place)
        self._placements = {}               # cell offset -> Placement (``_placement``)
        self._placement_lock = threading.Lock()
        if self.place:
            self._placement((0, 0))
        self._noise = residual_noise(table.h1, table.h2, kern1, kern2,
                                     table.camera.expected_gain)
        if mode == "fast":
            stride = stride or max(1, min(FAST_MAX_STRIDE, n // FAST_REGION_PER_STRIDE))
            self._fast = _fast_module().FastCost(
                kern1, kern2, table.h1, None if kern2 is None else table.h2, self.shape, n,
                stride, FAST_BASIS_TOL if basis_tol is None else basis_tol,
                lambda x, s, threads=None: _fft.rfft2(x, s, axes=(-2, -1), **_fft_kw(threads)),
                lambda x, s, threads=None: _fft.irfft2(x, s, axes=(-2, -1),
                                                       **_fft_kw(threads, overwrite=True)),
                _fast_len)
            self._threads = max(1, threads or os.cpu_count() or 1)
            return
        # The input block is the tile plus N + k - 2: tiles of 2 (N + k) keep that overlap
        # under half a tile (measured: 800x600, N = 69, k = 55: 0.8x the CPU of 2 N tiles).
        tile = int(tile or max(128, 2 * (n + k)))
        # Equal tiles of at most `tile` a side: no thin edge tiles paying the full overlap.
        self._step = sy, sx = tuple(-(-v // -(-v // tile)) for v in self.shape)
        self._tiles = [(y, x) for y in range(0, H, sy) for x in range(0, W, sx)]
        requested = max(1, threads or os.cpu_count() or 1)
        self._threads = min(requested, len(self._tiles))
        # A tile's regions span (tile + N - 1) domain rows, plus k - 1 rows of support.
        block = (min(sy + n + k - 2, H), min(sx + n + k - 2, W))
        # a lone tile thread's FFTs take the threads asked for (threads=1, a Dask task: one)
        fft_workers = requested if self._threads == 1 else 1
        self._conv1 = _Convolver(kern1, block, fft_workers, rank_tol)
        self._conv2 = None if kern2 is None else _Convolver(kern2, block, fft_workers, rank_tol)

    def estimate(self, image1, image2, progress=None, gain_field=None,
                 origin=(0, 0)) -> DepthResult:
        """The DepthResult of one pair (``estimate_depth``); progress(done, total, "tiles")
        after each tile (exact mode). For a tile of a larger image: ``gain_field``, the
        pair's brightness ratio [H, W] (``GainField.at``) known from the whole image
        (default: fitted to the pair, ``fit_gain_field`` of degree ``gain_degree``), and
        ``origin``, the tile's first (row, column) in it, to which the placement's cells
        are aligned (placement.py), so that tiles agree with the whole map."""
        args = (image1, image2, progress, self._threads, gain_field, origin)
        if self.mode != "fast":
            return self._estimate(*args)
        # the whole map, not only the cost volume: the brightness field's and the outputs'
        # small matrix products would wake a multi-threaded BLAS too (_OneBlasThread)
        with _OneBlasThread():
            return self._estimate(*args)

    def _placement(self, origin):
        """The Placement (placement.py) whose cells are those of the image the pair is a tile
        of, its first pixel at ``origin``: built once per cell offset."""
        module = _sibling("placement", "place=True")
        offset = tuple(-int(o) % module.CELL for o in origin)
        with self._placement_lock:
            if offset not in self._placements:
                kern1, kern2 = self.table.kernels(self.method)
                self._placements[offset] = module.Placement(
                    kern1, kern2, self.shape, self.window,
                    lambda x, s: _fft.rfft2(x, s, axes=(-2, -1)),
                    lambda x, s: _fft.irfft2(x, s, axes=(-2, -1)), _fast_len, offset)
            return self._placements[offset]

    def estimate_many(self, pairs, progress=None, total: int | None = None):
        """Yield the DepthResult of every (image1, image2) of ``pairs`` (any iterable, read
        lazily: a video), in order; progress(done, total, "pairs") after each.

        Fast mode: ``threads`` pairs at a time, each on one thread (its FFTs, bands and
        matrix products), so the cores stay busy through the steps of one map that do not
        divide (copies, interpolation, outputs); at most threads + 1 pairs are held.
        Exact mode: one pair after another, each on all threads (its tiles)."""
        for done, result in enumerate(self._results(pairs), start=1):
            if progress is not None:
                progress(done, total or done, "pairs")
            yield result

    def _results(self, pairs):
        if self.mode != "fast":
            yield from (self.estimate(i1, i2) for i1, i2 in pairs)
            return
        # One BLAS limit over the whole batch: toggling it between maps wakes BLAS's threads.
        with _OneBlasThread(), ThreadPoolExecutor(self._threads) as pool:
            pending = collections.deque()
            for i1, i2 in pairs:
                pending.append(pool.submit(self._estimate, i1, i2, None, 1))
                if len(pending) > self._threads:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()

    def _estimate(self, image1, image2, progress, threads: int, field=None,
                  origin=(0, 0)) -> DepthResult:
        i1, i2 = _check_images(image1, image2)
        if i1.shape != self.shape:
            raise ValueError(f"images are {i1.shape[1]}x{i1.shape[0]} pixels but this "
                             f"estimator was made for {self.shape[1]}x{self.shape[0]}")
        if field is None:
            field = fit_gain_field(self.table, i1, i2, self.gain_degree).at()
        field = np.broadcast_to(field, self.shape)
        out = {}                    # the fields: the fast mode's are its interpolated grids
        if self.mode == "fast":     # image 2 / field: divided by ``_estimate_fast`` (float32)
            at_end, entry, fraction = self._estimate_fast(i1, i2, out, threads, field)
        else:
            out.update((name, np.full(self.shape, np.nan)) for name in
                       ("cost", "index", "gain", "confidence", "index_sd"))
            at_end, entry, fraction = self._estimate_exact(i1, i2 / field, out, progress)
        K, conf, ok = self.table.entries, out["confidence"], np.empty(self.shape, bool)
        for rows in row_blocks(self.shape):     # in place, a block at a time (in cache)
            out["gain"][rows] *= field[rows]
            np.copyto(conf[rows], 0.0, where=np.isnan(conf[rows]))     # (clipped: no inf)
            np.logical_and(np.isfinite(out["index"][rows]), conf[rows] >= self.threshold,
                           out=ok[rows])
            # The index sd is that of a whole window (nu = N^2 eta); a partial window compares
            # the share `fraction` of its samples, so its variance is 1 / fraction times larger.
            sd = out["index_sd"][rows]
            sd *= self._sd_scale[rows]
            np.minimum(sd, _max_index_sd(K), out=sd)
        index, index_sd = out["index"], out["index_sd"]
        if self.place:
            # each estimate moved to its region's centre (placement.py)
            placed = self._placement(origin).shift(i1, i2, field, index, at_end)
            np.subtract(index, placed, out=placed)
            np.clip(placed, 0.0, K - 1.0, out=placed)
            np.copyto(placed, index, where=at_end)
            index = placed
        if self._recentring is not None:
            # at a table end the index is saturated, not affine in position: kept as is
            index = np.where(at_end, index,
                             np.clip(self._recentring.apply(index), 0.0, K - 1.0))
            index_sd = np.where(at_end, index_sd, np.minimum(
                self._recentring.apply(index_sd, sd=True), _max_index_sd(K)))
        depth, sigma = depth_and_sd(self.table.depth_m, index, index_sd, ok)
        if self._recentring is None:
            # a partial window's region is off its pixel: the surface's slope times the offset
            sigma = np.sqrt(sigma ** 2 + offcentre_error2(depth, sigma, self._k, self.window))
        return DepthResult(depth=depth, confidence=conf, cost=out["cost"], index=out["index"],
                           entry=entry, gain=out["gain"], at_end=at_end,
                           partial=fraction < 1.0, method=self.method, window=self.window,
                           threshold=self.threshold, sigma_m=sigma)

    def window_fraction(self) -> np.ndarray:
        """[H, W] share of each pixel's N x N window that is compared (1 inside, < 1 where
        the border cuts it; ``window_bounds``)."""
        (ly, hy), (lx, hx) = self._bounds
        return np.outer(hy - ly, hx - lx) / float(self.window ** 2)

    def _estimate_exact(self, i1, i2, out, progress):
        n, K, k = self.window, self.table.entries, self._conv1.k
        (H, W), (sy, sx) = self.shape, self._step
        at_end = np.zeros((H, W), bool)
        entry = np.full((H, W), -1, np.intp)
        fraction = self._fraction

        def run(tile_origin):
            y, x = tile_origin
            ty, tx = min(sy, H - y), min(sx, W - x)
            # The tile's regions in domain rows, then the image block holding their support.
            rows, cols = ((lo[t:t + d], hi[t:t + d]) for (lo, hi), t, d in
                          zip(self._bounds, (y, x), (ty, tx)))
            r0, c0, r1, c1 = int(rows[0][0]), int(cols[0][0]), int(rows[1][-1]), int(cols[1][-1])
            sl = np.s_[r0:r1 + k - 1, c0:c1 + k - 1]
            rows, cols = (rows[0] - r0, rows[1] - r0), (cols[0] - c0, cols[1] - c0)
            m = _minimum(*_cost_block(i1[sl], i2[sl], self._conv1, self._conv2, rows, cols))
            dst = np.s_[y:y + ty, x:x + tx]
            out["cost"][dst], out["index"][dst], out["gain"][dst] = m.cost, m.index, m.gain
            out["confidence"][dst] = _confidence(m, _texture(i2[sl], k, rows, cols),
                                                 fraction[dst], K, self.contrast,
                                                 self.sharpness)
            out["index_sd"][dst] = _index_sd(m, m.index, self._noise, float(n * n))
            at_end[dst], entry[dst] = m.at_end, m.entry

        # Tiles are independent and numpy/FFT release the GIL: threads use both cores.
        with ThreadPoolExecutor(self._threads) as pool:
            for t, _ in enumerate(pool.map(run, self._tiles)):
                if progress is not None:
                    progress(t + 1, len(self._tiles), "tiles")
        return at_end, entry, fraction

    def _estimate_fast(self, i1, i2, out, threads: int, field):
        f, K = self._fast, self.table.entries
        # image 2 / field, divided in float64 and kept in float32 (the fast mode's precision:
        # no float64 quotient); under _OneBlasThread (estimate, _results)
        nodes = f.cost(i1, np.divide(i2, field, out=np.empty(self.shape, np.float32)), threads)
        grids = np.empty((5,) + f.ng)   # index, cost, gain, confidence, index sd at the nodes

        def fields(rows):           # minimum and confidence of a block of node rows
            m = _minimum(nodes.cost[:, rows], nodes.gain[:, rows],
                         outside=(nodes.other[rows], nodes.peak[rows]))
            conf = _confidence(m, nodes.contrast2[rows], 1.0, K, self.contrast, self.sharpness)
            index = m.index + nodes.first[rows]
            grids[:, rows] = (index, m.cost, m.gain, conf,
                              _index_sd(m, index, self._noise, float(self.window ** 2)))

        blocks = np.array_split(np.arange(f.ng[0]), min(threads, f.ng[0]))
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(lambda b: fields(slice(b[0], b[-1] + 1)), blocks))
            up = list(pool.map(lambda g: _fast_module().upsample(g, f.s, f.nout), grids))
        # The interpolated fields become the outputs (no copies). The window factor of the
        # confidence is exact per pixel; the other three are interpolated (the index sd's
        # window share is applied per pixel in ``_estimate``).
        out["index"], out["cost"], out["gain"], out["confidence"], out["index_sd"] = up
        fraction = self._fraction
        entry, at_end = np.empty(self.shape, np.intp), np.empty(self.shape, bool)
        for rows in row_blocks(self.shape):     # in place, a block at a time (in cache)
            index, conf, sd = (out[name][rows] for name in ("index", "confidence", "index_sd"))
            np.clip(index, 0.0, K - 1.0, out=index)
            np.clip(conf, 0.0, 1.0, out=conf)
            conf *= fraction[rows]
            np.maximum(sd, 0.0, out=sd)
            np.rint(index, out=entry[rows], casting="unsafe")
            np.logical_or(entry[rows] == 0, entry[rows] == K - 1, out=at_end[rows])
        return at_end, entry, fraction


def estimate_depth(table: Table, image1, image2, window: int | None = None,
                   method: str = DEFAULT_COST_METHOD, *, threshold: float = DEFAULT_THRESHOLD,
                   contrast: float = DEFAULT_CONTRAST, sharpness: float = DEFAULT_SHARPNESS,
                   tile: int | None = None, threads: int | None = None,
                   rank_tol: float | None = None, progress=None,
                   mode: str = "exact", gain_degree: int = DEFAULT_GAIN_DEGREE,
                   recentre: bool = True, place: bool = True) -> DepthResult:
    """Depth from two linear images by searching the table for the minimum of eq. (72).

    One pair: ``DepthEstimator(table, image1.shape, method, window, mode, ...).estimate``.

    Parameters
    ----------
    table : Table
        From ``load_table``.
    image1, image2 : 2-D arrays, same shape
        Linear (radiometrically corrected) images; image 1 at the table's f_number_1
        (smaller aperture), image 2 at f_number_2. Any brightness ratio is allowed.
    window : int
        N, the side of the window centred on each output pixel, all of which is compared
        (N > k). Default ``default_window``. Even N centres the window half a pixel up-left.
    method : "ratio" | "equalize"
        Cost criterion (module docstring); ``DEFAULT_COST_METHOD`` = "equalize".
    threshold : float
        Depth is NaN where confidence < threshold.
    contrast, sharpness : float
        Scales of the texture and curvature factors of the confidence (``_confidence``).
    tile : int, optional
        Largest tile side in output pixels (tiles are made equal), default
        max(128, 2 (N + k)) (larger windows need larger tiles to keep the N + k - 2 overlap
        affordable); memory per thread ~ 12 K tile^2 bytes for the cost volume plus
        ~ 160 (tile + N + k)^2 bytes of temporaries.
    threads : int, optional
        Threads to use (default: CPU count): tiles in parallel, or the FFTs of one tile
        thread when there is one tile; ``threads=1`` (a Dask task) starts no other thread.
        Results do not depend on it.
    rank_tol : float, optional
        Convolve with a truncated-SVD basis of the kernels (relative Frobenius error
        <= rank_tol) instead of every kernel; None (default) = the exact kernels.
    progress : callable(done, total, what), optional
        Called after each tile with the tiles done, their number and "tiles" (the
        convention of dfdcal.progress).
    mode : "exact" | "fast"
        "exact" (default here) is eq. (72) at every pixel; "fast" see ``DepthEstimator``.
    gain_degree : int
        Degree of the brightness-ratio field (``GainField``); 0 = per-window gain only.
    recentre : bool
        Move partial windows' depth to their pixels (``recentre_index``).
    place : bool
        Move each window's estimate to its region's centre (placement.py).
    """
    shape = np.shape(image1)
    if len(shape) != 2 or np.shape(image2) != shape:
        _check_images(image1, image2)
    est = DepthEstimator(table, shape, method, window, mode, threshold=threshold,
                         contrast=contrast, sharpness=sharpness, tile=tile, threads=threads,
                         rank_tol=rank_tol, gain_degree=gain_degree, recentre=recentre,
                         place=place)
    return est.estimate(image1, image2, progress)


def reference_cost(table: Table, image1, image2, window: int, pixels, method: str = "ratio",
                   gain_degree: int = DEFAULT_GAIN_DEGREE):
    """Literal per-window, per-entry implementation of the normalized eq. (72) cost.

    For each output pixel (y, x) in ``pixels`` and each entry, the compared region is the
    n x n window on (y, x) cut to the convolution domain (``window_bounds``); image 1 is
    convolved with the kernel by a direct sum over the image around each compared pixel,
    compared with image 2 there (or image 2 convolved with h1 for ``equalize``), with the
    least-squares gain, image 2 divided first by the pair's brightness-ratio field
    (``fit_gain_field``, as the runtime). Returns cost [len(pixels), K]. Slow on
    purpose: it is the obviously correct definition the fast runtime is tested against.
    """
    kern1, kern2 = table.kernels(method)
    n, k = int(window), kern1.shape[-1]
    i1, i2 = _check_images(image1, image2)
    _check_window(k, n, i1.shape, method)
    i2 = i2 / fit_gain_field(table, i1, i2, gain_degree).at()
    (ly, hy), (lx, hx) = (window_bounds(v, n, k) for v in i1.shape)

    def conv(img, h, rows, cols):  # convolution, not correlation: flip the kernel
        patches = np.lib.stride_tricks.sliding_window_view(img[rows, cols], h.shape)
        return np.einsum("ijuv,uv->ij", patches, h[::-1, ::-1])

    costs = np.zeros((len(pixels), table.entries))
    for p, (y, x) in enumerate(pixels):
        # domain rows lo .. hi - 1 = image rows lo + k // 2 ..; their support lo .. hi + k - 2
        rows, cols = slice(ly[y], hy[y] + k - 1), slice(lx[x], hx[x] + k - 1)
        c = k // 2
        for e in range(table.entries):
            a = conv(i1, kern1[e], rows, cols)
            b = (i2[ly[y] + c:hy[y] + c, lx[x] + c:hx[x] + c] if kern2 is None
                 else conv(i2, kern2[e], rows, cols))
            g = np.sum(a * b) / np.sum(a * a)                     # least-squares gain
            costs[p, e] = np.sum((b - g * a) ** 2) / np.sum(b * b)
    return costs
