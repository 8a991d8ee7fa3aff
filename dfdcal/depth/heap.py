"""Keep freed memory in the process for the next depth map (glibc's malloc, mallopt(3)).

A fast-mode map of 800 x 600 pixels allocates and frees some 40 MB of temporaries (spectra,
stacks of basis images, the cost bands). glibc serves blocks above its mmap threshold
(dynamic, at most 32 MiB) by mmap and returns them to the kernel on free, trims the tops of
its heaps, and gives every thread an arena of its own (heaps of at most 64 MiB, above which
it falls back to mmap): so each map faults its temporaries in afresh, page by page, and two
threads' faults contend for the process's page tables. Measured on the 2-core machine
(a map per thread, 800 x 600, the reference table; by hand): a loop holding its last 8 maps faulted
7-11 thousand pages and spent 30-45 ms in the kernel per map beside ~130 ms of user time,
10.5 maps/s; with the settings below 10-100 faults and 5-14 ms, 11.5 maps/s. A stream that
drops each map once written faults far less either way (docs/runtime-speed.md: 137 -> 15
faults per map, 12.1 -> 12.7 maps/s).

The settings are process-wide, so the library never applies them by itself: an application
that estimates maps one after another (``dfdcal depth``, a video loop) calls
:func:`retain_freed_memory` once, before it starts its threads. The same is reached
without code by the environment, before Python starts: ``MALLOC_ARENA_MAX=1
MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=1073741824``. Other C libraries
(musl, macOS) are left alone. Standard library only: vendorable beside runtime.py.

References
----------
mallopt(3), Linux man-pages: M_ARENA_MAX, M_MMAP_THRESHOLD, M_TRIM_THRESHOLD.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform

# mallopt(3) parameter numbers (glibc malloc.h)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_ARENA_MAX = -8

#: One arena for every thread: the main arena grows by brk to any size, where a thread's own
#: arena is capped at 64 MiB heaps and maps anything larger afresh. The few large blocks of
#: a depth map contend for its lock negligibly (measured: no change in user time).
ARENAS = 1
#: Blocks up to glibc's largest mmap threshold (32 MiB on 64-bit, DEFAULT_MMAP_THRESHOLD_MAX)
#: come from the heap and stay there when freed. Setting it also fixes the threshold, which
#: glibc would otherwise move (and a trim threshold set alone drops it back to 128 KiB).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
#: Free memory at the top of the heap kept for the next map rather than returned to the
#: kernel: a map's working set (~0.1-0.25 GB at 800 x 600 to 1200 x 900) with room to spare,
#: bounded so a process that once handled a huge image does not hold it forever.
TRIM_THRESHOLD_BYTES = 1024 * 1024 * 1024


def retain_freed_memory() -> bool:
    """Set glibc's malloc to keep freed memory for reuse (:data:`ARENAS`,
    :data:`MMAP_THRESHOLD_BYTES`, :data:`TRIM_THRESHOLD_BYTES`); True when every setting was
    accepted, False on another C library or when glibc refused one. Process-wide: call once,
    before the threads that estimate start."""
    if platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    settings = ((M_ARENA_MAX, ARENAS), (M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
                (M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    return all([mallopt(param, value) == 1 for param, value in settings])
