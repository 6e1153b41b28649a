"""Small helpers shared by the mesh functions: numpy/torch dispatch and input checks."""

from __future__ import annotations

from typing import Any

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
        raise MeshError(f"{name} must have shape (n, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        bad = np.flatnonzero(~np.all(np.isfinite(V), axis=1))
        raise MeshError(f"{name} has non-finite coordinates at vertices {bad[:20].tolist()}"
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
