"""Triangle quality FQ = 4·√3·A / (ℓ1²+ℓ2²+ℓ3²)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from radmesh.mesh._arrays import as_faces, as_vertices, is_tensor

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def face_quality(V: ArrayLike, F: ArrayLike) -> np.ndarray | torch.Tensor:
    """Triangle quality FQ = 4·√3·A / (ℓ1² + ℓ2² + ℓ3²), in [0, 1]: 1 for an equilateral triangle,
    0 for a degenerate one (a triangle with all-zero edges also scores 0).

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    (m,) float64 numpy array, or a tensor like V.

    Example
    -------
    >>> V = np.array([[0., 0, 0], [1, 0, 0], [0.5, 3 ** 0.5 / 2, 0]])
    >>> round(float(face_quality(V, np.array([[0, 1, 2]]))[0]), 12)
    1.0
    """
    if is_tensor(V):
        Ft = torch.as_tensor(F, device=V.device).long()
        a, b, c = V[Ft[:, 0]], V[Ft[:, 1]], V[Ft[:, 2]]
        area2 = torch.linalg.norm(torch.cross(b - a, c - a, dim=1), dim=1)
        s = ((b - a) ** 2).sum(1) + ((c - b) ** 2).sum(1) + ((a - c) ** 2).sum(1)
        return torch.where(s > 0, 2.0 * 3 ** 0.5 * area2 / torch.where(s > 0, s, torch.ones_like(s)),
                           torch.zeros_like(s))
    V = as_vertices(V)
    F = as_faces(F, len(V))
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    s = ((b - a) ** 2).sum(1) + ((c - b) ** 2).sum(1) + ((a - c) ** 2).sum(1)
    out = np.zeros(len(F))
    ok = s > 0
    out[ok] = 2.0 * np.sqrt(3.0) * area2[ok] / s[ok]
    return out
