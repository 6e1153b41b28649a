"""Triangle areas."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from radmesh.mesh._arrays import as_faces, as_vertices, is_tensor

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def face_areas(V: ArrayLike, F: ArrayLike) -> np.ndarray | torch.Tensor:
    """Area of every triangle.

    Parameters
    ----------
    V : (n,3) float array or tensor
        Vertex positions.
    F : (m,3) int array or tensor
        Triangle indices.

    Returns
    -------
    (m,) float64 numpy array, or a tensor of V's dtype/device if V is a tensor (differentiable).

    Example
    -------
    >>> face_areas(np.eye(3), np.array([[0, 1, 2]]))
    array([0.8660254])
    """
    if is_tensor(V):
        Ft = torch.as_tensor(F, device=V.device).long()
        e1 = V[Ft[:, 1]] - V[Ft[:, 0]]
        e2 = V[Ft[:, 2]] - V[Ft[:, 0]]
        return 0.5 * torch.linalg.norm(torch.cross(e1, e2, dim=1), dim=1)
    V = as_vertices(V)
    F = as_faces(F, len(V))
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return 0.5 * np.linalg.norm(c, axis=1)
