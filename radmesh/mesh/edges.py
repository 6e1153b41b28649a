"""Unique undirected edges of a triangle mesh."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from radmesh.mesh._arrays import as_faces

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def edges(F: ArrayLike, *, return_face_count: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges, each as (i, j) with i < j, sorted lexicographically.

    Parameters
    ----------
    F : (m,3) int array or tensor
    return_face_count : bool
        Also return how many faces use each edge (1 = boundary, 2 = interior, >2 = non-manifold).

    Returns
    -------
    E : (k,2) int64 array; and, if requested, counts (k,) int64.

    Example
    -------
    >>> edges(np.array([[0, 1, 2], [2, 1, 3]])).tolist()
    [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    """
    F = as_faces(F)
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=0)
    he.sort(axis=1)
    n = int(F.max()) + 1 if F.size else 1
    ukey, counts = np.unique(he[:, 0] * n + he[:, 1], return_counts=True)
    E = np.stack([ukey // n, ukey % n], axis=1).astype(np.int64).reshape(-1, 2)
    if return_face_count:
        return E, counts.astype(np.int64)
    return E
