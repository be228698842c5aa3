"""A run directory's file discipline: one writer at a time, files replaced atomically or appended whole.

`RunLock(out)` is the exclusive lock a sweep holds on its run directory for the whole of an
invocation (learning, evaluation, `--finish`). It is an advisory `flock` on ``DIR/lock``, which the
kernel releases whenever the holder exits, kill -9 included, so a lock never outlives its process
on a local filesystem. The file names the holder as JSON (pid, host, started_utc, argv); a second
writer is refused with `LockedError` naming them. Only on a network filesystem whose lock server
lost the holder can a lock outlive it: then, after checking that the named process is gone, delete
``DIR/lock`` (never while the holder runs: a new file is a new lock, and two writers would
interleave).

Every other file is written by `atomic_write` (a temporary file beside it, fsynced, then renamed
over it: a reader sees the old or the new file, never half of one) or grows by `append` (one
`write` of whole lines under the lock, then fsync).
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import json
import os
import socket
import sys
from pathlib import Path

LOCK_NAME = "lock"


class LockedError(ValueError):
    """The run directory is locked by another writer (the message names it)."""


def atomic_write(path: Path, data: bytes) -> None:
    """Replace `path` by `data` atomically (tmp + fsync + rename); the tmp is removed on failure."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json(path: Path, obj) -> None:
    """`atomic_write` of `obj` as indented, key-sorted JSON."""
    atomic_write(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def append(path: Path, text: str) -> None:
    """Append whole lines to `path` in one write, then fsync (the run directory's lock keeps writers
    from interleaving; a crash can cut only the last write, which resume truncates)."""
    with open(path, "ab") as f:
        f.write(text.encode())
        f.flush()
        os.fsync(f.fileno())


class RunLock:
    """Exclusive lock on run directory `out` (module docstring); a context manager.

    Acquiring raises LockedError naming the holder when another process holds it. The holder's
    record stays in the file after release (the next holder overwrites it): it is information
    only, the lock is the flock."""

    def __init__(self, out):
        self.path = Path(out) / LOCK_NAME
        self._fd: int | None = None

    def holder(self) -> dict | None:
        """The holder record in the lock file (None if absent or unreadable)."""
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None

    def acquire(self) -> "RunLock":
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            h = self.holder() or {}
            raise LockedError(
                f"{self.path.parent} is in use by another run (pid {h.get('pid', '?')} on host "
                f"{h.get('host', '?')}, started {h.get('started_utc', '?')}): wait for it to end; "
                f"if that process is gone and the lock stayed (a network filesystem), delete "
                f"{self.path}"
            ) from None
        record = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "argv": sys.argv,
            "started_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
