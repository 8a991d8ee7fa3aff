"""No traceback from any command on any input file (issue 13): a FIFO, a folder, a
truncated file and garbage bytes given to every command that reads a file give one line
naming the file and exit code 2 (validate: its report and exit 1), without blocking."""

import os
import shutil
import threading

import pytest
from _paths import REFERENCE_PSF, REFERENCE_TABLE

from dfdcal.cli import main


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    os.mkfifo(d / "fifo")
    (d / "folder").mkdir()
    (d / "garbage").write_bytes(bytes(range(256)) * 40)
    (d / "truncated").write_bytes(REFERENCE_TABLE.read_bytes()[:300_000])
    return d


def _run(argv, capsys, timeout=60.0):
    """``main(argv)`` in a daemon thread: a command blocked on a FIFO fails the test (the
    thread is abandoned) instead of hanging the suite."""
    result = {}

    def target():
        try:
            main(argv)
            result["code"] = 0
        except SystemExit as e:
            result["code"] = e.code
        except BaseException as e:  # noqa: BLE001
            result["error"] = e

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), f"{argv} still running after {timeout} s"
    assert "error" not in result, result
    return result["code"], capsys.readouterr()


def _commands(bad, out):
    img = str(REFERENCE_TABLE.parent / "reference-kernels.png")
    return {
        "validate": ["validate", bad],
        "inspect": ["inspect", bad],
        "depth-table": ["depth", bad, img, img, "-o", str(out / "d.npy")],
        "depth-image": ["depth", str(REFERENCE_TABLE), bad, img, "-o", str(out / "d.npy")],
        "build-table": ["build-table", bad, "-o", str(out / "t.h5"), "--near", "0.9", "--far", "0.95"],
        "fit": ["fit", bad, "-o", str(out / "p.h5"), "--steps", "0"],
        "measure": ["measure", bad, "-o", str(out / "m.h5")],
    }


@pytest.mark.parametrize("kind", ["fifo", "folder", "garbage", "truncated"])
def test_every_command_gives_one_line_on_bad_input_files(bad_inputs, tmp_path, capsys, kind):
    bad = str(bad_inputs / kind)
    for name, argv in _commands(bad, tmp_path).items():
        code, cap = _run(argv, capsys)
        err = cap.err.strip()
        if code == 2 and err.startswith("Usage:") and "Error: Invalid value" in err:
            assert bad in err and "Traceback" not in err      # click's own check of the path
            continue
        if name == "validate":
            assert code == 1 and cap.out.startswith(bad) and "INVALID" in cap.out, (name, cap)
            continue
        assert code == 2, (name, kind, code, err)
        assert len(err.splitlines()) == 1 and bad in err and "Traceback" not in err, (name, err)
        assert "checks did not catch" not in err, (name, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == []        # nothing half-written


def test_a_hostile_psf_file_for_build_table(tmp_path, capsys):
    """A psf.h5 whose /map is an external link: refused with one line before any work."""
    import h5py

    path = tmp_path / "psf.h5"
    shutil.copy(REFERENCE_PSF, path)
    with h5py.File(path, "r+") as f:
        del f["map"]
        f["map"] = h5py.ExternalLink("/dev/zero", "/map")
    code, cap = _run(["build-table", str(path), "-o", str(tmp_path / "t.h5"), "--near", "0.9",
                      "--far", "0.95"], capsys)
    assert code == 2 and "/map: is an external link" in cap.err and len(cap.err.splitlines()) == 1
