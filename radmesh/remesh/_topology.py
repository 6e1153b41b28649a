"""Corner-table (implicit half-edge) construction and manifold checks for the remesher.

Half-edge ``h = 3*f + i`` runs from ``F[f, i]`` to ``F[f, (i+1) % 3]``; ``opp[h]`` is its twin or -1 on a
boundary. Everything here is numba-compiled and internal to :mod:`radmesh.remesh`.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from radmesh.errors import MeshError


@njit(nogil=True, cache=True, inline="always")
def nxt(h):
    """Next half-edge in the same face."""
    return h - h % 3 + (h % 3 + 1) % 3


@njit(nogil=True, cache=True, inline="always")
def prv(h):
    """Previous half-edge in the same face."""
    return h - h % 3 + (h % 3 + 2) % 3


@njit(nogil=True, cache=True)
def _build(F, nV):
    """Build twins, one outgoing half-edge per vertex and a list of manifold problems.

    Returns ``(opp (3F,), vhe (V,), val (V,), vb (V,) bool, bad (k,4))``; each row of ``bad`` is
    ``(kind, a, b, c)``: kind 0 = degenerate face a, 1 = edge (a, b) used by >2 faces or twice in the
    same direction (face c), 2 = non-manifold vertex a, 3 = index out of range in face a.
    """
    nF = F.shape[0]
    H = 3 * nF
    bad = np.full((64, 4), -1, np.int64)
    nbad = 0
    for f in range(nF):
        for j in range(3):
            x = F[f, j]
            if x < 0 or x >= nV:
                if nbad < 64:
                    bad[nbad, 0] = 3
                    bad[nbad, 1] = f
                    nbad += 1
        if F[f, 0] == F[f, 1] or F[f, 1] == F[f, 2] or F[f, 2] == F[f, 0]:
            if nbad < 64:
                bad[nbad, 0] = 0
                bad[nbad, 1] = f
                nbad += 1
    opp = np.full(H, -1, np.int64)
    vhe = np.full(nV, -1, np.int64)
    val = np.zeros(nV, np.int64)
    vb = np.zeros(nV, np.bool_)
    if nbad > 0:
        return opp, vhe, val, vb, bad[:nbad]
    # CSR of outgoing half-edges by source vertex
    start = np.zeros(nV + 1, np.int64)
    for h in range(H):
        start[F[h // 3, h % 3] + 1] += 1
    for v in range(nV):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    out = np.empty(H, np.int64)
    outt = np.empty(H, np.int64)
    for f in range(nF):
        for j in range(3):
            s = F[f, j]
            out[fill[s]] = 3 * f + j
            outt[fill[s]] = F[f, (j + 1) % 3]
            fill[s] += 1
    for h in range(H):
        a = F[h // 3, h % 3]
        b = F[h // 3, (h % 3 + 1) % 3]
        # (a directed edge used twice shows up either as two twins of its reverse, below, or as two
        # boundary half-edges leaving the same vertex, which the fan check reports)
        if opp[h] >= 0:
            continue  # set from its twin already
        cnt = 0
        for k in range(start[b], start[b + 1]):
            if outt[k] == a:
                cnt += 1
                opp[h] = out[k]
        if cnt > 1:
            if nbad < 64:
                bad[nbad, 0] = 1
                bad[nbad, 1] = min(a, b)
                bad[nbad, 2] = max(a, b)
                bad[nbad, 3] = h // 3
                nbad += 1
            opp[h] = -1
        elif cnt == 1:
            g = opp[h]
            if opp[g] >= 0:
                # g is already the twin of another a->b: the directed edge is used twice
                if nbad < 64:
                    bad[nbad, 0] = 1
                    bad[nbad, 1] = min(a, b)
                    bad[nbad, 2] = max(a, b)
                    bad[nbad, 3] = h // 3
                    nbad += 1
                opp[h] = -1
            else:
                opp[g] = h
    if nbad > 0:
        return opp, vhe, val, vb, bad[:nbad]
    for v in range(nV):
        deg = start[v + 1] - start[v]
        if deg == 0:
            continue
        # prefer a boundary outgoing half-edge as the fan start
        h0 = out[start[v]]
        for k in range(start[v], start[v + 1]):
            g = out[k]
            if opp[prv(g)] == -1:
                h0 = g
                vb[v] = True
                break
        vhe[v] = h0
        # walk the fan and count what it reaches
        n = 0
        h = h0
        while True:
            n += 1
            o = opp[h]
            if o == -1:
                break
            h = nxt(o)
            if h == h0:
                break
            if n > deg:
                break
        if n != deg:
            if nbad < 64:
                bad[nbad, 0] = 2
                bad[nbad, 1] = v
                nbad += 1
        val[v] = deg + (1 if vb[v] else 0)
    return opp, vhe, val, vb, bad[:nbad]


def build_topology(F: np.ndarray, nV: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Twins and per-vertex data for ``F`` (int64 (F,3)); raise :class:`MeshError` on bad input.

    Returns ``(opp (3F,) int64, vhe (V,) int64, val (V,) int64, vb (V,) bool)``. ``vhe[v]`` is -1 for an
    unreferenced vertex; for a boundary vertex it is the outgoing half-edge that starts the fan.
    """
    opp, vhe, val, vb, bad = _build(F, nV)
    if len(bad):
        msgs = []
        for kind, a, b, c in bad[:8]:
            if kind == 0:
                msgs.append(f"face {a} is degenerate (repeated vertex {F[a].tolist()})")
            elif kind == 1:
                msgs.append(f"edge ({a}, {b}) is non-manifold or inconsistently oriented (face {c} uses it "
                            f"in a direction another face already uses, or >2 faces share it)")
            elif kind == 2:
                msgs.append(f"vertex {a} is non-manifold (its faces do not form a single fan)")
            else:
                msgs.append(f"face {a} has a vertex index outside [0, {nV})")
        more = f" (and {len(bad) - 8} more)" if len(bad) > 8 else ""
        raise MeshError("remesh needs an oriented, edge- and vertex-manifold triangle mesh: "
                        + "; ".join(msgs) + more
                        + ". Fix the mesh (e.g. split non-manifold vertices, remove duplicate faces, "
                        "orient faces consistently) before remeshing.")
    return opp, vhe, val, vb
