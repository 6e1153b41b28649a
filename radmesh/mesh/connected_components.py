"""Vertex connected components of a triangle mesh."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as _cc

from radmesh.mesh._arrays import as_faces

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def connected_components(F: ArrayLike, n_vertices: int | None = None) -> tuple[int, np.ndarray]:
    """Connected components of the vertex graph (two vertices are connected if they share a face).
    Vertices referenced by no face form singleton components. Labels are numbered in order of
    each component's lowest vertex index, so vertex 0 is always in component 0.

    Parameters
    ----------
    F : (m,3) int array or tensor
    n_vertices : int, optional
        Number of vertices (default ``F.max()+1``).

    Returns
    -------
    (n_components, labels) with labels a (n,) int64 array.

    Example
    -------
    >>> connected_components(np.array([[0, 1, 2], [3, 4, 5]]), 7)
    (3, array([0, 0, 0, 1, 1, 1, 2]))
    """
    F = as_faces(F)
    n = int(F.max()) + 1 if n_vertices is None else int(n_vertices)
    if n == 0:
        return 0, np.zeros(0, dtype=np.int64)
    as_faces(F, n)
    r = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    c = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    A = sp.coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n, n)).tocsr()
    k, labels = _cc(A, directed=False)
    # renumber by first occurrence (lowest vertex index)
    _, first = np.unique(labels, return_index=True)
    order = np.argsort(first)
    remap = np.empty(k, dtype=np.int64)
    remap[order] = np.arange(k)
    return int(k), remap[labels].astype(np.int64)
