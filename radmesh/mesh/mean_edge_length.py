"""Mean length of the unique edges."""

from __future__ import annotations

from typing import Any

import numpy as np

from radmesh.errors import MeshError
from radmesh.mesh._arrays import as_faces, as_vertices
from radmesh.mesh.edges import edges


def mean_edge_length(V: Any, F: Any) -> float:
    """Mean length over the unique undirected edges (each edge counted once).

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    float

    Raises
    ------
    MeshError
        If the mesh has no edges (no faces): there is no length to average.

    Example
    -------
    >>> round(mean_edge_length(np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])), 12)
    1.138071187458
    """
    V = as_vertices(V)
    E = edges(as_faces(F, len(V)))
    if len(E) == 0:
        raise MeshError("the mesh has no edges (no faces); cannot compute a mean edge length")
    return float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
