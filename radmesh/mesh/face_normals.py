"""Unit triangle normals."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from radmesh.mesh._arrays import as_faces, as_vertices, is_tensor, unit_rows


def face_normals(V: Any, F: Any, *, fallback: Sequence[float] = (0.0, 0.0, 0.0),
                 eps: float = 0.0) -> Any:
    """Unit normal of every triangle, oriented by the right-hand rule on (F[:,0], F[:,1], F[:,2]).

    A triangle whose cross product has length ``<= eps`` (zero area by default) gets
    ``fallback``, a zero normal by default: the same rule as :func:`vertex_normals`.

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor
    fallback : 3 floats
    eps : float >= 0

    Returns
    -------
    (m,3) float64 numpy array, or a tensor like V (differentiable).

    Example
    -------
    >>> face_normals(np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    array([[0., 0., 1.]])
    """
    if is_tensor(V):
        Ft = torch.as_tensor(F, device=V.device).long()
        c = torch.cross(V[Ft[:, 1]] - V[Ft[:, 0]], V[Ft[:, 2]] - V[Ft[:, 0]], dim=1)
        return unit_rows(c, fallback, eps)
    V = as_vertices(V)
    F = as_faces(F, len(V))
    return unit_rows(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), fallback, eps)
