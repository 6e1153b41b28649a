"""The on-disk formats of a run folder: file names, the snapshot name, checksums, and the ``.npz``
reader and writer every run, session and evaluation file goes through.

A run folder holds::

    config.json                      the RunConfig (JSON)
    log.csv                          one row per epoch
    snapshots/rmsh{K}-epoch{N}.npz   the state right after remesh K, taken at the end of epoch N
    checkpoint.npz                   a state between two epochs past the last snapshot (Ctrl-C, Stop)
    final.obj, final.ply, summary.json, renders/turntable.png, evolution.gif
    .lock                            the writer's lock (``radmesh.run.lock``)

Every ``.npz`` written here gets a sidecar ``NAME.sha256`` in ``sha256sum`` format (so
``sha256sum -c`` checks it too), written after the data file; the old sidecar is removed before a
file is replaced, so a crash between the two writes leaves no sidecar rather than a wrong one. A
file whose sidecar disagrees is damaged; a file without a sidecar (older runs, or such a crash) is
checked by reading every array, which verifies the archive's CRCs.

Example
-------
>>> import tempfile, pathlib, numpy as np
>>> p = pathlib.Path(tempfile.mkdtemp()) / snapshot_name(2, 40)
>>> write_npz(p, {"x": np.arange(3)})
>>> parse_snapshot_name(p.name), damage(p), read_npz(p)["x"].tolist()
((2, 40), None, [0, 1, 2])
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from radmesh.atomic import atomic_write_bytes
from radmesh.errors import DamagedFile

#: Version of the run-state keys, stored as ``radmesh_schema`` (absent in files before version 1).
SCHEMA_VERSION = 1

SNAPSHOT_DIR = "snapshots"
CHECKPOINT = "checkpoint.npz"
CONFIG = "config.json"
LOG = "log.csv"
SUMMARY = "summary.json"
FINAL_MESHES = ("final.ply", "final.obj")
CHECKSUM_SUFFIX = ".sha256"

_SNAPSHOT = re.compile(r"^rmsh(\d+)-epoch(\d+)\.npz$")


def snapshot_name(index: int, epoch: int) -> str:
    """File name of the snapshot of remesh ``index`` taken at the end of epoch ``epoch``."""
    return f"rmsh{int(index)}-epoch{int(epoch)}.npz"


def parse_snapshot_name(name: str) -> tuple[int, int] | None:
    """``(index, epoch)`` of a snapshot file name, or None for any other name."""
    m = _SNAPSHOT.match(Path(name).name)
    return (int(m.group(1)), int(m.group(2))) if m else None


def snapshot_files(run_dir: str | Path) -> list[Path]:
    """The snapshot files of a run folder, ordered by (remesh index, epoch)."""
    d = Path(run_dir) / SNAPSHOT_DIR
    if not d.is_dir():
        return []
    named = [(parse_snapshot_name(p.name), p) for p in d.iterdir()]
    return [p for k, p in sorted((k, p) for k, p in named if k is not None)]


def checksum_path(path: str | Path) -> Path:
    """The sidecar holding ``path``'s sha256."""
    p = Path(path)
    return p.with_name(p.name + CHECKSUM_SUFFIX)


def remove(path: str | Path) -> None:
    """Delete a file written by :func:`write_npz` and its sidecar (absent ones are fine)."""
    checksum_path(path).unlink(missing_ok=True)
    Path(path).unlink(missing_ok=True)


def set_aside(path: str | Path) -> Path:
    """Rename a damaged file (and its checksum) to ``NAME.damaged[.N]`` so that nothing overwrites
    it; returns the new path (the old one if it cannot be renamed)."""
    path = Path(path)
    dst = path.with_name(path.name + ".damaged")
    n = 1
    while dst.exists():
        dst = path.with_name(f"{path.name}.damaged.{n}")
        n += 1
    try:
        os.replace(path, dst)
    except OSError:
        return path
    side = checksum_path(path)
    if side.exists():
        try:
            os.replace(side, checksum_path(dst))
        except OSError:
            pass
    return dst


def _npz_value(v: Any) -> np.ndarray:
    if isinstance(v, str):
        return np.array(v)
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().numpy()
    return np.asarray(v)


def write_npz(path: str | Path, arrays: dict[str, Any], *, compressed: bool = True) -> None:
    """Atomically write ``arrays`` (None values skipped; str → 0-d string; tensors → numpy) as an
    ``.npz``, then its checksum sidecar. Raises ``RunError`` on a write failure (full disk, …),
    leaving any previous file in place."""
    path = Path(path)
    out = {k: _npz_value(v) for k, v in arrays.items() if v is not None}
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **out)
    data = buf.getvalue()
    digest = hashlib.sha256(data).hexdigest()
    path.parent.mkdir(parents=True, exist_ok=True)
    checksum_path(path).unlink(missing_ok=True)
    atomic_write_bytes(path, data)
    atomic_write_bytes(checksum_path(path), f"{digest}  {path.name}\n".encode())


def _recorded_digest(path: Path) -> str | None:
    try:
        text = checksum_path(path).read_text()
    except (OSError, UnicodeDecodeError):
        return None
    word = text.split()[0] if text.split() else ""
    return word.lower() if re.fullmatch(r"[0-9a-fA-F]{64}", word) else ""


def _mismatch(path: Path, data: bytes) -> str | None:
    """Why ``data`` does not match ``path``'s recorded sha256, or None (also when none is recorded)."""
    want = _recorded_digest(path)
    if not want:
        return None
    got = hashlib.sha256(data).hexdigest()
    return None if got == want else (f"its sha256 {got[:12]}… differs from {want[:12]}…, recorded when it "
                                     "was written")


def damage(path: str | Path) -> str | None:
    """Why the ``.npz`` at ``path`` is unusable (missing, checksum mismatch, unreadable), or None
    when it is intact."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        return f"cannot read it ({e.strerror or e})"
    bad = _mismatch(p, data)
    if bad:
        return bad
    try:
        _load(io.BytesIO(data))
    except DamagedFile as e:
        return e.reason
    return None


def _load(src: Any) -> dict[str, Any]:
    try:
        with np.load(src, allow_pickle=False) as z:
            d: dict[str, Any] = {}
            for k in z.files:
                a = z[k]
                d[k] = str(a) if a.dtype.kind == "U" and a.ndim == 0 else a
            return d
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise DamagedFile(src if isinstance(src, (str, Path)) else None, f"it is not a readable .npz ({e})") from None


def read_npz(path: str | Path) -> dict[str, Any]:
    """Every array of an ``.npz`` (0-d strings become ``str``), after checking its checksum.
    Raises ``DamagedFile`` (a ``RunError``) naming the file and what is wrong with it."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise DamagedFile(p, f"cannot read it ({e.strerror or e})") from None
    bad = _mismatch(p, data)
    if bad:
        raise DamagedFile(p, bad)
    try:
        return _load(io.BytesIO(data))
    except DamagedFile as e:
        raise DamagedFile(p, e.reason) from None


def tensor_blob(obj: Any) -> np.ndarray:
    """Pack a tensor / dict of tensors (an RNG state) into a uint8 array for an npz."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return np.frombuffer(buf.getvalue(), dtype=np.uint8).copy()


def blob_tensor(arr: np.ndarray) -> Any:
    """Inverse of :func:`tensor_blob`."""
    return torch.load(io.BytesIO(np.asarray(arr, dtype=np.uint8).tobytes()), weights_only=True)

