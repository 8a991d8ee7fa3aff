"""What every dfdcal HDF5 format shares: the format/version check and the timestamp style.

Every file carries root attributes ``format`` (its name) and ``format_version``
(``MAJOR.MINOR``). A reader accepts any minor version of the major version it implements
(minor versions only add optional objects) and refuses other major versions, as the table
format's spec states (docs/table-format.md sec. 3.1). The rule is written once, in the
stand-alone depth runtime (``dfdcal.depth.runtime.version_problem``), because the runtime
must carry it to read tables alone; this module applies it to the other formats.

From format_version 1.1 every dfdcal file also carries a root attribute ``content_sha256``,
the content hash of docs/table-format.md sec. 5.1 (written once too, in the runtime's
``content_sha256``), and stores every dataset chunked with Fletcher-32: ``dataset`` writes
one, ``seal`` stores the hash of a file just written, ``check_content`` verifies it on read.
"""

from __future__ import annotations

from datetime import datetime, timezone

import h5py
import numpy as np

from dfdcal.depth.runtime import (CONTENT_ATTR, ContentError, content_problem, content_sha256,
                                  version_problem)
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


def dataset(group, name: str, data, dtype=None) -> h5py.Dataset:
    """A dataset stored as format 1.1 requires: chunked, with a Fletcher-32 checksum per
    chunk (HDF5 then refuses to return a corrupted chunk), gzip-compressed."""
    data = np.asarray(data, dtype=dtype)
    return group.create_dataset(name, data=data, chunks=True if data.ndim else None,
                                fletcher32=data.ndim > 0, compression="gzip" if data.ndim else None)


def seal(f: h5py.File) -> str:
    """Store the content hash of the open file ``f`` (written, not yet closed) as its root
    attribute content_sha256; returns it."""
    digest = content_sha256(f)
    f.attrs[CONTENT_ATTR] = digest
    return digest


def check_content(path, f: h5py.File, written_by: str) -> str:
    """The content hash of ``f`` after checking it (InputError naming ``path`` when the
    stored content_sha256 does not match, or a 1.1 file has none); for a 1.0 file without
    one, the hash computed now."""
    problem = content_problem(f)
    if problem:
        raise InputError(f"{path}: {problem}; write it again with `{written_by}`")
    stored = f.attrs.get(CONTENT_ATTR)
    if stored is not None:
        return stored.decode() if isinstance(stored, bytes) else str(stored)
    try:
        return content_sha256(f)
    except ContentError as e:
        raise InputError(f"{path}: {e}") from None
