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


@numba.njit(nogil=True, cache=True, error_model="numpy")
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


def face_geometry(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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


@numba.njit(nogil=True, cache=True, error_model="numpy")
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


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _voronoi_areas(F, l2, cot, area, n, out):
    for f in range(F.shape[0]):
        obtuse = -1
        for k in range(3):
            if cot[f, k] < 0.0:
                obtuse = k
        for k in range(3):
            if obtuse >= 0:
                a = 0.5 * area[f] if k == obtuse else 0.25 * area[f]
            else:
                k1 = (k + 1) % 3
                k2 = (k + 2) % 3
                a = 0.125 * (l2[f, k1] * cot[f, k1] + l2[f, k2] * cot[f, k2])
            out[F[f, k]] += a


def voronoi_areas(F: np.ndarray, l2: np.ndarray, cot: np.ndarray, area: np.ndarray,
                  n: int) -> np.ndarray:
    """Mixed Voronoi vertex areas (n,) float64 (Meyer et al.: the cot formula in non-obtuse
    faces, A/2 at an obtuse corner and A/4 at the other two), from the per-face squared edge
    lengths l2 (m,3), corner cotangents cot (m,3) (corner k opposite edge k) and areas (m,)."""
    out = np.zeros(n)
    _voronoi_areas(np.ascontiguousarray(F), l2, np.ascontiguousarray(cot), area, n, out)
    return out


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _count_free_corners(F, free):
    nc = 0
    nf = 0
    for f in range(F.shape[0]):
        c = 0
        for k in range(3):
            if free[F[f, k]]:
                c += 1
        nc += c
        if c:
            nf += 1
    return nc, nf


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _fill_free_corners(F, free, fmap, amap, kappa, d, face_act, corner_face, corner_g, corner_row):
    ic = 0
    jf = 0
    for f in range(F.shape[0]):
        any_free = False
        for k in range(3):
            if not free[F[f, k]]:
                continue
            any_free = True
            k1 = (k + 1) % 3
            k2 = (k + 2) % 3
            # g = κ_ab (v_a − v_b) + κ_ca (v_a − v_c): −d[k2] = v_a − v_b, d[k1] = v_a − v_c
            for r in range(3):
                corner_g[ic, r] = (kappa[f, k2] * (-d[f, k2, r])) + (kappa[f, k1] * d[f, k1, r])
            corner_face[ic] = jf
            corner_row[ic] = fmap[F[f, k]]
            ic += 1
        if any_free:
            for k in range(3):
                face_act[jf, k] = amap[F[f, k]]
            jf += 1


def free_corners(F: np.ndarray, free: np.ndarray, fmap: np.ndarray, amap: np.ndarray, kappa: np.ndarray,
                 d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The global-step RHS constants for the corners at free vertices, in face order: per face
    touching a free vertex its active indices ``face_act`` (Fa,3); per free corner its local face
    ``corner_face`` (C,), vector g = κ_ab(v_a − v_b) + κ_ca(v_a − v_c) ``corner_g`` (C,3) and
    free row ``corner_row`` (C,)."""
    F = np.ascontiguousarray(F)
    nc, nf = _count_free_corners(F, free)
    face_act = np.empty((nf, 3), dtype=np.int64)
    corner_face = np.empty(nc, dtype=np.int64)
    corner_g = np.empty((nc, 3))
    corner_row = np.empty(nc, dtype=np.int64)
    _fill_free_corners(F, free, fmap, amap, np.ascontiguousarray(kappa), d, face_act, corner_face,
                       corner_g, corner_row)
    return face_act, corner_face, corner_g, corner_row


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _vertex_sum(F, x, out):
    for f in range(F.shape[0]):
        for j in range(3):
            v = F[f, j]
            for r in range(x.shape[1]):
                out[v, r] += x[f, r]


def vertex_sum(F: np.ndarray, x: np.ndarray, n: int) -> np.ndarray:
    """out (n,k) float64: Σ over the faces around each vertex of the per-face rows x (m,k), added
    in face order (the same sums as the vertex-face incidence matrix product)."""
    out = np.zeros((n, x.shape[1]))
    _vertex_sum(np.ascontiguousarray(F), np.ascontiguousarray(x, dtype=np.float64), out)
    return out
