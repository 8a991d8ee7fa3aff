"""build-table at scale: time and peak memory per entry of each h3 solver (eq. 81) at
k = 37, 71, 141, 201, against the dense k^2 x k^2 normal equations where they fit, and the
`dfdcal build-table ... --near 0.5 --far 0.6` request end to end.

Lens: the shipped fit tables/reference-psf.h5 (pillbox-gauss), at the depth range whose
PSFs are wide enough for each k (k <= m, dfdcal.table.request). Each measurement runs in a
fresh interpreter that loads h1, h2 (sampled once here), solves one entry traced
(tracemalloc: numpy reports its data buffers; the peak of the arrays allocated, caches
included) and ``REPEATS`` more timed, and reports the time per entry. The end-to-end runs report the process's peak RSS (VmHWM of
/proc/self/status, not ru_maxrss: Linux carries ru_maxrss over fork + exec, so a child
would report its parent's peak). The dense reference (tests/_dense_h3.py: the
implementation before the matrix-free operators) is run where its 8 k^4 bytes are
< ``DENSE_LIMIT_BYTES``.

    python benchmarks/build_table_scaling.py     # writes docs/build-table-scaling.md + PNG

Takes ~5 min on 2 cores.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dfdcal.table.build import table_sizes  # noqa: E402
from dfdcal.table.sampling import psf_pair  # noqa: E402
from dfdcal.table.source import open_source  # noqa: E402

PSF = ROOT / "tables" / "reference-psf.h5"
#: (k, near, far): the range nearest focus whose PSFs (m) are at least k wide.
CASES = [(37, 0.80, 0.95), (71, 0.65, 0.75), (141, 0.50, 0.60), (201, 0.40, 0.50)]
SOLVERS = ("lift", "radial", "2d")
#: Timed entries per measurement, after a first, traced one (that one builds the caches:
#: the annulus basis).
REPEATS = 1
#: The dense reference runs only where its normal matrix (8 k^4 bytes) stays below this.
DENSE_LIMIT_BYTES = 1 << 30
DOC = ROOT / "docs" / "build-table-scaling.md"
FIG = ROOT / "docs" / "img" / "build_table_scaling.png"

CHILD = """
import json, sys, time, tracemalloc
import numpy as np
sys.path[:0] = [{root!r}, {tests!r}]
from dfdcal.table.regularization import Regularization
from dfdcal.table.solvers import ratio_from_psfs, solve_kernel_2d, solve_kernel_radial
import _dense_h3
d = np.load({npz!r})
h1, h2, k, solver = d["h1"], d["h2"], int(d["k"]), {solver!r}
def solve():
    if solver.startswith("dense"):
        getattr(_dense_h3, solver)(h1, h2, k, Regularization())
    else:
        ratio_from_psfs(h1, h2, k, Regularization(method=solver))
tracemalloc.start()      # a first solve, traced (tracemalloc would slow the timed ones)
t0 = time.perf_counter()
solve()
t = [time.perf_counter() - t0]
traced = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
for _ in range({repeats}):
    t0 = time.perf_counter()
    solve()
    t.append(time.perf_counter() - t0)
print(json.dumps({{"seconds": min(t[1:]), "first_seconds": t[0], "traced_mib": traced / 2**20}}))
"""


def measure(npz: Path, solver: str) -> dict:
    code = CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"), npz=str(npz), solver=solver,
                        repeats=REPEATS)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def end_to_end(args: list[str], out: Path) -> dict:
    """Wall time, peak RSS and exit code of `dfdcal build-table` in a fresh interpreter."""
    code = ("import runpy, sys\n"
            f"sys.path.insert(0, {str(ROOT)!r})\n"
            f"sys.argv = ['dfdcal', '-q', 'build-table', {str(PSF)!r}, '-o', {str(out)!r}, *{args!r}]\n"
            "try:\n    runpy.run_module('dfdcal', run_name='__main__')\n"
            "except SystemExit as e:\n    rc = e.code or 0\nelse:\n    rc = 0\n"
            "hwm = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
            "print('RSS', hwm, rc, file=sys.stderr)\n")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    _, rss, rc = r.stderr.strip().splitlines()[-1].split()
    return {"seconds": seconds, "mib": int(rss) / 1024, "rc": int(rc), "stdout": r.stdout.strip()}


def main():
    src = open_source(str(PSF))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, near, far in CASES:
            _, _, m = table_sizes(src.lens, near, far, 64, "inverse", k)
            h1, h2 = psf_pair(src.lens, 0.5 * (near + far), m)
            npz = Path(tmp) / f"k{k}.npz"
            np.savez(npz, h1=h1, h2=h2, k=k)
            names = list(SOLVERS)
            if 8 * k**4 < DENSE_LIMIT_BYTES:
                names += ["dense_radial", "dense_2d"]
            for name in names:
                r = measure(npz, name)
                rows.append({"k": k, "m": m, "solver": name, **r})
                print(rows[-1], flush=True)
        e2e = [(args, end_to_end(args, Path(tmp) / "t.h5")) for args in
               (["--near", "0.5", "--far", "0.6"], ["--near", "0.5", "--far", "0.6", "--method", "2d",
                                                     "--entries", "4"])]
    write(rows, e2e)


def write(rows, e2e):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name in sorted({r["solver"] for r in rows}):
        sel = [r for r in rows if r["solver"] == name]
        ks = [r["k"] for r in sel]
        style = "--" if name.startswith("dense") else "-"
        axes[0].loglog(ks, [r["seconds"] for r in sel], style, marker="o", label=name)
        axes[1].loglog(ks, [r["traced_mib"] for r in sel], style, marker="o", label=name)
    axes[0].set(xlabel="kernel size k [px]", ylabel="seconds per entry", title="time")
    axes[1].set(xlabel="kernel size k [px]", ylabel="peak traced allocations [MiB]", title="solver memory")
    for ax in axes:
        ax.legend()
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    FIG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG, dpi=100)
    lines = [
        "# build-table scaling", "",
        "Written by `python benchmarks/build_table_scaling.py` (lens: `tables/reference-psf.h5`; "
        "each row in a fresh interpreter; time = a second entry (the first builds the caches); "
        "memory = the peak of the arrays allocated during the first solve (tracemalloc; numpy "
        "reports its buffers to it). `dense_*` is the previous implementation (dense k^2 x k^2 "
        "normal matrix, Cholesky; `tests/_dense_h3.py`), run where its 8 k^4 bytes stay below "
        f"{DENSE_LIMIT_BYTES / 2**30:g} GiB: at k = 141 it needs 3.2 GB, at k = 201 13 GB.", "",
        "The solvers (dfdcal/table/operators.py): A'A by an FFT product on an N x N grid "
        "(N >= m + k - 1), the Laplacian of eq. (80) by its stencil, the tail weight diagonal; "
        "`radial` builds its (k/2+1)^2 system one annulus at a time, `2d` runs conjugate "
        "gradients on the unit-sum subspace, warm-started from the radial kernel and "
        "preconditioned by the circulant approximation of M on the k-periodic grid (4-6x "
        "fewer iterations: 168 instead of 754 at k = 37, 231 instead of 1293 at k = 71). "
        "Memory per "
        "entry is O(N^2), never O(k^4).", "",
        "| k | m | solver | s / entry | first entry (traced), s | peak traced, MiB |",
        "|---|---|---|---|---|---|"]
    lines += [f"| {r['k']} | {r['m']} | {r['solver']} | {r['seconds']:.3f} | {r['first_seconds']:.3f} "
              f"| {r['traced_mib']:.1f} |" for r in rows]
    lines += ["", "![time and memory per entry](img/build_table_scaling.png)", "",
              "## End to end: `dfdcal build-table tables/reference-psf.h5 -o t.h5 --near 0.5 --far 0.6`",
              "", "Before the matrix-free operators this request died with SIGSEGV at ~13 GB "
              "resident (default k = 141).", "",
              "| options | exit | wall time, s | peak RSS, MiB | output |", "|---|---|---|---|---|"]
    lines += [f"| `{' '.join(a)}` | {r['rc']} | {r['seconds']:.1f} | {r['mib']:.0f} | {r['stdout']} |"
              for a, r in e2e]
    lines += ["", "Wall time includes the interpreter start-up (~5 s on this shared machine) and the "
              "PSF sampling (an FFT grid 8x finer than the pixels, ~100 bytes per fine sample: "
              "at k > ~300 it, not the solver, bounds the memory).", "",
              "## What build-table checks before any work", "",
              "- `--kernel-size` larger than the PSF size m (the h1/h2 kernels, covering the "
              "widest PSF + 3 px): refused in one line (exit 2). h2 = h1 (x) h3 and supports add "
              "under convolution, so h3 is no wider than h2; pixels beyond m could only be zero. "
              "The default k (2 ceil(2.2 s3) + 1) is capped at m.",
              "- Memory (dfdcal/table/budget.py): the arrays of the table (20 bytes per kernel "
              "value: float64 entry, float64 stack, float32 copy), the PSF sampling and the "
              "solver's working set, estimated from (entries, k, m, solver); refused in one line "
              "naming the option (`--entries N or fewer`, or a smaller `--kernel-size` / a range "
              "nearer focus) when the estimate x 2 (safety factor: temporaries, other processes) "
              "exceeds MemAvailable of /proc/meminfo.",
              "- A range reaching past the distances the psf.h5 was calibrated at (its "
              "/residuals `distance_m`): one warning line on stderr; the table is still built. "
              "The built-in `reference` source records no distances and gives no warning.", ""]
    DOC.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
