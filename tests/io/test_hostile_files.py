"""measurements.h5 and psf.h5 readers on hostile files (issue 13, docs/hardening.md): one
InputError naming the file, never a traceback, a hang or an unbounded allocation."""

import os
import shutil

import h5py
import numpy as np
import pytest
from _fuzz import make_corpus, run_cases

from dfdcal.depth.runtime import MAX_MEMBERS
from dfdcal.errors import InputError
from dfdcal.io.format import seal
from dfdcal.io.measurements import read_measurements
from dfdcal.io.psffile import read_psf_file

EDGE = "/captures/d0.8000_f2/edges/0"


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("corpus")
    return make_corpus(folder)


def _copy(corpus, kind, tmp_path, edit):
    path = tmp_path / f"{kind}.h5"
    shutil.copy(corpus[kind], path)
    with h5py.File(path, "r+") as f:
        edit(f)
    return path


def test_fifo_links_and_storage_are_refused_without_hanging(corpus, tmp_path):
    """External links (and external storage) pointing at a FIFO, which blocks whoever opens
    it, in either format: refused in a worker with a 20 s timeout."""
    os.mkfifo(tmp_path / "fifo")
    fifo = str(tmp_path / "fifo")

    def link(name):
        def edit(f):
            del f[name]
            f[name] = h5py.ExternalLink(fifo, "/x")
        return edit

    def storage(f):
        del f["map"]
        f.create_dataset("map", shape=(6,), dtype="f8", external=[(fifo, 0, 48)])

    paths = {"measurements": _copy(corpus, "measurements", tmp_path, link(EDGE + "/lsf")),
             "psf": _copy(corpus, "psf", tmp_path, link("posterior"))}
    cases = [{"kind": k, "path": str(p)} for k, p in paths.items()]
    shutil.copy(corpus["psf"], tmp_path / "psf2.h5")
    with h5py.File(tmp_path / "psf2.h5", "r+") as f:
        storage(f)
    cases.append({"kind": "psf", "path": str(tmp_path / "psf2.h5")})
    out = run_cases(cases, timeout=20.0)
    messages = [c["results"][0]["message"] for c in out]
    assert [c["results"][0]["outcome"] for c in out] == ["refused"] * 3, out
    assert "lsf: is an external link" in messages[0] and "/posterior: is an external link" in messages[1]
    assert "/map: keeps its data in other files" in messages[2]


def test_declared_sizes_and_counts_are_capped(corpus, tmp_path):
    def huge(f):
        del f[EDGE + "/lsf"]
        f.create_dataset(EDGE + "/lsf", shape=(64, 4001, 4001), dtype="f4", chunks=(1, 64, 64))

    path = _copy(corpus, "measurements", tmp_path, huge)
    with pytest.raises(InputError, match=r"lsf: declares 64 x 4001 x 4001 float32 .* cap"):
        read_measurements(path)

    def many(f):
        caps = f["captures"]
        first = next(iter(caps))
        for i in range(MAX_MEMBERS + 1):
            caps[f"copy{i}"] = caps[first]          # hard links: cheap to make, many members

    path = _copy(corpus, "measurements", tmp_path, many)
    with pytest.raises(InputError, match=rf"/captures: has {MAX_MEMBERS + 7} members, more than the cap of {MAX_MEMBERS}"):
        read_measurements(path)


@pytest.mark.parametrize("kind, edit, expect", [
    ("measurements", lambda f: f.attrs.__setitem__("camera", np.ones((2, 2))),
     "attribute camera has shape (2, 2)"),
    ("measurements", lambda f: f.attrs.__setitem__("camera", "{not json"), "not valid JSON"),
    ("measurements", lambda f: f[EDGE].attrs.__setitem__("center_xy_px", "middle"),
     "center_xy_px MUST be two numbers"),
    ("psf", lambda f: f.attrs.__setitem__("family", np.array((1, 2.0), dtype=[("a", "i4"), ("b", "f8")])),
     "attribute family has type"),
    ("psf", lambda f: f["map"].attrs.__setitem__("noise_scale", "one"), "noise_scale is 'one'"),
    ("psf", lambda f: f.__delitem__("map"), "/map: required object is missing"),
])
def test_attribute_and_object_types_give_one_line(corpus, tmp_path, kind, edit, expect):
    path = _copy(corpus, kind, tmp_path, edit)
    read = read_measurements if kind == "measurements" else read_psf_file
    with pytest.raises(InputError) as e:
        read(path)
    assert str(e.value).startswith(str(path)) and expect in str(e.value) and "\n" not in str(e.value)


def test_unknown_objects_are_hashed_not_trusted(corpus, tmp_path):
    """1.1 files: the content hash covers every object, so unknown objects a newer writer
    sealed are read past (ignored), and unhashable or huge ones are refused in one line,
    from their metadata."""
    def benign(f):
        f.create_dataset("unknown_small", data=np.arange(3.0))
        f.create_group("unknown_group").attrs["note"] = "from a newer writer"
        seal(f)

    def hostile(f):
        f.create_dataset("unknown_huge", shape=(1 << 28,), dtype="f8")
        f[EDGE if EDGE in f else "map"].attrs["unknown_compound"] = np.array(
            (1, 2.0), dtype=[("a", "i4"), ("b", "f8")])

    ms = read_measurements(_copy(corpus, "measurements", tmp_path, benign))
    assert len(ms.captures) == 6
    assert read_psf_file(_copy(corpus, "psf", tmp_path, benign)).family == "pillbox-gauss"
    for kind, read in (("measurements", read_measurements), ("psf", read_psf_file)):
        with pytest.raises(InputError) as e:
            read(_copy(corpus, kind, tmp_path, hostile))
        assert "\n" not in str(e.value) and "unknown_" in str(e.value)

