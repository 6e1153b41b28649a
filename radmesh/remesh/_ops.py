"""Numba kernels for the local remeshing operators: split, collapse, flip and tangential smoothing.

All kernels work in place on the corner table (see :mod:`radmesh.remesh._topology`) and on per-vertex
arrays. A face is deleted by setting ``F[f, 0] = -1``; a vertex by ``alive[v] = False``. Counters live
in ``cnt = [n_vertices, n_faces, stamp]``. Only edges whose four surrounding vertices are all selected
change, and a vertex ``lock``-ed (it shares a face with an unselected vertex) is never removed or moved
by a collapse, so every face that touches an unselected vertex is left as it was.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from radmesh.remesh._project import _point, project_vertex, walk_to_surface
from radmesh.remesh._topology import nxt, prv


class Work(NamedTuple):
    """The working mesh the kernels edit in place; per-vertex arrays have ``capV`` rows, per-face ones
    ``capF`` (``opp`` ``3 capF``), of which the first ``cnt[0]`` / ``cnt[1]`` are in use.

    Attributes:
        P: (capV,3) float64 positions.
        F: (capF,3) int32 faces; a deleted face has ``F[f, 0] == -1``.
        opp: (3 capF,) int32 twin of each half-edge ``3 f + i`` (``F[f, i] -> F[f, (i+1) % 3]``), -1 on a
            boundary.
        vhe: (capV,) int32 one outgoing half-edge per vertex (the boundary one that starts the fan on a
            boundary vertex), -1 for a dead or unreferenced vertex.
        val: (capV,) int32 valence (number of neighbours). vb: (capV,) bool on the boundary.
        sel: (capV,) bool remeshable. lock: (capV,) bool selected but sharing a face with an unselected
            vertex, or a kept boundary corner: never moved or removed.
        Lv: (capV,) float64 per-vertex target edge length.
        vface: (capV,) int32 input face near the vertex (start of the projection walk).
        vbe: (capV,) int32 input boundary half-edge near a boundary vertex, -1 if none.
        moved: (capV,) bool left its input position (or is new). alive: (capV,) bool not collapsed away.
        bary: (capV,3) float64 barycentric coordinates in ``vface`` after projection.
        vorig: (capV,) int32 input index of an input vertex, -1 for a new one (slots are renumbered by
            :func:`compact`).
        forig: (capF,) int32 input index of an untouched input face, -1 once an operation changed it.
        mark, tch: (capV,) int32 scratch stamps. Q: (capV,3), W: (capV,7) float64 smoothing scratch.
        buf, buf2: (2 maxval + 16,) int32 fan buffers.
        cnt: (6,) int64 ``[n_vertices, n_faces, stamp, split resume face, split resume pass,
            split resume count]``.
    """

    P: np.ndarray
    F: np.ndarray
    opp: np.ndarray
    vhe: np.ndarray
    val: np.ndarray
    vb: np.ndarray
    sel: np.ndarray
    lock: np.ndarray
    Lv: np.ndarray
    vface: np.ndarray
    vbe: np.ndarray
    moved: np.ndarray
    alive: np.ndarray
    bary: np.ndarray
    vorig: np.ndarray
    forig: np.ndarray
    mark: np.ndarray
    tch: np.ndarray
    Q: np.ndarray
    W: np.ndarray
    buf: np.ndarray
    buf2: np.ndarray
    cnt: np.ndarray


class CollapseRule(NamedTuple):
    """Which short edges :func:`collapse_short_edges` removes, and how.

    Attributes:
        below: collapse edges shorter than ``below * L_edge``.
        max_edge: reject a collapse that makes an edge longer than ``max_edge * L_edge``.
        cos_min: reject a collapse that turns a face normal by more than ``acos(cos_min)``.
        passes: sweeps over the edges (later sweeps only revisit where collapses happened).
        midpoint: merge two free endpoints at the edge midpoint (the survivor then needs re-projection);
            False keeps one endpoint where it is.
    """

    below: float
    max_edge: float
    cos_min: float
    passes: int
    midpoint: bool


class FlipRule(NamedTuple):
    """What :func:`flip_valences` flips.

    Attributes:
        passes: sweeps over the edges (later sweeps only revisit where flips happened).
        fix_q: an edge whose worse triangle has a face quality below this is flipped when that raises it
            by 5 %; a valence flip may not make a new triangle below it that is worse than before.
        valence: also flip towards valence 6 (4 on a boundary); False keeps only the quality rule.
    """

    passes: int
    fix_q: float
    valence: bool


@njit(nogil=True, cache=True, inline="always")
def _tgt(F, h):
    return F[h // 3, (h % 3 + 1) % 3]


@njit(nogil=True, cache=True, inline="always")
def _src(F, h):
    return F[h // 3, h % 3]


@njit(nogil=True, cache=True)
def fan(v, opp, vhe, buf):
    """Write the outgoing half-edges of vertex ``v`` into ``buf``; return how many (-1 if buf overflows)."""
    h0 = vhe[v]
    n = 0
    h = h0
    while True:
        if n >= buf.shape[0]:
            return -1
        buf[n] = h
        n += 1
        o = opp[h]
        if o == -1:
            break
        h = nxt(o)
        if h == h0:
            return n
    h = h0
    while True:
        p = opp[prv(h)]
        if p == -1:
            break
        h = p
        if n >= buf.shape[0]:
            return -1
        buf[n] = h
        n += 1
    return n


@njit(nogil=True, cache=True, inline="always")
def _edge_at(F, h, b):
    """Of half-edge ``h`` (leaving vertex a) and its predecessor (entering a), the one on edge (a, b):
    ``h`` when it goes to b, ``prv(h)`` when it comes from b, else -1."""
    if _tgt(F, h) == b:
        return h
    q = prv(h)
    return q if _src(F, q) == b else -1


@njit(nogil=True, cache=True, inline="always")
def _half_edge_between(a, b, F, opp, vhe, limit):
    """The first half-edge on edge (a, b) in :func:`fan`'s order of ``a``'s outgoing half-edges: the
    one from a to b, or the one from b to a. -1 when there is no such edge, -2 when the walk passes
    ``limit`` half-edges (the buffer :func:`fan` would fill). Stops where it finds the edge, so it walks
    half of a fan on average where ``fan`` and a search walk all of it."""
    h0 = vhe[a]
    h = h0
    n = 0
    forward = True
    while True:
        if n >= limit:
            return -2
        n += 1
        e = _edge_at(F, h, b)
        if e >= 0:
            return e
        if forward:  # forwards from vhe[a] until the fan closes or meets a boundary
            o = opp[h]
            if o != -1:
                h = nxt(o)
                if h == h0:
                    return -1
                continue
            forward = False
            h = h0
        p = opp[prv(h)]  # then backwards from vhe[a] (an open fan)
        if p == -1:
            return -1
        h = p


@njit(nogil=True, cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(nogil=True, cache=True)
def _fnormal(P, x, y, z):
    return _cross(P[y, 0] - P[x, 0], P[y, 1] - P[x, 1], P[y, 2] - P[x, 2],
                  P[z, 0] - P[x, 0], P[z, 1] - P[x, 1], P[z, 2] - P[x, 2])


@njit(nogil=True, cache=True, inline="always")
def _flip_folds(P, a, b, c, d):
    """True when flipping edge (a, b), shared by faces (a, b, c) and (b, a, d), into (c, d) would turn
    a new face (a, d, c) or (d, b, c) against the summed normal of the old pair."""
    n0x, n0y, n0z = _fnormal(P, a, b, c)
    n1x, n1y, n1z = _fnormal(P, b, a, d)
    sx = n0x + n1x
    sy = n0y + n1y
    sz = n0z + n1z
    m0x, m0y, m0z = _fnormal(P, a, d, c)
    m1x, m1y, m1z = _fnormal(P, d, b, c)
    return m0x * sx + m0y * sy + m0z * sz <= 0.0 or m1x * sx + m1y * sy + m1z * sz <= 0.0


@njit(nogil=True, cache=True)
def _d2(P, a, b):
    dx = P[a, 0] - P[b, 0]
    dy = P[a, 1] - P[b, 1]
    dz = P[a, 2] - P[b, 2]
    return dx * dx + dy * dy + dz * dz


@njit(nogil=True, cache=True, inline="always")
def _split(h, w):
    P, F, opp, vhe, val, vb, sel, lock = w.P, w.F, w.opp, w.vhe, w.val, w.vb, w.sel, w.lock
    Lv, vface, vbe, moved, forig, alive, cnt = w.Lv, w.vface, w.vbe, w.moved, w.forig, w.alive, w.cnt
    f0 = h // 3
    i = h % 3
    a = F[f0, i]
    b = F[f0, (i + 1) % 3]
    c = F[f0, (i + 2) % 3]
    x_bc = opp[3 * f0 + (i + 1) % 3]
    x_ca = opp[3 * f0 + (i + 2) % 3]
    t = opp[h]
    m = cnt[0]
    cnt[0] += 1
    for k in range(3):
        P[m, k] = 0.5 * (P[a, k] + P[b, k])
    Lv[m] = 0.5 * (Lv[a] + Lv[b])
    sel[m] = True
    lock[m] = False
    vb[m] = t == -1
    moved[m] = True
    alive[m] = True
    w.vorig[m] = -1
    vface[m] = forig[f0] if forig[f0] >= 0 else vface[a]  # an untouched input face holds m
    vbe[m] = vbe[a] if vb[a] else vbe[b]
    g0 = cnt[1]
    cnt[1] += 1
    F[f0, 0] = a
    F[f0, 1] = m
    F[f0, 2] = c
    F[g0, 0] = m
    F[g0, 1] = b
    F[g0, 2] = c
    opp[3 * g0 + 1] = x_bc
    if x_bc >= 0:
        opp[x_bc] = 3 * g0 + 1
    opp[3 * f0 + 2] = x_ca
    if x_ca >= 0:
        opp[x_ca] = 3 * f0 + 2
    opp[3 * f0 + 1] = 3 * g0 + 2
    opp[3 * g0 + 2] = 3 * f0 + 1
    forig[f0] = -1
    forig[g0] = -1
    if t == -1:
        opp[3 * f0] = -1
        opp[3 * g0] = -1
        val[m] = 3
        val[c] += 1
    else:
        f1 = t // 3
        j = t % 3
        d = F[f1, (j + 2) % 3]
        x_ad = opp[3 * f1 + (j + 1) % 3]
        x_db = opp[3 * f1 + (j + 2) % 3]
        g1 = cnt[1]
        cnt[1] += 1
        F[f1, 0] = b
        F[f1, 1] = m
        F[f1, 2] = d
        F[g1, 0] = m
        F[g1, 1] = a
        F[g1, 2] = d
        opp[3 * g1 + 1] = x_ad
        if x_ad >= 0:
            opp[x_ad] = 3 * g1 + 1
        opp[3 * f1 + 2] = x_db
        if x_db >= 0:
            opp[x_db] = 3 * f1 + 2
        opp[3 * f1 + 1] = 3 * g1 + 2
        opp[3 * g1 + 2] = 3 * f1 + 1
        opp[3 * f0] = 3 * g1
        opp[3 * g1] = 3 * f0
        opp[3 * g0] = 3 * f1
        opp[3 * f1] = 3 * g0
        forig[f1] = -1
        forig[g1] = -1
        val[m] = 4
        val[c] += 1
        val[d] += 1
        vhe[d] = 3 * f1 + 2
    vhe[a] = 3 * f0
    vhe[b] = 3 * g0 + 1
    vhe[c] = 3 * f0 + 2
    vhe[m] = 3 * g0


#: A new vertex's projection onto the input is kept only if neither half of the split edge is longer
#: than this fraction of it (see :func:`_place_new`).
_HALF_MAX = 0.75
#: :func:`split_long_edges` stops after this many passes (longest-edge bisection needs about two per
#: halving of the longest edge; a safety bound, never reached on the bench meshes).
_SPLIT_PASSES = 64


@njit(nogil=True, cache=True, inline="always")
def _place_new(w, surf, m, a, b):
    """Put the vertex ``m`` just made at the midpoint of edge (a, b) on the input :class:`Surface`
    ``surf``, so that its input face is known before the next operation moves it: exactly on the input
    edge when a and b are unmoved input vertices joined by an input edge, else by
    :func:`radmesh.remesh._project.project_vertex` from the input face it inherited. Otherwise the
    projection after smoothing would start from an endpoint's input face, which next to a sharp, thin
    feature of the input can be on its far side, and land there (a fold).

    A projection that leaves either half longer than ``_HALF_MAX`` of the edge (the midpoint's closest
    input point is near an endpoint, or far to one side) is undone: the vertex stays at the midpoint,
    off the surface until the projection after smoothing, with the input face it found. Bisection
    then always shortens the edge, so the split passes end."""
    if not (w.moved[a] or w.moved[b]):
        ia = w.vorig[a]
        ib = w.vorig[b]
        V0, F0, opp0, vstart = surf.V, surf.F, surf.opp, surf.vstart
        for k in range(vstart[ia], vstart[ia + 1]):
            g = surf.vfaces[k]
            for c in range(3):
                if F0[g, c] != ib:
                    continue
                for j in range(3):
                    w.bary[m, j] = 0.0
                ca = 0 if F0[g, 0] == ia else (1 if F0[g, 1] == ia else 2)
                w.bary[m, ca] = 0.5
                w.bary[m, c] = 0.5
                w.vface[m] = g
                x, y, z = _point(V0, F0, g, w.bary[m, 0], w.bary[m, 1], w.bary[m, 2])
                w.P[m, 0] = x
                w.P[m, 1] = y
                w.P[m, 2] = z
                if w.vb[m]:
                    hb = 3 * g + ca if (ca + 1) % 3 == c else 3 * g + c
                    if opp0[hb] == -1:
                        w.vbe[m] = hb
                return
    mx = w.P[m, 0]
    my = w.P[m, 1]
    mz = w.P[m, 2]
    project_vertex(w, surf, m)
    lim = _HALF_MAX * _HALF_MAX * _d2(w.P, a, b)
    if _d2(w.P, m, a) > lim or _d2(w.P, m, b) > lim:
        w.P[m, 0] = mx
        w.P[m, 1] = my
        w.P[m, 2] = mz


@njit(nogil=True, cache=True)
def split_long_edges(w, hi, after_refine=False, surf=None):
    """Split (at the midpoint) every eligible edge of the :class:`Work` mesh ``w`` longer than
    ``hi * L_edge`` until none is left.

    Each pass splits the edges that are the longest of both their faces (longest-edge bisection), so
    repeated passes never create slivers. With ``after_refine`` the call follows
    :func:`refine_long_edges` with the same ``hi``, which split every eligible long edge and marked
    ``tch[v] = 1`` on each vertex whose faces it changed: a long eligible edge can only be left in a
    face with such a vertex, so the first pass visits only those (later passes always visit only the
    faces the previous pass changed).

    With ``surf`` (the input :class:`radmesh.remesh._project.Surface`) each new vertex is put on the
    input surface at once (:func:`_place_new`). At most ``_SPLIT_PASSES`` passes run.

    Returns ``(status, n_split)``; status 1 means the arrays are full: grow them and call again, and the
    call resumes exactly where it stopped (so the result does not depend on the initial capacity).
    """
    P, F, opp, sel, Lv, cnt, tch = w.P, w.F, w.opp, w.sel, w.Lv, w.cnt, w.tch
    total = 0
    # pass p marks the vertices of the faces it changes with tch = p + 1 and visits the faces with a
    # vertex marked by pass p - 1 or p (pass 1 with after_refine: by refine_long_edges, tch = 1)
    if cnt[4] == 0:
        # fresh call (cnt[3:6] hold the position of a call interrupted by full arrays)
        if not after_refine:
            for v in range(cnt[0]):
                tch[v] = 0
        pas = 1
        ns = 0
        f = 0
    else:
        f = cnt[3]
        pas = cnt[4]
        ns = cnt[5]
    while True:
        while f < cnt[1]:
            if F[f, 0] >= 0 and ((pas == 1 and not after_refine) or tch[F[f, 0]] >= pas
                                 or tch[F[f, 1]] >= pas or tch[F[f, 2]] >= pas):
                for i in range(3):
                    h = 3 * f + i
                    t = opp[h]
                    if t != -1 and t < h:
                        continue
                    a = F[f, i]
                    b = F[f, (i + 1) % 3]
                    if not (sel[a] and sel[b]):
                        continue
                    c = F[f, (i + 2) % 3]
                    if not sel[c]:
                        continue
                    if t != -1:
                        d = F[t // 3, (t % 3 + 2) % 3]
                        if not sel[d] or d == c:
                            continue
                    L = 0.5 * (Lv[a] + Lv[b]) * hi
                    lab = _d2(P, a, b)
                    if lab <= L * L:
                        continue
                    # longest-edge bisection: split only an edge that is the longest of both its faces,
                    # otherwise arbitrary-order midpoint splits breed slivers
                    if lab < _d2(P, b, c) or lab < _d2(P, c, a):
                        continue
                    if t != -1:
                        if lab < _d2(P, a, d) or lab < _d2(P, d, b):
                            continue
                    if cnt[0] + 1 > P.shape[0] or cnt[1] + 2 > F.shape[0]:
                        cnt[3] = f
                        cnt[4] = pas
                        cnt[5] = ns
                        return 1, total + ns
                    _split(h, w)
                    if surf is not None:
                        _place_new(w, surf, cnt[0] - 1, a, b)
                    tch[a] = pas + 1
                    tch[b] = pas + 1
                    tch[c] = pas + 1
                    tch[cnt[0] - 1] = pas + 1
                    if t != -1:
                        tch[d] = pas + 1
                    ns += 1
                    break
            f += 1
        total += ns
        if ns == 0 or pas >= _SPLIT_PASSES:
            break
        pas += 1
        ns = 0
        f = 0
    cnt[4] = 0
    return 0, total


@njit(nogil=True, cache=True)
def compact(w):
    """Close the holes that collapses leave in the :class:`Work` mesh ``w``: renumber the alive vertices
    and faces in their slot order (so the output, and every kernel's visiting order, stay the same) and
    return the new ``(n_vertices, n_faces)``."""
    F, opp, vhe, cnt = w.F, w.opp, w.vhe, w.cnt
    nV = cnt[0]
    nF = cnt[1]
    newv = np.full(nV, -1, np.int64)
    k = 0
    for v in range(nV):
        if w.alive[v]:
            newv[v] = k
            k += 1
    newf = np.full(nF, -1, np.int64)
    m = 0
    for f in range(nF):
        if F[f, 0] >= 0:
            newf[f] = m
            m += 1
    for v in range(nV):
        j = newv[v]
        if j < 0 or j == v:
            continue
        for c in range(3):
            w.P[j, c] = w.P[v, c]
            w.bary[j, c] = w.bary[v, c]
        w.val[j] = w.val[v]
        w.vb[j] = w.vb[v]
        w.sel[j] = w.sel[v]
        w.lock[j] = w.lock[v]
        w.Lv[j] = w.Lv[v]
        w.vface[j] = w.vface[v]
        w.vbe[j] = w.vbe[v]
        w.moved[j] = w.moved[v]
        w.alive[j] = True
        w.vorig[j] = w.vorig[v]
        w.mark[j] = w.mark[v]
        vhe[j] = vhe[v]
    for j in range(k):
        h = vhe[j]
        if h >= 0:
            vhe[j] = 3 * newf[h // 3] + h % 3
    for v in range(k, nV):
        w.alive[v] = False
        vhe[v] = -1
    for f in range(nF):
        g = newf[f]
        if g < 0:
            continue
        for c in range(3):
            F[g, c] = newv[F[f, c]]
            o = opp[3 * f + c]
            opp[3 * g + c] = -1 if o < 0 else 3 * newf[o // 3] + o % 3
        w.forig[g] = w.forig[f]
    for f in range(m, nF):
        F[f, 0] = -1
    cnt[0] = k
    cnt[1] = m
    return k, m


#: Bits per axis of the grid that :func:`changed_face_keys` puts the face centroids on (keys below
#: 2^(3 * this)): a 2048^3 grid gives each face of a mesh of millions its own cell.
MORTON_BITS = 11


@njit(nogil=True, cache=True, inline="always")
def _spread3(x):
    """The low 21 bits of the non-negative integer ``x`` moved to every third bit (bit i to bit 3 i)."""
    k = np.uint64(x) & np.uint64(0x1FFFFF)
    k = (k | (k << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    k = (k | (k << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    k = (k | (k << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    k = (k | (k << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    return (k | (k << np.uint64(2))) & np.uint64(0x1249249249249249)


@njit(nogil=True, cache=True)
def _morton3(x, y, z):
    """Interleave the low 21 bits of three non-negative integers (a Morton / Z-order key): bit i of x,
    y, z goes to bit 3 i, 3 i + 1, 3 i + 2."""
    return _spread3(x) | (_spread3(y) << np.uint64(1)) | (_spread3(z) << np.uint64(2))


@njit(nogil=True, cache=True)
def radix_order(keys, bits):
    """The stable argsort of ``keys`` ((n,) uint64, each below 2^bits), by a least-significant-digit
    radix sort with 11-bit digits: ``ceil(bits / 11)`` linear passes instead of a comparison sort.

    Returns (n,) int64, equal to ``np.argsort(keys, kind="stable")``.
    """
    n = keys.shape[0]
    order = np.arange(n)
    k1 = keys.copy()
    o2 = np.empty(n, np.int64)
    k2 = np.empty(n, np.uint64)
    count = np.empty(2049, np.int64)
    mask = np.uint64(2047)
    shift = 0
    while shift < bits:
        sh = np.uint64(shift)
        count[:] = 0
        for i in range(n):
            count[np.int64((k1[i] >> sh) & mask) + 1] += 1
        for d in range(2048):
            count[d + 1] += count[d]
        for i in range(n):
            d = np.int64((k1[i] >> sh) & mask)
            j = count[d]
            count[d] = j + 1
            o2[j] = order[i]
            k2[j] = k1[i]
        order, o2 = o2, order
        k1, k2 = k2, k1
        shift += 11
    return order


@njit(nogil=True, cache=True)
def changed_face_keys(w):
    """The changed faces of the :class:`Work` mesh ``w`` (alive, ``forig < 0``) in slot order and the Morton
    key of each one's centroid on a 2^MORTON_BITS grid over their bounding box: ``(faces (m,) int64,
    keys (m,) uint64)``; ``faces[radix_order(keys, 3 * MORTON_BITS)]`` is the input of :func:`reorder`."""
    P, F, forig, cnt = w.P, w.F, w.forig, w.cnt
    nF = cnt[1]
    m = 0
    for f in range(nF):
        if F[f, 0] >= 0 and forig[f] < 0:
            m += 1
    faces = np.empty(m, np.int64)
    C = np.empty((m, 3))
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    m = 0
    for f in range(nF):
        if F[f, 0] >= 0 and forig[f] < 0:
            faces[m] = f
            for k in range(3):
                c = P[F[f, 0], k] + P[F[f, 1], k] + P[F[f, 2], k]
                C[m, k] = c
                lo[k] = min(lo[k], c)
                hi[k] = max(hi[k], c)
            m += 1
    keys = np.empty(m, np.uint64)
    sc = np.empty(3)
    for k in range(3):
        sc[k] = ((1 << MORTON_BITS) - 1) / (hi[k] - lo[k]) if hi[k] > lo[k] else 0.0
    for j in range(m):
        keys[j] = _morton3(int((C[j, 0] - lo[0]) * sc[0]), int((C[j, 1] - lo[1]) * sc[1]),
                           int((C[j, 2] - lo[2]) * sc[2]))
    return faces, keys


@njit(nogil=True, cache=True)
def reorder(w, changed):
    """Compact the :class:`Work` mesh ``w`` (like :func:`compact`) into a memory order that keeps
    neighbours close: the untouched input faces first, in slot order, then the ``changed`` faces (every
    alive face with ``forig < 0``) in the given order; the input vertices (``vorig >= 0``) first, in slot
    order, then the new ones in the order the faces first use them.

    The kernels walk one-rings and scan faces in slot order; after a refinement the new faces sit at the
    end of the arrays, far from their neighbours, and an order along a space-filling curve
    (:func:`changed_face_keys`) makes those walks cache friendly. Untouched faces and input vertices keep
    their relative order (the output order of :func:`radmesh.remesh._assemble.assemble` relies on it).
    Returns the new ``(n_vertices, n_faces)``.
    """
    F, opp, vhe, cnt = w.F, w.opp, w.vhe, w.cnt
    nV = cnt[0]
    nF = cnt[1]
    newf = np.full(nF, -1, np.int64)
    order = np.empty(nF, np.int64)
    m = 0
    for f in range(nF):
        if F[f, 0] >= 0 and w.forig[f] >= 0:
            newf[f] = m
            order[m] = f
            m += 1
    for j in range(changed.shape[0]):
        f = changed[j]
        newf[f] = m
        order[m] = f
        m += 1
    newv = np.full(nV, -1, np.int64)
    vorder = np.empty(nV, np.int64)
    k = 0
    for v in range(nV):
        if w.alive[v] and w.vorig[v] >= 0:
            newv[v] = k
            vorder[k] = v
            k += 1
    for j in range(m):
        f = order[j]
        for c in range(3):
            v = F[f, c]
            if newv[v] < 0:
                newv[v] = k
                vorder[k] = v
                k += 1
    for v in range(nV):
        if w.alive[v] and newv[v] < 0:
            newv[v] = k
            vorder[k] = v
            k += 1
    # vertices (scratch arrays mark, tch, Q, W are not carried: every kernel resets what it reads)
    P = w.P[:nV].copy()
    bary = w.bary[:nV].copy()
    val = w.val[:nV].copy()
    vb = w.vb[:nV].copy()
    sel = w.sel[:nV].copy()
    lock = w.lock[:nV].copy()
    Lv = w.Lv[:nV].copy()
    vface = w.vface[:nV].copy()
    vbe = w.vbe[:nV].copy()
    moved = w.moved[:nV].copy()
    vorig = w.vorig[:nV].copy()
    he = vhe[:nV].copy()
    for j in range(k):
        v = vorder[j]
        for c in range(3):
            w.P[j, c] = P[v, c]
            w.bary[j, c] = bary[v, c]
        w.val[j] = val[v]
        w.vb[j] = vb[v]
        w.sel[j] = sel[v]
        w.lock[j] = lock[v]
        w.Lv[j] = Lv[v]
        w.vface[j] = vface[v]
        w.vbe[j] = vbe[v]
        w.moved[j] = moved[v]
        w.alive[j] = True
        w.vorig[j] = vorig[v]
        h = he[v]
        vhe[j] = -1 if h < 0 else 3 * newf[h // 3] + h % 3
    for v in range(k, nV):
        w.alive[v] = False
        vhe[v] = -1
    # faces
    F0 = F[:nF].copy()
    opp0 = opp[:3 * nF].copy()
    forig = w.forig[:nF].copy()
    for g in range(m):
        f = order[g]
        for c in range(3):
            F[g, c] = newv[F0[f, c]]
            o = opp0[3 * f + c]
            opp[3 * g + c] = -1 if o < 0 else 3 * newf[o // 3] + o % 3
        w.forig[g] = forig[f]
    for f in range(m, nF):
        F[f, 0] = -1
    cnt[0] = k
    cnt[1] = m
    return k, m


@njit(nogil=True, cache=True, inline="always")
def _edge_long(p, smove, c, d, f0, f1, Le2, P, F, g):
    """Whether face ``g // 3`` of a fan (other than f0, f1) gets an edge longer than ``sqrt(Le2)`` when the
    fan's vertex moves to ``p`` (with ``smove`` False the edges to c and d exist already)."""
    fg = g // 3
    if fg == f0 or fg == f1:
        return False
    px, py, pz = p
    y = _tgt(F, g)
    ax = P[y, 0] - px
    ay = P[y, 1] - py
    az = P[y, 2] - pz
    if ax * ax + ay * ay + az * az > Le2 and (smove or (y != c and y != d)):
        return True
    z = _src(F, prv(g))
    bx = P[z, 0] - px
    by = P[z, 1] - py
    bz = P[z, 2] - pz
    return bx * bx + by * by + bz * bz > Le2 and (smove or (z != c and z != d))


@njit(nogil=True, cache=True, inline="always")
def _fan_lengths(v, p, smove, c, d, f0, f1, Le2, P, F, opp, vhe, buf):
    """:func:`fan` of ``v`` into ``buf`` that stops at the first face that :func:`_edge_long` rejects:
    the fan size, or -1 on a rejection or a full buffer (most collapse candidates are rejected here, so
    the rest of their fan is never walked)."""
    h0 = vhe[v]
    n = 0
    h = h0
    while True:
        if n >= buf.shape[0] or _edge_long(p, smove, c, d, f0, f1, Le2, P, F, h):
            return -1
        buf[n] = h
        n += 1
        o = opp[h]
        if o == -1:
            break
        h = nxt(o)
        if h == h0:
            return n
    h = h0
    while True:
        q = opp[prv(h)]
        if q == -1:
            break
        h = q
        if n >= buf.shape[0] or _edge_long(p, smove, c, d, f0, f1, Le2, P, F, h):
            return -1
        buf[n] = h
        n += 1
    return n


@njit(nogil=True, cache=True, inline="always")
def _normals_ok(p, f0, f1, Le2, cos_min, P, F, fb, n):
    """Whether no face in fan ``fb[:n]`` (other than f0, f1) degenerates or turns its normal by more than
    ``acos(cos_min)`` when the fan's vertex moves to ``p``."""
    px, py, pz = p
    for k in range(n):
        g = fb[k]
        fg = g // 3
        if fg == f0 or fg == f1:
            continue
        y = _tgt(F, g)
        z = _src(F, prv(g))
        ox, oy, oz = _fnormal(P, F[fg, 0], F[fg, 1], F[fg, 2])
        ax = P[y, 0] - px
        ay = P[y, 1] - py
        az = P[y, 2] - pz
        bx = P[z, 0] - px
        by = P[z, 1] - py
        bz = P[z, 2] - pz
        nx, ny, nz = _cross(ax, ay, az, bx, by, bz)
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        on = np.sqrt(ox * ox + oy * oy + oz * oz)
        if nn <= 1e-14 * Le2:
            return False
        if nx * ox + ny * oy + nz * oz <= cos_min * nn * on:
            return False
    return True


@njit(nogil=True, cache=True, inline="always")
def _collapse_ok(r, s, p, smove, c, d, bedge, f0, f1, Le2, cos_min, w):
    """Link condition, new edge lengths and face-normal turns for collapsing r into s at ``p``."""
    P, F, opp, vhe, mark, cnt, buf, buf2 = w.P, w.F, w.opp, w.vhe, w.mark, w.cnt, w.buf, w.buf2
    px, py, pz = p
    # cheapest tests first: the new edges to the opposite vertices (they already exist if s stays put),
    # then the new edge lengths (nearly every rejection), then the face turns and the link condition
    if smove:
        dx = P[c, 0] - px
        dy = P[c, 1] - py
        dz = P[c, 2] - pz
        if dx * dx + dy * dy + dz * dz > Le2:
            return False, 0, 0
        if not bedge:
            dx = P[d, 0] - px
            dy = P[d, 1] - py
            dz = P[d, 2] - pz
            if dx * dx + dy * dy + dz * dz > Le2:
                return False, 0, 0
    nr = _fan_lengths(r, p, smove, c, d, f0, f1, Le2, P, F, opp, vhe, buf)
    if nr < 0:
        return False, 0, 0
    if smove:
        ns = _fan_lengths(s, p, smove, c, d, f0, f1, Le2, P, F, opp, vhe, buf2)
    else:
        ns = fan(s, opp, vhe, buf2)
    if ns < 0:
        return False, 0, 0
    if not _normals_ok(p, f0, f1, Le2, cos_min, P, F, buf, nr):
        return False, 0, 0
    if smove and not _normals_ok(p, f0, f1, Le2, cos_min, P, F, buf2, ns):
        return False, 0, 0
    # link condition: a and b share exactly the vertices opposite the edge
    st = cnt[2]
    cnt[2] += 2
    for k in range(nr):
        g = buf[k]
        mark[_tgt(F, g)] = st
        mark[_src(F, prv(g))] = st
    common = 0
    for k in range(ns):
        g = buf2[k]
        x = _tgt(F, g)
        if x != r and mark[x] == st:
            common += 1
            mark[x] = st + 1
        x = _src(F, prv(g))
        if x != r and mark[x] == st:
            common += 1
            mark[x] = st + 1
    if common != (1 if bedge else 2):
        return False, 0, 0
    return True, nr, ns


@njit(nogil=True, cache=True, inline="always")
def _try_collapse(h, w, rule):
    P, F, opp, vhe, val, vb, lock, Lv = w.P, w.F, w.opp, w.vhe, w.val, w.vb, w.lock, w.Lv
    moved, forig, alive, buf = w.moved, w.forig, w.alive, w.buf
    maxval = (buf.shape[0] - 16) // 2
    f0 = h // 3
    i = h % 3
    a = F[f0, i]
    b = F[f0, (i + 1) % 3]
    c = F[f0, (i + 2) % 3]
    t = opp[h]
    bedge = t == -1
    d = -1
    f1 = -1
    if not bedge:
        f1 = t // 3
        d = F[f1, (t % 3 + 2) % 3]
        if c == d:
            return False
    pa = lock[a] or (vb[a] and not bedge)
    pb = lock[b] or (vb[b] and not bedge)
    if pa and pb:
        return False
    if bedge:
        if val[c] - 1 < 3:
            return False
        newval = val[a] + val[b] - 3
    else:
        if val[c] - 1 < 3 or val[d] - 1 < 3:
            return False
        newval = val[a] + val[b] - 4
    if newval < 3 or newval > maxval:
        return False
    Le = 0.5 * (Lv[a] + Lv[b]) * rule.max_edge
    Le2 = Le * Le
    ok = False
    nr = 0
    ns = 0
    s = -1
    r = -1
    px = 0.0
    py = 0.0
    pz = 0.0
    smove = False
    for attempt in range(2):
        if not pa and not pb and rule.midpoint:
            if attempt == 1:
                break
            # keep the smaller slot: input vertices come first, so they survive where they can
            s = min(a, b)
            r = max(a, b)
            px = 0.5 * (P[a, 0] + P[b, 0])
            py = 0.5 * (P[a, 1] + P[b, 1])
            pz = 0.5 * (P[a, 2] + P[b, 2])
            smove = True
        else:
            if pa or pb:
                if attempt == 1:
                    break
                s = a if pa else b
            else:
                # both free, no midpoint: try keeping either endpoint
                s = min(a, b) if attempt == 0 else max(a, b)
            r = b if s == a else a
            px = P[s, 0]
            py = P[s, 1]
            pz = P[s, 2]
            smove = False
        ok, nr, ns = _collapse_ok(r, s, (px, py, pz), smove, c, d, bedge, f0, f1, Le2, rule.cos_min, w)
        if ok:
            break
    if not ok:
        return False
    # --- perform the collapse
    o1 = opp[3 * f0 + (i + 1) % 3]
    o2 = opp[3 * f0 + (i + 2) % 3]
    if o1 >= 0:
        opp[o1] = o2
    if o2 >= 0:
        opp[o2] = o1
    p1 = -1
    p2 = -1
    if not bedge:
        j = t % 3
        p1 = opp[3 * f1 + (j + 1) % 3]
        p2 = opp[3 * f1 + (j + 2) % 3]
        if p1 >= 0:
            opp[p1] = p2
        if p2 >= 0:
            opp[p2] = p1
    for k in range(nr):
        fg = buf[k] // 3
        if fg == f0 or fg == f1:
            continue
        for j in range(3):
            if F[fg, j] == r:
                F[fg, j] = s
        forig[fg] = -1
    F[f0, 0] = -1
    forig[f0] = -1
    if not bedge:
        F[f1, 0] = -1
        forig[f1] = -1
    if smove:
        P[s, 0] = px
        P[s, 1] = py
        P[s, 2] = pz
        moved[s] = True
    vb[s] = vb[s] or vb[r]
    alive[r] = False
    vhe[r] = -1
    val[s] = newval
    val[c] -= 1
    vhe[c] = o1 if o1 >= 0 else nxt(o2)
    if not bedge:
        val[d] -= 1
        vhe[d] = p1 if p1 >= 0 else nxt(p2)
    vhe[s] = o2 if o2 >= 0 else nxt(o1)
    return True


@njit(nogil=True, cache=True)
def collapse_short_edges(w, rule):
    """Collapse eligible edges of the :class:`Work` mesh ``w`` shorter than ``rule.below * L_edge``;
    return the number of collapses.

    A collapse is rejected when it would create an edge longer than ``rule.max_edge * L_edge``, turn a
    face normal by more than ``acos(rule.cos_min)``, break the link condition (non-manifold result) or
    leave a vertex of valence < 3. Locked and boundary vertices keep their position (a boundary edge
    collapses to its midpoint). With ``rule.midpoint`` False the survivor always keeps its position (no
    re-projection needed); a survivor placed at a midpoint is marked moved and stays there until the
    projection after smoothing (``docs/method.md``). ``rule`` is a :class:`CollapseRule`.
    """
    P, F, opp, vhe, sel, Lv = w.P, w.F, w.opp, w.vhe, w.sel, w.Lv
    alive, cnt, tch, buf = w.alive, w.cnt, w.tch, w.buf
    lo = rule.below
    total = 0
    # tch[v] = the pass in which v's neighbourhood last changed; later passes only retry edges there
    for v in range(cnt[0]):
        tch[v] = 0
    for pas in range(1, rule.passes + 1):
        nc = 0
        for f in range(cnt[1]):
            if F[f, 0] < 0:
                continue
            for i in range(3):
                h = 3 * f + i
                t = opp[h]
                if t != -1 and t < h:
                    continue
                a = F[f, i]
                b = F[f, (i + 1) % 3]
                if not (sel[a] and sel[b]):
                    continue
                if pas > 1 and tch[a] < pas - 1 and tch[b] < pas - 1:
                    continue
                L = 0.5 * (Lv[a] + Lv[b]) * lo
                if _d2(P, a, b) >= L * L:
                    continue
                if _try_collapse(h, w, rule):
                    if pas < rule.passes:  # the survivor's new one-ring, for the next pass
                        s = a if alive[a] else b
                        n = fan(s, opp, vhe, buf)
                        tch[s] = pas
                        for k in range(n):
                            tch[_tgt(F, buf[k])] = pas
                            tch[_src(F, prv(buf[k]))] = pas
                    nc += 1
                    break
        total += nc
        if nc == 0:
            break
    return total


@njit(nogil=True, cache=True, inline="always")
def _edge_exists(c, d, F, opp, vhe, buf):
    """Whether edge (c, d) exists (True as well when c's fan is longer than ``buf``)."""
    return _half_edge_between(c, d, F, opp, vhe, buf.shape[0]) != -1


@njit(nogil=True, cache=True, inline="always")
def _flip(w, f, i):
    """Flip the interior edge ``3 f + i`` (a, b) of faces (a, b, c) and (b, a, d) into (a, d, c) and
    (d, b, c)."""
    F, opp, val, vhe, forig = w.F, w.opp, w.val, w.vhe, w.forig
    t = opp[3 * f + i]
    f1 = t // 3
    j = t % 3
    a = F[f, i]
    b = F[f, (i + 1) % 3]
    c = F[f, (i + 2) % 3]
    d = F[f1, (j + 2) % 3]
    x_bc = opp[3 * f + (i + 1) % 3]
    x_ca = opp[3 * f + (i + 2) % 3]
    x_ad = opp[3 * f1 + (j + 1) % 3]
    x_db = opp[3 * f1 + (j + 2) % 3]
    F[f, 0] = a
    F[f, 1] = d
    F[f, 2] = c
    F[f1, 0] = d
    F[f1, 1] = b
    F[f1, 2] = c
    opp[3 * f] = x_ad
    if x_ad >= 0:
        opp[x_ad] = 3 * f
    opp[3 * f + 2] = x_ca
    if x_ca >= 0:
        opp[x_ca] = 3 * f + 2
    opp[3 * f1] = x_db
    if x_db >= 0:
        opp[x_db] = 3 * f1
    opp[3 * f1 + 1] = x_bc
    if x_bc >= 0:
        opp[x_bc] = 3 * f1 + 1
    opp[3 * f + 1] = 3 * f1 + 2
    opp[3 * f1 + 2] = 3 * f + 1
    forig[f] = -1
    forig[f1] = -1
    val[a] -= 1
    val[b] -= 1
    val[c] += 1
    val[d] += 1
    vhe[a] = 3 * f
    vhe[d] = 3 * f + 1
    vhe[c] = 3 * f + 2
    vhe[b] = 3 * f1 + 1


@njit(nogil=True, cache=True)
def flip_valences(w, rule):
    """Flip interior edges of the :class:`Work` mesh ``w`` among selected vertices when that lowers the
    valence excess (the sum of squared deviations from the target valence).

    Target valence is 6 inside and 4 on a boundary. A flip is rejected when the new edge exists, a
    valence would drop below 3, a new face is degenerate or turns against the old ones, or the worse new
    triangle's quality is below ``rule.fix_q`` and worse than before. An edge whose worse triangle has
    face quality below ``rule.fix_q`` is also flipped when that raises the worse quality by 5 % (this
    removes the flat triangles that projection onto creases can leave), whatever it does to the
    valences. ``rule.valence`` False keeps only that quality rule. ``rule`` is a :class:`FlipRule`.
    Returns the number of flips.
    """
    P, F, opp, vhe, val, vb, sel, forig, cnt, buf, tch = (w.P, w.F, w.opp, w.vhe, w.val, w.vb, w.sel, w.forig,
                                                          w.cnt, w.buf, w.tch)
    fix_q = rule.fix_q
    use_valence = rule.valence
    total = 0
    nF = cnt[1]
    # faces below fix_q (the only ones the quality rule looks at)
    badf = np.zeros(nF, np.bool_)
    if fix_q > 0.0:
        for f in range(nF):
            if F[f, 0] >= 0:
                x = F[f, 0]
                y = F[f, 1]
                z = F[f, 2]
                ux, uy, uz = _fnormal(P, x, y, z)
                q = 3.4641016151377544 * np.sqrt(ux * ux + uy * uy + uz * uz) / (
                    _d2(P, x, y) + _d2(P, y, z) + _d2(P, z, x))
                badf[f] = q < fix_q
    for v in range(cnt[0]):
        tch[v] = 0
    for pas in range(1, rule.passes + 1):
        nfl = 0
        for f in range(nF):
            if F[f, 0] < 0:
                continue
            if pas > 1 and tch[F[f, 0]] < pas - 1 and tch[F[f, 1]] < pas - 1 and tch[F[f, 2]] < pas - 1:
                continue
            for i in range(3):
                h = 3 * f + i
                t = opp[h]
                if t == -1 or t < h:
                    continue
                f1 = t // 3
                if not use_valence and not (badf[f] or badf[f1]):
                    continue
                a = F[f, i]
                b = F[f, (i + 1) % 3]
                c = F[f, (i + 2) % 3]
                j = t % 3
                d = F[f1, (j + 2) % 3]
                if c == d or not (sel[a] and sel[b] and sel[c] and sel[d]):
                    continue
                if val[a] <= 3 or val[b] <= 3:
                    continue
                ta = 4 if vb[a] else 6
                tb = 4 if vb[b] else 6
                tc = 4 if vb[c] else 6
                td = 4 if vb[d] else 6
                before2 = ((val[a] - ta) ** 2 + (val[b] - tb) ** 2 + (val[c] - tc) ** 2
                           + (val[d] - td) ** 2)
                after2 = ((val[a] - 1 - ta) ** 2 + (val[b] - 1 - tb) ** 2 + (val[c] + 1 - tc) ** 2
                          + (val[d] + 1 - td) ** 2)
                vgood = use_valence and after2 < before2
                if not vgood and not (badf[f] or badf[f1]):
                    continue
                n0x, n0y, n0z = _fnormal(P, a, b, c)
                n1x, n1y, n1z = _fnormal(P, b, a, d)
                lab = _d2(P, a, b)
                lbc = _d2(P, b, c)
                lca = _d2(P, c, a)
                lad = _d2(P, a, d)
                ldb = _d2(P, d, b)
                # face quality 4*sqrt(3)*A / sum(l^2) = 2*sqrt(3)*|n| / sum(l^2)
                q0 = 3.4641016151377544 * np.sqrt(n0x * n0x + n0y * n0y + n0z * n0z) / (lab + lbc + lca)
                q1 = 3.4641016151377544 * np.sqrt(n1x * n1x + n1y * n1y + n1z * n1z) / (lab + lad + ldb)
                qold = min(q0, q1)
                if not vgood and qold >= fix_q:
                    continue
                sx = n0x + n1x
                sy = n0y + n1y
                sz = n0z + n1z
                m0x, m0y, m0z = _fnormal(P, a, d, c)
                m1x, m1y, m1z = _fnormal(P, d, b, c)
                if m0x * sx + m0y * sy + m0z * sz <= 0.0 or m1x * sx + m1y * sy + m1z * sz <= 0.0:
                    continue
                lcd = _d2(P, c, d)
                r0 = 3.4641016151377544 * np.sqrt(m0x * m0x + m0y * m0y + m0z * m0z) / (lad + lcd + lca)
                r1 = 3.4641016151377544 * np.sqrt(m1x * m1x + m1y * m1y + m1z * m1z) / (ldb + lbc + lcd)
                qnew = min(r0, r1)
                if vgood:
                    # a valence flip may not make a new triangle below fix_q (that the quality rule
                    # would flip back)
                    if qnew < fix_q and qnew < qold:
                        continue
                else:
                    # quality rule: the worse triangle must get clearly better
                    if qnew <= 1.05 * qold:
                        continue
                if _edge_exists(c, d, F, opp, vhe, buf):
                    continue
                _flip(w, f, i)
                if fix_q > 0.0:
                    badf[f] = r0 < fix_q
                    badf[f1] = r1 < fix_q
                tch[a] = pas
                tch[b] = pas
                tch[c] = pas
                tch[d] = pas
                nfl += 1
                break
        total += nfl
        if nfl == 0:
            break
    return total


@njit(nogil=True, cache=True)
def tangential_smooth(w, lam, cos_min):
    """One Jacobi sweep of tangential smoothing of the selected vertices of the :class:`Work` mesh ``w``.

    Interior vertices move towards the centroid of their neighbours (uniform Laplacian), projected onto
    the tangent plane (area-weighted normal); boundary vertices move along the boundary towards the
    midpoint of their two boundary neighbours. Locked vertices (selected vertices that share a face with
    an unselected one) stay put, so every face that touches an unselected vertex keeps its geometry bit
    for bit. Moves that would turn a face by more than ``acos(cos_min)`` are undone. ``lam`` is the step
    towards the target (1 = all the way). Returns the number of vertices moved.

    The neighbour centroid gives better shaped triangles than the area-weighted centroid of the incident
    faces' centroids (face quality mean 0.987 against 0.984 on a uniform sphere remeshed at its own
    edge length, 0.978 against 0.973 on the stretched spot at half its mean edge: bench/remesh_bench.py).
    """
    P, F, opp, vhe, vb, sel, lock = w.P, w.F, w.opp, w.vhe, w.vb, w.sel, w.lock
    alive, moved, cnt, buf, Q, W = w.alive, w.moved, w.cnt, w.buf, w.Q, w.W
    nV = cnt[0]
    nF = cnt[1]
    for v in range(nV):
        for k in range(7):
            W[v, k] = 0.0
    # face pass: each corner gets the other two corners (so an interior vertex sums every neighbour
    # twice) and the face's area-weighted normal
    for f in range(nF):
        if F[f, 0] < 0:
            continue
        x = F[f, 0]
        y = F[f, 1]
        z = F[f, 2]
        ux, uy, uz = _fnormal(P, x, y, z)
        sx = P[x, 0] + P[y, 0] + P[z, 0]
        sy = P[x, 1] + P[y, 1] + P[z, 1]
        sz = P[x, 2] + P[y, 2] + P[z, 2]
        for j in range(3):
            w = F[f, j]
            W[w, 0] += 2.0
            W[w, 1] += sx - P[w, 0]
            W[w, 2] += sy - P[w, 1]
            W[w, 3] += sz - P[w, 2]
            W[w, 4] += ux
            W[w, 5] += uy
            W[w, 6] += uz
    nmove = 0
    for v in range(nV):
        Q[v, 0] = P[v, 0]
        Q[v, 1] = P[v, 1]
        Q[v, 2] = P[v, 2]
        if not alive[v] or not sel[v] or lock[v] or vhe[v] < 0:
            continue
        if vb[v]:
            n = fan(v, opp, vhe, buf)
            x = -1
            y = -1
            for k in range(n):
                g = buf[k]
                if opp[g] == -1:
                    x = _tgt(F, g)
                if opp[prv(g)] == -1:
                    y = _src(F, prv(g))
            if x < 0 or y < 0:
                continue
            tx = P[x, 0] - P[y, 0]
            ty = P[x, 1] - P[y, 1]
            tz = P[x, 2] - P[y, 2]
            tn = np.sqrt(tx * tx + ty * ty + tz * tz)
            if tn == 0.0:
                continue
            tx /= tn
            ty /= tn
            tz /= tn
            dx = 0.5 * (P[x, 0] + P[y, 0]) - P[v, 0]
            dy = 0.5 * (P[x, 1] + P[y, 1]) - P[v, 1]
            dz = 0.5 * (P[x, 2] + P[y, 2]) - P[v, 2]
            s = lam * (tx * dx + ty * dy + tz * dz)
            Q[v, 0] = P[v, 0] + s * tx
            Q[v, 1] = P[v, 1] + s * ty
            Q[v, 2] = P[v, 2] + s * tz
        else:
            sa = W[v, 0]
            nx = W[v, 4]
            ny = W[v, 5]
            nz = W[v, 6]
            nn = np.sqrt(nx * nx + ny * ny + nz * nz)
            if sa == 0.0 or nn == 0.0:
                continue
            nx /= nn
            ny /= nn
            nz /= nn
            dx = W[v, 1] / sa - P[v, 0]
            dy = W[v, 2] / sa - P[v, 1]
            dz = W[v, 3] / sa - P[v, 2]
            dn = dx * nx + dy * ny + dz * nz
            Q[v, 0] = P[v, 0] + lam * (dx - dn * nx)
            Q[v, 1] = P[v, 1] + lam * (dy - dn * ny)
            Q[v, 2] = P[v, 2] + lam * (dz - dn * nz)
        nmove += 1
    # undo moves that turn a face too much; repeat since undoing one vertex changes its faces again
    for _round in range(4):
        nrej = 0
        for f in range(nF):
            if F[f, 0] < 0:
                continue
            x = F[f, 0]
            y = F[f, 1]
            z = F[f, 2]
            if (Q[x, 0] == P[x, 0] and Q[x, 1] == P[x, 1] and Q[x, 2] == P[x, 2]
                    and Q[y, 0] == P[y, 0] and Q[y, 1] == P[y, 1] and Q[y, 2] == P[y, 2]
                    and Q[z, 0] == P[z, 0] and Q[z, 1] == P[z, 1] and Q[z, 2] == P[z, 2]):
                continue
            ox, oy, oz = _fnormal(P, x, y, z)
            ux, uy, uz = _fnormal(Q, x, y, z)
            dot = ox * ux + oy * uy + oz * uz
            un2 = ux * ux + uy * uy + uz * uz
            # the new face is degenerate or turns by more than acos(cos_min) (compared squared: no sqrt)
            c2 = cos_min * cos_min * (ox * ox + oy * oy + oz * oz) * un2
            if cos_min >= 0.0:
                bad = dot <= 0.0 or dot * dot <= c2
            else:
                bad = dot < 0.0 and dot * dot >= c2
            if bad or un2 == 0.0:
                for j in range(3):
                    w = F[f, j]
                    Q[w, 0] = P[w, 0]
                    Q[w, 1] = P[w, 1]
                    Q[w, 2] = P[w, 2]
                nrej += 1
        if nrej == 0:
            break
    nmoved = 0
    for v in range(nV):
        if Q[v, 0] == P[v, 0] and Q[v, 1] == P[v, 1] and Q[v, 2] == P[v, 2]:
            continue
        P[v, 0] = Q[v, 0]
        P[v, 1] = Q[v, 1]
        P[v, 2] = Q[v, 2]
        moved[v] = True
        nmoved += 1
    return nmoved


@njit(nogil=True, cache=True)
def _quality(P, x, y, z):
    """Face quality 4 sqrt(3) A / (l1^2 + l2^2 + l3^2) of triangle (x, y, z): 1 when equilateral."""
    ux, uy, uz = _fnormal(P, x, y, z)
    s = _d2(P, x, y) + _d2(P, y, z) + _d2(P, z, x)
    if s == 0.0:
        return 0.0
    return 3.4641016151377544 * np.sqrt(ux * ux + uy * uy + uz * uz) / s


@njit(nogil=True, cache=True)
def _ring_quality(P, F, v, fb, n, px, py, pz):
    """Worst face quality over the faces of fan ``fb[:n]`` of ``v`` with ``v`` placed at ``p``, and the
    fan index of that face; ``(-1, -1)`` if a face would turn by 90 degrees or more."""
    qmin = 2.0
    kmin = -1
    for k in range(n):
        g = fb[k] // 3
        x0 = F[g, 0]
        x1 = F[g, 1]
        x2 = F[g, 2]
        ox, oy, oz = _fnormal(P, x0, x1, x2)
        y, z = _others(F, g, v)
        ax = P[y, 0] - px
        ay = P[y, 1] - py
        az = P[y, 2] - pz
        bx = P[z, 0] - px
        by = P[z, 1] - py
        bz = P[z, 2] - pz
        nx, ny, nz = _cross(ax, ay, az, bx, by, bz)
        if nx * ox + ny * oy + nz * oz <= 0.0:
            return -1.0, -1
        s = ax * ax + ay * ay + az * az + bx * bx + by * by + bz * bz + _d2(P, y, z)
        q = 3.4641016151377544 * np.sqrt(nx * nx + ny * ny + nz * nz) / s
        if q < qmin:
            qmin = q
            kmin = k
    return qmin, kmin


@njit(nogil=True, cache=True, inline="always")
def _others(F, g, v):
    """The two other corners (y, z) of face ``g``, in order after its corner ``v``."""
    if F[g, 0] == v:
        return F[g, 1], F[g, 2]
    if F[g, 1] == v:
        return F[g, 2], F[g, 0]
    return F[g, 0], F[g, 1]


@njit(nogil=True, cache=True)
def _apex(P, px, py, pz, y, z):
    """Apex of the equilateral triangle on edge (y, z), in the plane of (p, y, z), on p's side."""
    ex = P[z, 0] - P[y, 0]
    ey = P[z, 1] - P[y, 1]
    ez = P[z, 2] - P[y, 2]
    nx, ny, nz = _cross(P[y, 0] - px, P[y, 1] - py, P[y, 2] - pz, P[z, 0] - px, P[z, 1] - py, P[z, 2] - pz)
    ux, uy, uz = _cross(nx, ny, nz, ex, ey, ez)
    un = np.sqrt(ux * ux + uy * uy + uz * uz)
    mx = 0.5 * (P[y, 0] + P[z, 0])
    my = 0.5 * (P[y, 1] + P[z, 1])
    mz = 0.5 * (P[y, 2] + P[z, 2])
    if un == 0.0:
        return px, py, pz
    if ux * (px - mx) + uy * (py - my) + uz * (pz - mz) < 0.0:
        un = -un
    hgt = 0.8660254037844386 * np.sqrt(ex * ex + ey * ey + ez * ez) / un
    return mx + hgt * ux, my + hgt * uy, mz + hgt * uz


@njit(nogil=True, cache=True)
def _best_flip(w, f, q_f):
    """The edge of face ``f`` (quality ``q_f``) whose flip most raises the worse quality of its two
    triangles, and that worse quality after the flip; ``(-1, q_f)`` if no flip raises it."""
    P, F, opp, val, sel = w.P, w.F, w.opp, w.val, w.sel
    best_i = -1
    best_q = q_f
    for i in range(3):
        t = opp[3 * f + i]
        if t == -1:
            continue
        f1 = t // 3
        j = t % 3
        a = F[f, i]
        b = F[f, (i + 1) % 3]
        c = F[f, (i + 2) % 3]
        d = F[f1, (j + 2) % 3]
        if c == d or not sel[d] or val[a] <= 3 or val[b] <= 3:
            continue
        qold = min(q_f, _quality(P, b, a, d))
        if _flip_folds(P, a, b, c, d):
            continue
        qnew = min(_quality(P, a, d, c), _quality(P, d, b, c))
        if qnew > qold and qnew > best_q and not _edge_exists(c, d, F, opp, w.vhe, w.buf):
            best_q = qnew
            best_i = i
    return best_i, best_q


@njit(nogil=True, cache=True)
def _relocate(w, surf, v, n):
    """Move free vertex ``v`` (fan in ``w.buf[:n]``) on the input surface to raise the worst quality of
    its one-ring: a few steps, each towards the apex of the equilateral triangle on the far edge of the
    ring's worst face (or, first, the centroid of the neighbours), halving the step until the worst
    quality rises. Returns whether ``v`` moved."""
    P, F, buf, vface = w.P, w.F, w.buf, w.vface
    q0, kw = _ring_quality(P, F, v, buf, n, P[v, 0], P[v, 1], P[v, 2])
    best_q = q0
    px = P[v, 0]
    py = P[v, 1]
    pz = P[v, 2]
    bf = -1
    b0 = 0.0
    b1 = 0.0
    b2 = 0.0
    for it in range(8):
        if it == 0:
            cx = 0.0
            cy = 0.0
            cz = 0.0
            for kk in range(n):
                x = _tgt(F, buf[kk])
                cx += P[x, 0]
                cy += P[x, 1]
                cz += P[x, 2]
            cx /= n
            cy /= n
            cz /= n
        else:
            if kw < 0:
                break
            y, z = _others(F, buf[kw] // 3, v)
            cx, cy, cz = _apex(P, px, py, pz, y, z)
        improved = False
        for step in range(5):
            tt = 1.0 / (1 << step)
            fi, e0, e1, e2 = walk_to_surface(px + tt * (cx - px), py + tt * (cy - py), pz + tt * (cz - pz),
                                             vface[v] if bf < 0 else bf, surf.V, surf.F, surf.opp,
                                             surf.vstart, surf.vfaces)
            qx, qy, qz = _point(surf.V, surf.F, fi, e0, e1, e2)
            q, k2 = _ring_quality(P, F, v, buf, n, qx, qy, qz)
            if q > best_q + 1e-9:
                best_q = q
                kw = k2
                px = qx
                py = qy
                pz = qz
                bf = fi
                b0 = e0
                b1 = e1
                b2 = e2
                improved = True
                break
        if not improved and it > 0:
            break
    if bf < 0:
        return False
    P[v, 0] = px
    P[v, 1] = py
    P[v, 2] = pz
    vface[v] = bf
    w.bary[v, 0] = b0
    w.bary[v, 1] = b1
    w.bary[v, 2] = b2
    w.moved[v] = True
    return True


#: Faces below q_min + this next to a face that cannot be repaired have their far corners moved too.
_ROOM = 0.15


@njit(nogil=True, cache=True)
def remove_slivers(w, surf, q_min, rounds):
    """Raise every face of the :class:`Work` mesh ``w`` among selected vertices whose quality is below
    ``q_min``, by local moves that never lower the worst quality around them.

    For each such face, in order: flip the one of its edges that most raises the worse quality of the two
    triangles it bounds; else move one of its free corners (selected, not locked, not on a boundary) on
    the input surface ``surf`` (a :class:`radmesh.remesh._project.Surface`) where the worst quality of its
    one-ring is higher, without folding a face (see :func:`_relocate`); if the face is still below
    ``q_min``, also move the far corners of its corners' other faces that are barely above it, so the
    next sweep has room. Locked vertices never move, so a face against the selection border is repaired
    by moving its apex away from the long locked edge that it cannot split. ``rounds`` sweeps at most. Returns the number of flips and moves made.
    """
    P, F, opp, vhe, sel, lock, vb, buf = w.P, w.F, w.opp, w.vhe, w.sel, w.lock, w.vb, w.buf
    ring = np.empty(buf.shape[0], np.int64)
    total = 0
    for _round in range(rounds):
        nfix = 0
        for f in range(w.cnt[1]):
            if F[f, 0] < 0:
                continue
            if not (sel[F[f, 0]] and sel[F[f, 1]] and sel[F[f, 2]]):
                continue
            q_f = _quality(P, F[f, 0], F[f, 1], F[f, 2])
            if q_f >= q_min:
                continue
            i, _q = _best_flip(w, f, q_f)
            if i >= 0:
                _flip(w, f, i)
                nfix += 1
                continue
            for k in range(3):
                v = F[f, k]
                if lock[v] or vb[v] or not sel[v]:
                    continue
                n = fan(v, opp, vhe, buf)
                if n < 0:
                    continue
                if _relocate(w, surf, v, n):
                    nfix += 1
                    break
            if _quality(P, F[f, 0], F[f, 1], F[f, 2]) >= q_min:
                continue
            # its corners are held back by their other faces: move the far corners of those that are
            # barely above q_min, to make room for the next sweep
            for k in range(3):
                v = F[f, k]
                if lock[v] or vb[v] or not sel[v]:
                    continue
                n = fan(v, opp, vhe, buf)
                if n < 0:
                    continue
                for kk in range(n):
                    ring[kk] = buf[kk] // 3
                for kk in range(n):
                    g = ring[kk]
                    if g == f or _quality(P, F[g, 0], F[g, 1], F[g, 2]) >= q_min + _ROOM:
                        continue
                    for c in range(3):
                        u = F[g, c]
                        if u == F[f, 0] or u == F[f, 1] or u == F[f, 2] or lock[u] or vb[u] or not sel[u]:
                            continue
                        nu = fan(u, opp, vhe, buf)
                        if nu >= 0 and _relocate(w, surf, u, nu):
                            nfix += 1
        total += nfix
        if nfix == 0:
            break
    return total


@njit(nogil=True, cache=True)
def refine_long_edges(w, hi, surf=None):
    """Split every eligible edge of the :class:`Work` mesh ``w`` longer than ``hi * L_edge`` at its
    midpoint, all at once, then flip each edge that a split drew across a face, from the new vertex to an
    old one, when its two opposite vertices are both new: a face whose three edges were split becomes four similar triangles (red
    refinement) instead of the cascade of bisections :func:`split_long_edges` needs, which leaves many
    edges too short that the collapse step then removes again.

    Every vertex whose faces it changes gets ``tch[v] = 1``, every other one 0 (what
    ``split_long_edges(w, hi, after_refine=True)`` reads). With ``surf`` each new vertex is put on the
    input surface at once (:func:`_place_new`).

    Returns ``(status, n_split)``; status 1 means the arrays are too small for all the splits (nothing
    was changed): grow them and call again.
    """
    P, F, opp, vhe, val, sel, Lv, cnt, buf, tch = (w.P, w.F, w.opp, w.vhe, w.val, w.sel, w.Lv, w.cnt, w.buf,
                                                   w.tch)
    nF = cnt[1]
    for v in range(cnt[0]):
        tch[v] = 0
    ea = np.empty(3 * nF, np.int64)
    eb = np.empty(3 * nF, np.int64)
    n = 0
    for f in range(nF):
        if F[f, 0] < 0:
            continue
        for i in range(3):
            h = 3 * f + i
            t = opp[h]
            if t != -1 and t < h:
                continue
            a = F[f, i]
            b = F[f, (i + 1) % 3]
            c = F[f, (i + 2) % 3]
            if not (sel[a] and sel[b] and sel[c]):
                continue
            if t != -1:
                d = F[t // 3, (t % 3 + 2) % 3]
                if not sel[d] or d == c:
                    continue
            L = 0.5 * (Lv[a] + Lv[b]) * hi
            if _d2(P, a, b) <= L * L:
                continue
            ea[n] = a
            eb[n] = b
            n += 1
    if n == 0:
        return 0, 0
    if cnt[0] + n > P.shape[0] or cnt[1] + 2 * n > F.shape[0]:
        return 1, 0
    first = cnt[0]
    ns = 0
    for k in range(n):
        # splitting other edges keeps edge (a, b): find its half-edge in a's fan
        a = ea[k]
        b = eb[k]
        h = _half_edge_between(a, b, F, opp, vhe, buf.shape[0])
        tch[a] = 1
        tch[b] = 1
        if h < 0:
            continue
        tch[F[h // 3, (h % 3 + 2) % 3]] = 1
        t = opp[h]
        if t != -1:
            tch[F[t // 3, (t % 3 + 2) % 3]] = 1
        _split(h, w)
        if surf is not None:
            _place_new(w, surf, cnt[0] - 1, a, b)
        tch[cnt[0] - 1] = 1
        ea[ns] = a  # the parents of new vertex first + ns
        eb[ns] = b
        ns += 1
    for m in range(first, cnt[0]):
        for _rep in range(2):
            nn = fan(m, opp, vhe, buf)
            done = True
            for j in range(nn):
                g = buf[j]
                x = _tgt(F, g)
                t = opp[g]
                if x >= first or t == -1 or x == ea[m - first] or x == eb[m - first]:
                    continue  # only an edge across a split face, not half of a split edge
                y = _src(F, prv(g))
                z = F[t // 3, (t % 3 + 2) % 3]
                if y < first or z < first or val[x] <= 3 or val[m] <= 3:
                    continue
                if _flip_folds(P, m, x, y, z):
                    continue
                if _edge_exists(y, z, F, opp, vhe, w.buf2):
                    continue
                _flip(w, g // 3, g % 3)
                tch[x] = 1
                tch[y] = 1
                tch[z] = 1
                done = False
                break
            if done:
                break
    return 0, ns
