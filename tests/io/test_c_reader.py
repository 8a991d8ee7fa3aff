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

import hashlib
import os
import random
import shutil
import signal
import subprocess
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor

import pytest
import table_corpus
from _paths import REFERENCE_TABLE, ROOT
from c_reader import (
    SANITIZE,
    STRICT_CFLAGS,
    faulting_function,
    fuzz,
    h5_version,
    make,
    run_c,
)

PY_TIMEOUT_S = 15         # a run takes ~0.1 s after the warm start; a timeout is a hang
PY_EXTRA_AS = 3 << 30     # address space beyond the start-up's: 3 GiB, ~30x what validation needs
WORKERS = max(2, 2 * (os.cpu_count() or 1))
FUZZ_SEED = 20261216
FUZZ_CASES = 240


@pytest.fixture(scope="module")
def reader(tmp_path_factory):
    """The C reader, built with the sanitizers when available: (path, sanitized)."""
    if not shutil.which("h5cc"):
        pytest.skip("h5cc (libhdf5-dev) not installed: cannot build docs/examples/c")
    build = tmp_path_factory.mktemp("c") / "asan"
    r = make(build, SANITIZE=SANITIZE)
    if r.returncode == 0:
        return build / "h3table_check", True
    shutil.rmtree(build)
    r = make(build)
    assert r.returncode == 0, r.stderr
    return build / "h3table_check", False


@pytest.fixture(scope="module")
def plain_reader(tmp_path_factory):
    """The reader as users build it, with -Werror: it must compile warning-free."""
    if not shutil.which("h5cc"):
        pytest.skip("h5cc (libhdf5-dev) not installed")
    build = tmp_path_factory.mktemp("c") / "plain"
    r = make(build, CFLAGS=STRICT_CFLAGS)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    return build / "h3table_check"


def test_the_c_reader_compiles_warning_free(plain_reader):
    assert plain_reader.exists()


#: FIPS 180-4 / NIST CSRC example digests (independent of any implementation here).
SHA256_VECTORS = {
    b"": "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855",
    b"abc": "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad",
    b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq":
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1",
}


def test_the_c_sha256_gives_the_standard_digests(plain_reader, tmp_path):
    """The reader's own SHA-256 (`--sha256 FILE`) on the standard vectors, and on lengths
    around the 55/56/64-byte padding boundaries and the 64 KiB read size against hashlib."""
    rng = random.Random(7)
    cases = dict(SHA256_VECTORS)
    for n in (55, 56, 63, 64, 65, 119, 120, 128, 1000, 65536, 65537 + 64):
        data = rng.randbytes(n)
        cases[data] = hashlib.sha256(data).hexdigest()
    for i, (data, digest) in enumerate(cases.items()):
        path = tmp_path / f"{i}.bin"
        path.write_bytes(data)
        r = subprocess.run([str(plain_reader), "--sha256", str(path)], capture_output=True,
                           text=True, check=False)
        assert r.returncode == 0 and r.stdout.split()[0] == digest, (len(data), r.stdout)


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
    names = sorted(corpus)
    verdicts = run_py_all([corpus[n][0] for n in names], tmp_path_factory.mktemp("py"))
    return dict(zip(names, verdicts))


NAMES = [e.name for e in table_corpus.ENTRIES]


def _expected(name):
    return "accepted" if next(e for e in table_corpus.ENTRIES if e.name == name).good else "rejected"


def test_the_corpus_names_are_unique():
    assert len(set(NAMES)) == len(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_the_c_reader_accepts_good_and_rejects_bad_tables(name, c_verdicts):
    assert c_verdicts[name] == _expected(name), table_corpus.ENTRIES[NAMES.index(name)].rule


@pytest.mark.parametrize("name", NAMES)
def test_dfdcal_validate_agrees(name, py_verdicts):
    """The Python validator and the C reader agree on every MUST of the corpus."""
    assert py_verdicts[name] == _expected(name), table_corpus.ENTRIES[NAMES.index(name)].rule


def test_the_c_reader_was_built_with_sanitizers_where_available(reader):
    if not reader[1]:
        pytest.skip("this compiler has no -fsanitize=address,undefined: the corpus ran unsanitized")


# --- fuzzing ---------------------------------------------------------------------------------

def test_the_c_reader_survives_bit_flips_and_truncations(reader, plain_reader, tmp_path):
    """Zero hangs and zero faults in the reader's own code; a fault inside libhdf5 (its
    decoders of corrupted object headers and heaps over-read in 1.10) is reported, not
    hidden, must stay rare, and the plain build refuses that file (exit 1, one line)."""
    results = fuzz(reader[0], REFERENCE_TABLE, FUZZ_SEED, FUZZ_CASES, tmp_path, WORKERS,
                   plain=plain_reader)
    ours = [f"{what}: {v}" for what, v in results
            if v not in ("accepted", "rejected") and not v.startswith("crashed in libhdf5")]
    assert not ours, f"seed {FUZZ_SEED}: {len(ours)} crash(es)/hang(s):\n" + "\n".join(ours[:5])
    library = [f"{what}: {v.splitlines()[0]} {faulting_function(v)}" for what, v in results
               if v.startswith("crashed in libhdf5")]
    if library:     # out-of-bounds reads inside libhdf5's decoders: see docs/examples/c/README.md
        warnings.warn(f"libhdf5 {h5_version()} faulted on {len(library)} of {len(results)} "
                      "fuzzed files (not in the reader):\n" + "\n".join(library))
    assert len(library) <= len(results) // 20
    plain = [v.splitlines()[-1] for _, v in results if v.startswith("crashed in libhdf5")]
    assert all(v in ("plain build: accepted", "plain build: rejected") for v in plain), plain
    assert sum(v == "rejected" for _, v in results) > len(results) // 2
