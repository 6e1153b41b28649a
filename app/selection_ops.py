"""Geodesic growth of a vertex selection (the viewer's "grow by geodesic radius").

Selection files and ring growth are :mod:`radmesh.selection`'s (``load_selection``,
``save_selection``, ``grow_selection``): the viewer and ``radmesh run --select`` read a file alike.
Masks are (V,) bool arrays, True = deformable.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra


def edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Symmetric sparse matrix of the mesh's edge lengths.

    Parameters
    ----------
    V : (N,3) float vertices. F : (K,3) int faces.

    Returns
    -------
    (N,N) float64 CSR matrix; entry (i,j) is the length of edge ij (0 where there is no edge).

    Example
    -------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0]], float)
    >>> edge_graph(V, np.array([[0, 1, 2]]))[0, 2]
    np.float64(2.0)
    """
    F = np.asarray(F, dtype=np.int64)
    V = np.asarray(V, dtype=np.float64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    n = len(V)
    G = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                 np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n))
    return G.tocsr()


def grow_geodesic(V: np.ndarray, F: np.ndarray, seeds: np.ndarray, radius: float) -> np.ndarray:
    """Vertices whose edge-path (Dijkstra) distance to the nearest seed is at most ``radius``.

    Parameters
    ----------
    V : (N,3) float vertices. F : (K,3) int faces. seeds : (N,) bool mask.
    radius : distance in the units of ``V``.

    Returns
    -------
    (N,) bool mask (a superset of ``seeds``).

    Example
    -------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0]], float)
    >>> grow_geodesic(V, np.array([[0, 1, 2]]), np.array([True, False, False]), 1.5).tolist()
    [True, True, False]
    """
    mask = np.asarray(seeds, dtype=bool)
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return mask.copy()
    d = dijkstra(edge_graph(V, F), directed=False, indices=idx, limit=float(radius) * 1.0000001,
                 min_only=True)
    return np.isfinite(d) & (d <= radius)
