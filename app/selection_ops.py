"""Selection editing on a triangle mesh: ring and geodesic growth, invert, .npy IO.

Masks are (V,) bool arrays, True = deformable.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from radmesh.errors import SelectionError


def edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """(N,N) symmetric sparse matrix of edge lengths of the mesh (V (N,3), F (K,3))."""
    F = np.asarray(F, dtype=np.int64)
    V = np.asarray(V, dtype=np.float64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    n = len(V)
    G = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                 np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n))
    return G.tocsr()


def grow_rings(F: np.ndarray, n_vertices: int, seeds: np.ndarray, rings: int) -> np.ndarray:
    """Vertices within ``rings`` edge hops of ``seeds`` (an index array or a bool mask).

    Example:
        >>> F = np.array([[0, 1, 2], [1, 3, 2], [3, 4, 2]])
        >>> grow_rings(F, 5, np.array([0]), 1).nonzero()[0].tolist()
        [0, 1, 2]
    """
    F = np.asarray(F, dtype=np.int64)
    mask = _as_mask(seeds, n_vertices)
    if rings <= 0:
        return mask
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e) * 2), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(n_vertices, n_vertices)).tocsr()
    for _ in range(int(rings)):
        mask = mask | (A @ mask.astype(np.float64) > 0)
    return mask


def grow_geodesic(V: np.ndarray, F: np.ndarray, seeds: np.ndarray, radius: float) -> np.ndarray:
    """Vertices whose edge-path (Dijkstra) distance to the nearest seed is <= ``radius``."""
    mask = _as_mask(seeds, len(V))
    idx = np.nonzero(mask)[0]
    if len(idx) == 0:
        return mask
    d = dijkstra(edge_graph(V, F), directed=False, indices=idx, limit=float(radius) * 1.0000001,
                 min_only=True)
    return np.isfinite(d) & (d <= radius)


def save_selection(path: str | Path, mask: np.ndarray) -> None:
    """Write a (V,) bool mask as ``.npy`` (atomically)."""
    import os
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npy.tmp")
    with os.fdopen(fd, "wb") as f:
        np.save(f, np.asarray(mask, dtype=bool))
    os.replace(tmp, path)


def load_selection(path: str | Path, n_vertices: int) -> np.ndarray:
    """Read a selection ``.npy``: a (V,) bool mask, or an int array of vertex indices.

    Raises:
        SelectionError: unreadable file, wrong length, or indices out of range.
    """
    try:
        a = np.load(Path(path), allow_pickle=False)
    except (OSError, ValueError) as e:
        raise SelectionError(f"cannot read selection {path}: {e}") from None
    if a.dtype == bool:
        if a.shape != (n_vertices,):
            raise SelectionError(f"selection {path} has shape {a.shape}, but the mesh has "
                                 f"{n_vertices} vertices; select again on this mesh")
        return a.copy()
    if np.issubdtype(a.dtype, np.integer) and a.ndim == 1:
        if len(a) and (a.min() < 0 or a.max() >= n_vertices):
            raise SelectionError(f"selection {path} has vertex indices outside [0, {n_vertices})")
        m = np.zeros(n_vertices, dtype=bool)
        m[a] = True
        return m
    raise SelectionError(f"selection {path} must be a bool mask or an int index array, got "
                         f"dtype {a.dtype} shape {a.shape}")


def _as_mask(seeds: np.ndarray, n: int) -> np.ndarray:
    s = np.asarray(seeds)
    if s.dtype == bool:
        return s.copy()
    m = np.zeros(n, dtype=bool)
    m[s.astype(np.int64)] = True
    return m
