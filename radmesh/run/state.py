"""Serialising a run's state into snapshot / checkpoint ``.npz`` files and back.

Snapshot keys are a superset of the official drmsh format (research note §1.4)::

    deform_by_csd_cfg, dataset_cfg                      0-d str (JSON)
    deformed_verts (V,3) f64, deformed_faces (F,3) i64  the base mesh right after the remesh
    original_verts (V0,3), original_faces (F0,3)        the normalized input, before inflation
    new2old_fi (F,) i64                                 face origin in original_faces, -1 if new
    original_vsel (V0,), deformed_vsel (V,) bool
    original_geometry_xyz_for_current_triangles (V,3)

plus ``radmesh_*`` keys holding what a resume needs: the remesh index and epoch, the normalization,
the Adam moments and step, the run's and the guidance's RNG states, and the epoch history.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from radmesh.atomic import atomic_savez
from radmesh.errors import RunError
from radmesh.run.types import EpochInfo


def tensor_blob(obj: Any) -> np.ndarray:
    """Pack a tensor / dict of tensors (an RNG state) into a uint8 array for an npz."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return np.frombuffer(buf.getvalue(), dtype=np.uint8).copy()


def blob_tensor(arr: np.ndarray) -> Any:
    """Inverse of :func:`tensor_blob`."""
    return torch.load(io.BytesIO(np.asarray(arr, dtype=np.uint8).tobytes()), weights_only=True)


def history_json(history: list[EpochInfo]) -> str:
    return json.dumps([asdict(h) for h in history])


def history_from_json(text: str) -> list[EpochInfo]:
    return [EpochInfo(**d) for d in json.loads(text)]


def write_state(path: Path, arrays: dict[str, Any]) -> None:
    """Write a state dict atomically; str values become 0-d string arrays."""
    out: dict[str, np.ndarray] = {}
    for k, v in arrays.items():
        if v is None:
            continue
        if isinstance(v, str):
            out[k] = np.array(v)
        elif isinstance(v, torch.Tensor):
            out[k] = v.detach().cpu().numpy()
        else:
            out[k] = np.asarray(v)
    atomic_savez(path, **out)


def read_state(path: Path) -> dict[str, Any]:
    """Read a snapshot or checkpoint into a plain dict (0-d strings become ``str``)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d: dict[str, Any] = {}
            for k in z.files:
                a = z[k]
                d[k] = str(a) if a.dtype.kind == "U" and a.ndim == 0 else a
            return d
    except (OSError, ValueError, KeyError) as e:
        raise RunError(f"cannot read run state {path}: {e}. The file is damaged; delete it to resume "
                       "from the previous snapshot.") from None


def snapshot_files(run_dir: Path) -> list[Path]:
    """The run's snapshot files, ordered by remesh index."""
    files = list((Path(run_dir) / "snapshots").glob("rmsh*-epoch*.npz"))

    def key(p: Path) -> tuple[int, int]:
        stem = p.stem  # rmsh{K}-epoch{N}
        k, _, n = stem[4:].partition("-epoch")
        try:
            return int(k), int(n)
        except ValueError:
            return (-1, -1)

    return sorted((p for p in files if key(p) != (-1, -1)), key=key)
