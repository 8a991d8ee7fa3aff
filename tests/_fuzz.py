"""A seeded mutator of dfdcal HDF5 files and a guarded runner of the readers on the mutants,
shared by tests/io/test_fuzz.py (a few hundred cases) and benchmarks/fuzz_readers.py (the
long run, docs/hardening.md).

Mutations: bit flips (anywhere, or in the first 4 KiB where the superblock and root
metadata live), truncation, and structural edits made with h5py on an intact copy: objects
deleted, datasets replaced by other dtypes, ranks and shapes (including huge declared
shapes that take no space in the file), attributes of odd types and shapes, soft links,
external links (to a FIFO, which blocks any reader that opens it), external and virtual
storage, extra unknown objects, many attributes.

The runner feeds the cases to a worker subprocess (``python _fuzz.py worker``) one at a
time, with an address-space limit, and waits for each result with a timeout: a case that
hangs or kills the worker is recorded as such and the worker restarted for the others.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import resource
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
#: Address space of the worker (numpy, scipy, h5py, OpenCV and the dfdcal CLI loaded need
#: ~1.5 GiB of it): an allocation the caps failed to stop fails instead of swapping.
WORKER_AS_BYTES = 4 << 30
#: Peak resident memory allowed for the worker (MiB): the imports take ~150 MiB, the
#: largest legitimate read (the reference table, float64 copies included) < 100 MiB; a
#: deep run of fit or build-table peaks at ~600 MiB (benchmarks/fuzz_readers.py).
MAX_RSS_MB = 1024
#: Outcomes that are failures.
BAD = ("traceback", "uncaught", "unnamed", "hang", "crash", "memory")


# --------------------------------------------------------------------------- corpus

def make_corpus(folder) -> dict[str, Path]:
    """The good files the mutants derive from: the shipped reference table and psf.h5, and
    a small measurements.h5 (3 distances x 2 f-numbers x 2 edges of a simulated lens)."""
    from _fit_sets import TRUE_CAM, small_set
    from _paths import REFERENCE_PSF, REFERENCE_TABLE

    from dfdcal.io.measurements import write_measurements
    from dfdcal.optics.camera import inverse_spaced
    from dfdcal.optics.lens import ThinLens

    folder = Path(folder)
    out = {"table": folder / "table.h5", "psf": folder / "psf.h5",
           "measurements": folder / "measurements.h5"}
    shutil.copy(REFERENCE_TABLE, out["table"])
    shutil.copy(REFERENCE_PSF, out["psf"])
    write_measurements(out["measurements"], small_set(ThinLens(TRUE_CAM), distances=inverse_spaced(
        0.8, 0.95, 3), edges=2))
    return out


# --------------------------------------------------------------------------- mutations

_INVENTORY: dict = {}


def _inventory(f) -> tuple[list[str], list[str], list[str]]:
    """(every object, the datasets, the groups) of an intact file, by path; cached by size
    and name, the mutants of one source being copies of it."""
    import h5py

    key = (Path(f.filename).name.split("-")[0], os.path.getsize(f.filename))
    if key not in _INVENTORY:
        names = []
        f.visit(names.append)
        objs = ["/" + n for n in names]
        _INVENTORY[key] = (objs, [n for n in objs if isinstance(f[n], h5py.Dataset)],
                           [n for n in objs if isinstance(f[n], h5py.Group)])
    return _INVENTORY[key]


def _pick(rng, seq):
    return seq[int(rng.integers(len(seq)))]


def _flip(path, rng, head: bool) -> str:
    data = bytearray(path.read_bytes())
    n = int(rng.integers(1, 9))
    span = min(len(data), 4096) if head else len(data)
    at = rng.integers(0, span, n)
    for i in at:
        data[i] ^= 1 << int(rng.integers(8))
    path.write_bytes(bytes(data))
    return f"flip {n} bit(s) {'in the head' if head else 'anywhere'} at {sorted(at.tolist())[:3]}"


def _truncate(path, rng) -> str:
    size = path.stat().st_size
    keep = int(rng.integers(0, size))
    with open(path, "r+b") as fh:
        fh.truncate(keep)
    return f"truncate to {keep} of {size} bytes"


_ODD_VALUES = [
    ("2-D array", lambda: np.ones((3, 4))),
    ("long list", lambda: np.arange(100000.0)),
    ("compound", lambda: np.array([(1, 2.0)], dtype=[("a", "i4"), ("b", "f8")])[0]),
    ("empty string", lambda: ""),
    ("long string", lambda: "x" * 200000),
    ("non-UTF-8 bytes", lambda: np.bytes_(b"\xff\xfe\x80abc")),
    ("NaN", lambda: np.nan),
    ("negative", lambda: -1.0),
    ("bool", lambda: np.bool_(True)),
    ("huge int", lambda: np.int64(2**62)),
    ("complex", lambda: np.complex128(1 + 2j)),
    ("number as string", lambda: "1.0"),
    ("string as number", lambda: 3.0),
    ("JSON list", lambda: "[1, 2]"),
    ("bad JSON", lambda: "{not json"),
]


def _odd_attr(f, rng, objs) -> str:
    import h5py

    obj = f[_pick(rng, ["/", *objs])]
    names = list(obj.attrs.keys())
    name = _pick(rng, names) if names and rng.random() < 0.85 else "unknown_attr"
    what, make = _pick(rng, _ODD_VALUES)
    if rng.random() < 0.1:
        what = "vlen int"
        dt = h5py.vlen_dtype(np.int32)
        if name in obj.attrs:
            del obj.attrs[name]
        v = np.empty(1, dtype=object)
        v[0] = np.arange(3, dtype=np.int32)
        obj.attrs.create(name, v, dtype=dt)
    elif rng.random() < 0.1:
        what = "object reference"
        obj.attrs[name] = f.ref
    else:
        obj.attrs[name] = make()
    return f"attribute {obj.name}@{name} := {what}"


def _replace_dataset(f, rng, datasets) -> str:
    name = _pick(rng, datasets)
    old = f[name]
    data = old[()]
    del f[name]
    choice = int(rng.integers(9))
    kw = {"chunks": True, "compression": "gzip", "shuffle": True, "fletcher32": True}
    if choice == 0:
        shape = (64, 4001, 4001) if rng.random() < 0.5 else (int(rng.integers(1, 2**31)),)
        f.create_dataset(name, shape=shape, dtype="f4", chunks=(1,) * (len(shape) - 1) + (64,),
                         compression="gzip")
        return f"{name} := declared {shape} float32, no data written"
    if choice == 1:
        dt = _pick(rng, ["f8", ">f4", ">f8", "i8", "u1", "f2", "c8", "S8", "?"])
        f.create_dataset(name, data=np.asarray(data).astype(dt), **(kw if np.ndim(data) else {}))
        return f"{name} := dtype {dt}"
    if choice == 2:
        a = np.asarray(data)
        v = _pick(rng, [a.ravel(), a.reshape(1, -1) if a.size else a, a[:0], a[..., :1] if a.ndim else a,
                        np.float32(1.0), np.stack([a, a])])
        f.create_dataset(name, data=v)
        return f"{name} := shape {np.shape(v)}"
    if choice == 3:
        target = _pick(rng, [*datasets, "/nowhere"])
        f[name] = __import__("h5py").SoftLink(target)
        return f"{name} := soft link to {target}"
    if choice == 4:
        f[name] = __import__("h5py").ExternalLink(str(Path(f.filename).parent / "fifo"), "/x")
        return f"{name} := external link to a FIFO"
    if choice == 5:
        size = int(np.asarray(data).nbytes) or 8
        f.create_dataset(name, shape=np.shape(data) or (1,), dtype=np.asarray(data).dtype if
                         np.asarray(data).dtype.kind in "fiu" else "f8",
                         external=[(str(Path(f.filename).parent / "fifo"), 0, size)])
        return f"{name} := external storage in a FIFO"
    if choice == 6:
        import h5py

        layout = h5py.VirtualLayout(shape=(4,), dtype="f8")
        layout[:] = h5py.VirtualSource(str(Path(f.filename).parent / "fifo"), "x", shape=(4,))
        f.create_virtual_dataset(name, layout, fillvalue=0)
        return f"{name} := virtual dataset over a FIFO"
    if choice == 7:
        f.create_group(name)
        return f"{name} := empty group"
    a = np.asarray(data, dtype=np.float64) if np.asarray(data).dtype.kind in "fiu" else np.asarray(data)
    if a.dtype.kind == "f" and a.size:
        a = a.astype(np.float64)
        a.flat[int(rng.integers(a.size))] = _pick(rng, [np.nan, np.inf, -1.0, 1e308, 0.0])
    with np.errstate(over="ignore"):     # 1e308 to float32 is inf, deliberately
        a = a.astype(np.asarray(data).dtype) if a.dtype.kind == "f" else a
    f.create_dataset(name, data=a, **(kw if a.ndim else {}))
    return f"{name} := one value changed"


def _structural(path, rng) -> str:
    import h5py

    with h5py.File(path, "r+") as f:
        objs, datasets, groups = _inventory(f)
        choice = int(rng.integers(8))
        if choice <= 2:
            return _replace_dataset(f, rng, datasets)
        if choice == 3:
            return _odd_attr(f, rng, objs)
        if choice == 4:
            name = _pick(rng, objs)
            del f[name]
            return f"delete {name}"
        if choice == 5:
            where = f[_pick(rng, ["/", *groups])]
            what = _pick(rng, ["dataset", "group", "huge", "link", "attrs"])
            if what == "dataset":
                where.create_dataset("unknown_data", data=np.arange(10.0))
            elif what == "group":
                where.create_group("unknown_group").attrs["x"] = 1
            elif what == "huge":
                where.create_dataset("unknown_huge", shape=(1 << 28,), dtype="f8", chunks=(1024,))
            elif what == "link":
                where["unknown_link"] = h5py.ExternalLink(str(path.parent / "fifo"), "/x")
            else:
                for i in range(300):
                    where.attrs[f"a{i}"] = i
            return f"add {what} at {where.name}"
        if choice == 6 and groups:
            name = _pick(rng, groups)
            target = _pick(rng, ["/", *groups])
            del f[name]
            f[name] = f[target] if target in f else f["/"]
            return f"{name} := hard link to {target} (a cycle when it is an ancestor)"
        name = _pick(rng, groups or ["/"])
        src = _pick(rng, ["/", *groups])
        if name != "/":
            del f[name]
            f[name] = h5py.SoftLink(src)
            return f"{name} := soft link to {src}"
        return _odd_attr(f, rng, objs)


def mutate(src, dst, rng) -> str:
    """Write one mutant of ``src`` to ``dst``; returns what was done."""
    src, dst = Path(src), Path(dst)
    shutil.copy(src, dst)
    r = rng.random()
    if r < 0.25:
        return _flip(dst, rng, head=False)
    if r < 0.45:
        return _flip(dst, rng, head=True)
    if r < 0.55:
        return _truncate(dst, rng)
    try:
        return _structural(dst, rng)
    except (OSError, ValueError, TypeError, KeyError, RuntimeError) as e:   # an edit h5py refuses
        shutil.copy(src, dst)
        return f"(edit refused by h5py: {e.__class__.__name__}) " + _flip(dst, rng, head=True)


# --------------------------------------------------------------------------- worker

def _classify_cli(path: str, argv: list[str]) -> tuple[str, str]:
    from dfdcal.cli import main

    err, out = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            main(argv)
        except SystemExit as e:
            code = e.code or 0
    msg = err.getvalue().strip()
    msg = "\n".join(m for m in msg.splitlines() if not m.startswith(("warning:", "dfdcal: warning:")))
    if code == 0:
        return "accepted", ""
    if "checks did not catch" in msg or "Traceback" in msg:
        return "uncaught", msg
    if code == 1 and argv[0] == "validate":
        return "refused", " | ".join(out.getvalue().strip().splitlines())
    if code == 2 and len(msg.splitlines()) == 1 and path in msg:
        return "refused", msg
    return "unnamed", f"exit {code}: {msg}"


def _classify_reader(path: str, read) -> tuple[str, str]:
    from dfdcal.errors import InputError

    try:
        read(path)
    except InputError as e:
        return ("refused" if str(e).startswith(path) else "unnamed"), str(e)
    return "accepted", ""


def _commands(kind: str, path: str, deep: bool = False) -> list:
    """(label, callable) pairs run on one mutant; ``deep`` adds the command that consumes
    the file (fit for measurements, build-table for psf.h5, depth for a table), which
    does real work on the mutants that are accepted."""
    out = path + ".out"
    if kind == "table":
        cmds = [("validate", lambda: _classify_cli(path, ["validate", path])),
                ("inspect", lambda: _classify_cli(path, ["inspect", path]))]
        img = str(Path(path).parent / "img.png")       # written by make_cases
        deep_cmd = ("depth", ["depth", path, img, img, "-o", out + ".npy"])
    elif kind == "measurements":
        from dfdcal.io.measurements import read_measurements

        cmds = [("read_measurements", lambda: _classify_reader(path, read_measurements))]
        deep_cmd = ("fit", ["fit", path, "-o", out, "--model", "gauss", "--steps", "0",
                            "--global-opt", "none"])
    else:
        from dfdcal.io.psffile import read_psf_file

        cmds = [("read_psf_file", lambda: _classify_reader(path, read_psf_file))]
        deep_cmd = ("build-table", ["build-table", path, "-o", out, "--near", "0.9", "--far",
                                    "0.95", "--entries", "4", "--kernel-size", "15"])
    if deep:
        cmds.append((deep_cmd[0], lambda: _classify_cli(path, ["-q", *deep_cmd[1]])))
    return cmds


def _peak_rss_mb() -> float:
    """Peak resident memory of this process image (MiB): VmHWM of /proc/self/status where
    there is one -- getrusage's ru_maxrss is carried over fork and exec from the parent (a
    test session that grew large would make every worker look large) -- else ru_maxrss."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def worker() -> None:
    """Read cases (JSON lines: kind, path) from stdin, print one JSON result line each."""
    import dfdcal.cli  # noqa: F401 - imported once, before the first case

    resource.setrlimit(resource.RLIMIT_AS, (WORKER_AS_BYTES, WORKER_AS_BYTES))
    for line in sys.stdin:
        case = json.loads(line)
        results = []
        for label, run in _commands(case["kind"], case["path"], case.get("deep", False)):
            try:
                outcome, msg = run()
            except BaseException as e:  # noqa: BLE001 - the point: report anything
                outcome, msg = "traceback", f"{e.__class__.__name__}: {e}"
            if "MemoryError" in msg:
                outcome = "memory"
            results.append({"command": label, "outcome": outcome, "message": msg[:1000]})
        print(json.dumps({"results": results, "max_rss_mb": _peak_rss_mb()}), flush=True)


# --------------------------------------------------------------------------- runner

class _Worker:
    def __init__(self):
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                   PYTHONPATH=os.pathsep.join([str(HERE.parent), str(HERE),
                                               os.environ.get("PYTHONPATH", "")]))
        self.p = subprocess.Popen([sys.executable, str(Path(__file__)), "worker"], env=env,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.DEVNULL, text=True, bufsize=1)

    def run(self, case: dict, timeout: float) -> dict | None:
        """The worker's result, or None after a hang (killed) or a crash."""
        self.p.stdin.write(json.dumps(case) + "\n")
        self.p.stdin.flush()
        ready, _, _ = select.select([self.p.stdout], [], [], timeout)
        line = self.p.stdout.readline() if ready else ""
        return json.loads(line) if line else None

    def close(self) -> int | None:
        with contextlib.suppress(OSError):
            self.p.stdin.close()
        if self.p.poll() is None:
            self.p.kill()
        return self.p.wait()


def run_cases(cases: list[dict], timeout: float = 20.0, startup: float = 60.0) -> list[dict]:
    """Run every case ({"kind", "path", ...}); each gets "results" (per command: outcome,
    message), "max_rss_mb" and "seconds". A hang or crash of the worker marks the case
    and restarts the worker."""
    out, w = [], None
    for case in cases:
        if w is None:
            w = _Worker()
            first = startup
        else:
            first = 0.0
        t0 = time.perf_counter()
        res = w.run(case, timeout + first)
        dt = time.perf_counter() - t0
        if res is None:
            code = w.close()
            w = None
            outcome = "hang" if code in (-9, None) and dt >= timeout else "crash"
            res = {"results": [{"command": "*", "outcome": outcome,
                                "message": f"worker exit {code} after {dt:.1f} s"}],
                   "max_rss_mb": float("nan")}
        elif res["max_rss_mb"] > MAX_RSS_MB:
            for r in res["results"]:
                r["outcome"] = "memory"
        out.append({**case, **res, "seconds": dt})
    if w is not None:
        w.close()
    return out


def make_cases(corpus: dict[str, Path], folder, counts: dict[str, int], seed: int,
               prefix: str = "", deep: bool = False) -> list[dict]:
    """``counts[kind]`` mutants of each corpus file, written into ``folder`` (names start
    with ``prefix``); ``deep`` cases also run the consuming command (``_commands``)."""
    rng = np.random.default_rng(seed)
    folder = Path(folder)
    if not (folder / "fifo").exists():
        os.mkfifo(folder / "fifo")      # the target of the FIFO links of the mutants
    import cv2                          # a textured 160 x 160 frame for `depth`

    cv2.imwrite(str(folder / "img.png"), rng.integers(20, 235, (160, 160)).astype(np.uint8))
    cases = []
    for kind, n in counts.items():
        for i in range(n):
            dst = folder / f"{prefix}{kind}-{i:04d}.h5"
            cases.append({"kind": kind, "path": str(dst), "deep": deep,
                          "mutation": mutate(corpus[kind], dst, rng)})
    return cases


if __name__ == "__main__":
    if sys.argv[1:] == ["worker"]:
        worker()
