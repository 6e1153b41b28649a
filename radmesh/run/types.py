"""Plain data that a run hands to its readers (CLI, session, viewer, evaluation).

A ``Snapshot`` is one remesh event of a run: the new base mesh right after the remesh (index 0 is
the initial remesh, before any epoch). It is stored as ``snapshots/rmsh{index}-epoch{epoch}.npz``
(``radmesh.run.schema.snapshot_name``) with the keys of ``radmesh.run.state``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class EpochInfo:
    """What one ``Run.step()`` did.

    ``losses`` holds the per-term losses of the epoch (e.g. ``{"stage1": .., "stage2": ..}`` or
    ``{"l1": .., "silhouette": ..}``); ``loss`` is their weighted total.
    """

    epoch: int
    loss: float
    losses: dict[str, float]
    faces: int
    vertices: int
    seconds: float
    remeshed: bool
    remesh_index: int | None = None
    nan_grads: int = 0
    lr: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class Snapshot:
    """One remesh snapshot.

    Shapes: ``vertices (V,3) float64``, ``faces (F,3) int64``, ``selection (V,) bool``,
    ``face_origin (F,) int64`` (index into the run's original faces, -1 for remesh-made faces),
    ``original_xyz (V,3) float64`` (each vertex's point on the original, pre-inflation surface).
    """

    index: int
    epoch: int
    vertices: np.ndarray
    faces: np.ndarray
    selection: np.ndarray
    face_origin: np.ndarray
    original_xyz: np.ndarray
    path: Path | None = None
    layers: dict[str, np.ndarray] = field(default_factory=dict)  # see radmesh.run.layers

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def name(self) -> str:
        from radmesh.run.schema import snapshot_name

        return snapshot_name(self.index, self.epoch).removesuffix(".npz")


#: Keys of a mesh state (a snapshot, or a session's latest result) → the names that session
#: ``result.npz`` files used before they shared the snapshot keys; read as aliases.
_OLD_RESULT_KEYS = {"deformed_verts": "vertices", "deformed_faces": "faces", "deformed_vsel": "selection",
                    "new2old_fi": "face_origin", "original_geometry_xyz_for_current_triangles": "original_xyz",
                    "radmesh_epoch": "epoch"}


def mesh_state_arrays(vertices: np.ndarray, faces: np.ndarray, selection: np.ndarray, face_origin: np.ndarray,
                      original_xyz: np.ndarray | None, epoch: int,
                      layers: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The ``.npz`` arrays of one mesh state under the snapshot keys (what :func:`load_snapshot`
    reads): ``vertices (V,3)``, ``faces (F,3)``, ``selection (V,)``, ``face_origin (F,)``,
    ``original_xyz (V,3)`` or None, ``epoch``, and ``layer_<name>`` arrays."""
    d = {"deformed_verts": np.asarray(vertices, np.float64), "deformed_faces": np.asarray(faces, np.int64),
         "deformed_vsel": np.asarray(selection, bool), "new2old_fi": np.asarray(face_origin, np.int64),
         "radmesh_epoch": np.int64(epoch)}
    if original_xyz is not None:
        d["original_geometry_xyz_for_current_triangles"] = np.asarray(original_xyz, np.float64)
    d.update({f"layer_{k}": v for k, v in (layers or {}).items()})
    return d


def load_snapshot(path: str | Path) -> Snapshot:
    """Read a snapshot ``.npz`` written by a run (or any file with the official drmsh keys, or a
    session ``result.npz``, also in its older key names).

    The index and epoch come from the ``radmesh_*`` keys, else from the file name. Raises
    ``DamagedFile`` when the file fails its checksum or does not read, ``RunError`` when it lacks
    the drmsh keys."""
    from radmesh.errors import RunError
    from radmesh.run.schema import parse_snapshot_name, read_npz

    path = Path(path)
    z = read_npz(path)
    for key, old in _OLD_RESULT_KEYS.items():
        if key not in z and old in z:
            z[key] = z[old]
    named = parse_snapshot_name(path.name) or (-1, 0)
    try:
        V = np.asarray(z["deformed_verts"], dtype=np.float64)
        F = np.asarray(z["deformed_faces"], dtype=np.int64)
    except KeyError as e:
        raise RunError(f"cannot read snapshot {path}: it has no {e} array") from None
    sel = np.asarray(z["deformed_vsel"], dtype=bool) if "deformed_vsel" in z else np.ones(len(V), bool)
    fo = np.asarray(z["new2old_fi"], dtype=np.int64) if "new2old_fi" in z else np.full(len(F), -1)
    key = "original_geometry_xyz_for_current_triangles"
    oxyz = np.asarray(z[key], dtype=np.float64) if key in z else V.copy()
    index = int(z["radmesh_remesh_index"]) if "radmesh_remesh_index" in z else named[0]
    epoch = int(z["radmesh_epoch"]) if "radmesh_epoch" in z else named[1]
    layers = {k[len("layer_"):]: np.asarray(z[k]) for k in z if k.startswith("layer_")}
    return Snapshot(index, epoch, V, F, sel, fo, oxyz, path, layers)
