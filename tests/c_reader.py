"""Building and running the C reference reader (docs/examples/c) on hostile files: shared by
tests/io/test_c_reader.py and benchmarks/fuzz_c_reader.py."""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
from _paths import ROOT

SRC = ROOT / "docs" / "examples" / "c"
STRICT_CFLAGS = "-O2 -Wall -Wextra -Wpedantic -std=c99 -Werror"
SANITIZE = "-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer"
SANITIZER_EXIT = 99
#: allocator_may_return_null, max_allocation_size_mb: a huge malloc inside libhdf5 (from
#: corrupted metadata) returns NULL, as the reader's address-space cap makes it do without
#: ASan (which needs terabytes of address space), and HDF5 reports an error.
SANITIZER_ENV = {
    "ASAN_OPTIONS": f"allocator_may_return_null=1:max_allocation_size_mb=2048:"
                    f"exitcode={SANITIZER_EXIT}:detect_leaks=1",
    "UBSAN_OPTIONS": f"halt_on_error=1:print_stacktrace=1:exitcode={SANITIZER_EXIT}",
}
C_TIMEOUT_S = 20          # a run takes ~0.1 s; a timeout is a hang


def make(dest, **variables):
    """Copies the reader's folder to ``dest`` and runs make there with ``variables``."""
    shutil.copytree(SRC, dest, ignore=shutil.ignore_patterns("h3table_check", "*.o"))
    args = [f"{k}={v}" for k, v in variables.items()]
    return subprocess.run(["make", "-s", "-C", str(dest), *args], capture_output=True, text=True,
                          check=False)


def faulting_function(report: str) -> str:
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
        where = "in libhdf5" if faulting_function(r.stderr).startswith("H5") else "in the reader"
        return f"crashed {where} (exit {r.returncode}): {r.stderr[:3000]}"
    if r.returncode == 1:
        lines = r.stdout.splitlines()
        assert lines[-1].startswith("INVALID") and any(x.startswith("VIOLATION: ") for x in lines)
        return "rejected"
    assert r.stdout.splitlines()[-1] == "VALID"
    return "accepted"


def metadata_ranges(path):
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


def mutants(data: bytes, ranges, rng: random.Random, cases: int):
    """``cases`` (description, bytes): bit flips (mostly in metadata), overwritten byte
    runs in metadata, truncations."""
    weights = [b - a for a, b in ranges]

    def meta_offset():
        a, b = rng.choices(ranges, weights)[0]
        return rng.randrange(a, b)

    for i in range(cases):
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



def fuzz(exe, source: Path, seed: int, cases: int, folder: Path, workers: int, plain=None):
    """Runs the reader on ``cases`` seeded mutants of ``source``: [(what, verdict)]. Where
    the (sanitized) reader faults inside libhdf5, the ``plain`` build (without sanitizers) is
    run too and its verdict appended as a last line "plain build: VERDICT"."""
    data = source.read_bytes()
    todo = enumerate(mutants(data, metadata_ranges(source), random.Random(seed), cases))

    def run(item):
        i, (what, content) = item
        path = folder / f"fuzz{i}.h5"
        path.write_bytes(content)
        verdict = run_c(exe, path, leaks=False)
        if plain is not None and verdict.startswith("crashed in libhdf5"):
            verdict += "\nplain build: " + run_c(plain, path, leaks=False).splitlines()[0]
        path.unlink()
        return what, verdict

    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(run, todo))
