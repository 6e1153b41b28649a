"""Small private mesh operators for preprocessing (numpy/scipy only)."""

from __future__ import annotations

import numpy as np

from radmesh.errors import MeshError
from radmesh.selection import _faces_array, _to_numpy


def as_vertices(V) -> np.ndarray:
    """(V,3) float64 copy-free view of numpy input or a detached copy of a tensor."""
    V = _to_numpy(V)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"vertices must have shape (V, 3), got {V.shape}")
    V = V.astype(np.float64, copy=False)
    if not np.all(np.isfinite(V)):
        bad = np.flatnonzero(~np.isfinite(V).all(axis=1))[:8]
        raise MeshError(f"vertices contain NaN/inf (e.g. vertices {bad.tolist()})")
    return V


def as_faces(F, n_vertices: int) -> np.ndarray:
    """(F,3) int64 faces, checked against the vertex count."""
    try:
        F = _faces_array(F)
    except ValueError as e:
        raise MeshError(str(e)) from None
    if F.size and (F.min() < 0 or F.max() >= n_vertices):
        raise MeshError(f"faces index vertices outside [0, {n_vertices - 1}]")
    return F


def as_selection(selection, n_vertices: int) -> np.ndarray:
    """(V,) bool mask; None means every vertex."""
    from radmesh.selection import _check_mask

    if selection is None:
        return np.ones(n_vertices, dtype=bool)
    return _check_mask(selection, n_vertices)


def area_weighted_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit area-weighted vertex normals (V,3) float64: the normalized sum of the incident faces'
    cross products (pytorch3d's ``verts_normals``). Vertices with a zero sum get a zero normal."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)


def mean_edge_length(V, F) -> float:
    """Mean length of the unique undirected edges (``igl.avg_edge_length``)."""
    from radmesh.selection import _unique_edges

    V = as_vertices(V)
    F = as_faces(F, V.shape[0])
    e = _unique_edges(F)
    if e.shape[0] == 0:
        raise MeshError("mesh has no edges; cannot compute a mean edge length")
    return float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())
