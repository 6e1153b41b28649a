"""Compiled (numba) set-up kernels of the deformer: per-face geometry and the per-vertex constant
edge covariances, one pass each instead of a chain of numpy temporaries.

Example
-------
>>> import numpy as np
>>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]); F = np.array([[0, 1, 2]])
>>> d, l2, cr, area = face_geometry(V, F)
>>> float(area[0])
0.5
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, error_model="numpy")
def _face_geometry(V, F, d, l2, cr, area):
    for f in range(F.shape[0]):
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        for r in range(3):
            d[f, 0, r] = V[c, r] - V[b, r]
            d[f, 1, r] = V[a, r] - V[c, r]
            d[f, 2, r] = V[b, r] - V[a, r]
        for k in range(3):
            l2[f, k] = d[f, k, 0] * d[f, k, 0] + d[f, k, 1] * d[f, k, 1] + d[f, k, 2] * d[f, k, 2]
        # (v1 − v0) × (v2 − v0) = d2 × (−d1)
        x0, x1, x2 = d[f, 2, 0], d[f, 2, 1], d[f, 2, 2]
        y0, y1, y2 = -d[f, 1, 0], -d[f, 1, 1], -d[f, 1, 2]
        cr[f, 0] = x1 * y2 - x2 * y1
        cr[f, 1] = x2 * y0 - x0 * y2
        cr[f, 2] = x0 * y1 - x1 * y0
        area[f] = 0.5 * np.sqrt(cr[f, 0] * cr[f, 0] + cr[f, 1] * cr[f, 1] + cr[f, 2] * cr[f, 2])


def face_geometry(V: np.ndarray, F: np.ndarray):
    """Edge vectors d (m,3,3) (edge k is opposite corner k: d0 = v2−v1, d1 = v0−v2, d2 = v1−v0),
    squared lengths l2 (m,3), the unnormalised normal cr = (v1−v0)×(v2−v0) (m,3) and the area
    (m,), all float64, for V (n,3) float64 and F (m,3) int64."""
    m = len(F)
    d = np.empty((m, 3, 3))
    l2 = np.empty((m, 3))
    cr = np.empty((m, 3))
    area = np.empty(m)
    _face_geometry(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F), d, l2, cr,
                   area)
    return d, l2, cr, area


@numba.njit(cache=True, error_model="numpy")
def _vertex_covariances(F, d, omega_he, amap, n_act, sign, E):
    G = np.empty((3, 3))
    for f in range(F.shape[0]):
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += omega_he[f, k] * d[f, k, r] * d[f, k, s]
                G[r, s] = acc
        for j in range(3):
            a = amap[F[f, j]]
            if a == n_act:
                continue
            for r in range(3):
                for s in range(3):
                    E[a, r, s] += G[r, s]
    if sign != 1.0:
        for a in range(n_act):
            for r in range(3):
                for s in range(3):
                    E[a, r, s] *= sign


def vertex_covariances(F: np.ndarray, d: np.ndarray, omega_he: np.ndarray, amap: np.ndarray,
                       n_act: int, sign: float) -> np.ndarray:
    """E (n_act,3,3) float64: sign·Σ_{faces f ∋ i} Σ_k ω_k d_k d_kᵀ for each active vertex
    i (``amap`` (n,) maps a vertex to its active index, ``n_act`` = not active)."""
    E = np.zeros((n_act, 3, 3))
    _vertex_covariances(np.ascontiguousarray(F), d, np.ascontiguousarray(omega_he),
                        np.ascontiguousarray(amap), n_act, float(sign), E)
    return E
