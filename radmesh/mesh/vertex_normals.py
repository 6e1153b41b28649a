"""Area-weighted unit vertex normals."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from radmesh.mesh._arrays import as_faces, as_vertices, is_tensor, unit_rows


def vertex_normals(V: Any, F: Any, *, fallback: Sequence[float] = (0.0, 0.0, 0.0),
                   eps: float = 0.0) -> Any:
    """Area-weighted unit vertex normals: the normalised sum of the (unnormalised) cross products
    of the incident triangles, i.e. each face contributes its unit normal times twice its area.

    Degenerate input has one rule (see :func:`radmesh.mesh._arrays.unit_rows`): a vertex whose
    summed cross product has length ``<= eps`` (one that touches no face, or only zero-area ones)
    gets ``fallback``, a zero normal by default. The renderer asks for ``fallback=(0, 0, 1)``,
    ``eps=1e-20`` (its fused CPU kernel's rule), so a degenerate vertex there still shades.

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor
    fallback : 3 floats
        The normal of a degenerate vertex.
    eps : float >= 0
        Sums of length ``<= eps`` are degenerate.

    Returns
    -------
    (n,3) float64 numpy array, or a tensor like V (differentiable; degenerate rows have zero
    gradient).

    Example
    -------
    >>> V = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    >>> vertex_normals(V, np.array([[0, 1, 2]]))[[0, 3]]
    array([[0., 0., 1.],
           [0., 0., 0.]])
    """
    if is_tensor(V):
        Ft = torch.as_tensor(F, device=V.device).long()
        c = torch.cross(V[Ft[:, 1]] - V[Ft[:, 0]], V[Ft[:, 2]] - V[Ft[:, 0]], dim=1)
        N = torch.zeros_like(V)
        for k in range(3):
            N = N.index_add(0, Ft[:, k], c)
        return unit_rows(N, fallback, eps)
    V = as_vertices(V)
    F = as_faces(F, len(V))
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.stack([np.bincount(F.reshape(-1), weights=np.repeat(c[:, d], 3), minlength=len(V))
                  for d in range(3)], axis=1)
    return unit_rows(N, fallback, eps)
