"""Ctrl-C at any moment (issue 13): during the start-up imports and during the work, one
line `dfdcal: interrupted`, exit code 130, no traceback and no file left behind."""

import os
import signal
import subprocess
import sys
import time

from _paths import ROOT


def _start(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT), TQDM_DISABLE="1")
    return subprocess.Popen([sys.executable, "-m", "dfdcal", *args], env=env, cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_mapping(p, needle: str, timeout: float = 60.0) -> None:
    """Until the process has mapped a shared library whose path contains ``needle``: a
    point inside dfdcal's own imports (numpy) or inside the work (scipy's FFT)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            if needle in open(f"/proc/{p.pid}/maps").read():
                return
        except FileNotFoundError:
            break
        time.sleep(0.002)
    raise AssertionError(f"{needle} never loaded (exit {p.poll()})")


def _interrupt(p) -> tuple[int, str]:
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    return p.returncode, err.decode()


def test_ctrl_c_during_the_start_up_imports(tmp_path):
    """numpy being mapped means the interpreter is inside ``dfdcal.cli``'s imports (the
    command line pulls numpy, scipy, h5py, OpenCV: ~1 s)."""
    p = _start(["validate", str(ROOT / "tables" / "reference.h5")], tmp_path)
    _wait_for_mapping(p, "numpy")
    code, err = _interrupt(p)
    assert code == 130 and err.strip() == "dfdcal: interrupted", err


def test_ctrl_c_during_the_work_leaves_nothing(tmp_path):
    """build-table of 64 entries takes ~20 s here: interrupted 1 s into the build, no
    table, no temporary file."""
    p = _start(["build-table", "reference", "-o", "t.h5", "--near", "0.8", "--far", "0.95"],
               tmp_path)
    _wait_for_mapping(p, "h5py")
    time.sleep(1.0)
    code, err = _interrupt(p)
    assert code == 130 and err.strip() == "dfdcal: interrupted", err
    assert list(tmp_path.iterdir()) == []
