"""Area-weighted unit vertex normals."""

from __future__ import annotations

import numpy as np
import torch

from radmesh.mesh._arrays import as_faces, as_vertices, is_tensor


def vertex_normals(V, F):
    """Area-weighted unit vertex normals: the normalised sum of the (unnormalised) cross products
    of the incident triangles, i.e. each face contributes its unit normal times twice its area.
    Vertices that touch no face (or only degenerate ones) get a zero normal.

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    (n,3) float64 numpy array, or a tensor like V (differentiable).

    Example
    -------
    >>> V = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> vertex_normals(V, np.array([[0, 1, 2]]))[0]
    array([0., 0., 1.])
    """
    if is_tensor(V):
        Ft = torch.as_tensor(F, device=V.device).long()
        c = torch.cross(V[Ft[:, 1]] - V[Ft[:, 0]], V[Ft[:, 2]] - V[Ft[:, 0]], dim=1)
        N = torch.zeros_like(V)
        for k in range(3):
            N = N.index_add(0, Ft[:, k], c)
        n = torch.linalg.norm(N, dim=1, keepdim=True)
        return N / torch.where(n > 0, n, torch.ones_like(n))
    V = as_vertices(V)
    F = as_faces(F, len(V))
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.stack([np.bincount(F.reshape(-1), weights=np.repeat(c[:, d], 3), minlength=len(V))
                  for d in range(3)], axis=1)
    n = np.linalg.norm(N, axis=1, keepdims=True)
    return N / np.where(n > 0, n, 1.0)
