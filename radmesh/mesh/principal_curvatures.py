"""Discrete principal curvatures from the mean-curvature normal and the angle defect."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from radmesh.mesh._arrays import as_faces, as_vertices
from radmesh.mesh.cot_laplacian import cot_laplacian
from radmesh.mesh.edges import edges
from radmesh.mesh.vertex_normals import vertex_normals
from radmesh.mesh.voronoi_areas import voronoi_areas

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def principal_curvatures(V: ArrayLike, F: ArrayLike) -> np.ndarray:
    """Per-vertex principal curvatures κ₁ >= κ₂ (Meyer et al. 2003 discrete operators).

    The mean curvature is H = −½·nᵢ·(M⁻¹LV)ᵢ (L the cotangent Laplacian, M the mixed Voronoi areas,
    nᵢ the area-weighted vertex normal, so a sphere of radius r has H = 1/r with outward faces); the
    Gaussian curvature is K = (2π − Σ corner angles)/Mᵢ; then κ₁,₂ = H ± √max(H² − K, 0). The
    estimates are not defined on a boundary, so a boundary vertex gets the mean of its interior
    neighbours (0 if it has none); vertices in no face get 0.

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    (n,2) float64 numpy array: column 0 is κ₁ (the larger), column 1 κ₂. The largest absolute
    curvature, which sets an adaptive remesher's edge length, is ``np.abs(k).max(1)``.

    Example
    -------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(4, radius=2.0)
    >>> k = principal_curvatures(s.vertices, s.faces)
    >>> bool(np.allclose(k, 0.5, atol=0.01))
    True
    """
    V = as_vertices(V)
    F = as_faces(F, len(V))
    n = len(V)
    k = np.zeros((n, 2))
    if len(F) == 0:
        return k
    area = voronoi_areas(V, F)
    LV = cot_laplacian(V, F) @ V                               # ≈ −2H·n·A at interior vertices
    unit = vertex_normals(V, F)
    # corner angles
    P = V[F]                                                    # (m,3,3)
    ang = np.empty((len(F), 3))
    for j in range(3):
        a = P[:, (j + 1) % 3] - P[:, j]
        b = P[:, (j + 2) % 3] - P[:, j]
        ang[:, j] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1))
    angle_sum = np.bincount(F.reshape(-1), weights=ang.reshape(-1), minlength=n)

    E, count = edges(F, return_face_count=True)
    boundary = np.zeros(n, dtype=bool)
    boundary[E[count == 1].reshape(-1)] = True                 # endpoints of one-face edges
    referenced = np.zeros(n, dtype=bool)
    referenced[F.reshape(-1)] = True
    ok = referenced & ~boundary & (area > 0)

    safe = np.where(area > 0, area, 1.0)
    H = -0.5 * (LV * unit).sum(1) / safe
    K = (2.0 * np.pi - angle_sum) / safe
    root = np.sqrt(np.maximum(H * H - K, 0.0))
    k[ok, 0] = (H + root)[ok]
    k[ok, 1] = (H - root)[ok]

    fill = referenced & ~ok
    if fill.any():
        u = np.concatenate([E[:, 0], E[:, 1]])
        w = np.concatenate([E[:, 1], E[:, 0]])
        A = sp.csr_matrix((np.ones(len(u)), (u, w)), shape=(n, n))   # one entry per neighbour
        src = ok.astype(np.float64)
        cnt = A @ src
        tot = A @ (k * src[:, None])
        has = fill & (cnt > 0)
        k[has] = tot[has] / cnt[has, None]
    return k
