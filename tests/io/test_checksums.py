"""Format 1.1 of measurements.h5, psf.h5 and the table: Fletcher-32 on every dataset, the
content hash of docs/table-format.md sec. 5.1 verified by every reader, each file naming its
input's hash, the capture settings carried through, and 1.0 files still read."""

import dataclasses
import hashlib
import struct

import h5py
import numpy as np
import pytest

import dfdcal.depth.runtime as runtime
import dfdcal.io.table as tableio
import dfdcal.table.build as h3
from dfdcal.errors import InputError
from dfdcal.io.measurements import read_measurements, write_measurements
from dfdcal.io.psffile import PSFRecord, read_psf_file, write_psf_file
from dfdcal.io.settings import CaptureSettings
from dfdcal.optics.camera import Camera
from dfdcal.optics.families import get_family, param_names
from dfdcal.optics.lens import ThinLens
from dfdcal.simulate.measurements import simulate_measurements
from dfdcal.table.request import TableRequest, build_table_file
from _paths import ROOT

DATA = ROOT / "tests" / "io" / "data"
# Not the reference camera: 35 mm at f/2.8 and f/1.8, 4.5 um pixels, focused at 2 m.
CAMERA = Camera(0.035, 2.0, 4.5e-6, (2.8, 1.8))
SETTINGS = CaptureSettings("gamma:2.2", 64.0, 4095.0, "g", (320, 240))
#: Random single-byte flips per file type (issue 13: every one rejected or harmless).
FLIPS = 60


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """measurements.h5 -> psf.h5 -> table, small, written by the project's writers."""
    d = tmp_path_factory.mktemp("chain")
    ms = simulate_measurements(ThinLens(CAMERA, 0.5), [2.4], edges_per_capture=2, seed=3)
    ms = dataclasses.replace(ms, response=SETTINGS.response, black_level=SETTINGS.black_level,
                             white_level=SETTINGS.white_level, channel=SETTINGS.channel,
                             image_size_px=SETTINGS.image_size_px)
    write_measurements(d / "measurements.h5", ms)
    ms = read_measurements(d / "measurements.h5")
    fam = get_family("pillbox-gauss")
    theta = np.array([0.035, 2.0, 2.8, 1.8, 0.5, 0.0])
    rng = np.random.default_rng(1)
    samples = theta + np.array([0, 4e-3, 0.01, 0.01, 0.05, 0]) * rng.standard_normal((8, 6))
    rec = PSFRecord("pillbox-gauss", param_names(fam), theta, 1.0, ms.camera, samples=samples,
                    sample_noise_scale=np.ones(8), sample_log_prob=np.zeros(8),
                    comparison=[{"family": "pillbox-gauss", "n_params": 6, "bic": 1.0}],
                    diagnostics={"converged": True, "tau": [1.0, 2.0], "seed": 0},
                    capture=ms.settings, measurements_content_sha256=ms.content_sha256)
    write_psf_file(d / "psf.h5", rec, d / "measurements.h5", "dfdcal fit measurements.h5")
    build_table_file(TableRequest(str(d / "psf.h5"), str(d / "table.h5"), 2.3, 2.6, entries=4,
                                  kernel_size=11, posterior_samples=2))
    return {"measurements": d / "measurements.h5", "psf": d / "psf.h5", "table": d / "table.h5"}


def test_every_dataset_has_fletcher32_and_every_file_a_content_hash(chain):
    for kind, path in chain.items():
        with h5py.File(path, "r") as f:
            sets = _datasets(f)
            assert sets and all(o.fletcher32 and o.chunks for o in sets), kind
            # 1.1 brought the checksums; measurements.h5 (MTF figures) and psf.h5 (the smooth
            # model) are at 1.2
            assert tuple(map(int, f.attrs["format_version"].split("."))) >= (1, 1)
            assert f.attrs["content_sha256"] == runtime.content_sha256(f)


def _datasets(f) -> list:
    out = []
    f.visititems(lambda name, obj: out.append(obj) if isinstance(obj, h5py.Dataset) else None)
    return out


def test_each_file_names_the_content_hash_of_its_input(chain):
    ms = read_measurements(chain["measurements"])
    psf = read_psf_file(chain["psf"])
    table = tableio.read_table(chain["table"])
    assert psf.measurements_content_sha256 == ms.content_sha256
    assert table.source_content_sha256 == psf.content_sha256
    assert table.source_sha256 == psf.source_sha256 == hashlib.sha256(
        chain["psf"].read_bytes()).hexdigest()          # the file hash is kept


def test_capture_settings_reach_the_table(chain):
    assert read_measurements(chain["measurements"]).settings == SETTINGS
    assert read_psf_file(chain["psf"]).capture == SETTINGS
    assert tableio.read_table(chain["table"]).capture == SETTINGS
    t = runtime.load_table(chain["table"])
    assert t.capture["response"] == "gamma:2.2" and t.capture["image_width_px"] == 320


def _record(tag, size, ndim_shape, body):
    return tag + bytes([size]) + struct.pack(f"<Q{len(ndim_shape)}Q", len(ndim_shape),
                                             *ndim_shape) + body


def _field(b):
    return struct.pack("<Q", len(b)) + b


def test_content_hash_follows_the_spec_recipe(tmp_path):
    """Sec. 5.1 written out by hand for a tiny file: the recipe a C or Rust reader follows."""
    path = tmp_path / "tiny.h5"
    with h5py.File(path, "w") as f:
        f.attrs.update(format="x", created_utc="2026-01-01T00:00:00Z", n=np.int64(3))
        g = f.create_group("g")
        g.attrs["on"] = True
        g.create_dataset("v", data=np.array([1.5, -2.0], "<f4"))
    expected = hashlib.sha256(
        b"G" + _field(b"/")
        + b"A" + _field(b"/") + _field(b"format") + _record(b"s", 0, (), _field(b"x"))
        + b"A" + _field(b"/") + _field(b"n") + _record(b"i", 8, (), struct.pack("<q", 3))
        + b"G" + _field(b"/g")
        + b"A" + _field(b"/g") + _field(b"on") + _record(b"i", 1, (), b"\x01")
        + b"D" + _field(b"/g/v") + _record(b"f", 4, (2,), struct.pack("<2f", 1.5, -2.0))
    ).hexdigest()
    with h5py.File(path, "r") as f:
        assert runtime.content_sha256(f) == expected


def _same(a, b) -> bool:
    """Deep equality of what a reader returned (arrays bit for bit, NaN equal to NaN)."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return _same(dataclasses.asdict(a), dataclasses.asdict(b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(
            a, b, equal_nan=a.dtype.kind in "fc")
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return a == b


def _psf_contents(path):
    p = read_psf_file(path)
    return {k: v for k, v in vars(p).items() if k not in ("path", "source_sha256", "lens")}


def _table_contents(path):
    t = dataclasses.asdict(tableio.read_table(path))
    t.pop("created_utc")          # outside the content hash (sec. 5.1): informational
    return t


READERS = {"measurements": read_measurements, "psf": _psf_contents, "table": _table_contents}


@pytest.mark.parametrize("kind", list(READERS))
def test_random_byte_flips_are_rejected_with_one_line_or_harmless(kind, chain, tmp_path):
    """Every single-byte flip is either refused by the reader with one line (InputError or
    TableError) or changes nothing the reader returns; never different data accepted."""
    read = READERS[kind]
    original = read(chain[kind])
    blob = chain[kind].read_bytes()
    rng = np.random.default_rng({"measurements": 11, "psf": 12, "table": 13}[kind])
    bad = tmp_path / "flipped.h5"
    rejected = 0
    for pos, xor in zip(rng.integers(0, len(blob), FLIPS), rng.integers(1, 256, FLIPS)):
        mutant = bytearray(blob)
        mutant[pos] ^= int(xor)
        bad.write_bytes(mutant)
        try:
            got = read(bad)
        except (InputError, runtime.TableError) as e:
            assert "\n" not in str(e) and str(bad) in str(e), (pos, str(e))
            rejected += 1
            continue
        assert _same(got, original), f"byte {pos} ^ {xor}: different data accepted"
    # much of a small HDF5 file is unused header space, but flips do land on data and metadata
    assert rejected > 0


def test_a_corrupted_chunk_is_one_line_naming_the_dataset(chain, tmp_path):
    for kind, name in (("measurements", "captures/d2.4000_f2.8/edges/0/lsf"),
                       ("psf", "posterior/samples")):
        bad = tmp_path / f"{kind}.h5"
        bad.write_bytes(chain[kind].read_bytes())
        with h5py.File(bad, "r") as f:
            info = f[name].id.get_chunk_info(0)
        with open(bad, "r+b") as fh:
            fh.seek(info.byte_offset + info.size // 2)
            b = fh.read(1)
            fh.seek(info.byte_offset + info.size // 2)
            fh.write(bytes([b[0] ^ 0x01]))
        reader = read_measurements if kind == "measurements" else read_psf_file
        with pytest.raises(InputError, match=f"/{name}: cannot be read, its Fletcher-32"):
            reader(bad)


def test_an_attribute_edit_without_a_new_hash_is_rejected(chain, tmp_path):
    """The issue's case: a changed /camera focus distance passes every other check."""
    bad = tmp_path / "t.h5"
    bad.write_bytes(chain["table"].read_bytes())
    with h5py.File(bad, "r+") as f:
        f["camera"].attrs["focus_distance_m"] = 2.0625
    assert runtime.check_table(bad) == [
        "root attribute content_sha256 does not match the file's content (changed or "
        "corrupted after writing)"]
    bad = tmp_path / "p.h5"
    bad.write_bytes(chain["psf"].read_bytes())
    with h5py.File(bad, "r+") as f:
        f["map"][0] = 0.0348
    with pytest.raises(InputError, match="content_sha256 does not match"):
        read_psf_file(bad)


def test_a_1_1_file_without_its_hash_is_refused(chain, tmp_path):
    bad = tmp_path / "t.h5"
    bad.write_bytes(chain["table"].read_bytes())
    with h5py.File(bad, "r+") as f:
        del f.attrs["content_sha256"]
    assert runtime.check_table(bad) == ["root attribute content_sha256 is missing"]


def test_format_1_0_files_are_still_read():
    """Fixtures written by the 1.0 writers (no /capture, no content hash, unchunked
    measurement datasets): 1.1 readers read them, settings unknown where 1.0 had none."""
    ms = read_measurements(DATA / "measurements-1.0.h5")
    assert ms.captures and ms.channel == "" and ms.image_size_px is None
    assert ms.response == "linear" and len(ms.content_sha256) == 64
    psf = read_psf_file(DATA / "psf-1.0.h5")
    assert psf.capture is None and psf.measurements_content_sha256 == ""
    assert len(psf.samples) == 8
    path = DATA / "table-1.0.h5"
    assert runtime.check_table(path) == []
    t = runtime.load_table(path)
    assert t.format_version == "1.0" and t.capture is None and t.entries == 4
    assert tableio.read_table(path).source_content_sha256 == ""


def test_a_table_from_a_1_0_psf_names_its_computed_content_hash(tmp_path):
    out = tmp_path / "t.h5"
    build_table_file(TableRequest(str(DATA / "psf-1.0.h5"), str(out), 0.9, 0.95, entries=3,
                                  kernel_size=11))
    t = tableio.read_table(out)
    with h5py.File(DATA / "psf-1.0.h5", "r") as f:
        assert t.source_content_sha256 == runtime.content_sha256(f)
    assert t.capture is None


def test_capture_group_values_are_checked(chain, tmp_path):
    from dfdcal.io.format import seal

    bad = tmp_path / "t.h5"
    bad.write_bytes(chain["table"].read_bytes())
    with h5py.File(bad, "r+") as f:
        f["capture"].attrs["white_level"] = 10.0          # below the black level 64
        f["capture"].attrs["response"] = "log"
        seal(f)
    problems = runtime.check_table(bad)
    assert any("black_level and white_level" in p for p in problems)
    assert any("response 'log'" in p for p in problems)


def test_a_table_built_without_a_source_file_still_has_both_hashes(tmp_path):
    lens = ThinLens(CAMERA, 0.5)
    t = h3.build_table(lens, 2.3, 2.6, entries=3, kernel_size=11)
    tableio.write_table(tmp_path / "t.h5", t)
    back = tableio.read_table(tmp_path / "t.h5")
    assert back.source_content_sha256 == back.source_sha256 == t.source_sha256


def test_cli_refuses_a_corrupted_input_in_one_line(chain, tmp_path, capsys):
    """`dfdcal build-table` on a psf.h5 whose MAP was edited (the issue's 49.99 -> 48.03 mm
    case): exit 2, one line, no table written."""
    from dfdcal.cli import main

    bad = tmp_path / "psf.h5"
    bad.write_bytes(chain["psf"].read_bytes())
    with h5py.File(bad, "r+") as f:
        f["map"][0] = 0.0343
    out = tmp_path / "t.h5"
    with pytest.raises(SystemExit) as e:
        main(["build-table", str(bad), "-o", str(out), "--near", "2.3", "--far", "2.6",
              "--entries", "3", "--kernel-size", "11"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert e.value.code == 2 and len(err) == 1 and "content_sha256 does not match" in err[0]
    assert not out.exists()


def test_fit_file_carries_the_settings_and_names_the_measurements(tmp_path):
    """`dfdcal fit` (dfdcal.fit.run.fit_file, MAP only) writes the measurements' settings
    and content hash into psf.h5."""
    from dfdcal.fit.run import fit_file

    ms = simulate_measurements(ThinLens(CAMERA, 0.5), [2.2, 2.4, 2.6], edges_per_capture=2,
                               seed=4)
    ms = dataclasses.replace(ms, response="srgb", black_level=16.0, white_level=255.0,
                             channel="r", image_size_px=(64, 48))
    digest = write_measurements(tmp_path / "m.h5", ms)
    fit_file(tmp_path / "m.h5", tmp_path / "psf.h5", model="gauss", n_steps=0)
    psf = read_psf_file(tmp_path / "psf.h5")
    assert psf.capture == CaptureSettings("srgb", 16.0, 255.0, "r", (64, 48))
    assert psf.measurements_content_sha256 == digest == read_measurements(
        tmp_path / "m.h5").content_sha256


def test_the_shipped_reference_files_carry_the_settings_of_their_captures():
    """Built by the recipe of tables/README.md (`dfdcal measure` of the simulated 640 x 480
    16-bit captures): the settings `measure` recorded reached psf.h5 and the table."""
    from _paths import REFERENCE_PSF, REFERENCE_TABLE

    expected = CaptureSettings("linear", 0.0, 65535.0, "luma", (640, 480))
    psf = read_psf_file(REFERENCE_PSF)
    table = tableio.read_table(REFERENCE_TABLE)
    assert psf.capture == table.capture == expected
    assert table.source_content_sha256 == psf.content_sha256
    assert len(psf.measurements_content_sha256) == 64
