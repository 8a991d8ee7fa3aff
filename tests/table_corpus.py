"""A corpus of good and bad h3 tables (docs/table-format.md), shared by every reader's tests.

``write_corpus(folder)`` writes the shipped reference table and mutants of it, each an
``Entry`` labelled good (a conforming reader MUST accept it) or bad (it MUST refuse it),
with the spec rule the mutant tests. The reference table is format 1.1; a few entries start
from a 1.0 table (tests/io/data/table-1.0.h5). Mutants change one thing; where that thing is
data covered by the table_id, the id is recomputed, and after every edit the content hash
(section 5.1) is re-sealed, so that the mutant tests its own rule and not the id or hash
check (entries with ``seal=False`` test the hash itself). The corpus is written with h5py
and numpy; the re-seal uses dfdcal's content hash, which the C reader, computing its own,
then cross-checks on every entry.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from _paths import REFERENCE_TABLE, ROOT

from dfdcal.depth.runtime import ContentError, content_sha256

#: A table of format 1.0 (no content hash, no /capture), written by the 1.0 writer.
TABLE_1_0 = ROOT / "tests" / "io" / "data" / "table-1.0.h5"

#: The spec's storage (section 2.2): chunked by entry, shuffle + gzip + Fletcher-32.
SPEC_STORAGE = {"compression": "gzip", "compression_opts": 6, "shuffle": True, "fletcher32": True}


@dataclass(frozen=True)
class Entry:
    """One corpus table: ``edit`` changes an open (r+) copy of the reference table, or
    ``raw`` writes the file itself (for files that are not HDF5 or are damaged)."""

    name: str
    good: bool
    rule: str
    edit: Callable[[h5py.File, Path], None] | None = None
    raw: Callable[[Path], None] | None = None
    source: Path = REFERENCE_TABLE
    seal: bool = True


# --- helpers ---------------------------------------------------------------------------------

def _chunks(shape):
    return (1,) + tuple(shape[1:]) if len(shape) > 1 else tuple(shape)


def put(f, name, data, dtype=None):
    """(Re)write dataset ``name`` with the spec's storage."""
    data = np.asarray(data, dtype=dtype)
    if name in f:
        del f[name]
    f.create_dataset(name, data=data, chunks=_chunks(data.shape), **SPEC_STORAGE)


def reid(f):
    """Recompute table_id (section 5) after a data edit."""
    h = hashlib.sha256(np.ascontiguousarray(f["depth_m"][()], "<f8").tobytes())
    for n in ("h3", "h1", "h2"):
        h.update(np.ascontiguousarray(f[n][()], "<f4").tobytes())
    f.attrs["table_id"] = h.hexdigest()


def seal(f):
    """Recompute content_sha256 (section 5.1) of a file that has one, after an edit. A file
    the edit made unhashable (a link, an unsupported type, an unwritten chunk) keeps the
    old value: being unhashable is then the rule it tests."""
    if "content_sha256" in f.attrs:
        try:
            f.attrs["content_sha256"] = content_sha256(f)
        except ContentError:
            pass


def _data(f, name, change, dtype=None):
    """Dataset ``name`` replaced by ``change(values)``, table_id recomputed."""
    a = f[name][()]
    put(f, name, change(a.copy()), dtype or a.dtype)
    reid(f)


def _set(group, **attrs):
    def edit(f, _):
        f[group].attrs.update(attrs)
    return edit


def _del_attr(group, name):
    def edit(f, _):
        del f[group].attrs[name]
    return edit


def _del(name):
    def edit(f, _):
        del f[name]
    return edit


def _attr_fixed(group, name, value: bytes):
    """A fixed-length ASCII string attribute (readers MUST accept those)."""
    def edit(f, _):
        f[group].attrs.create(name, np.bytes_(value), dtype=h5py.string_dtype("ascii", len(value)))
    return edit


def _each_entry(f, change):
    """Every entry-indexed dataset sliced by ``change`` (K changed), table_id recomputed."""
    for n in [n for n in f if isinstance(f[n], h5py.Dataset)]:
        a = change(f[n][()])
        del f[n]
        f.create_dataset(n, data=a, chunks=(1,) + a.shape[1:], maxshape=(None,) + a.shape[1:],
                         **SPEC_STORAGE)
    reid(f)


def _scaled(name, e, factor):
    def change(a):
        a[e] *= factor
        return a
    return lambda f, _: _data(f, name, change)


def _value(name, index, value):
    def change(a):
        a[index] = value
        return a
    return lambda f, _: _data(f, name, change)


def _kernels_padded(f, _):
    """/h2 zero-padded to m + 2: still unit sums, but a different shape from /h1."""
    _data(f, "h2", lambda a: np.pad(a, ((0, 0), (1, 1), (1, 1))))


def _h3_cropped(size):
    def edit(f, _):
        def change(a):
            c = (a.shape[1] - size) // 2
            b = a[:, c:c + size, c:c + size]
            return b / b.sum(axis=(1, 2), keepdims=True, dtype=np.float64)
        _data(f, "h3", change, "<f4")
    return edit


def _h3_not_square(f, _):
    def change(a):
        b = a[:, :, 1:-1]
        return b / b.sum(axis=(1, 2), keepdims=True, dtype=np.float64)
    _data(f, "h3", change, "<f4")


def _profile_short(f, _):
    def change(a):
        b = a[:, 1:-1]
        return b / b.sum(axis=1, keepdims=True, dtype=np.float64)
    _data(f, "h3_profile", change, "<f4")


def _repeat_depth(f, _):
    def change(a):
        a[7] = a[6]
        return a
    _data(f, "depth_m", change)


def _swap_depths(f, _):
    def change(a):
        a[[3, 4]] = a[[4, 3]]
        return a
    _data(f, "depth_m", change)


def _declared(name, shape, dtype="<f4", chunks=None):
    """A dataset declaring ``shape`` with no chunk written: a tiny file, a huge read."""
    def edit(f, _):
        if name in f:
            del f[name]
        f.create_dataset(name, shape=shape, dtype=dtype, chunks=chunks or _chunks(shape),
                         **SPEC_STORAGE)
    return edit


def _unfiltered(name):
    def edit(f, _):
        a = f[name][()]
        del f[name]
        f.create_dataset(name, data=a)
    return edit


def _no_fletcher(f, _):
    a = f["h3"][()]
    del f["h3"]
    f.create_dataset("h3", data=a, chunks=_chunks(a.shape), compression="gzip", shuffle=True)


def _moved_behind_soft_link(f, _):
    f.create_group("store")
    f.move("h1", "store/h1")
    f["h1"] = h5py.SoftLink("/store/h1")


def _external_h1(target_name, make_target):
    def edit(f, folder):
        target = folder / target_name
        make_target(f, target)
        del f["h1"]
        f["h1"] = h5py.ExternalLink(target_name, "/h1")
    return edit


def _h1_file(f, target):
    with h5py.File(target, "w") as t:
        put(t, "h1", f["h1"][()], "<f4")


def _fifo(_, target):
    if not target.exists():
        os.mkfifo(target)


def _extra(f, _):
    put(f, "notes", np.arange(10.0))
    f.create_group("future").attrs["anything"] = np.arange(3)
    put(f["future"], "more", np.ones((2, 3), "<f4"))
    f.attrs["future_attribute"] = np.arange(4, dtype=np.int32)
    f["camera"].attrs["sensor_name"] = "xyz"


def _extra_unfiltered(f, _):
    f.create_dataset("notes", data=np.arange(10.0))


def _unknown_links(f, _):
    f["dangling"] = h5py.SoftLink("/nowhere")
    f["elsewhere"] = h5py.ExternalLink("no-such-file.h5", "/x")


def _group_named(name):
    def edit(f, _):
        del f[name]
        f.create_group(name)
    return edit


def _dataset_named(name):
    def edit(f, _):
        del f[name]
        f.create_dataset(name, data=np.zeros(3))
    return edit


def _h3_rank2(f, _):
    a = f["h3"][()]
    put(f, "h3", a.reshape(a.shape[0], -1))


def _h1_rank4(f, _):
    a = f["h1"][()]
    put(f, "h1", a[:, None])
    reid(f)


def _every_type(f, _):
    """Unknown objects of every type class the content hash encodes (section 5.1): the
    C reader's hash of them must equal dfdcal's (which sealed the file)."""
    g = f.create_group("future/\u00e9t\u00e9")
    g.attrs["flag"] = True                                        # enum (bool): i, 1 byte
    g.attrs.create("big", np.array([1, -2], ">i4"))               # big-endian int32
    g.attrs.create("u16", np.array([[1, 2], [3, 65535]], ">u2"))  # unsigned, rank 2
    g.attrs.create("half", np.float16(1.5))                       # float of 2 bytes
    g.attrs.create("names", np.array(["a", "\u00e9", ""], dtype=h5py.string_dtype()))
    g.attrs.create("fixed", np.bytes_(b"ab"), dtype=h5py.string_dtype("ascii", 8))
    g.attrs.create("level", 2, dtype=h5py.enum_dtype({"lo": 0, "hi": 2}, basetype="u1"))
    f["future"].attrs["B"] = "sorted before a"
    f["future"].attrs["a"] = np.float32(-0.0)
    f.create_dataset("future/be", data=np.array([[1.5, np.nan], [-2.0, 3.0]], ">f8"),
                     chunks=(1, 2), **SPEC_STORAGE)
    f.create_dataset("future/scalar", data=np.int64(-7))
    f.create_dataset("future/text", data=np.array(["x", "yz"], dtype=h5py.string_dtype()))
    f.create_group("future/B")


def _capture(**attrs):
    def edit(f, _):
        for n, v in attrs.items():
            if v is None:
                del f["capture"].attrs[n]
            else:
                f["capture"].attrs[n] = v
    return edit


def _chunk_unwritten(f, _):
    """/residual with its last chunk never written (a value of 0 there would pass 8.9)."""
    a = f["residual"][()]
    del f["residual"]
    ds = f.create_dataset("residual", shape=a.shape, dtype=a.dtype, chunks=(1,), **SPEC_STORAGE)
    ds[:-1] = a[:-1]


def _add_content(value):
    def edit(f, _):
        f.attrs["content_sha256"] = value
    return edit


def _compound_attribute(f, _):
    f["provenance"].attrs.create("extra", np.zeros(2, [("a", "<i4"), ("b", "<f8")]))


def _reference_attribute(f, _):
    f["provenance"].attrs["points_at"] = f["h3"].ref


def _hard_link_cycle(f, _):
    f["camera/loop"] = f["camera"]


def _edited_unsealed(f, _):
    """The issue's bit flip of /camera focus_distance_m (1.0001 -> 1.0626 m): a valid value,
    every rule but the content hash satisfied."""
    f["camera"].attrs["focus_distance_m"] = 1.0626


# --- raw files -------------------------------------------------------------------------------

def _text(path):
    path.write_text("this is not an HDF5 file\n")


def _empty(path):
    path.write_bytes(b"")


def _truncated(path):
    data = REFERENCE_TABLE.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flipped_chunk(path):
    shutil.copy(REFERENCE_TABLE, path)
    with h5py.File(path, "r") as f:
        info = f["h3"].id.get_chunk_info(1)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        b = fh.read(1)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes([b[0] ^ 0x10]))


# --- the corpus ------------------------------------------------------------------------------

G, B = True, False
ENTRIES = [
    Entry("reference", G, "the shipped table", edit=lambda f, _: None),
    Entry("table_1_0", G, "3.1: a 1.1 reader reads a 1.0 file, without a content hash",
          lambda f, _: None, source=TABLE_1_0),
    Entry("table_1_0_with_content_sha256", G, "3.1: a 1.0 file carrying a content hash (verified)",
          _add_content("0" * 64), source=TABLE_1_0),
    Entry("minor_version_1_7", G, "3.1: every minor version of major 1 is accepted",
          _set("/", format_version="1.7")),
    Entry("leading_zero_version", G, "3: MAJOR.MINOR are decimal integers",
          _set("/", format_version="01.0")),
    Entry("created_utc_fraction", G, "3: a fraction is allowed before Z",
          _set("/", created_utc="2026-12-12T09:31:53.125Z")),
    Entry("fixed_length_strings", G, "2.1: fixed-length strings are accepted",
          lambda f, p: [_attr_fixed("/", n, f.attrs[n].encode())(f, p)
                        for n in ("format", "format_version", "created_utc", "table_id")]),
    Entry("integer_lambda", G, "2.1: numbers may be integers",
          _set("regularization", lambda_tail=np.int32(0))),
    Entry("float_kernel_size", G, "2.1: numbers may be floats", _set("regularization", kernel_size=37.0)),
    Entry("no_depth_sigma", G, "4: /depth_sigma_m is optional", _del("depth_sigma_m")),
    Entry("unknown_objects", G, "2: unknown attributes, datasets and groups MUST be ignored", _extra),
    Entry("unknown_objects_every_type", G, "5.1: every type class the content hash encodes",
          _every_type),
    Entry("unknown_unfiltered_dataset", G, "2: unknown datasets MUST be ignored (their storage too)",
          _extra_unfiltered),
    Entry("unknown_huge_dataset_1_0", G, "2: a 1.0 reader ignores unknown datasets (this one "
          "declares 4 GiB, none written)", _declared("blob", (1 << 30,), chunks=(1 << 18,)),
          source=TABLE_1_0),
    Entry("unknown_links_1_0", G, "2: in a 1.0 file unknown objects are ignored, their links "
          "never followed", _unknown_links, source=TABLE_1_0),
    Entry("capture_missing", G, "7: /capture is optional", _del("capture")),
    Entry("capture_gamma", G, "7: response gamma:<g>", _capture(response="gamma:2.2")),
    Entry("capture_gamma_exponent", G, "7: response gamma:<g>, g a decimal number",
          _capture(response="gamma:22e-1")),
    Entry("capture_no_size_no_channel", G, "7: channel and the image size are optional",
          _capture(image_width_px=None, image_height_px=None, channel=None)),
    Entry("capture_integer_levels", G, "2.1/7: levels are numbers, integers too",
          _capture(black_level=np.int32(64), white_level=np.uint16(4095))),

    Entry("content_hash_mismatch", B, "8.12: an attribute edited without re-sealing",
          _edited_unsealed, seal=False),
    Entry("content_hash_mismatch_data", B, "8.12: data edited (table_id recomputed), not re-sealed",
          _scaled("residual", 3, 1.5), seal=False),
    Entry("content_hash_mismatch_1_0", B, "3.1: a 1.0 file's content_sha256 is verified too",
          _add_content("0" * 64), source=TABLE_1_0, seal=False),
    Entry("content_sha256_missing", B, "8.3: content_sha256 required from 1.1",
          _del_attr("/", "content_sha256")),
    Entry("source_content_sha256_missing", B, "8.3: source_content_sha256 required from 1.1",
          _del_attr("/", "source_content_sha256")),
    Entry("content_sha256_uppercase", B, "8.3/8.12: 64 lowercase hex digits",
          lambda f, _: f.attrs.update(content_sha256=f.attrs["content_sha256"].upper()), seal=False),
    Entry("content_sha256_short", B, "8.3/8.12: 64 lowercase hex digits",
          _set("/", content_sha256="abc"), seal=False),
    Entry("source_content_sha256_bad_hex", B, "8.3: 64 lowercase hex digits",
          _set("/", source_content_sha256="g" * 64)),
    Entry("unknown_huge_dataset", B, "2.2/8.4: every chunk written, an unknown dataset's too "
          "(hashed, sec. 5.1; this one declares 4 GiB, none written)",
          _declared("blob", (1 << 30,), chunks=(1 << 18,))),
    Entry("unknown_links", B, "5.1/8.12: a soft or external link anywhere is refused", _unknown_links),
    Entry("unknown_compound_attribute", B, "5.1/8.12: a compound type cannot be hashed",
          _compound_attribute),
    Entry("unknown_reference_attribute", B, "5.1/8.12: an object reference cannot be hashed",
          _reference_attribute),
    Entry("unknown_named_datatype", B, "5.1/8.12: only groups, datasets and attributes are hashed",
          lambda f, _: f.update(future_type=np.dtype("<f4"))),
    Entry("hard_link_cycle", B, "5.1/8.12: a group hard-linked into itself cannot be hashed",
          _hard_link_cycle),
    Entry("residual_chunk_unwritten", B, "2.2/8.4: every chunk MUST be written", _chunk_unwritten),
    Entry("capture_response_unknown", B, "8.10: response linear, srgb or gamma:<g>",
          _capture(response="log")),
    Entry("capture_response_gamma_empty", B, "8.10: gamma:<g> with a number",
          _capture(response="gamma:")),
    Entry("capture_response_missing", B, "8.10: required /capture attribute",
          _capture(response=None)),
    Entry("capture_response_number", B, "8.10: response is a string", _capture(response=2.2)),
    Entry("capture_black_equals_white", B, "8.10: black_level < white_level",
          _capture(black_level=100.0, white_level=100.0)),
    Entry("capture_white_nan", B, "8.10: levels finite", _capture(white_level=np.nan)),
    Entry("capture_black_inf", B, "8.10: levels finite", _capture(black_level=-np.inf)),
    Entry("capture_black_string", B, "8.10: levels are numbers", _capture(black_level="0")),
    Entry("capture_white_missing", B, "8.10: required /capture attribute",
          _capture(white_level=None)),
    Entry("capture_width_only", B, "8.10: image_width_px and image_height_px together",
          _capture(image_height_px=None)),
    Entry("capture_height_zero", B, "8.10: image size positive", _capture(image_height_px=0)),
    Entry("capture_width_negative", B, "8.10: image size positive", _capture(image_width_px=-640)),
    Entry("capture_width_float", B, "8.10: image size integers", _capture(image_width_px=640.0)),
    Entry("capture_channel_number", B, "7: channel is a string", _capture(channel=3)),
    Entry("capture_is_a_dataset", B, "7: /capture is a group", _dataset_named("capture")),
    Entry("not_hdf5", B, "8.1: not an HDF5 file", raw=_text),
    Entry("empty_file", B, "8.1: not an HDF5 file", raw=_empty),
    Entry("truncated", B, "8.1/8.5: truncated file", raw=_truncated),
    Entry("h3_chunk_bit_flip", B, "8.5: Fletcher-32 failure", raw=_flipped_chunk),
    Entry("format_wrong", B, "8.1: format", _set("/", format="dfdcal-h2-table")),
    Entry("format_missing", B, "8.1: format", _del_attr("/", "format")),
    Entry("format_array", B, "2.1: string attributes are scalar", _set("/", format=["dfdcal-h3-table"])),
    Entry("format_embedded_nul", B, "8.1: format is exactly dfdcal-h3-table",
          _attr_fixed("/", "format", b"dfdcal-h3-table\0x")),
    Entry("version_2_0", B, "3.1: newer major version", _set("/", format_version="2.0")),
    Entry("version_0_9", B, "3.1: older major version", _set("/", format_version="0.9")),
    Entry("version_no_minor", B, "8.2: not MAJOR.MINOR", _set("/", format_version="1")),
    Entry("version_three_parts", B, "8.2: not MAJOR.MINOR", _set("/", format_version="1.0.1")),
    Entry("version_trailing_space", B, "8.2: not MAJOR.MINOR", _set("/", format_version="1.0 ")),
    Entry("version_huge_major", B, "3.1: newer major version",
          _set("/", format_version="99999999999999999999.0")),
    Entry("version_is_a_number", B, "2.1/8.2: format_version is a string", _set("/", format_version=1.0)),
    Entry("version_non_ascii_digits", B, "8.2: MAJOR.MINOR in ASCII decimal digits",
          _set("/", format_version="\u0661.\u0660")),
    Entry("version_missing", B, "8.2: format_version missing", _del_attr("/", "format_version")),
    Entry("created_utc_space", B, "8.3: created_utc syntax", _set("/", created_utc="2026-12-12 09:31:53Z")),
    Entry("created_utc_offset", B, "8.3: created_utc is UTC (Z)",
          _set("/", created_utc="2026-12-12T09:31:53+01:00")),
    Entry("created_utc_month_13", B, "8.3: created_utc is an ISO 8601 time",
          _set("/", created_utc="2026-13-12T09:31:53Z")),
    Entry("created_utc_newline", B, "8.3: created_utc syntax (nothing after Z)",
          _set("/", created_utc="2026-12-12T09:31:53Z\n")),
    Entry("created_utc_is_a_number", B, "2.1: created_utc is a string", _set("/", created_utc=20261212)),
    Entry("created_utc_missing", B, "8.3: required root attribute", _del_attr("/", "created_utc")),
    Entry("dfdcal_version_missing", B, "8.3: required root attribute", _del_attr("/", "dfdcal_version")),
    Entry("table_id_uppercase", B, "8.3: 64 lowercase hex digits",
          lambda f, _: f.attrs.update(table_id=f.attrs["table_id"].upper())),
    Entry("table_id_wrong", B, "8.11: table_id is the digest", _set("/", table_id="0" * 64)),
    Entry("source_sha256_short", B, "8.3: 64 lowercase hex digits", _set("/", source_sha256="abc")),
    Entry("depth_m_missing", B, "8.6: required dataset", _del("depth_m")),
    Entry("h3_missing", B, "8.6: required dataset", _del("h3")),
    Entry("h1_missing", B, "8.6: required dataset", _del("h1")),
    Entry("residual_missing", B, "8.6: required dataset", _del("residual")),
    Entry("h1_is_a_group", B, "8.6: a dataset", _group_named("h1")),
    Entry("camera_is_a_dataset", B, "8.10: a group", _dataset_named("camera")),
    Entry("depth_m_float32", B, "8.6: dtype", lambda f, _: _data(f, "depth_m", lambda a: a, "<f4")),
    Entry("h3_float64", B, "8.6: dtype", lambda f, _: put(f, "h3", f["h3"][()], "<f8")),
    Entry("h3_int32", B, "8.6: dtype", lambda f, _: put(f, "h3", f["h3"][()], "<i4")),
    Entry("h1_big_endian", B, "2.2: float datasets are little-endian",
          lambda f, _: put(f, "h1", f["h1"][()], ">f4")),
    Entry("depth_m_big_endian", B, "2.2: float datasets are little-endian",
          lambda f, _: put(f, "depth_m", f["depth_m"][()], ">f8")),
    Entry("h3_rank_2", B, "8.6: rank", _h3_rank2),
    Entry("h1_rank_4", B, "8.6: rank", _h1_rank4),
    Entry("depth_nan", B, "8.7: finite", _value("depth_m", 5, np.nan)),
    Entry("depth_inf", B, "8.7: finite", _value("depth_m", 63, np.inf)),
    Entry("depth_negative", B, "8.7: positive", _value("depth_m", 0, -0.8)),
    Entry("depth_not_increasing", B, "8.7: strictly increasing", _swap_depths),
    Entry("depth_repeated", B, "8.7: strictly increasing", _repeat_depth),
    Entry("one_entry", B, "8.7: K >= 2", lambda f, _: _each_entry(f, lambda a: a[:1])),
    Entry("zero_entries", B, "8.7: K >= 2", lambda f, _: _each_entry(f, lambda a: a[:0])),
    Entry("h3_nan", B, "8.8: finite kernels", _value("h3", (2, 18, 18), np.nan)),
    Entry("h1_inf", B, "8.8: finite kernels", _value("h1", (9, 27, 27), np.inf)),
    Entry("h3_sum_off", B, "8.8: sums to 1", _scaled("h3", 10, 1.001)),
    Entry("h2_sum_off", B, "8.8: sums to 1", _scaled("h2", 0, 0.99)),
    Entry("h3_profile_sum_off", B, "8.8: sums to 1", _scaled("h3_profile", 4, 1.01)),
    Entry("h2_shape_differs", B, "8.8: /h1 and /h2 have the same shape", _kernels_padded),
    Entry("h3_even_size", B, "8.8: odd size",
          lambda f, p: (_h3_cropped(36)(f, p), f["regularization"].attrs.update(kernel_size=36))),
    Entry("h3_not_square", B, "8.8: square", _h3_not_square),
    Entry("h3_profile_short", B, "8.8: /h3_profile of length k", _profile_short),
    Entry("residual_negative", B, "8.9: residuals >= 0", _value("residual", 3, -0.1)),
    Entry("residual_nan", B, "8.8/8.9: finite", _value("residual_profile", 3, np.nan)),
    Entry("residual_short", B, "8.6: first dimension K", lambda f, _: _data(f, "residual", lambda a: a[:-1])),
    Entry("depth_sigma_negative", B, "8.9: /depth_sigma_m >= 0", _value("depth_sigma_m", 1, -1e-3)),
    Entry("depth_sigma_float32", B, "8.6: dtype",
          lambda f, _: put(f, "depth_sigma_m", f["depth_sigma_m"][()], "<f4")),
    Entry("h3_unfiltered", B, "8.4: shuffle + gzip + Fletcher-32", _unfiltered("h3")),
    Entry("h3_no_fletcher", B, "8.4: shuffle + gzip + Fletcher-32", _no_fletcher),
    Entry("camera_missing", B, "8.10: required group", _del("camera")),
    Entry("regularization_missing", B, "8.10: required group", _del("regularization")),
    Entry("provenance_missing", B, "8.10: required group", _del("provenance")),
    Entry("focal_length_missing", B, "8.10: required attribute", _del_attr("camera", "focal_length_m")),
    Entry("parameters_missing", B, "8.10: required attribute", _del_attr("provenance", "parameters")),
    Entry("smooth_operator_missing", B, "8.10: required attribute",
          _del_attr("regularization", "smooth_operator")),
    Entry("pixel_pitch_zero", B, "8.10: camera values positive", _set("camera", pixel_pitch_m=0.0)),
    Entry("focus_nan", B, "8.10: camera values positive", _set("camera", focus_distance_m=np.nan)),
    Entry("focus_inf", B, "7: camera values are finite numbers > 0", _set("camera", focus_distance_m=np.inf)),
    Entry("f_numbers_swapped", B, "8.10: f_number_1 > f_number_2",
          _set("camera", f_number_1=1.3003091239128366, f_number_2=1.999969476105202)),
    Entry("focal_length_array", B, "2.1: number attributes are scalar",
          _set("camera", focal_length_m=np.array([0.05, 0.05]))),
    Entry("focal_length_one_element_array", B, "2.1: number attributes are scalar",
          _set("camera", focal_length_m=np.array([0.05]))),
    Entry("focal_length_empty", B, "2.1: number attributes are scalar",
          _set("camera", focal_length_m=h5py.Empty("<f8"))),
    Entry("focal_length_string", B, "2.1: number attributes are HDF5 floats or integers",
          _set("camera", focal_length_m="0.05")),
    Entry("smooth_operator_number", B, "7: smooth_operator is a string",
          _set("regularization", smooth_operator=2.0)),
    Entry("kernel_size_wrong", B, "8.10: kernel_size equals k", _set("regularization", kernel_size=35)),
    Entry("kernel_size_fraction", B, "8.10: kernel_size equals k", _set("regularization", kernel_size=37.5)),
    Entry("lambda_negative", B, "8.10: lambdas >= 0", _set("regularization", lambda_smooth=-1e-3)),
    Entry("lambda_nan", B, "8.10: lambdas >= 0", _set("regularization", lambda_tail=np.nan)),
    Entry("lambda_inf", B, "7: lambdas are finite numbers >= 0", _set("regularization", lambda_tail=np.inf)),
    Entry("h1_soft_link", B, "8.6: the spec's datasets are stored in the file (links refused)",
          _moved_behind_soft_link),
    Entry("h1_external_link", B, "8.6: the spec's datasets are stored in the file (links refused)",
          _external_h1("h1_target.h5", _h1_file)),
    Entry("h1_external_link_to_fifo", B, "links refused: a FIFO would block every reader",
          _external_h1("fifo.h5", _fifo)),
    Entry("h1_huge_declared", B, "reader limits: 64 x 4001 x 4001 declared in a tiny file",
          _declared("h1", (64, 4001, 4001))),
    Entry("depth_m_huge_declared", B, "reader limits: 2^29 entries (4 GiB) declared in a tiny file",
          _declared("depth_m", (1 << 29,), "<f8", chunks=(1 << 16,))),
]


def write_corpus(folder) -> dict[str, tuple[Path, Entry]]:
    """Writes every entry as ``folder/NAME.h5`` (plus the link targets the entries name);
    returns ``{name: (path, entry)}``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for e in ENTRIES:
        path = folder / f"{e.name}.h5"
        if e.raw is not None:
            e.raw(path)
        else:
            shutil.copy(e.source, path)
            with h5py.File(path, "r+") as f:
                e.edit(f, folder)
                if e.seal:
                    seal(f)
        out[e.name] = (path, e)
    return out
