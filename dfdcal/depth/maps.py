"""Maps derived from a depth result: the per-pixel depth uncertainty and a one-line summary."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Names a runtime may give its own per-pixel 1-sigma depth uncertainty (metres) on its
#: result; the first present is combined with the table's (``sigma_map``).
RUNTIME_SIGMA_FIELDS = ("depth_sigma_m", "sigma_m", "sigma")


def runtime_sigma(result) -> np.ndarray | None:
    """The runtime's own per-pixel depth uncertainty (metres) if its result has one."""
    for name in RUNTIME_SIGMA_FIELDS:
        value = getattr(result, name, None)
        if value is not None:
            return np.asarray(value, dtype=np.float64)
    return None


def sigma_map(table, result) -> np.ndarray | None:
    """Per-pixel 1-sigma depth uncertainty in metres, NaN where there is no depth.

    The table's ``/depth_sigma_m`` (the calibration's uncertainty of each entry, propagated
    from the PSF posterior; docs/table-format.md 4.5) is interpolated at each pixel's
    fractional table index -- the same index the depth itself is interpolated at -- and
    combined in quadrature with the runtime's own uncertainty when its result carries one
    (``RUNTIME_SIGMA_FIELDS``): the two are independent (calibration vs. image noise).
    None when neither is available.
    """
    own = runtime_sigma(result)
    cal = None
    if table.depth_sigma_m is not None:
        index = np.asarray(result.index, dtype=np.float64)
        ok = np.isfinite(index)
        cal = np.full(index.shape, np.nan)
        cal[ok] = np.interp(index[ok], np.arange(table.entries), table.depth_sigma_m)
    if cal is None and own is None:
        return None
    parts = [p for p in (cal, own) if p is not None]
    sigma = np.sqrt(sum(p ** 2 for p in parts))
    return np.where(np.isfinite(result.depth), sigma, np.nan)


@dataclass(frozen=True)
class Summary:
    """Coverage (fraction of pixels with depth), depth range (metres, NaN when empty) and
    the pixels with depth whose minimum is at a table end (the true depth may lie beyond)."""

    width: int
    height: int
    coverage: float
    near_m: float
    far_m: float
    at_end: int = 0

    def text(self) -> str:
        rng = f", {self.near_m:.3f}-{self.far_m:.3f} m" if self.coverage > 0 else ""
        end = f", {self.at_end} px at a table end" if self.at_end else ""
        return f"{self.width}x{self.height}, {100 * self.coverage:.1f} % with depth{rng}{end}"


def summarize(depth: np.ndarray, at_end: np.ndarray | None = None) -> Summary:
    ok = np.isfinite(depth)
    near, far = (float(np.min(depth[ok])), float(np.max(depth[ok]))) if ok.any() else (np.nan, np.nan)
    ends = int(np.count_nonzero(at_end[ok])) if at_end is not None else 0
    return Summary(depth.shape[1], depth.shape[0], float(ok.mean()), near, far, ends)
