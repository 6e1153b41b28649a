"""Atomic file writes: write to a temporary file in the target's folder, fsync, then rename.

A crash or a full disk never leaves a half-written file in place: either the old file or the new
one is there. Failures raise ``RunError`` naming the path and the cause, and the temporary file is
removed. New files get the usual mode (0o666 less the umask).

Example
-------
>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
>>> atomic_write_text(p, "hello")
>>> p.read_text()
'hello'
"""

from __future__ import annotations

import errno
import io
import os
import secrets
from pathlib import Path
from typing import Callable

import numpy as np

from radmesh.errors import RunError


def atomic_write(path: str | Path, writer: Callable[[io.BufferedWriter], None]) -> None:
    """Call ``writer(fileobj)`` on a temporary file next to ``path``, then rename it onto ``path``."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = _create_temp(path)
    except OSError as e:
        raise RunError(f"could not write {path}: {e.strerror or e}{_hint(e)}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            writer(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise RunError(f"could not write {path}: {e.strerror or e}{_hint(e)}") from None
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _hint(e: OSError) -> str:
    return " (the disk is full: free some space; the previous file is kept)" if e.errno == errno.ENOSPC else ""


def _create_temp(path: Path) -> tuple[int, str]:
    """A new temporary file next to ``path``, created with mode 0o666 less the umask (as ``open``
    would create ``path`` itself; ``tempfile.mkstemp`` would make it 0o600)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    while True:
        tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Atomically replace ``path`` with ``data``."""
    atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    """Atomically replace ``path`` with UTF-8 ``text``."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_savez(path: str | Path, compressed: bool = True, **arrays: np.ndarray) -> None:
    """Atomically write an ``.npz`` archive (``np.savez_compressed`` by default)."""
    save = np.savez_compressed if compressed else np.savez
    atomic_write(path, lambda f: save(f, **arrays))
