"""Find degenerate triangles."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from radmesh.mesh._arrays import as_faces, as_vertices

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def degenerate_faces(V: ArrayLike, F: ArrayLike, *, rel_tol: float = 1e-12) -> np.ndarray:
    """Indices of degenerate triangles: a repeated vertex index, or an area below
    ``rel_tol · d²`` where d is the bounding-box diagonal.

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor
    rel_tol : float
        Area tolerance relative to the squared bounding-box diagonal.

    Returns
    -------
    (k,) int64 array of face indices.

    Example
    -------
    >>> V = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]])
    >>> degenerate_faces(V, np.array([[0, 1, 2], [0, 1, 3], [0, 0, 2]])).tolist()
    [1, 2]
    """
    V = as_vertices(V)
    F = as_faces(F, len(V))
    if len(F) == 0:
        return np.zeros(0, dtype=np.int64)
    d2 = float(((V.max(0) - V.min(0)) ** 2).sum()) if len(V) else 0.0
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    area = 0.5 * np.linalg.norm(c, axis=1)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    return np.flatnonzero(repeated | (area <= rel_tol * d2)).astype(np.int64)
