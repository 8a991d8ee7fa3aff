"""Atomic writes: an interrupted write leaves nothing behind."""

import pytest


def test_atomic_write_leaves_no_temporary_and_normal_permissions(tmp_path):
    import os

    from dfdcal.io.atomic import atomic_path

    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"whole")
    umask = os.umask(0)
    os.umask(umask)
    assert target.read_bytes() == b"whole" and (target.stat().st_mode & 0o777) == 0o666 & ~umask


# --------------------------------------------------------------------------- issue 13

_WRITER = """
import sys, time
from dfdcal.io.atomic import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_bytes(b"half")
    print("writing", flush=True)
    time.sleep(120)
"""


def _python(*args, **kw):
    import os
    import subprocess
    import sys

    from _paths import ROOT

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, *args], env=env, stdout=subprocess.PIPE, **kw)


def test_a_killed_writer_leaves_a_temporary_that_the_next_write_removes(tmp_path):
    """SIGKILL mid-write: the target is untouched, the pid-named temporary stays, and the
    next write into the folder removes it; a live process's temporary is kept."""
    import os

    from dfdcal.io.atomic import TMP_SUFFIX, atomic_path

    target = tmp_path / "out.h5"
    target.write_bytes(b"old")
    p = _python("-c", _WRITER, str(target))
    assert p.stdout.readline().strip() == b"writing"
    p.kill()
    p.wait()
    (stale,) = [q for q in tmp_path.iterdir() if q.name.endswith(TMP_SUFFIX)]
    assert stale.name.startswith(f".out.h5.{p.pid}-") and target.read_bytes() == b"old"
    alive = tmp_path / f".other.{os.getppid()}-00{TMP_SUFFIX}"     # pytest's parent: alive
    alive.write_bytes(b"busy")
    with atomic_path(tmp_path / "second.bin") as tmp:
        tmp.write_bytes(b"new")
    assert sorted(q.name for q in tmp_path.iterdir()) == sorted([alive.name, "out.h5", "second.bin"])


_CONCURRENT = """
import sys
from dfdcal.io.atomic import atomic_path
byte, n = sys.argv[2].encode(), 4 << 20
for _ in range(int(sys.argv[3])):
    with atomic_path(sys.argv[1]) as tmp, open(tmp, "wb") as fh:
        for _ in range(64):                   # written in pieces: a mixed file is possible
            fh.write(byte * (n // 64))
"""


def test_two_concurrent_writers_never_leave_a_mixed_file(tmp_path):
    """Two processes rewrite the same 4 MiB output 15 times each, with bytes A and B; every
    read in between, and the result, is one complete file of one writer."""
    target = tmp_path / "same.bin"
    writers = [_python("-c", _CONCURRENT, str(target), b, "15") for b in "AB"]
    seen = set()
    while any(w.poll() is None for w in writers):
        if target.exists():
            data = target.read_bytes()
            assert len(data) == 4 << 20 and data.count(data[:1]) == len(data)
            seen.add(data[:1])
    assert [w.returncode for w in writers] == [0, 0]
    data = target.read_bytes()
    assert len(data) == 4 << 20 and data in (b"A" * (4 << 20), b"B" * (4 << 20))
    assert [q.name for q in tmp_path.iterdir()] == ["same.bin"] and seen


def test_symlinks_and_missing_folders_are_refused_unless_allowed(tmp_path):
    from dfdcal.errors import InputError
    from dfdcal.io.atomic import atomic_path, output_policy

    real = tmp_path / "real.bin"
    real.write_bytes(b"old")
    link = tmp_path / "link.bin"
    link.symlink_to(real)
    with pytest.raises(InputError, match="link.bin: is a symbolic link; .*--follow-symlinks"):
        with atomic_path(link):
            pass
    with output_policy(follow_symlinks=True), atomic_path(link) as tmp:
        tmp.write_bytes(b"new")
    assert link.is_symlink() and real.read_bytes() == b"new"
    deep = tmp_path / "a" / "b" / "out.bin"
    with pytest.raises(InputError, match=r"folder .*a/b does not exist; create it or pass --mkdir"):
        with atomic_path(deep):
            pass
    assert not (tmp_path / "a").exists()
    with output_policy(mkdir=True), atomic_path(deep) as tmp:
        tmp.write_bytes(b"x")
    assert deep.read_bytes() == b"x"


def test_commands_refuse_before_work_and_accept_with_the_options(tmp_path, capsys):
    """`depth` refuses a symlinked or folder-less output before reading anything (its
    inputs here do not even exist), unless --mkdir allows the folder (created on writing)."""
    from dfdcal.cli import main

    (tmp_path / "real.npy").write_bytes(b"")
    (tmp_path / "link.npy").symlink_to(tmp_path / "real.npy")
    for out, expect in ((tmp_path / "link.npy", "is a symbolic link"),
                        (tmp_path / "no" / "d.npy", "does not exist; create it or pass --mkdir")):
        with pytest.raises(SystemExit) as e:
            main(["depth", "missing.h5", "a.png", "b.png", "-o", str(out)])
        err = capsys.readouterr().err
        assert e.value.code == 2 and expect in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit):       # --mkdir passes the folder check: the next
        main(["depth", "missing.h5", "a.png", "b.png", "-o", str(tmp_path / "no" / "d.npy"),
              "--mkdir"])                 # problem is the missing table
    err = capsys.readouterr().err
    assert "missing.h5" in err and "--mkdir" not in err and not (tmp_path / "no").exists()
