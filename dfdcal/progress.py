"""Progress reporting for long library calls.

Library functions never draw progress bars or print: they take an optional ``progress``
callback and call it as ``progress(done, total, what)`` (``done`` of ``total`` units of
work, ``what`` a short label such as a capture name). Only the CLI turns the calls into a
bar, so library callers, logs and ``-q`` stay quiet.
"""

from __future__ import annotations

from typing import Callable, Optional

#: ``progress(done, total, what)``: ``done`` of ``total`` units finished, ``what`` a label.
Progress = Callable[[int, int, str], None]


def report(progress: Optional[Progress], done: int, total: int, what: str = "") -> None:
    """Call ``progress`` if one was given (the one place that checks for None)."""
    if progress is not None:
        progress(done, total, what)
