"""Mixed Voronoi vertex areas (the diagonal of libigl's Voronoi mass matrix)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import igl
import numpy as np

from radmesh.mesh._arrays import as_faces, as_vertices

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def voronoi_areas(V: ArrayLike, F: ArrayLike) -> np.ndarray:
    """Mixed Voronoi area of every vertex (Meyer et al.: Voronoi cells for non-obtuse triangles,
    area/2 or area/4 splits for obtuse ones), the diagonal of ``igl.massmatrix(V, F, VORONOI)``.
    They sum to the total surface area. A vertex that no face uses has area 0 (libigl's matrix stops
    at the last vertex a face uses; the result is padded to one entry per vertex).

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    (n,) float64 numpy array.

    Example
    -------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(2)
    >>> bool(np.isclose(voronoi_areas(s.vertices, s.faces).sum(), s.area))
    True
    """
    V = as_vertices(V)
    F = as_faces(F, len(V))
    out = np.zeros(len(V), dtype=np.float64)
    if len(F) == 0:
        return out
    d = np.asarray(igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal(), dtype=np.float64)
    out[:len(d)] = d
    return out
