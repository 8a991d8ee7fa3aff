"""How much memory a table build needs, estimated from its sizes before any work.

``estimate_bytes(entries, k, m, method)`` adds the arrays a build holds (counted from
dfdcal.table.build, dfdcal.table.solvers and dfdcal.table.operators):

* kept for the whole table: per entry h3 (k x k) and h1, h2 (m x m) in float64, their
  float64 stacks and the float32 copies written to the file: 20 bytes per kernel value;
* the solver's working set, for one entry at a time: the FFT grid of
  ``operators.fft_size`` (the |H1|^2 spectrum, two transforms and a product, ~6 real
  N x N arrays), the sparse annulus basis (~3 values of 16 bytes per pixel, as
  coordinates while it is built), the supersampled block it is built from, the radial
  Gram matrix, and for "2d" the conjugate-gradient vectors (~8 kernels);
* the PSF sampling of dfdcal.optics.psf (``RadialPSF.kernel``): the transfer function on
  a grid ``DEFAULT_OVERSAMPLE`` times finer than the pixels, ~(m + 10) x 8 on a side;
* the 1-D problems ("lift", the L-curve, /depth_sigma_m): dense k x k and (m+k) x k.

``available_bytes()`` reads MemAvailable from /proc/meminfo (the kernel's estimate of what
can be allocated without swapping), else the free physical pages of os.sysconf.
``check_fits`` refuses a request whose estimate times ``MEMORY_SAFETY_FACTOR`` exceeds it.
"""

from __future__ import annotations

import os

from scipy import fft

from dfdcal.optics.psf import DEFAULT_OVERSAMPLE
from dfdcal.table.operators import BASIS_BLOCK_SAMPLES, fft_size

#: A build may use at most 1 / MEMORY_SAFETY_FACTOR of the available memory: the estimate
#: counts the named arrays only (not numpy temporaries, allocator slack or the
#: interpreter, ~150 MB), and other processes may claim memory while the build runs.
MEMORY_SAFETY_FACTOR = 2.0
#: Bytes per stored kernel value: float64 in the entry, the float64 stack, the float32 copy.
_TABLE_BYTES_PER_VALUE = 8 + 8 + 4
#: Real N x N float64 arrays the FFT product holds at once (spectrum, transform, product).
_FFT_ARRAYS = 6
#: Basis bytes per pixel: ~3 annuli meet a pixel (value, row, column while built).
_BASIS_BYTES_PER_PIXEL = 3 * 16
#: int64 arrays of the supersampled block while the basis is built (ring, pixel, key, ...).
_BASIS_BLOCK_ARRAYS = 8
#: k x k float64 vectors the conjugate gradients of the "2d" solver keep.
_CG_VECTORS = 8
#: Bytes per fine-grid sample of one PSF kernel (complex spectrum, radius, OTF temporaries,
#: complex inverse FFT): 85 measured (ru_maxrss) for a 1531 px pillbox-gauss kernel,
#: rounded up.
_PSF_BYTES_PER_SAMPLE = 96
#: The PSF sampler's span exceeds m by at most this many pixels (2 support + 9, + 8 margin,
#: against m = 2 ceil(support + 3) + 1).
_PSF_SPAN_MARGIN_PX = 10
_GIB = 2.0**30


def estimate_bytes(entries: int, k: int, m: int, method: str) -> int:
    """Peak bytes of a build of ``entries`` kernels of size k from m x m PSFs (module
    docstring); an upper bound of the arrays, not of the interpreter."""
    table = entries * _TABLE_BYTES_PER_VALUE * (k * k + 2 * m * m)
    one_d = 8 * (k * k + (m + k) * k)
    psf = _PSF_BYTES_PER_SAMPLE * (fft.next_fast_len(m + _PSF_SPAN_MARGIN_PX) * DEFAULT_OVERSAMPLE) ** 2
    if method == "lift":
        solver = 2 * 8 * m * m
    else:
        n = fft_size(m, k)
        solver = (_FFT_ARRAYS * 8 * n * n + _BASIS_BYTES_PER_PIXEL * k * k
                  + _BASIS_BLOCK_ARRAYS * 8 * BASIS_BLOCK_SAMPLES + 8 * (k // 2 + 1) ** 2)
        if method == "2d":
            solver += _CG_VECTORS * 8 * k * k
    return int(table + one_d + max(psf, solver))


def available_bytes() -> int | None:
    """Memory the system can give without swapping: MemAvailable of /proc/meminfo, else
    the free physical pages (os.sysconf); None when neither can be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def max_entries(k: int, m: int, method: str, budget: float) -> int:
    """The most entries whose estimate fits in ``budget`` bytes (0 if none)."""
    fixed = estimate_bytes(0, k, m, method)
    per_entry = estimate_bytes(1, k, m, method) - fixed
    return max(0, int((budget - fixed) // per_entry))


def shortfall(entries: int, k: int, m: int, method: str, available: int | None = None) -> str | None:
    """None if the build fits in ``available`` bytes (default: ``available_bytes()``) with
    the safety factor, else what to do, naming the option to change."""
    available = available_bytes() if available is None else available
    if available is None:
        return None
    need = estimate_bytes(entries, k, m, method) * MEMORY_SAFETY_FACTOR
    if need <= available:
        return None
    budget = available / MEMORY_SAFETY_FACTOR
    fits = max_entries(k, m, method, budget)
    what = (f"use --entries {fits} or fewer" if fits >= 2
            else "use a smaller --kernel-size or a range nearer the focus distance (smaller PSFs)")
    return (f"--entries {entries} with k = {k}, m = {m} px ({method}) needs ~{need / _GIB:.1f} GiB "
            f"(estimate x {MEMORY_SAFETY_FACTOR:g} safety) but {available / _GIB:.1f} GiB is "
            f"available: {what}")
