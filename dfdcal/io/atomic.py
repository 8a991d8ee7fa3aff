"""Atomic artifact writing: a temporary file in the target folder, renamed on success.

Rename is atomic within a file system, so a reader, or a second writer of the same output,
only ever sees a complete file: of two concurrent writers, the last rename wins and the
result is one of the two complete files. Temporary files are named
``.NAME.<pid>-<token>.dfdcal-tmp``; one left behind by a killed process (SIGKILL, power
loss) is removed by the next write into the same folder once that pid is no longer
running.

Outputs never silently replace a symbolic link, nor create a folder the user did not ask
for: both are refused with an ``InputError`` unless the command line allowed them
(``--follow-symlinks``, ``--mkdir``: :func:`output_policy`).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from pathlib import Path

from dfdcal.errors import InputError

TMP_SUFFIX = ".dfdcal-tmp"
_TMP = re.compile(r"^\..+\.(\d+)-[0-9a-f]+" + re.escape(TMP_SUFFIX) + "$")

#: What the running command allows (set by ``output_policy``; plain library calls get
#: the safe defaults).
_POLICY = {"mkdir": False, "follow_symlinks": False}


@contextlib.contextmanager
def output_policy(mkdir: bool = False, follow_symlinks: bool = False):
    """Within the block, ``atomic_path`` and ``output_dir`` create missing folders
    (``mkdir``) and write through symbolic links to the files they point at
    (``follow_symlinks``)."""
    saved = dict(_POLICY)
    _POLICY.update(mkdir=mkdir, follow_symlinks=follow_symlinks)
    try:
        yield
    finally:
        _POLICY.update(saved)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # another user's live process
        return True
    return True


def remove_stale_temporaries(folder) -> list[Path]:
    """Remove the dfdcal temporary files in ``folder`` whose writing process is no longer
    running; returns them."""
    removed = []
    with contextlib.suppress(OSError):
        for entry in os.scandir(folder):
            m = _TMP.match(entry.name)
            if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(entry.path)
                    removed.append(Path(entry.path))
    return removed


def _ensure_folder(folder: Path, what: str, create: bool = True) -> None:
    """InputError unless ``folder`` exists or may be made (``--mkdir``); made if ``create``."""
    if folder.is_dir():
        return
    if folder.exists():
        raise InputError(f"{what}: {folder} is not a folder")
    if not _POLICY["mkdir"]:
        raise InputError(f"{what}: folder {folder} does not exist; create it or pass --mkdir")
    if create:
        folder.mkdir(parents=True, exist_ok=True)


def check_output_dir(path) -> None:
    """InputError unless ``output_dir(path)`` may create or use the folder ``path``."""
    path = Path(path)
    if not path.is_dir():
        _ensure_folder(path.parent, str(path), create=False)


def output_dir(path) -> Path:
    """An output folder the user named: created if only its last component is missing
    (that is the folder asked for), its parents only with ``--mkdir``."""
    path = Path(path)
    if not path.is_dir():
        _ensure_folder(path.parent, str(path))
        path.mkdir(exist_ok=True)
    return path


def check_output(path, create: bool = False) -> Path:
    """The file ``atomic_path(path)`` will replace, or the InputError it would raise (a
    symbolic link, a folder, a missing folder): commands check their outputs before work.
    ``create`` makes the missing folders ``--mkdir`` allows."""
    target = _target(Path(path))
    _ensure_folder(target.parent, str(path), create)
    return target


def _target(path: Path) -> Path:
    """The file to replace: ``path``, or with ``--follow-symlinks`` the file a symbolic link
    points at; a link is refused otherwise."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder; name a file to write")
    if not path.is_symlink():
        return path
    if not _POLICY["follow_symlinks"]:
        raise InputError(f"{path}: is a symbolic link; remove it, or pass --follow-symlinks to "
                         "write to the file it points at")
    return Path(os.path.realpath(path))


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the body
    succeeds, so an interrupted run never leaves a truncated artifact (module docstring:
    links, folders, stale temporaries)."""
    path = check_output(path, create=True)
    remove_stale_temporaries(path.parent)
    tmp = path.parent / f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}{TMP_SUFFIX}"
    # O_EXCL: never an existing file; mode 0666 & ~umask, what a plain open() would give
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
