"""Discrete principal curvatures from the mean-curvature normal and the angle defect."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from radmesh.mesh._arrays import as_faces, as_vertices
from radmesh.mesh.cot_laplacian import cot_laplacian
from radmesh.mesh.voronoi_areas import voronoi_areas


def principal_curvatures(V, F) -> np.ndarray:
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
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    nrm = np.zeros((n, 3))
    cr = np.cross(e1, e2)
    for j in range(3):
        np.add.at(nrm, F[:, j], cr)
    # corner angles
    P = V[F]                                                    # (m,3,3)
    ang = np.empty((len(F), 3))
    for j in range(3):
        a = P[:, (j + 1) % 3] - P[:, j]
        b = P[:, (j + 2) % 3] - P[:, j]
        ang[:, j] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1))
    angle_sum = np.bincount(F.reshape(-1), weights=ang.reshape(-1), minlength=n)

    # boundary vertices: endpoints of edges used by exactly one face
    ea = F[:, [0, 1, 2]].reshape(-1)
    eb = F[:, [1, 2, 0]].reshape(-1)
    key = np.minimum(ea, eb) * n + np.maximum(ea, eb)
    ukey, count = np.unique(key, return_counts=True)
    bkey = ukey[count == 1]
    boundary = np.zeros(n, dtype=bool)
    boundary[bkey // n] = True
    boundary[bkey % n] = True
    referenced = np.zeros(n, dtype=bool)
    referenced[F.reshape(-1)] = True
    ok = referenced & ~boundary & (area > 0)

    nn = np.linalg.norm(nrm, axis=1)
    unit = np.divide(nrm, nn[:, None], out=np.zeros_like(nrm), where=nn[:, None] > 0)
    safe = np.where(area > 0, area, 1.0)
    H = -0.5 * (LV * unit).sum(1) / safe
    K = (2.0 * np.pi - angle_sum) / safe
    root = np.sqrt(np.maximum(H * H - K, 0.0))
    k[ok, 0] = (H + root)[ok]
    k[ok, 1] = (H - root)[ok]

    fill = referenced & ~ok
    if fill.any():
        u = np.concatenate([ea, eb])
        w = np.concatenate([eb, ea])
        A = sp.csr_matrix((np.ones(len(u)), (u, w)), shape=(n, n))
        A.data[:] = 1.0                                         # each neighbour once
        src = ok.astype(np.float64)
        cnt = A @ src
        tot = A @ (k * src[:, None])
        has = fill & (cnt > 0)
        k[has] = tot[has] / cnt[has, None]
    return k
