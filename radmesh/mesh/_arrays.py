"""Small helpers shared by the mesh functions: numpy/torch dispatch and input checks."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from radmesh.errors import MeshError


def is_tensor(x: Any) -> bool:
    """True if ``x`` is a torch tensor."""
    return isinstance(x, torch.Tensor)


def as_vertices(V: Any, name: str = "V") -> np.ndarray:
    """Return ``V`` as a C-contiguous float64 (n,3) numpy array (tensors are detached and moved
    to the CPU). Raises MeshError on a wrong shape or non-finite values."""
    if is_tensor(V):
        V = V.detach().cpu().numpy()
    V = np.ascontiguousarray(np.asarray(V, dtype=np.float64))
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{name} must have shape (V, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        bad = np.flatnonzero(~np.all(np.isfinite(V), axis=1))
        raise MeshError(f"{name} has non-finite (NaN/inf) coordinates at vertices {bad[:20].tolist()}"
                        f"{' ...' if bad.size > 20 else ''}")
    return V


def as_faces(F: Any, n_vertices: int | None = None, name: str = "F") -> np.ndarray:
    """Return ``F`` as a C-contiguous int64 (m,3) numpy array, checking the index range."""
    if is_tensor(F):
        F = F.detach().cpu().numpy()
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"{name} must have shape (m, 3) (triangles), got {F.shape}")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        if not np.all(F == np.round(F)):
            raise MeshError(f"{name} must hold integer vertex indices")
    F = np.ascontiguousarray(F, dtype=np.int64)
    if n_vertices is not None and F.size:
        lo, hi = int(F.min()), int(F.max())
        if lo < 0 or hi >= n_vertices:
            bad = np.flatnonzero(np.any((F < 0) | (F >= n_vertices), axis=1))
            raise MeshError(f"{name} indexes vertices outside [0, {n_vertices}) in faces "
                            f"{bad[:20].tolist()}")
    return F


def format_indices(idx: np.ndarray, limit: int = 20) -> str:
    """Format an index list for an error message, truncated after ``limit`` entries."""
    idx = np.asarray(idx).reshape(-1)
    text = ", ".join(str(int(i)) for i in idx[:limit])
    if idx.size > limit:
        text += f", ... ({idx.size} in total)"
    return text


def unit_rows(X: Any, fallback: Sequence[float] = (0.0, 0.0, 0.0), eps: float = 0.0) -> Any:
    """Rows of ``X (n,3)`` scaled to unit length; a row of length ``<= eps`` becomes ``fallback``.

    The one degenerate-input rule of the normals (:func:`radmesh.mesh.vertex_normals`,
    :func:`radmesh.mesh.face_normals`). For a tensor the result is differentiable and the rows
    replaced by ``fallback`` get a zero gradient (never NaN).

    Example
    -------
    >>> unit_rows(np.array([[3.0, 0, 4], [0, 0, 0]]), (0.0, 0.0, 1.0))
    array([[0.6, 0. , 0.8],
           [0. , 0. , 1. ]])
    """
    if is_tensor(X):
        n = torch.linalg.norm(X, dim=1, keepdim=True)
        ok = n > eps
        fb = torch.tensor(tuple(fallback), dtype=X.dtype, device=X.device)
        return torch.where(ok, X / torch.where(ok, n, torch.ones_like(n)), fb)
    X = np.asarray(X, dtype=np.float64)
    n = np.linalg.norm(X, axis=1, keepdims=True)
    ok = n > eps
    return np.where(ok, X / np.where(ok, n, 1.0), np.asarray(fallback, dtype=np.float64))
