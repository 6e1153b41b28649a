"""A run between two epochs (``RunState``), and its snapshot / checkpoint ``.npz`` keys.

Every ``Run`` is entered from a ``RunState``: a fresh run from the preprocessed input, a resumed
run from a file, and an interrupted epoch from the state before it. A state is only ever taken
between epochs, so a checkpoint never holds half an epoch.

Snapshot keys are a superset of the official drmsh format (docs/architecture.md, "On disk")::

    deform_by_csd_cfg, dataset_cfg                      0-d str (JSON)
    deformed_verts (V,3) f64, deformed_faces (F,3) i64  the base mesh right after the remesh
    original_verts (V0,3), original_faces (F0,3)        the normalized input, before inflation
    new2old_fi (F,) i64                                 face origin in original_faces, -1 if new
    original_vsel (V0,), deformed_vsel (V,) bool
    original_geometry_xyz_for_current_triangles (V,3)

plus ``radmesh_*`` keys holding what a resume needs: the schema version, the remesh index and
epoch, the normalization, the Adam moments and step, the run's and the guidance's RNG states, and
the epoch history, and ``radmesh_user_verts (V0,3) f64`` (the input in the user's units exactly as
loaded, when the run was started from them); a checkpoint adds ``radmesh_q`` and
``radmesh_current``; ``layer_*`` are the
attribute layers of a snapshot (``radmesh.run.layers``). File names, checksums and the reader are
in ``radmesh.run.schema``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from radmesh.run.schema import SCHEMA_VERSION, blob_tensor, read_npz, tensor_blob, write_npz
from radmesh.run.types import EpochInfo, Snapshot, mesh_state_arrays

__all__ = ["RunState", "state_arrays", "state_from_arrays", "read_state", "write_state",
           "history_json", "history_from_json"]


@dataclass
class RunState:
    """Everything a run is between two epochs, in the run's normalized frame.

    Shapes: ``original_vertices (V0,3) float64``, ``original_faces (F0,3) int64``,
    ``original_selection (V0,) bool``; the base mesh ``vertices (V,3) float64``, ``faces (F,3)
    int64``, ``selection (V,) bool``, ``face_origin (F,) int64`` (index into the original faces,
    -1 for remesh-made faces), ``original_xyz (V,3) float64``; ``exp_avg``/``exp_avg_sq`` the
    Adam moments ``(V,6)`` (None: zeros); ``q (V,6)`` and ``current (V,3)`` mid-interval (None: q at
    rest and current = vertices, as right after a remesh); ``rng`` the run's torch generator state
    (None: seeded from ``config.seed``); ``guidance_rng`` the guidance's (None: leave it as is).
    ``snapshots`` are the in-memory snapshots up to ``epoch`` (not written with the state).
    ``user_vertices (V0,3) float64`` is the input in the user's units exactly as loaded (None when
    unknown: a run started in the normalized frame, or a file written before it was recorded);
    exports write these numbers for the unselected vertices instead of a unit conversion.
    """

    config: Any
    normalization: Any
    source_path: str | None
    original_vertices: np.ndarray
    original_faces: np.ndarray
    original_selection: np.ndarray
    avglen: float
    avglen_post_init: float
    inflation: float
    selection_volume: float | None
    vertices: np.ndarray
    faces: np.ndarray
    selection: np.ndarray
    face_origin: np.ndarray
    original_xyz: np.ndarray
    epoch: int = 0
    remesh_count: int = 0
    history: list[EpochInfo] = field(default_factory=list)
    exp_avg: Any = None
    exp_avg_sq: Any = None
    adam_step: int = 0
    rng: torch.Tensor | None = None
    guidance_rng: Any = None
    q: Any = None
    current: np.ndarray | None = None
    nan_grad_total: int = 0
    seconds: float = 0.0
    preprocess_seconds: float = 0.0
    last_target_length: float | None = None
    snapshots: list[Snapshot] = field(default_factory=list)
    user_vertices: np.ndarray | None = None


def history_json(history: list[EpochInfo]) -> str:
    return json.dumps([asdict(h) for h in history])


def history_from_json(text: str) -> list[EpochInfo]:
    return [EpochInfo(**d) for d in json.loads(text)]


def state_arrays(s: RunState, *, layers: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """The ``.npz`` arrays of a state (``radmesh_q``/``radmesh_current`` only when set)."""
    d: dict[str, Any] = {
        "deform_by_csd_cfg": s.config.to_json(),
        "dataset_cfg": json.dumps({"mesh": s.source_path, "local": not bool(np.all(s.original_selection))}),
        **mesh_state_arrays(s.vertices, s.faces, s.selection, s.face_origin, s.original_xyz, s.epoch, layers),
        "original_verts": s.original_vertices,
        "original_faces": s.original_faces,
        "original_vsel": s.original_selection,
        "radmesh_schema": np.int64(SCHEMA_VERSION),
        "radmesh_remesh_index": np.int64(s.remesh_count),
        "radmesh_normalization": json.dumps(s.normalization.to_dict()),
        "radmesh_exp_avg": s.exp_avg,
        "radmesh_exp_avg_sq": s.exp_avg_sq,
        "radmesh_adam_step": np.int64(s.adam_step),
        "radmesh_rng": None if s.rng is None else tensor_blob(s.rng),
        "radmesh_history": history_json(s.history),
        "radmesh_avglen": np.float64(s.avglen),
        "radmesh_avglen_post_init": np.float64(s.avglen_post_init),
        "radmesh_misc": json.dumps({"inflation": s.inflation, "selection_volume": s.selection_volume,
                                    "nan_grad_total": s.nan_grad_total, "seconds": s.seconds,
                                    "preprocess_seconds": s.preprocess_seconds,
                                    "source_path": s.source_path, "target_length": s.last_target_length}),
        "radmesh_guidance_rng": None if s.guidance_rng is None else tensor_blob(s.guidance_rng),
        "radmesh_q": s.q,
        "radmesh_current": s.current,
        "radmesh_user_verts": s.user_vertices,
    }
    return d


def state_from_arrays(d: dict[str, Any]) -> RunState:
    """Inverse of :func:`state_arrays` (files without ``radmesh_schema`` are version 0: the same
    keys, without ``target_length``)."""
    from radmesh.config import RunConfig
    from radmesh.mesh import Normalization

    misc = json.loads(d["radmesh_misc"])
    epoch = int(d["radmesh_epoch"])
    return RunState(
        config=RunConfig.from_dict(json.loads(d["deform_by_csd_cfg"])),
        normalization=Normalization.from_dict(json.loads(d["radmesh_normalization"])),
        source_path=misc.get("source_path"),
        original_vertices=np.asarray(d["original_verts"], dtype=np.float64),
        original_faces=np.asarray(d["original_faces"], dtype=np.int64),
        original_selection=np.asarray(d["original_vsel"], dtype=bool),
        avglen=float(d["radmesh_avglen"]),
        avglen_post_init=float(d["radmesh_avglen_post_init"]),
        inflation=float(misc["inflation"]),
        selection_volume=misc["selection_volume"],
        vertices=np.asarray(d["deformed_verts"], dtype=np.float64),
        faces=np.asarray(d["deformed_faces"], dtype=np.int64),
        selection=np.asarray(d["deformed_vsel"], dtype=bool),
        face_origin=np.asarray(d["new2old_fi"], dtype=np.int64),
        original_xyz=np.asarray(d["original_geometry_xyz_for_current_triangles"], dtype=np.float64),
        epoch=epoch,
        remesh_count=int(d["radmesh_remesh_index"]),
        history=history_from_json(d["radmesh_history"])[:epoch],
        exp_avg=torch.as_tensor(d["radmesh_exp_avg"]),
        exp_avg_sq=torch.as_tensor(d["radmesh_exp_avg_sq"]),
        adam_step=int(d["radmesh_adam_step"]),
        rng=blob_tensor(d["radmesh_rng"]),
        guidance_rng=blob_tensor(d["radmesh_guidance_rng"]) if "radmesh_guidance_rng" in d else None,
        q=torch.as_tensor(d["radmesh_q"]) if "radmesh_q" in d else None,
        current=np.asarray(d["radmesh_current"], dtype=np.float64) if "radmesh_current" in d else None,
        nan_grad_total=int(misc["nan_grad_total"]),
        seconds=float(misc["seconds"]),
        preprocess_seconds=float(misc["preprocess_seconds"]),
        last_target_length=misc.get("target_length"),
        user_vertices=(np.asarray(d["radmesh_user_verts"], dtype=np.float64)
                       if "radmesh_user_verts" in d else None),
    )


def write_state(path: Path, arrays: dict[str, Any]) -> None:
    """Write state arrays (see :func:`state_arrays`) atomically, with their checksum."""
    write_npz(path, arrays)


def read_state(path: Path) -> RunState:
    """Read a snapshot or checkpoint. Raises ``DamagedFile`` for a damaged file and ``RunError``
    for one that is not a run state."""
    from radmesh.errors import RunError

    d = read_npz(path)
    try:
        return state_from_arrays(d)
    except (KeyError, ValueError, TypeError) as e:
        raise RunError(f"{path} is not a RADmesh run state (missing or bad field {e})") from None
