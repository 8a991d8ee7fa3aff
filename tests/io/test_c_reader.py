"""The C reference reader (docs/examples/c/h3table_check) and `dfdcal validate` on the shared
corpus of good and bad tables (tests/table_corpus.py), and the C reader under fuzzing.

The C reader is built with AddressSanitizer + UndefinedBehaviorSanitizer when the compiler
has them. Its verdicts: exit 0 = accepted, exit 1 = rejected (one line per violation);
anything else -- a signal, a sanitizer report (exit ``SANITIZER_EXIT``), a timeout -- is a
crash or a hang, never a rejection. `dfdcal validate` is run through its command line in a
subprocess (so the Python internals may change) with its address space capped, so that a
reader that allocates what a hostile file declares fails here instead of swapping.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import signal
import subprocess
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor

import h5py
import pytest
import table_corpus
from _paths import REFERENCE_TABLE, ROOT

SRC = ROOT / "docs" / "examples" / "c"
STRICT_CFLAGS = "-O2 -Wall -Wextra -Wpedantic -std=c99 -Werror"
SANITIZE = "-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer"
SANITIZER_EXIT = 99
#: allocator_may_return_null: a huge malloc inside libhdf5 (from corrupted metadata) returns
#: NULL as it would without ASan, so HDF5 reports an error instead of ASan aborting.
SANITIZER_ENV = {
    "ASAN_OPTIONS": f"allocator_may_return_null=1:exitcode={SANITIZER_EXIT}:detect_leaks=1",
    "UBSAN_OPTIONS": f"halt_on_error=1:print_stacktrace=1:exitcode={SANITIZER_EXIT}",
}
C_TIMEOUT_S = 20          # a run takes ~0.1 s; a timeout is a hang
PY_TIMEOUT_S = 10         # a run takes ~0.1 s after the warm start; a timeout is a hang
PY_EXTRA_AS = 3 << 30     # address space beyond the start-up's: 3 GiB, ~30x what validation needs
WORKERS = max(2, 2 * (os.cpu_count() or 1))
FUZZ_SEED = 20261216
FUZZ_CASES = 240

#: Entries where the current Python validator disagrees with the spec (and the C reader);
#: each reason names the disagreement, for the Python side to fix.
PY_DISAGREES = {
    "unknown_unfiltered_dataset": "dfdcal validate checks the filters of every dataset and rejects "
                                  "an unknown one, which the spec says MUST be ignored",
    "unknown_huge_dataset": "dfdcal validate reads every dataset: an unknown one declaring 4 GiB "
                            "exhausts memory (traceback) instead of being ignored",
    "version_is_a_number": "dfdcal validate accepts a float format_version (str(1.0) == '1.0'); "
                           "the spec requires a string",
    "version_non_ascii_digits": "dfdcal validate's \\d and int() accept non-ASCII decimal digits",
    "created_utc_month_13": "dfdcal validate checks the created_utc syntax only, not the date",
    "created_utc_newline": "dfdcal validate's regex '$' accepts a newline after the Z",
    "zero_entries": "dfdcal validate tracebacks (reshape of an empty array) on zero entries",
    "focus_inf": "dfdcal validate accepts infinite camera values (checks > 0 only)",
    "focal_length_array": "dfdcal validate tracebacks on an array number attribute",
    "focal_length_one_element_array": "dfdcal validate tracebacks on an array number attribute",
    "focal_length_empty": "dfdcal validate tracebacks on an empty (null dataspace) attribute",
    "focal_length_string": "dfdcal validate accepts a number attribute stored as a string",
    "smooth_operator_number": "dfdcal validate checks that string attributes exist, not their type",
    "kernel_size_fraction": "dfdcal validate compares int(kernel_size): 37.5 passes as 37",
    "lambda_inf": "dfdcal validate accepts infinite lambdas (checks >= 0 only)",
    "h1_soft_link": "dfdcal validate follows a soft link at /h1",
    "h1_external_link": "dfdcal validate follows an external link at /h1 (to any file)",
    "h1_external_link_to_fifo": "dfdcal validate follows an external link at /h1 to a FIFO and "
                                "hangs",
    "h1_huge_declared": "dfdcal validate allocates the declared 64 x 4001 x 4001 /h1 before "
                        "failing (no limit checked from the metadata)",
    "depth_m_huge_declared": "dfdcal validate allocates the declared 4 GiB /depth_m before "
                             "failing (no limit checked from the metadata)",
}


def _make(dest, **variables):
    shutil.copytree(SRC, dest, ignore=shutil.ignore_patterns("h3table_check", "*.o"))
    args = [f"{k}={v}" for k, v in variables.items()]
    return subprocess.run(["make", "-s", "-C", str(dest), *args], capture_output=True, text=True,
                          check=False)


@pytest.fixture(scope="module")
def reader(tmp_path_factory):
    """The C reader, built with the sanitizers when available: (path, sanitized)."""
    if not shutil.which("h5cc"):
        pytest.skip("h5cc (libhdf5-dev) not installed: cannot build docs/examples/c")
    build = tmp_path_factory.mktemp("c") / "asan"
    r = _make(build, SANITIZE=SANITIZE)
    if r.returncode == 0:
        return build / "h3table_check", True
    shutil.rmtree(build)
    r = _make(build)
    assert r.returncode == 0, r.stderr
    return build / "h3table_check", False


def test_the_c_reader_compiles_warning_free(tmp_path):
    if not shutil.which("h5cc"):
        pytest.skip("h5cc (libhdf5-dev) not installed")
    r = _make(tmp_path / "c", CFLAGS=STRICT_CFLAGS)
    assert r.returncode == 0 and r.stderr == "", r.stderr


def _faulting_function(report: str) -> str:
    """The first function of a sanitizer stack trace that is not the sanitizer's own."""
    for m in re.finditer(r"^\s+#\d+ 0x[0-9a-f]+ in (\S+)", report, re.MULTILINE):
        if not m.group(1).startswith(("__interceptor_", "__asan", "__ubsan", "__sanitizer")):
            return m.group(1)
    return ""


def run_c(exe, path, leaks=True) -> str:
    """'accepted', 'rejected', or 'crashed ...' / 'hung' with the evidence. ``leaks=False``
    for fuzzed files: libhdf5 leaks on some of its error paths (a leak is not a crash)."""
    env = {**os.environ, **SANITIZER_ENV}
    if not leaks:
        env["ASAN_OPTIONS"] += ":detect_leaks=0"
    try:
        r = subprocess.run([str(exe), str(path)], capture_output=True, text=True,
                           errors="replace", timeout=C_TIMEOUT_S, env=env, check=False)
    except subprocess.TimeoutExpired:
        return "hung"
    if "ERROR: " in r.stderr and "Sanitizer" in r.stderr or "runtime error:" in r.stderr \
            or r.returncode not in (0, 1):
        where = "in libhdf5" if _faulting_function(r.stderr).startswith("H5") else "in the reader"
        return f"crashed {where} (exit {r.returncode}): {r.stderr[:3000]}"
    if r.returncode == 1:
        lines = r.stdout.splitlines()
        assert lines[-1].startswith("INVALID") and any(x.startswith("VIOLATION: ") for x in lines)
        return "rejected"
    assert r.stdout.splitlines()[-1] == "VALID"
    return "accepted"


#: Runs `python -m dfdcal ARGS...` once per file, each in its own forked process (so a crash,
#: a hang or a memory blow-up stays in that file's process) after importing the CLI once:
#: equivalent to starting `python -m dfdcal validate FILE` per file, ~20x faster.
#: argv: timeout_s address_space_bytes workers out_folder FILE...; prints one exit status a line.
_FORKING_RUNNER = r"""
import os, resource, runpy, signal, sys, time
timeout, extra_as, workers, out = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
files = sys.argv[5:]
try:
    import dfdcal.cli  # noqa: F401  (warm start; the children still enter through `-m dfdcal`)
except ImportError:
    pass
base = os.sysconf("SC_PAGE_SIZE") * int(open("/proc/self/statm").read().split()[0])
status, running, todo = {}, {}, list(enumerate(files))
while todo or running:
    while todo and len(running) < workers:
        i, f = todo.pop(0)
        pid = os.fork()
        if pid == 0:
            fd = os.open(os.path.join(out, f"{i}.log"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            resource.setrlimit(resource.RLIMIT_AS, (base + extra_as, base + extra_as))
            signal.alarm(timeout)
            sys.argv = ["dfdcal", "validate", f]
            code = 0
            try:
                runpy.run_module("dfdcal", run_name="__main__", alter_sys=True)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 1
            except BaseException:
                import traceback
                traceback.print_exc()
                code = 1
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        running[pid] = i
    pid, st = os.wait()
    status[running.pop(pid)] = (os.WEXITSTATUS(st) if os.WIFEXITED(st) else -os.WTERMSIG(st))
for i in range(len(files)):
    print(status[i])
"""


def run_py_all(paths, log_folder) -> list[str]:
    """`dfdcal validate FILE` for each path: 'accepted', 'rejected', 'crashed ...', 'hung'."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-c", _FORKING_RUNNER, str(PY_TIMEOUT_S), str(PY_EXTRA_AS),
                        str(WORKERS), str(log_folder), *map(str, paths)],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    verdicts = []
    for i, code in enumerate(int(c) for c in r.stdout.split()):
        log = (log_folder / f"{i}.log").read_text(errors="replace")
        if code == -signal.SIGALRM:
            verdicts.append("hung")
        elif "Traceback" in log or code not in (0, 1):
            verdicts.append(f"crashed (exit {code}): {log[-600:]}")
        else:
            verdicts.append("accepted" if code == 0 else "rejected")
    return verdicts


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return table_corpus.write_corpus(tmp_path_factory.mktemp("corpus"))


def _all(run, corpus, *args):
    with ThreadPoolExecutor(WORKERS) as pool:
        verdicts = pool.map(lambda name: run(*args, corpus[name][0]), list(corpus))
        return dict(zip(corpus, verdicts))


@pytest.fixture(scope="module")
def c_verdicts(reader, corpus):
    return _all(run_c, corpus, reader[0])


@pytest.fixture(scope="module")
def py_verdicts(corpus, tmp_path_factory):
    # the known disagreements first: a hang among them then overlaps the other runs
    names = sorted(corpus, key=lambda n: n not in PY_DISAGREES)
    verdicts = run_py_all([corpus[n][0] for n in names], tmp_path_factory.mktemp("py"))
    return dict(zip(names, verdicts))


NAMES = [e.name for e in table_corpus.ENTRIES]


def _expected(name):
    return "accepted" if next(e for e in table_corpus.ENTRIES if e.name == name).good else "rejected"


def test_the_corpus_names_are_unique_and_the_disagreements_exist():
    assert len(set(NAMES)) == len(NAMES)
    assert set(PY_DISAGREES) <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_the_c_reader_accepts_good_and_rejects_bad_tables(name, c_verdicts):
    assert c_verdicts[name] == _expected(name), table_corpus.ENTRIES[NAMES.index(name)].rule


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(reason=PY_DISAGREES[n]))
                                  if n in PY_DISAGREES else n for n in NAMES])
def test_dfdcal_validate_agrees(name, py_verdicts):
    assert py_verdicts[name] == _expected(name), table_corpus.ENTRIES[NAMES.index(name)].rule


def test_the_c_reader_was_built_with_sanitizers_where_available(reader):
    if not reader[1]:
        pytest.skip("this compiler has no -fsanitize=address,undefined: the corpus ran unsanitized")


# --- fuzzing ---------------------------------------------------------------------------------

def _metadata_ranges(path):
    """Byte ranges of the file that are not chunk data (superblock, object headers, B-trees,
    heaps): where a bit flip reaches the parser rather than a Fletcher-32 check."""
    size = path.stat().st_size
    chunks = []
    with h5py.File(path, "r") as f:
        for obj in f.values():
            if isinstance(obj, h5py.Dataset):
                for i in range(obj.id.get_num_chunks()):
                    info = obj.id.get_chunk_info(i)
                    chunks.append((info.byte_offset, info.byte_offset + info.size))
    ranges, at = [], 0
    for a, b in sorted(chunks):
        if a > at:
            ranges.append((at, a))
        at = max(at, b)
    if at < size:
        ranges.append((at, size))
    return ranges


def _mutants(data: bytes, ranges, rng: random.Random):
    """FUZZ_CASES (description, bytes): bit flips (mostly in metadata), overwritten byte
    runs in metadata, truncations."""
    weights = [b - a for a, b in ranges]

    def meta_offset():
        a, b = rng.choices(ranges, weights)[0]
        return rng.randrange(a, b)

    for i in range(FUZZ_CASES):
        kind = i % 6
        buf = bytearray(data)
        if kind == 5:
            n = rng.randrange(len(data))
            yield f"truncated to {n} bytes", bytes(buf[:n])
            continue
        if kind == 4:
            at, n = meta_offset(), rng.randint(1, 16)
            buf[at:at + n] = rng.randbytes(n)
            yield f"{n} random bytes at {at}", bytes(buf[:len(data)])
            continue
        flips = []
        for _ in range(rng.randint(1, 3)):
            at = meta_offset() if kind < 3 else rng.randrange(len(data))
            bit = rng.randrange(8)
            buf[at] ^= 1 << bit
            flips.append(f"{at}:{bit}")
        yield "bit flips " + " ".join(flips), bytes(buf)


def h5_version() -> str:
    r = subprocess.run(["h5cc", "-showconfig"], capture_output=True, text=True, check=False)
    m = re.search(r"HDF5 Version:\s*(\S+)", r.stdout)
    return m.group(1) if m else "?"


def test_the_c_reader_survives_bit_flips_and_truncations(reader, tmp_path):
    """Zero hangs and zero faults in the reader's own code; a fault inside libhdf5 (its
    decoders of corrupted object headers and heaps over-read in 1.10) is reported, not
    hidden, and must stay rare."""
    data = REFERENCE_TABLE.read_bytes()
    rng = random.Random(FUZZ_SEED)
    cases = list(_mutants(data, _metadata_ranges(REFERENCE_TABLE), rng))

    def run(item):
        i, (what, content) = item
        path = tmp_path / f"fuzz{i}.h5"
        path.write_bytes(content)
        verdict = run_c(reader[0], path, leaks=False)
        path.unlink()
        return what, verdict

    with ThreadPoolExecutor(WORKERS) as pool:
        results = list(pool.map(run, enumerate(cases)))
    ours = [f"{what}: {v}" for what, v in results
            if v not in ("accepted", "rejected") and not v.startswith("crashed in libhdf5")]
    assert not ours, f"seed {FUZZ_SEED}: {len(ours)} crash(es)/hang(s):\n" + "\n".join(ours[:5])
    library = [f"{what}: {v.splitlines()[0]} {_faulting_function(v)}" for what, v in results
               if v.startswith("crashed in libhdf5")]
    if library:     # out-of-bounds reads inside libhdf5's decoders: see docs/examples/c/README.md
        warnings.warn(f"libhdf5 {h5_version()} faulted on {len(library)} of {len(results)} "
                      "fuzzed files (not in the reader):\n" + "\n".join(library))
    assert len(library) <= len(results) // 20
    assert sum(v == "rejected" for _, v in results) > len(results) // 2
