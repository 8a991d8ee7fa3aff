"""The table validator on hostile files (issue 13, docs/hardening.md): caps checked from
metadata before reading, links and external storage refused without being followed (a
FIFO would block), attribute types checked, unknown objects ignored as the spec says."""

import os
import shutil
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest
from _fuzz import run_cases
from _paths import REFERENCE_TABLE

from dfdcal.depth import runtime


@pytest.fixture
def table(tmp_path):
    path = tmp_path / "t.h5"
    shutil.copy(REFERENCE_TABLE, path)
    os.mkfifo(tmp_path / "fifo")
    return path


def _replace(path, name, **kw):
    with h5py.File(path, "r+") as f:
        del f[name]
        if "link" in kw:
            f[name] = kw["link"]
        else:
            f.create_dataset(name, **kw)


def test_declared_huge_kernels_are_refused_before_any_allocation(table):
    """/h1 declared 64 x 4001 x 4001 float32 (4 GB) in a file of < 1 MB: refused from its
    shape, with at most a few MB allocated (the good table itself reads ~4 MB)."""
    _replace(table, "h1", shape=(64, 4001, 4001), dtype="f4", chunks=(1, 64, 64),
             compression="gzip", shuffle=True, fletcher32=True)
    assert table.stat().st_size < 2_000_000
    tracemalloc.start()
    problems = runtime.check_table(table)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert any(p.startswith("/h1:") and "cap" in p for p in problems), problems
    assert peak < 20e6


def test_links_and_external_storage_are_refused_never_followed(table):
    """Each mutant goes to `dfdcal validate` and `inspect` in a worker with a 20 s timeout:
    following any of these would block on the FIFO."""
    fifo = str(table.parent / "fifo")
    mutants = {
        "h3": ({"link": h5py.SoftLink("/h2")}, "/h3: is a soft link"),
        "h2": ({"link": h5py.ExternalLink(fifo, "/h2")}, "/h2: is an external link"),
        "camera": ({"link": h5py.ExternalLink(fifo, "/camera")}, "/camera: is an external link"),
        "h1": ({"shape": (64, 43, 43), "dtype": "f4", "external": [(fifo, 0, 64 * 43 * 43 * 4)]},
               "/h1: keeps its data in other files"),
    }
    cases = []
    for name, (kw, expect) in mutants.items():
        path = table.parent / f"{name}.h5"
        shutil.copy(table, path)
        _replace(path, name, **kw)
        cases.append({"kind": "table", "path": str(path), "expect": expect})
    cases.append({"kind": "table", "path": str(_zero_free_space(table)),
                  "expect": "object 0 declares 0 bytes, which its collection cannot hold"})
    for case in run_cases(cases, timeout=20.0):
        assert [r["outcome"] for r in case["results"]] == ["refused", "refused"], case
        assert case["expect"] in case["results"][0]["message"], case


def _zero_free_space(table):
    """A copy whose string heap's free-space object declares 0 bytes: reading any string
    attribute then loops forever inside HDF5 (found by the fuzzer: three bit flips)."""
    data = bytearray(table.read_bytes())
    at = data.find(b"GCOL")
    end, p = at + int.from_bytes(data[at + 8:at + 16], "little"), at + 16
    while int.from_bytes(data[p:p + 2], "little") != 0:      # walk to the free space
        p += 16 + -(-int.from_bytes(data[p + 8:p + 16], "little") // 8) * 8
    assert p < end
    data[p + 8:p + 16] = bytes(8)
    path = table.parent / "heap.h5"
    path.write_bytes(bytes(data))
    return path


def _hostile_unknowns(f):
    f.create_dataset("extra_huge", shape=(1 << 28,), dtype="f8")   # 2 GiB, unfiltered
    f["extra_soft"] = h5py.SoftLink("/nowhere")
    f["camera"].attrs["extra_compound"] = np.array((1, 2.0), dtype=[("a", "i4"), ("b", "f8")])


def test_unknown_objects_of_a_1_0_table_are_ignored(tmp_path):
    """Sec. 2: in a 1.0 table (no content hash) unknown datasets, groups, links and
    attributes MUST be ignored, whatever their storage, size, type or target (none is read)."""
    table = shutil.copy(Path(__file__).parents[1] / "io" / "data" / "table-1.0.h5",
                        tmp_path / "t.h5")
    with h5py.File(table, "r+") as f:
        _hostile_unknowns(f)
        f.create_group("extra_group").attrs["x"] = np.ones((2, 2))
        f.attrs["extra_reference"] = f.ref
    assert runtime.check_table(table) == []
    assert runtime.load_table(table).entries > 0


def test_unknown_objects_of_a_1_1_table_are_hashed_not_trusted(table):
    """From 1.1 the content hash covers every object (sec. 5.1): benign unknown objects
    that a newer writer sealed are accepted; unhashable or oversized ones are refused
    from their metadata, without being read."""
    with h5py.File(table, "r+") as f:
        f.create_dataset("extra_small", data=np.arange(3.0))
        f.create_group("extra_group").attrs["x"] = np.ones((2, 2))
        f.attrs[runtime.CONTENT_ATTR] = runtime.content_sha256(f)   # as that writer seals
    assert runtime.check_table(table) == []
    tracemalloc.start()
    with h5py.File(table, "r+") as f:
        _hostile_unknowns(f)
    problems = runtime.check_table(table)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(problems) == 1 and "extra" in problems[0], problems
    assert peak < 256 << 20          # the 2 GiB dataset was never read


@pytest.mark.parametrize("where, attr, value, expect", [
    ("camera", "focal_length_m", np.ones((2, 2)), "/camera: attributes MUST be finite numbers"),
    ("camera", "f_number_1", "2.0", "/camera: attributes MUST be finite numbers"),
    ("/", "format", np.array((1, 2.0), dtype=[("a", "i4"), ("b", "f8")]),
     "root attribute format is <has type"),
    ("/", "created_utc", np.bytes_(b"\xff\xfe"), "created_utc"),
    ("regularization", "kernel_size", np.arange(3.0), "kernel_size MUST be a number"),
])
def test_attribute_types_are_checked_before_use(table, where, attr, value, expect):
    with h5py.File(table, "r+") as f:
        f[where].attrs[attr] = value
    problems = runtime.check_table(table)
    assert any(expect in p for p in problems), problems


def test_too_many_attributes_and_non_regular_files(table):
    with h5py.File(table, "r+") as f:
        for i in range(runtime.MAX_ATTRS + 1):
            f["camera"].attrs[f"a{i}"] = i
    assert any("/camera: has" in p and "cap" in p for p in runtime.check_table(table))
    assert "not a regular file" in runtime.check_table(table.parent / "fifo")[0]
    assert "not a regular file" in runtime.check_table(table.parent)[0]
