"""The long fuzz run of the C reference reader (docs/examples/c/h3table_check).

The test suite (tests/io/test_c_reader.py) fuzzes a few hundred mutants of the reference
table; this runs many more, with the same seeded mutator (bit flips, mostly in the HDF5
metadata, overwritten byte runs, truncations) and the AddressSanitizer + UBSan build. Prints
the verdict counts and every fault; exits 1 on a hang or a fault in the reader's own code
(faults inside libhdf5 are listed, see docs/examples/c/README.md).

    python benchmarks/fuzz_c_reader.py [--cases 5000] [--seed 1] [--table tables/reference.h5]
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _paths import REFERENCE_TABLE  # noqa: E402
from c_reader import SANITIZE, faulting_function, fuzz, h5_version, make  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--table", type=Path, default=REFERENCE_TABLE)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        build = Path(tmp) / "c"
        r = make(build, SANITIZE=SANITIZE)
        if r.returncode != 0:
            print(f"cannot build with {SANITIZE}:\n{r.stderr}", file=sys.stderr)
            return 2
        t = time.perf_counter()
        results = fuzz(build / "h3table_check", args.table, args.seed, args.cases, Path(tmp),
                       2 * (os.cpu_count() or 1))
        seconds = time.perf_counter() - t
    counts = collections.Counter(v.split(" (")[0] for _, v in results)
    print(f"{args.cases} mutants of {args.table} (seed {args.seed}, libhdf5 {h5_version()}) "
          f"in {seconds:.0f} s: " + ", ".join(f"{n} {k}" for k, n in counts.most_common()))
    for what, v in results:
        if v not in ("accepted", "rejected"):
            print(f"  {what}: {v.splitlines()[0]} {faulting_function(v)}")
    ours = [v for _, v in results if v not in ("accepted", "rejected")
            and not v.startswith("crashed in libhdf5")]
    return 1 if ours else 0


if __name__ == "__main__":
    sys.exit(main())
