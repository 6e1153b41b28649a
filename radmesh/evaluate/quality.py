"""Face quality (FQ) statistics, the paper's mesh-quality number."""

from __future__ import annotations

from typing import Any

import numpy as np

from radmesh.errors import MeshError
from radmesh.mesh import face_quality


def face_quality_values(vertices: Any, faces: Any) -> np.ndarray:
    """Per-face quality ``FQ = 4·√3·A / (ℓ1²+ℓ2²+ℓ3²)``; ``(F,) float64`` in [0,1], 1 = equilateral.

    This is :func:`radmesh.mesh.face_quality` (so evaluation and the run agree to the last bit)
    behind this module's shape check; a degenerate face scores 0.
    """
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"face quality needs vertices (V,3) and faces (F,3), got {V.shape} and {F.shape}")
    return np.asarray(face_quality(V, F), np.float64)


def face_quality_stats(vertices: np.ndarray, faces: np.ndarray, *, bins: int = 10,
                       mask: np.ndarray | None = None) -> dict:
    """FQ summary: ``fq_mean``, ``fq_min``, ``fq_median``, ``fq_below_half`` (fraction of faces with
    FQ < 0.5), ``fq_histogram`` (``bins`` counts over equal-width bins of [0,1]; the last bin is
    closed) and ``fq_bin_edges``. ``mask (F,) bool`` restricts to some faces.

    Example: ``face_quality_stats(V, F)["fq_mean"]`` is 1.0 for a mesh of equilateral triangles.
    """
    q = face_quality_values(vertices, faces)
    if mask is not None:
        q = q[np.asarray(mask, bool)]
    edges = np.linspace(0.0, 1.0, bins + 1)
    if len(q) == 0:
        return {"fq_mean": None, "fq_min": None, "fq_median": None, "fq_below_half": None,
                "fq_histogram": [0] * bins, "fq_bin_edges": edges.tolist()}
    hist, _ = np.histogram(np.clip(q, 0.0, 1.0), bins=edges)
    return {"fq_mean": float(q.mean()), "fq_min": float(q.min()), "fq_median": float(np.median(q)),
            "fq_below_half": float((q < 0.5).mean()), "fq_histogram": hist.astype(int).tolist(),
            "fq_bin_edges": edges.tolist()}
