"""Progress bars for the command line: the one place that turns library progress callbacks
(:mod:`dfdcal.progress`) into tqdm bars.

A bar appears at the first callback, so input that is refused before any work starts gives
one error line and no bar. ``dfdcal -q`` (or ``TQDM_DISABLE=1``, read by tqdm itself)
silences bars and progress notes; warnings and results are still printed.
"""

from __future__ import annotations

import contextlib
import sys

import click


def quiet() -> bool:
    """True when the running command was given ``dfdcal -q`` (False outside a click context)."""
    ctx = click.get_current_context(silent=True)
    return bool(ctx and ctx.find_root().obj and ctx.find_root().obj.get("quiet"))


@contextlib.contextmanager
def progress_bar(desc: str | None, unit: str = "it", *, enabled: bool = True, leave: bool = True):
    """Yield ``(progress, note)``: a ``progress(done, total, what)`` callback drawing a bar on
    stderr, and ``note(message)`` that prints above the bar without breaking it.

    ``desc=None`` labels the bar with the first callback's ``what``. ``enabled=False``
    (or ``-q``) gives a silent callback and a silent ``note``.
    """
    from tqdm import tqdm

    on = enabled and not quiet()
    bars: list = []

    def progress(done: int, total: int, what: str = "") -> None:
        if not on:
            return
        if not bars:
            bars.append(tqdm(total=total, desc=desc or what, unit=unit, file=sys.stderr, leave=leave))
        bar = bars[0]
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)

    def note(message: str) -> None:
        if on:
            tqdm.write(message, file=sys.stderr)

    try:
        yield progress, note
    finally:
        for b in bars:
            b.close()
