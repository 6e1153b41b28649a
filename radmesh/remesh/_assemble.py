"""Compaction of the working arrays into the remesher's output (numba)."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(nogil=True, cache=True)
def assemble(w, F0):
    """Compact the alive vertices (slot order) and faces (untouched input faces first, in input order,
    then the new ones) of the working mesh ``w`` (a :class:`radmesh.remesh._ops.Work`) made from the input
    faces ``F0``. Returns ``(V, F, sel, vertex_origin, face_origin, bary_face, bary)``."""
    P, F, sel, alive, moved, forig, vface, bary, cnt = (w.P, w.F, w.sel, w.alive, w.moved, w.forig, w.vface,
                                                        w.bary, w.cnt)
    nV = cnt[0]
    nF = cnt[1]
    newidx = np.full(nV, -1, np.int64)
    k = 0
    for v in range(nV):
        if alive[v]:
            newidx[v] = k
            k += 1
    Vo = np.empty((k, 3))
    So = np.empty(k, np.bool_)
    vo = np.full(k, -1, np.int64)
    bf = np.full(k, -1, np.int64)
    bo = np.zeros((k, 3))
    for v in range(nV):
        j = newidx[v]
        if j < 0:
            continue
        Vo[j, 0] = P[v, 0]
        Vo[j, 1] = P[v, 1]
        Vo[j, 2] = P[v, 2]
        So[j] = sel[v]
        f = vface[v]
        bf[j] = f
        if w.vorig[v] >= 0 and not moved[v]:
            vo[j] = w.vorig[v]
            if f >= 0:
                for c in range(3):
                    if F0[f, c] == vo[j]:
                        bo[j, c] = 1.0
        else:
            bo[j, 0] = bary[v, 0]
            bo[j, 1] = bary[v, 1]
            bo[j, 2] = bary[v, 2]
    m = 0
    for f in range(nF):
        if F[f, 0] >= 0:
            m += 1
    Fo = np.empty((m, 3), np.int64)
    fo = np.empty(m, np.int64)
    n = 0
    for rnd in range(2):
        for f in range(nF):
            if F[f, 0] < 0:
                continue
            if (forig[f] >= 0) != (rnd == 0):
                continue
            Fo[n, 0] = newidx[F[f, 0]]
            Fo[n, 1] = newidx[F[f, 1]]
            Fo[n, 2] = newidx[F[f, 2]]
            fo[n] = forig[f]
            n += 1
    return Vo, Fo, So, vo, fo, bf, bo


@njit(nogil=True, cache=True)
def selected_area_and_lock(V, F, sel):
    """Total area of faces with a selected vertex, and the lock mask (unselected, or sharing a face
    with an unselected vertex)."""
    nV = V.shape[0]
    lock = np.empty(nV, np.bool_)
    for v in range(nV):
        lock[v] = not sel[v]
    area = 0.0
    for f in range(F.shape[0]):
        a = F[f, 0]
        b = F[f, 1]
        c = F[f, 2]
        if sel[a] or sel[b] or sel[c]:
            ux = V[b, 0] - V[a, 0]
            uy = V[b, 1] - V[a, 1]
            uz = V[b, 2] - V[a, 2]
            wx = V[c, 0] - V[a, 0]
            wy = V[c, 1] - V[a, 1]
            wz = V[c, 2] - V[a, 2]
            nx = uy * wz - uz * wy
            ny = uz * wx - ux * wz
            nz = ux * wy - uy * wx
            area += 0.5 * np.sqrt(nx * nx + ny * ny + nz * nz)
        if not (sel[a] and sel[b] and sel[c]):
            lock[a] = True
            lock[b] = True
            lock[c] = True
    return area, lock


@njit(nogil=True, cache=True)
def input_maps(F0, nV0, opp0):
    """Vertex-to-face CSR of the input, the first incident face per vertex, and the boundary-walk links
    (previous / next boundary half-edge, -1 for interior half-edges) plus each vertex's outgoing
    boundary half-edge (-1 if interior)."""
    nF0 = F0.shape[0]
    vstart = np.zeros(nV0 + 1, np.int64)
    for f in range(nF0):
        for c in range(3):
            vstart[F0[f, c] + 1] += 1
    for v in range(nV0):
        vstart[v + 1] += vstart[v]
    fill = vstart[:-1].copy()
    vfaces = np.empty(3 * nF0, np.int64)
    for f in range(nF0):
        for c in range(3):
            v = F0[f, c]
            vfaces[fill[v]] = f
            fill[v] += 1
    vface = np.full(nV0, -1, np.int64)
    for v in range(nV0):
        if vstart[v + 1] > vstart[v]:
            vface[v] = vfaces[vstart[v]]
    bout = np.full(nV0, -1, np.int64)
    bin_ = np.full(nV0, -1, np.int64)
    H = 3 * nF0
    for h in range(H):
        if opp0[h] == -1:
            bout[F0[h // 3, h % 3]] = h
            bin_[F0[h // 3, (h % 3 + 1) % 3]] = h
    bprev = np.full(H, -1, np.int64)
    bnext = np.full(H, -1, np.int64)
    for h in range(H):
        if opp0[h] == -1:
            bnext[h] = bout[F0[h // 3, (h % 3 + 1) % 3]]
            bprev[h] = bin_[F0[h // 3, h % 3]]
    return vstart, vfaces, vface, bout, bprev, bnext
