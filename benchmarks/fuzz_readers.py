"""The long fuzz run of the readers (issue 13): seeded mutants of the reference table, a
small measurements.h5 and the reference psf.h5 (tests/_fuzz.py: bit flips, truncation,
structural edits with h5py), each read by the CLI or the reader in a worker subprocess
with a timeout and an address-space limit; a share of them also through the command that
consumes the file (depth, fit, build-table). Counts every outcome by file kind and
mutation class, and writes them into the results section of docs/hardening.md.

    python benchmarks/fuzz_readers.py [--per-kind 400] [--deep 40] [--seed 2026]
"""

from __future__ import annotations

import argparse
import collections
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from _fuzz import BAD, make_cases, make_corpus, run_cases  # noqa: E402

DOC = ROOT / "docs" / "hardening.md"
BEGIN, END = "<!-- fuzz-results:begin -->", "<!-- fuzz-results:end -->"
OUTCOMES = ("accepted", "refused", *BAD)
KINDS = ("table", "measurements", "psf")


def mutation_class(description: str) -> str:
    if description.startswith("flip"):
        return "bit flips, first 4 KiB" if "head" in description else "bit flips, anywhere"
    if description.startswith("truncate"):
        return "truncation"
    if description.startswith("(edit refused"):
        return "bit flips, first 4 KiB"
    return "structural edit"


def run(per_kind: int, deep: int, seed: int, timeout: float) -> tuple[list[dict], float]:
    with tempfile.TemporaryDirectory() as d:
        corpus = make_corpus(d)
        cases = make_cases(corpus, d, {k: per_kind for k in KINDS}, seed)
        if deep:
            cases += make_cases(corpus, d, {k: deep for k in KINDS}, seed + 1, "deep_", True)
        t0 = time.perf_counter()
        out = run_cases(cases, timeout=timeout)
        return out, time.perf_counter() - t0


def table(rows: dict, title: str) -> list[str]:
    lines = [f"| {title} | runs | " + " | ".join(OUTCOMES) + " |",
             "|---|---:|" + "---:|" * len(OUTCOMES)]
    for key, count in rows.items():
        lines.append(f"| {key} | {sum(count.values())} | "
                     + " | ".join(str(count.get(o, 0)) for o in OUTCOMES) + " |")
    return lines


def report(out: list[dict], seconds: float, args) -> list[str]:
    by_kind = collections.defaultdict(collections.Counter)
    by_class = collections.defaultdict(collections.Counter)
    by_command = collections.defaultdict(collections.Counter)
    for c in out:
        for r in c["results"]:
            by_kind[c["kind"]][r["outcome"]] += 1
            by_class[(c["kind"], mutation_class(c["mutation"]))][r["outcome"]] += 1
            by_command[r["command"]][r["outcome"]] += 1
    failures = [(c["mutation"], r) for c in out for r in c["results"] if r["outcome"] in BAD]
    rss = max((c["max_rss_mb"] for c in out if c["max_rss_mb"] == c["max_rss_mb"]), default=0)
    slowest = max(out, key=lambda c: c["seconds"])
    lines = [
        f"`python benchmarks/fuzz_readers.py --per-kind {args.per_kind} --deep {args.deep} "
        f"--seed {args.seed}` on {platform.machine()}, Python {platform.python_version()}: "
        f"{len(out)} mutants, {sum(len(c['results']) for c in out)} reader/command runs in "
        f"{seconds:.0f} s; per-run timeout {args.timeout:g} s; worker address space capped "
        "(tests/_fuzz.py `WORKER_AS_BYTES`).",
        "",
        f"**{len(failures)} failures** (traceback, uncaught, unnamed, hang, crash, memory); "
        f"peak worker RSS {rss:.0f} MiB (the worker's imports alone take ~150 MiB; fit and build-table runs the rest); slowest "
        f"case {slowest['seconds']:.1f} s ({slowest['mutation'][:60]}).",
        "",
        *table({k: by_kind[k] for k in KINDS}, "file"), "",
        *table({f"{k}: {m}": v for (k, m), v in sorted(by_class.items())}, "file: mutation"), "",
        *table(dict(sorted(by_command.items())), "command"), "",
        "`accepted`: read without complaint (flips in data that no checksum covers yet, "
        "unknown objects the spec says to ignore, values still within the spec); "
        "`refused`: one line naming the file (or `validate`'s report).",
    ]
    for mutation, r in failures[:20]:
        lines.append(f"- {r['outcome']}: {mutation}: {r['command']}: {r['message'][:200]}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-kind", type=int, default=400)
    ap.add_argument("--deep", type=int, default=40, help="mutants per kind also consumed")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()
    out, seconds = run(args.per_kind, args.deep, args.seed, args.timeout)
    lines = report(out, seconds, args)
    text = DOC.read_text()
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    DOC.write_text(head + BEGIN + "\n" + "\n".join(lines) + "\n" + END + tail)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
