"""What every dfdcal HDF5 format shares: the format/version check and the timestamp style.

Every file carries root attributes ``format`` (its name) and ``format_version``
(``MAJOR.MINOR``). A reader accepts any minor version of the major version it implements
(minor versions only add optional objects) and refuses other major versions, as the table
format's spec states (docs/table-format.md sec. 3.1). The rule is written once, in the
stand-alone depth runtime (``dfdcal.depth.runtime.version_problem``), because the runtime
must carry it to read tables alone; this module applies it to the other formats.
"""

from __future__ import annotations

from datetime import datetime, timezone

from dfdcal.depth.runtime import version_problem
from dfdcal.errors import InputError

#: ISO 8601 UTC to the second, with a ``Z`` (docs/table-format.md, ``created_utc``).
UTC_FORMAT = "%Y-%m-%dT%H:%M:%SZ"


def utc_now() -> str:
    """The current time in the one timestamp style of dfdcal files, e.g. 2026-01-31T12:00:00Z."""
    return datetime.now(timezone.utc).strftime(UTC_FORMAT)


def check_version(path, attrs, name: str, version: str, written_by: str) -> None:
    """Raise InputError naming ``path`` unless its ``attrs`` say format ``name`` in a
    version a reader of ``version`` reads; ``written_by`` is the command that writes it."""
    problem = version_problem(attrs, name, version, f"pass the file written by `{written_by}`")
    if problem:
        raise InputError(f"{path}: {problem}")
