"""Unit triangle normals."""

from __future__ import annotations

import numpy as np
import torch

from radmesh.mesh._arrays import as_faces, as_vertices, is_tensor


def face_normals(V, F):
    """Unit normal of every triangle, oriented by the right-hand rule on (F[:,0], F[:,1], F[:,2]).
    Degenerate (zero-area) triangles get a zero normal.

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    (m,3) float64 numpy array, or a tensor like V.

    Example
    -------
    >>> face_normals(np.eye(3), np.array([[0, 1, 2]]))  # doctest: +SKIP
    array([[0.57735027, 0.57735027, 0.57735027]])
    """
    if is_tensor(V):
        Ft = torch.as_tensor(F, device=V.device).long()
        c = torch.cross(V[Ft[:, 1]] - V[Ft[:, 0]], V[Ft[:, 2]] - V[Ft[:, 0]], dim=1)
        n = torch.linalg.norm(c, dim=1, keepdim=True)
        return c / torch.where(n > 0, n, torch.ones_like(n))
    V = as_vertices(V)
    F = as_faces(F, len(V))
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n = np.linalg.norm(c, axis=1, keepdims=True)
    return c / np.where(n > 0, n, 1.0)
