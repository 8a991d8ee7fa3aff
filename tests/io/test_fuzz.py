"""Fuzzed readers (issue 13): a few hundred seeded mutants of the reference table, a small
measurements.h5 and the reference psf.h5, each read by the CLI (`validate`, `inspect`) or
the reader in a worker subprocess with a timeout and an address-space limit: no
traceback, no hang, no crash, bounded memory (tests/_fuzz.py; the long run is
benchmarks/fuzz_readers.py)."""

import collections

import pytest
from _fuzz import BAD, make_cases, make_corpus, run_cases

#: Mutants per file: 240 cases in ~25 s here (2 shared cores).
COUNTS = {"table": 80, "measurements": 80, "psf": 80}
#: A case reads a < 1 MB file: 0.2 s normally; 20 s means it blocks (a FIFO) or spins.
TIMEOUT_S = 20.0


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    cases = make_cases(make_corpus(folder), folder, COUNTS, seed=13)
    return run_cases(cases, timeout=TIMEOUT_S)


def test_no_traceback_hang_crash_or_memory_blow_up(outcomes):
    bad = [(c["mutation"], r["command"], r["outcome"], r["message"])
           for c in outcomes for r in c["results"] if r["outcome"] in BAD]
    assert bad == []


def test_the_mutants_exercise_both_refusal_and_acceptance(outcomes):
    """Not a vacuous run: every file kind has refused mutants (corruption detected) and
    accepted ones (edits the spec allows, e.g. unknown objects, which MUST be ignored, or
    flips in data that no checksum covers yet)."""
    count = collections.Counter((c["kind"], r["outcome"]) for c in outcomes for r in c["results"])
    for kind in COUNTS:
        assert count[kind, "refused"] >= 10 and count[kind, "accepted"] >= 1, count
