"""Closest-point projection onto the input surface by a local walk, and barycentric transfer.

Each remeshed vertex remembers an input face (interior vertices) or an input boundary half-edge
(boundary vertices). Projection starts there and walks to a neighbouring face (or boundary segment)
while that strictly lowers the distance, so the cost is a few triangle tests per vertex instead of a
scan of the whole input.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class Surface(NamedTuple):
    """The input surface the remeshed vertices are projected onto (see :func:`project_vertices`).

    Attributes:
        V: (V0,3) float64 input vertices. F: (F0,3) int32 input faces. opp: (3 F0,) int32 twins.
        vstart: (V0+1,) int32 and vfaces: (3 F0,) int32: the vertex-to-face CSR.
        bprev, bnext: (3 F0,) int32 previous / next boundary half-edge of a boundary half-edge, -1 for
            interior half-edges.
    """

    V: np.ndarray
    F: np.ndarray
    opp: np.ndarray
    vstart: np.ndarray
    vfaces: np.ndarray
    bprev: np.ndarray
    bnext: np.ndarray


@njit(nogil=True, cache=True)
def closest_on_triangle(px, py, pz, V, F, f):
    """Barycentric coordinates (b0, b1, b2) of the closest point of triangle ``f`` to ``p``.

    Coordinates are exactly 0 when the closest point lies on an edge or a vertex (the walk uses that).
    """
    a = F[f, 0]
    b = F[f, 1]
    c = F[f, 2]
    abx = V[b, 0] - V[a, 0]
    aby = V[b, 1] - V[a, 1]
    abz = V[b, 2] - V[a, 2]
    acx = V[c, 0] - V[a, 0]
    acy = V[c, 1] - V[a, 1]
    acz = V[c, 2] - V[a, 2]
    apx = px - V[a, 0]
    apy = py - V[a, 1]
    apz = pz - V[a, 2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx = px - V[b, 0]
    bpy = py - V[b, 1]
    bpz = pz - V[b, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        den = d1 - d3
        w = d1 / den if den > 0.0 else 0.0
        return 1.0 - w, w, 0.0
    cpx = px - V[c, 0]
    cpy = py - V[c, 1]
    cpz = pz - V[c, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        den = d2 - d6
        w = d2 / den if den > 0.0 else 0.0
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        den = (d4 - d3) + (d5 - d6)
        w = (d4 - d3) / den if den > 0.0 else 0.0
        return 0.0, 1.0 - w, w
    den = va + vb + vc
    if not den > 0.0:
        return 1.0, 0.0, 0.0
    v = max(vb / den, 0.0)
    w = max(vc / den, 0.0)
    u = 1.0 - v - w
    if u < 0.0:
        # rounding at an edge: renormalise onto edge b-c
        s = v + w
        return 0.0, v / s, w / s
    return u, v, w


@njit(nogil=True, cache=True, inline="always")
def _point(V, F, f, b0, b1, b2):
    a = F[f, 0]
    b = F[f, 1]
    c = F[f, 2]
    return (b0 * V[a, 0] + b1 * V[b, 0] + b2 * V[c, 0],
            b0 * V[a, 1] + b1 * V[b, 1] + b2 * V[c, 1],
            b0 * V[a, 2] + b1 * V[b, 2] + b2 * V[c, 2])


@njit(nogil=True, cache=True)
def _dist2_face(px, py, pz, V, F, f):
    b0, b1, b2 = closest_on_triangle(px, py, pz, V, F, f)
    x, y, z = _point(V, F, f, b0, b1, b2)
    return (x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2, b0, b1, b2


@njit(nogil=True, cache=True)
def walk_to_surface(px, py, pz, f, V, F, opp, vstart, vfaces):
    """Local descent over input faces from face ``f``; return ``(face, b0, b1, b2)``."""
    d, b0, b1, b2 = _dist2_face(px, py, pz, V, F, f)
    for _ in range(10000):
        if d == 0.0:
            break
        nz = (b0 == 0.0) + (b1 == 0.0) + (b2 == 0.0)
        if nz == 0:
            break
        best = d * (1.0 - 1e-13)
        bf = -1
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        if nz == 1:
            k = 0 if b0 == 0.0 else (1 if b1 == 0.0 else 2)
            o = opp[3 * f + (k + 1) % 3]
            if o >= 0:
                g = o // 3
                dd, e0, e1, e2 = _dist2_face(px, py, pz, V, F, g)
                if dd < best:
                    best = dd
                    bf = g
                    c0 = e0
                    c1 = e1
                    c2 = e2
        else:
            j = 0 if b0 != 0.0 else (1 if b1 != 0.0 else 2)
            w = F[f, j]
            for kk in range(vstart[w], vstart[w + 1]):
                g = vfaces[kk]
                if g == f:
                    continue
                dd, e0, e1, e2 = _dist2_face(px, py, pz, V, F, g)
                if dd < best:
                    best = dd
                    bf = g
                    c0 = e0
                    c1 = e1
                    c2 = e2
        if bf < 0:
            break
        f = bf
        d = best
        b0 = c0
        b1 = c1
        b2 = c2
    return f, b0, b1, b2


@njit(nogil=True, cache=True)
def _seg(px, py, pz, V, F, hb):
    f = hb // 3
    i = hb % 3
    u = F[f, i]
    w = F[f, (i + 1) % 3]
    ex = V[w, 0] - V[u, 0]
    ey = V[w, 1] - V[u, 1]
    ez = V[w, 2] - V[u, 2]
    ee = ex * ex + ey * ey + ez * ez
    t = 0.0
    if ee > 0.0:
        t = ((px - V[u, 0]) * ex + (py - V[u, 1]) * ey + (pz - V[u, 2]) * ez) / ee
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
    x = V[u, 0] + t * ex
    y = V[u, 1] + t * ey
    z = V[u, 2] + t * ez
    return (x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2, t


@njit(nogil=True, cache=True)
def walk_to_boundary(px, py, pz, hb, V, F, bprev, bnext):
    """Local descent along the input boundary polyline from boundary half-edge ``hb``; ``(hb, t)``."""
    d, t = _seg(px, py, pz, V, F, hb)
    for _ in range(10000):
        if t <= 0.0:
            g = bprev[hb]
        elif t >= 1.0:
            g = bnext[hb]
        else:
            break
        if g < 0:
            break
        dd, tt = _seg(px, py, pz, V, F, g)
        if not dd < d * (1.0 - 1e-13):
            break
        d = dd
        t = tt
        hb = g
    return hb, t


@njit(nogil=True, cache=True, inline="always")
def project_vertex(w, surf, v):
    """Project vertex ``v`` of the working mesh ``w`` onto the input :class:`Surface` ``surf`` (onto the
    input boundary if ``v`` is a boundary vertex), walking from its input face ``w.vface[v]`` (or boundary
    half-edge ``w.vbe[v]``); store its input face and barycentric coordinates and put it exactly there."""
    P, vb, vface, vbe, bary = w.P, w.vb, w.vface, w.vbe, w.bary
    V0, F0, opp0, vstart, vfaces, bprev, bnext = surf
    if vb[v] and vbe[v] >= 0:
        hb, t = walk_to_boundary(P[v, 0], P[v, 1], P[v, 2], vbe[v], V0, F0, bprev, bnext)
        vbe[v] = hb
        f = hb // 3
        i = hb % 3
        # the point at t along the half-edge from F[f, i] (weight 1 - t) to F[f, (i + 1) % 3] (weight t)
        b0 = (1.0 - t) if i == 0 else (t if i == 2 else 0.0)
        b1 = (1.0 - t) if i == 1 else (t if i == 0 else 0.0)
        b2 = (1.0 - t) if i == 2 else (t if i == 1 else 0.0)
    else:
        f, b0, b1, b2 = walk_to_surface(P[v, 0], P[v, 1], P[v, 2], vface[v], V0, F0, opp0, vstart, vfaces)
    vface[v] = f
    bary[v, 0] = b0
    bary[v, 1] = b1
    bary[v, 2] = b2
    x, y, z = _point(V0, F0, f, b0, b1, b2)
    P[v, 0] = x
    P[v, 1] = y
    P[v, 2] = z


@njit(nogil=True, cache=True)
def project_vertices(w, surf):
    """Project every moved selected vertex of the working mesh ``w`` (a :class:`radmesh.remesh._ops.Work`)
    onto the input :class:`Surface` ``surf`` with :func:`project_vertex`."""
    sel, alive, moved = w.sel, w.alive, w.moved
    for v in range(w.cnt[0]):
        if alive[v] and sel[v] and moved[v]:
            project_vertex(w, surf, v)


@njit(nogil=True, cache=True)
def interpolate_rows(A, F0, bf, bo, rows):
    """Barycentric interpolation of the input rows ``A (V0,k)`` at ``(bf, bo)`` for output ``rows``."""
    k = A.shape[1]
    out = np.empty((rows.shape[0], k))
    for n in range(rows.shape[0]):
        i = rows[n]
        f = bf[i]
        a = F0[f, 0]
        b = F0[f, 1]
        c = F0[f, 2]
        w0 = bo[i, 0]
        w1 = bo[i, 1]
        w2 = bo[i, 2]
        for j in range(k):
            out[n, j] = w0 * A[a, j] + w1 * A[b, j] + w2 * A[c, j]
    return out
