"""build-table at scale: the matrix-free solvers agree with the dense ones, a 141-px request
builds in bounded memory, requests that cannot be built are refused up front in one line."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from _dense_h3 import dense_2d, dense_radial
from _paths import REFERENCE_PSF

from dfdcal.optics.camera import REFERENCE_CAMERA, Camera
from dfdcal.optics.lens import RimLens, ThinLens
from dfdcal.optics.psf import DEFAULT_OVERSAMPLE
from dfdcal.table.budget import MEMORY_SAFETY_FACTOR, estimate_bytes, shortfall
from dfdcal.table.operators import annulus_basis
from dfdcal.table.regularization import Regularization
from dfdcal.table.request import TableRequest, extrapolation_warning
from dfdcal.table.sampling import psf_pair
from dfdcal.table.solvers import residual_2d, solve_kernel_2d, solve_kernel_radial
from dfdcal.table.source import open_source

#: A camera unlike the reference one (35 mm, f/2.8 and f/1.8, 5 um pixels, focused at 2 m).
OTHER = Camera(0.035, 2.0, 5e-6, (2.8, 1.8))
CASES = [(ThinLens(REFERENCE_CAMERA, 0.5), 0.90, 41, 21), (RimLens(OTHER, 0.4), 1.6, 31, 15)]


def _dense_annuli(k, supersample=8):
    """The annulus basis as it was built before (dense supersampled masks)."""
    c = k // 2
    s = (np.arange(supersample) + 0.5) / supersample - 0.5
    fine = (np.arange(k)[:, None] - c + s[None, :]).ravel()
    ring = np.floor(np.hypot(fine[:, None], fine[None, :]) + 0.5).astype(int)
    B = np.stack([(ring == i) for i in range(c + 1)]).astype(float)
    return B.reshape(c + 1, k, supersample, k, supersample).sum(axis=(2, 4)) / supersample**2


def test_sparse_annulus_basis_is_exactly_the_dense_one():
    # the values are integer counts / 64: exact in any summation order, so equality is exact
    for k in (3, 21):
        assert np.array_equal(annulus_basis(k).toarray().reshape(k // 2 + 1, k, k), _dense_annuli(k))


@pytest.mark.parametrize("lens, depth, m, k", CASES)
def test_matrix_free_solvers_match_the_dense_normal_equations(lens, depth, m, k):
    """Tolerance: the stored kernels are float32 (rounding 6e-8 relative); 1e-5 of the peak
    leaves room for the conditioning of eq. (81) and still fails any wrong operator (a
    missing or mis-scaled penalty moves the kernel by > 1e-3 of its peak)."""
    h1, h2 = psf_pair(lens, depth, m)
    reg = Regularization()
    for fast, dense in ((solve_kernel_2d, dense_2d), (solve_kernel_radial, dense_radial)):
        a, b = fast(h1, h2, k, reg), dense(h1, h2, k, reg)
        assert np.abs(a - b).max() <= 1e-5 * np.abs(b).max()
        assert abs(a.sum() - 1) < 1e-12                       # the constraint holds exactly
        assert residual_2d(h1, a, h2) == pytest.approx(residual_2d(h1, b, h2), abs=1e-6)
    # a penalty left out would be seen: the unregularized kernel differs at the 1e-3 level
    free = dense_2d(h1, h2, k, Regularization(0.0, 0.0))
    assert np.abs(free - dense_2d(h1, h2, k, reg)).max() > 1e-3 * np.abs(free).max()


def _run_measured(*args):
    """Run `dfdcal ARGS` in a fresh interpreter; (returncode, stdout, stderr, peak RSS bytes)."""
    # VmHWM, not ru_maxrss: Linux carries ru_maxrss over fork + exec, so a child of a large
    # pytest process would report the parent's peak
    code = ("import runpy, sys\n"
            f"sys.argv = ['dfdcal', *{list(args)!r}]\n"
            "try:\n    runpy.run_module('dfdcal', run_name='__main__')\n"
            "except SystemExit as e:\n    rc = e.code or 0\nelse:\n    rc = 0\n"
            "hwm = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
            "print(hwm, rc, file=sys.stderr)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    *lines, last = r.stderr.strip().splitlines()
    rss_kb, rc = last.split()
    return int(rc), r.stdout, "\n".join(lines), int(rss_kb) * 1024


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="VmHWM is Linux's")
def test_a_141_px_request_builds_in_bounded_memory_and_warns_of_extrapolation(tmp_path):
    out = tmp_path / "t.h5"
    rc, stdout, stderr, rss = _run_measured("-q", "build-table", str(REFERENCE_PSF), "-o", str(out),
                                            "--near", "0.5", "--far", "0.6", "--entries", "2")
    assert rc == 0, stderr
    assert "k = 141" in stdout
    assert stderr.count("\n") == 0 and "extrapolates past the calibrated distances" in stderr
    _, _, _, base = _run_measured("--version")          # the interpreter alone
    # the bound: the interpreter with the build's modules (~100 MB, the sampling and solver
    # modules pull in scipy.sparse, h5py) + the arrays the estimate counts, times the safety
    # factor the up-front check allows for temporaries; the dense normal matrix alone would
    # take 8 k^4 = 3.2 GB
    bound = base + 100 * 2**20 + MEMORY_SAFETY_FACTOR * estimate_bytes(2, 141, 181, "radial")
    assert rss < bound < 8 * 141**4 / 4, (rss, base, bound)
    table = json.loads(__import__("h5py").File(out, "r")["provenance"].attrs["parameters"])
    assert table["psf_size"] == 181


@pytest.mark.parametrize("extra, says", [(["--near", "0.5", "--far", "0.6", "--kernel-size", "1001"],
                                          "--kernel-size 1001: wider than the PSFs"),
                                         (["--near", "0.8", "--far", "0.95", "--entries", "100000000"],
                                          "--entries 100000000")])
def test_requests_that_cannot_be_built_are_refused_in_one_line(tmp_path, extra, says):
    out = tmp_path / "t.h5"
    r = subprocess.run([sys.executable, "-m", "dfdcal", "-q", "build-table", str(REFERENCE_PSF),
                        "-o", str(out), *extra], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    line = r.stderr.strip()
    assert "\n" not in line and says in line and "Traceback" not in r.stderr
    assert not out.exists()


def test_memory_refusal_names_the_option_and_the_fit():
    entries = 10_000                               # the table, not the solver, dominates
    need = estimate_bytes(entries, 37, 55, "radial") * MEMORY_SAFETY_FACTOR
    assert shortfall(entries, 37, 55, "radial", available=int(need) + 1) is None
    msg = shortfall(entries, 37, 55, "radial", available=int(need / 4))
    n = int(msg.split("use --entries ")[1].split()[0])
    assert entries / 8 < n < entries / 4           # a quarter of the memory, minus the solver
    assert shortfall(n, 37, 55, "radial", available=int(need / 4)) is None   # the advice fits
    assert shortfall(n + 1, 37, 55, "radial", available=int(need / 4)) is not None
    # PSFs too large for any entry count: the advice is the range or the kernel, not --entries
    psf_bytes = (1600 * DEFAULT_OVERSAMPLE) ** 2
    assert "range nearer the focus" in shortfall(2, 627, 1531, "radial", available=psf_bytes)


def test_extrapolation_warning_only_outside_the_calibrated_distances():
    src = open_source(str(REFERENCE_PSF))
    lo, hi = src.calibrated_m
    assert lo < 0.8 and hi > 0.95                                  # the planned 11 distances
    inside = TableRequest(str(REFERENCE_PSF), "t.h5", 0.8, 0.95)
    outside = TableRequest(str(REFERENCE_PSF), "t.h5", 0.8, hi + 0.01)
    assert extrapolation_warning(inside, src) is None
    assert "extrapolates" in extrapolation_warning(outside, src)
    ref = open_source("reference")
    assert ref.calibrated_m is None
    assert extrapolation_warning(TableRequest("reference", "t.h5", 0.5, 0.6), ref) is None
