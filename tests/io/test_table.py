"""The h3 table format v1.0 (docs/table-format.md): writer, reader, validator, CLI, and
readers that are not dfdcal's own (h5dump/h5ls, a C program against libhdf5)."""

import json
import re
import shlex
import shutil
import subprocess

import h5py
import numpy as np
import pytest

import dfdcal.table.build as h3
import dfdcal.depth.runtime as runtime
import dfdcal.io.table as tableio
from dfdcal.cli import main
from dfdcal.errors import InputError
from dfdcal.io.format import seal
from dfdcal.optics.lens import ThinLens
from dfdcal.optics.camera import REFERENCE_CAMERA
from _paths import REFERENCE_TABLE, ROOT

LENS = ThinLens(REFERENCE_CAMERA, 0.5)


@pytest.fixture(scope="module")
def table():
    return h3.build_table(LENS, 0.90, 0.95, entries=5, kernel_size=15)


@pytest.fixture()
def path(table, tmp_path):
    return tableio.write_table(tmp_path / "t.h5", table)


def _copy(path, tmp_path, name="bad.h5"):
    out = tmp_path / name
    shutil.copy(path, out)
    return out


def _rewrite(path, name, data):
    """Replace a dataset keeping the spec's filters (to test the checks behind them)."""
    with h5py.File(path, "r+") as f:
        del f[name]
        tableio._dataset(f, name, data, data.dtype)


def test_round_trip_and_valid(table, path):
    assert tableio.validate(path) == []
    t = tableio.read_table(path)
    assert t.table_id == table.table_id
    for name in ("depth_m", "h3", "h3_profile", "residual", "residual_profile", "h1", "h2"):
        assert np.array_equal(getattr(t, name), getattr(table, name)), name
    assert t.camera == table.camera
    assert t.regularization["kernel_size"] == 15
    with h5py.File(path) as f:
        for name, ds in f.items():
            if isinstance(ds, h5py.Dataset):
                assert ds.compression == "gzip" and ds.shuffle and ds.fletcher32, name
        assert f["depth_m"].dtype == np.float64 and f["h3"].dtype == np.float32
        assert re.fullmatch(r"[0-9a-f]{64}", f.attrs["table_id"])


def test_the_runtime_loader_accepts_what_the_writer_writes(table, path):
    from dfdcal.depth.runtime import load_table
    t = load_table(path)
    assert t.table_id == table.table_id and t.h3.shape == table.h3.shape


def _flip_byte_in_chunk(path, name, chunk=1):
    with h5py.File(path, "r") as f:
        info = f[name].id.get_chunk_info(chunk)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        b = fh.read(1)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes([b[0] ^ 0xFF]))


def test_a_flipped_byte_fails_validation_and_loading(path, tmp_path, capsys):
    bad = _copy(path, tmp_path)
    _flip_byte_in_chunk(bad, "h3")
    problems = tableio.validate(bad)
    assert len(problems) == 1 and problems[0].startswith("/h3:") and "Fletcher-32" in problems[0]
    with pytest.raises(InputError, match="Fletcher-32"):
        tableio.read_table(bad)
    with pytest.raises(SystemExit) as e:
        main(["validate", str(bad)])
    assert e.value.code == 1
    assert "/h3" in capsys.readouterr().out


def test_newer_major_version_is_refused_with_a_clear_message(path, tmp_path):
    bad = _copy(path, tmp_path)
    with h5py.File(bad, "r+") as f:
        f.attrs["format_version"] = "2.0"
    assert tableio.validate(bad) == [
        f"format_version 2.0 is newer than this reader ({tableio.FORMAT_VERSION}): upgrade dfdcal "
        "to read it"]
    with pytest.raises(InputError, match="newer than this reader"):
        tableio.read_table(bad)
    # a newer minor version of the same major is accepted
    with h5py.File(bad, "r+") as f:
        f.attrs["format_version"] = "1.7"
        seal(f)              # as a 1.7 writer would: the version is part of the content hash
    assert tableio.validate(bad) == []


@pytest.mark.parametrize("mutate, expected", [
    (lambda f: f.attrs.__setitem__("format", "something-else"), "format is"),
    (lambda f: f["camera"].attrs.__delitem__("pixel_pitch_m"), "pixel_pitch_m is missing"),
    (lambda f: f["camera"].attrs.__setitem__("f_number_2", 4.0), "f_number_1"),
    (lambda f: f["regularization"].attrs.__setitem__("kernel_size", 17), "kernel_size 17"),
    (lambda f: f["provenance"].attrs.__delitem__("command_line"), "command_line is missing"),
    (lambda f: f.__delitem__("h2"), "/h2: required dataset is missing"),
    (lambda f: f.attrs.__setitem__("created_utc", "yesterday"), "created_utc"),
    (lambda f: f.attrs.__setitem__("table_id", "0" * 64), "table_id does not match"),
])
def test_each_must_violation_is_listed(path, tmp_path, mutate, expected):
    bad = _copy(path, tmp_path)
    with h5py.File(bad, "r+") as f:
        mutate(f)
    problems = tableio.validate(bad)
    assert any(expected in p for p in problems), problems


def test_data_violations_are_listed(table, path, tmp_path):
    bad = _copy(path, tmp_path)
    _rewrite(bad, "depth_m", table.depth_m[::-1].copy())
    h = table.h3.copy()
    h[2] *= 1.01
    _rewrite(bad, "h3", h)
    with h5py.File(bad, "r+") as f:
        del f["residual"]
        f.create_dataset("residual", data=table.residual)          # no filters
    problems = tableio.validate(bad)
    text = "\n".join(problems)
    assert "strictly increasing" in text
    assert "/h3: entries [2]" in text
    assert "/residual: MUST be stored with gzip" in text


def test_identical_builds_give_identical_ids_and_files_differ_only_in_time(table, tmp_path):
    again = h3.build_table(LENS, 0.90, 0.95, entries=5, kernel_size=15)
    assert again.table_id == table.table_id
    assert again.table_id == runtime.table_id(again.depth_m, again.h3, again.h1, again.h2)


def test_cli_build_inspect_validate(tmp_path, capsys):
    out = tmp_path / "cli.h5"
    main(["build-table", "reference", "-o", str(out), "--near", "0.9", "--far", "0.95",
          "--entries", "4", "--kernel-size", "13", "--lambda-smooth", "0.01"])
    assert tableio.validate(out) == []
    t = tableio.read_table(out)
    assert t.regularization["lambda_smooth"] == 0.01
    assert "build-table reference" in t.provenance["command_line"]
    main(["inspect", str(out), "--plot", str(tmp_path / "m.png")])
    text = capsys.readouterr().out
    assert "K = 4 entries, h3 k = 13" in text and "residual eq. (82)" in text
    assert (tmp_path / "m.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    main(["validate", str(out)])
    assert "valid h3 table" in capsys.readouterr().out


def test_cli_refuses_a_range_across_focus(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["build-table", "reference", "-o", str(tmp_path / "x.h5"), "--near", "0.9",
              "--far", "1.1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "ambiguous" in err and err.count("\n") == 1
    assert not (tmp_path / "x.h5").exists()


# --- readers that are not dfdcal's ---------------------------------------------------------

needs_h5tools = pytest.mark.skipif(not (shutil.which("h5dump") and shutil.which("h5ls")),
                                   reason="HDF5 command-line tools (hdf5-tools) not installed")


@needs_h5tools
def test_h5ls_and_h5dump_read_the_table(table, path):
    ls = subprocess.run(["h5ls", "-r", str(path)], capture_output=True, text=True, check=True).stdout
    K, k, m = len(table.depth_m), table.kernel_size, table.h1.shape[-1]
    assert re.search(rf"^/h3\s+Dataset \{{{K}, {k}, {k}\}}", ls, re.M), ls
    assert re.search(rf"^/h1\s+Dataset \{{{K}, {m}, {m}\}}", ls, re.M), ls
    assert re.search(rf"^/depth_m\s+Dataset \{{{K}\}}", ls, re.M), ls
    attr = subprocess.run(["h5dump", "-a", "/format_version", str(path)], capture_output=True,
                          text=True, check=True).stdout
    assert f'"{tableio.FORMAT_VERSION}"' in attr
    dump = subprocess.run(["h5dump", "-d", "/depth_m", "-m", "%.17g", str(path)],
                          capture_output=True, text=True, check=True).stdout
    values = [float(v) for v in re.findall(r"\d+\.\d+(?:e-?\d+)?", dump.split("DATA {")[1])]
    assert np.array_equal(values, table.depth_m)
    props = subprocess.run(["h5dump", "-p", "-H", "-d", "/h3", str(path)], capture_output=True,
                           text=True, check=True).stdout
    assert "CHECKSUM FLETCHER32" in props and "SHUFFLE" in props and "DEFLATE" in props


def _c_reader(tmp_path):
    if not shutil.which("h5cc"):
        pytest.skip("h5cc (libhdf5-dev) not installed: cannot build docs/examples/c")
    src = ROOT / "docs" / "examples" / "c"
    build = tmp_path / "c"
    shutil.copytree(src, build, ignore=shutil.ignore_patterns("h3table_check"))
    r = subprocess.run(["make", "-s", "-C", str(build)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return build / "h3table_check"


def test_the_c_reader_checks_the_musts_and_prints_kernel_sums(table, path, tmp_path):
    exe = _c_reader(tmp_path)
    r = subprocess.run([str(exe), str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout
    sums = [float(v) for v in re.findall(r"h3\[\d+\] sum = ([0-9.]+)", r.stdout)]
    assert len(sums) == len(table.depth_m) and np.allclose(sums, 1.0, atol=1e-6)
    assert f"table_id {table.table_id} (verified)" in r.stdout
    bad = _copy(path, tmp_path)
    _flip_byte_in_chunk(bad, "h3")
    r = subprocess.run([str(exe), str(bad)], capture_output=True, text=True)
    assert r.returncode == 1 and "/h3 cannot be read" in r.stdout
    with h5py.File(bad, "r+") as f:
        f.attrs["format_version"] = "2.0"
    r = subprocess.run([str(exe), str(bad)], capture_output=True, text=True)
    assert r.returncode == 1 and "major version 1 only" in r.stdout


# --- the shipped reference table -------------------------------------------------------------

REFERENCE = REFERENCE_TABLE
#: float32 ulps (of an array's largest value) a rebuild on other numpy/scipy builds may differ by
FLOAT32_ULPS = 4


@pytest.mark.skipif(not REFERENCE.exists(), reason="tables/reference.h5 not built yet")
def test_reference_table_is_valid_and_rebuilds_from_its_documented_command(tmp_path):
    """The documented recipe rebuilds the shipped table. Bit-identical (the same table_id) on
    the numpy/scipy builds it was made with; another FFT or BLAS build moves the last bits of
    some values (seen: 8 of 87616 h3 values by 1e-12 of their scale), so the arrays are
    compared to a few float32 ulps of each array's scale, the depths exactly."""
    assert tableio.validate(REFERENCE) == []
    ref = tableio.read_table(REFERENCE)
    cmd = shlex.split(ref.provenance["command_line"])
    readme = (ROOT / "tables" / "README.md").read_text()
    assert ref.provenance["command_line"] in readme          # the documented command is the one used
    assert cmd[0] == "dfdcal" and "--output" in cmd
    cmd[cmd.index("--output") + 1] = str(tmp_path / "rebuilt.h5")
    main(cmd[1:])
    again = tableio.read_table(tmp_path / "rebuilt.h5")
    np.testing.assert_array_equal(again.depth_m, ref.depth_m)
    for name in ("h1", "h2", "h3", "depth_sigma_m"):
        a, b = getattr(again, name), getattr(ref, name)
        ulps = FLOAT32_ULPS * np.finfo(np.float32).eps * float(np.max(np.abs(b)))
        np.testing.assert_allclose(a, b, rtol=0, atol=ulps, err_msg=name)
    params = json.loads(ref.provenance["parameters"])
    assert params["entries"] == len(ref.depth_m)


def test_cli_builds_from_a_fitted_psf_file_with_posterior(tmp_path, capsys):
    """SOURCE = psf.h5 (dfdcal.io.psffile): camera from the MAP, source_sha256 = the file's
    sha256, /depth_sigma_m from --posterior-samples."""
    from dfdcal.optics.families import get_family, param_names
    from dfdcal.io.psffile import PSFRecord, sha256_file, write_psf_file

    fam = get_family("pillbox-gauss")
    theta = [0.05, 1.0, 2.0, 1.3, 0.5, 0.0]
    rng = np.random.default_rng(1)
    samples = np.array(theta) + np.array([0, 2e-3, 0.01, 0.01, 0.05, 0]) * rng.standard_normal((20, 6))
    psf = tmp_path / "psf.h5"
    write_psf_file(psf, PSFRecord("pillbox-gauss", param_names(fam), np.array(theta), 1.0,
                                  REFERENCE_CAMERA, samples=samples))
    out = tmp_path / "fit.h5"
    main(["build-table", str(psf), "-o", str(out), "--near", "0.9", "--far", "0.95",
          "--entries", "5", "--kernel-size", "13", "--posterior-samples", "4"])
    t = tableio.read_table(out)
    assert t.source_sha256 == sha256_file(psf)
    assert t.provenance["family"] == "pillbox-gauss"
    assert t.depth_sigma_m is not None and np.all(t.depth_sigma_m > 0)
    assert "depth sigma (posterior)" in __import__("dfdcal.table.summary", fromlist=["x"]).summarize(t)


def test_cli_auto_lambda_prints_its_choice_and_stores_it(tmp_path, capsys):
    out = tmp_path / "auto.h5"
    main(["build-table", "reference", "-o", str(out), "--near", "0.9", "--far", "0.95",
          "--entries", "4", "--kernel-size", "13", "--auto-lambda", "--lambda-tail", "0.02"])
    printed = capsys.readouterr().out
    t = tableio.read_table(out)
    lam = t.regularization["lambda_smooth"]
    assert "L-curve" in printed and f"lambda_smooth={lam:.3g}" in printed
    assert t.regularization["lambda_tail"] == 0.02 and "L-curve" in t.regularization["auto"]
    assert "--auto-lambda" in t.provenance["command_line"]
