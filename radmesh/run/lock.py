"""An exclusive lock on a run or session folder, held for the writer's whole life.

The lock is ``fcntl.flock(LOCK_EX | LOCK_NB)`` on ``DIR/.lock``. The kernel drops it when the
holder's file is closed, so a process that was killed leaves no lock behind: the lock file stays,
with the dead holder's record, but it no longer blocks anyone. The file records the holder (pid,
host, command, start time) as one JSON line, so a refused writer can say who is running.

The lock file is never renamed or deleted: a second writer must lock the same inode as the first.

A lock taken with ``share_in_process=True`` (sessions: the viewer may reopen the folder it holds)
is shared by every such ``RunLock`` of this process on the same folder, and dropped when the last
of them is released; other processes are refused all the same.

Example
-------
>>> import tempfile
>>> d = tempfile.mkdtemp()
>>> with RunLock(d) as lock:
...     lock.held
True
>>> RunLock(d).acquire().release()
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from radmesh.errors import RunError, RunLocked

#: The lock file's name inside the locked folder.
LOCK_NAME = ".lock"


class _Shared:
    """One flock held by this process for several ``share_in_process`` locks."""

    def __init__(self, fd: int, pid: int) -> None:
        self.fd, self.pid, self.users = fd, pid, 0


#: flock is per open file: the shared locks of this process, by resolved folder path.
_SHARED: dict[str, _Shared] = {}


def read_holder(directory: str | Path) -> dict[str, Any] | None:
    """The record of the last process that locked ``directory`` (pid, host, command, started), or
    None when there is none or it is unreadable. The holder may have exited since."""
    try:
        text = (Path(directory) / LOCK_NAME).read_text()
        rec = json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _describe(rec: dict[str, Any] | None) -> str:
    if not rec:
        return "another process (it has not recorded itself yet)"
    parts = [f"pid {rec.get('pid')}"]
    if rec.get("host") and rec.get("host") != socket.gethostname():
        parts.append(f"on {rec['host']}")
    if rec.get("command"):
        parts.append(f"running `{rec['command']}`")
    if rec.get("started"):
        parts.append(f"since {rec['started']}")
    return " ".join(parts)


class RunLock:
    """Exclusive writer lock on ``directory`` (created if absent).

    Parameters
    ----------
    directory : the run or session folder.
    command : what the holder is doing, recorded for a refused writer's message (default: this
        process's command line).
    share_in_process : share the lock with the other ``share_in_process`` locks of this process
        on the same folder (see the module docstring).

    Use it as a context manager, or call :meth:`acquire` and :meth:`release` (both idempotent).
    A second ``RunLock`` on the same folder, in this process or another, raises ``RunLocked``
    until the first is released or its process exits.
    """

    def __init__(self, directory: str | Path, command: str | None = None, *,
                 share_in_process: bool = False) -> None:
        self.directory = Path(directory)
        self.command = command if command is not None else " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
        self.share_in_process = bool(share_in_process)
        self._fd: int | None = None
        self._shared: _Shared | None = None

    @property
    def held(self) -> bool:
        """True while this object holds the lock."""
        return self._fd is not None or self._shared is not None

    @property
    def path(self) -> Path:
        return self.directory / LOCK_NAME

    def acquire(self) -> "RunLock":
        """Take the lock, or raise ``RunLocked`` naming the holder. Raises ``RunError`` when the
        folder cannot be created or written (a file in the way, no permission, a full disk)."""
        if self.held:
            return self
        key = ""
        if self.share_in_process:
            key = str(self.directory.resolve())
            sh = _SHARED.get(key)
            if sh is not None and sh.pid == os.getpid():
                sh.users += 1
                self._shared = sh
                return self
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        except OSError as e:
            raise RunError(f"cannot use {self.directory} as an output folder: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunLocked(f"{self.directory} is in use by {_describe(read_holder(self.directory))}; "
                                "wait for it to finish (or stop it), or choose another folder") from None
            raise RunError(f"cannot lock {self.path}: {e.strerror or e}") from None
        rec = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
               "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(rec) + "\n").encode(), 0)
        except OSError:
            pass  # the record is informative only; the flock is what excludes other writers
        if self.share_in_process:
            sh = _SHARED[key] = _Shared(fd, os.getpid())
            sh.users = 1
            self._shared = sh
        else:
            self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock (clearing the holder record); nothing happens if it is not held."""
        fd, self._fd = self._fd, None
        sh, self._shared = self._shared, None
        if sh is not None:
            sh.users -= 1
            if sh.users > 0 or sh.pid != os.getpid():
                return
            for k in [k for k, v in _SHARED.items() if v is sh]:
                del _SHARED[k]
            fd = sh.fd
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.release()

    def __del__(self) -> None:
        # An unreleased lock goes with its object, as it would with its process.
        try:
            self.release()
        except Exception:
            pass
