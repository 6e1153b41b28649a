"""Selection-restricted Botsch–Kobbelt isotropic remeshing with barycentric attribute transfer."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from radmesh.remesh._assemble import assemble, input_maps, selected_area_and_lock
from radmesh.remesh._ops import (MORTON_BITS, CollapseRule, FlipRule, Work, changed_face_keys, collapse_short_edges,
                                 compact, flip_valences, radix_order, refine_long_edges, remove_slivers, reorder,
                                 split_long_edges, tangential_smooth)
from radmesh.remesh._project import Surface, interpolate_rows, project_vertices
from radmesh.remesh._topology import build_topology

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

#: Spare room in the working arrays, in faces of an ideal mesh at the target (they grow if needed).
_CAPACITY = 1.6
#: Botsch–Kobbelt bounds relative to the target length.
SPLIT_ABOVE = 4.0 / 3.0
COLLAPSE_BELOW = 4.0 / 5.0
#: Input boundary vertices whose boundary turns by more than acos(this) are kept as corners.
_CORNER_COS = 0.866
#: Relaxation sweeps per smoothing step, their step size, and the largest face turn a move may cause
#: (acos of this).
_RELAX_SWEEPS = 3
_RELAX_LAMBDA = 1.0
_COS_SMOOTH = 0.0
#: Each iteration: one sweep of BK collapses (later iterations catch the rest); a collapse may turn a face
#: normal by at most acos(0.5).
_COLLAPSE = CollapseRule(below=COLLAPSE_BELOW, max_edge=SPLIT_ABOVE, cos_min=0.5, passes=1, midpoint=True)
#: After the last iteration, edges shorter than 0.4 L are collapsed onto an endpoint (no vertex moves)
#: unless that makes an edge longer than 1.6 L: a slightly long edge beats a needle.
_CLEANUP = CollapseRule(below=0.4, max_edge=1.6, cos_min=0.5, passes=2, midpoint=False)
#: Valence flips (4 sweeps; edges whose worse triangle is below quality 0.5 are flipped when that improves
#: it), and after the cleanup only that quality rule.
_FLIP = FlipRule(passes=4, fix_q=0.5, valence=True)
_FLIP_QUALITY = FlipRule(passes=4, fix_q=0.5, valence=False)
#: The target at a selection-border vertex is at least this times its longest fixed border edge (the
#: edge is then inside the BK band 4/3 of the target).
_BORDER_GRADE = 0.75
#: The kernels skip deleted slots and keep their relative order, so compacting changes nothing but the
#: scan length: it runs once collapses have freed this fraction of the vertex slots (assemble compacts
#: the output).
_HOLES = 0.25
#: When the splits of an iteration appended more than this fraction of the faces, the arrays are
#: reordered along a space-filling curve (see radmesh.remesh._ops.reorder): the new faces otherwise sit
#: far from their neighbours in memory, and the one-ring walks of every later kernel miss the cache.
_REORDER = 0.25
#: Finally, faces below this quality are repaired by flips and vertex moves (at most this many sweeps).
_SLIVER_Q = 0.5
_SLIVER_ROUNDS = 8


@dataclass(frozen=True)
class RemeshResult:
    """Output of :func:`remesh`.

    Attributes:
        vertices: (V',3) float64. Vertices outside the selection are bit-identical to the input, in the
            same relative order; surviving input vertices come first (input order), new ones after.
        faces: (F',3) int64. Untouched input faces come first, in input order (every face with an
            unselected vertex is among them), then the faces the remesh made.
        selection: (V',) bool. True for vertices that come from a selected vertex or were born inside
            the selected region.
        attributes: (V',k) (same dtype and trailing shape as given) or None. Rows of untouched vertices
            are copied; every other row is the barycentric interpolation of the input rows at
            ``(bary_face, bary)``.
        face_origin: (F',) int64: the input face index of an untouched face (same three input vertices,
            never modified by an edge operation), -1 for a face made by the remesh.
        vertex_origin: (V',) int64: the input vertex index of an untouched vertex (same position and
            attributes, bit for bit), -1 for new or moved vertices.
        bary: (V',3) float64 and bary_face: (V',) int64: where each output vertex lies on the input
            surface, ``vertices[i] == bary[i] @ V_in[F_in[bary_face[i]]]`` (to rounding). An unreferenced
            input vertex has ``bary_face == -1``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    selection: np.ndarray
    attributes: np.ndarray | None
    face_origin: np.ndarray
    vertex_origin: np.ndarray
    bary: np.ndarray
    bary_face: np.ndarray


def _to_numpy(x):
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _grown(a, cap, fill):
    out = np.full((cap,) + a.shape[1:], fill, a.dtype)
    out[: len(a)] = a
    return out


#: Index dtype of the working arrays and of the input surface: the kernels' one-ring walks are bound by
#: memory latency, and 4-byte indices halve the memory they touch (a mesh has far fewer than 2^31
#: half-edges; the capacity estimate is capped at 5e7 faces).
_INDEX = np.int32
_FILL = dict(vhe=-1, vface=-1, vbe=-1, vorig=-1, F=-1, forig=-1, opp=-1)


def _check_room(capF: int) -> None:
    """Refuse working arrays whose half-edge indices would not fit :data:`_INDEX`."""
    if 3 * capF > np.iinfo(_INDEX).max:
        raise ValueError(f"the remeshed mesh would need room for {capF} faces, more than the remesher's "
                         f"{np.iinfo(_INDEX).max // 3} (raise target_length or remesh a smaller selection)")


def _work(V, F, opp, vhe, val, vb, sel, lock, Lv, vface, vbe, capV, capF, maxval) -> Work:
    """The working arrays with spare room for ``capV`` vertices and ``capF`` faces."""
    nV, nF = len(V), len(F)
    I = _INDEX
    F, opp, vhe, val, vface, vbe = (F.astype(I), opp.astype(I), vhe.astype(I), val.astype(I), vface.astype(I),
                                    vbe.astype(I))
    alive = np.zeros(capV, np.bool_)
    alive[:nV] = True
    return Work(P=_grown(V, capV, 0.0), F=_grown(F, capF, -1), opp=_grown(opp, 3 * capF, -1),
                vhe=_grown(vhe, capV, -1), val=_grown(val, capV, 0), vb=_grown(vb, capV, False),
                sel=_grown(sel, capV, False), lock=_grown(lock, capV, False), Lv=_grown(Lv, capV, 0.0),
                vface=_grown(vface, capV, -1), vbe=_grown(vbe, capV, -1), moved=np.zeros(capV, np.bool_),
                alive=alive, bary=np.zeros((capV, 3)), vorig=_grown(np.arange(nV, dtype=I), capV, -1),
                forig=_grown(np.arange(nF, dtype=I), capF, -1),
                mark=np.zeros(capV, I), tch=np.zeros(capV, I), Q=np.empty((capV, 3)),
                W=np.empty((capV, 7)), buf=np.empty(2 * maxval + 16, I),
                buf2=np.empty(2 * maxval + 16, I),
                # n_vertices, n_faces, stamp, and the resume point of an interrupted split (face, pass, n)
                cnt=np.array([nV, nF, 1, 0, 0, 0], np.int64))


def _grow(w: Work) -> Work:
    """``w`` with 1.6x the room (the kernels fill the arrays from the front, so the copy is exact)."""
    capV = int(w.P.shape[0] * 1.6) + 64
    capF = int(w.F.shape[0] * 1.6) + 128
    _check_room(capF)
    out = {}
    for name, a in w._asdict().items():
        if name in ("buf", "buf2", "cnt"):
            out[name] = a
        elif name == "opp":
            out[name] = _grown(a, 3 * capF, -1)
        elif name in ("F", "forig"):
            out[name] = _grown(a, capF, -1)
        else:
            out[name] = _grown(a, capV, _FILL.get(name, 0))
    return Work(**out)


def _graded_at_border(V, F, sel, Lv):
    """``Lv`` raised at the selection border to at least ``_BORDER_GRADE`` x its longest fixed edge.

    An edge between two selected vertices of a face that touches an unselected vertex never changes, and
    at a fine target it can be several times the target; the faces against it can only be good if their
    apex is far from it, so the target grows towards the border (new vertices inherit the mean target of
    the edge they split, which spreads the grading over a few rings).
    """
    T = F[~sel[F].all(1)]
    E = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    E = E[sel[E].all(1)]
    if not len(E):
        return Lv
    ell = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1) * _BORDER_GRADE
    out = Lv.copy()
    np.maximum.at(out, E[:, 0], ell)
    np.maximum.at(out, E[:, 1], ell)
    return out


def _identity_result(V, F, sel, attributes):
    nV = len(V)
    vface = np.full(nV, -1, np.int64)
    bary = np.zeros((nV, 3))
    if len(F):
        fl = F.ravel()
        order = np.arange(fl.size)[::-1]
        vface[fl[order]] = order // 3
        corner = np.full(nV, -1, np.int64)
        corner[fl[order]] = order % 3
        ref = vface >= 0
        bary[np.nonzero(ref)[0], corner[ref]] = 1.0
    return RemeshResult(vertices=V.copy(), faces=F.copy(), selection=sel.copy(),
                        attributes=None if attributes is None else attributes.copy(),
                        face_origin=np.arange(len(F), dtype=np.int64),
                        vertex_origin=np.arange(nV, dtype=np.int64), bary=bary, bary_face=vface)


def remesh(vertices: ArrayLike, faces: ArrayLike, target_length: float | np.ndarray, *, iterations: int = 2,
           selection: ArrayLike | None = None, attributes: np.ndarray | None = None,
           smooth: bool = True) -> RemeshResult:
    """Isotropic Botsch–Kobbelt remeshing restricted to a vertex selection, carrying attributes.

    Each iteration: split every eligible edge longer than 4/3·L (all at once with red refinement, then
    longest-edge bisection until none is left), collapse edges shorter than 4/5·L (rejecting collapses
    that would create an edge longer than 4/3·L, flip a face, break manifoldness or drop a valence
    below 3), flip edges towards valence 6 (4 on a boundary), smooth tangentially (towards the neighbour
    centroids) and project the moved vertices onto the input surface (boundary vertices onto the input
    boundary) by a local walk. Finally, very short edges are collapsed onto an endpoint and faces of
    quality below 0.5 are repaired by flips and vertex moves on the input surface.

    The fixed edges along the selection border cannot be split, so the target grows towards them
    (at least 0.75x the longest fixed edge at each border vertex) and the faces against them stay well
    shaped at fine targets.

    Only edges whose surrounding faces have all three vertices selected change, and selected vertices
    that share a face with an unselected one are not moved, so every face that touches an unselected
    vertex (its corners and their positions), every unselected vertex and its attribute row stay
    bit-identical.

    Args:
        vertices: (V,3) float array (numpy or tensor).
        faces: (F,3) integer array; an oriented edge- and vertex-manifold triangle mesh (boundaries and
            several components are fine).
        target_length: the target edge length L > 0, a float or a (V,) array of per-vertex targets
            (an edge uses the mean of its endpoints; new vertices inherit the mean).
        iterations: number of remeshing iterations (>= 0).
        selection: (V,) bool mask of remeshable vertices; None means all.
        attributes: optional (V,) or (V,k) float array carried to the output by barycentric
            interpolation on the input surface.
        smooth: run the tangential smoothing step.

    Returns:
        :class:`RemeshResult`.

    Raises:
        ValueError: ``target_length`` is not a positive finite number, or shapes do not match.
        MeshError: the mesh is non-manifold, inconsistently oriented or has degenerate faces.

    Example:
        >>> import numpy as np, trimesh
        >>> m = trimesh.creation.icosphere(3)
        >>> r = remesh(m.vertices, m.faces, 0.1, attributes=m.vertices)
        >>> bool(np.abs(r.attributes - r.vertices).max() < 1e-9)
        True
    """
    V = np.ascontiguousarray(_to_numpy(vertices), dtype=np.float64)
    Fa = _to_numpy(faces)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {V.shape}")
    if Fa.ndim != 2 or (Fa.size and Fa.shape[1] != 3):
        raise ValueError(f"faces must have shape (F, 3), got {Fa.shape}")
    if Fa.size and not np.issubdtype(Fa.dtype, np.integer):
        if not np.all(np.mod(Fa, 1) == 0):
            raise ValueError("faces must hold integer vertex indices")
    F = np.ascontiguousarray(Fa.reshape(-1, 3), dtype=np.int64)
    nV = len(V)
    if not np.all(np.isfinite(V)):
        bad = np.nonzero(~np.isfinite(V).all(1))[0][:5].tolist()
        raise ValueError(f"vertices contain NaN or inf (e.g. vertices {bad})")
    if not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
    L = _to_numpy(target_length).astype(np.float64)
    if L.ndim == 0:
        if not (np.isfinite(L) and L > 0):
            raise ValueError(f"target_length must be a positive finite number, got {float(L)!r}")
        Lv = np.full(nV, float(L))
    else:
        if L.shape != (nV,):
            raise ValueError(f"a per-vertex target_length must have shape ({nV},), got {L.shape}")
        if not (np.all(np.isfinite(L)) and np.all(L > 0)):
            raise ValueError("every per-vertex target_length must be a positive finite number")
        Lv = np.ascontiguousarray(L)
    if selection is None:
        sel = np.ones(nV, np.bool_)
    else:
        sel = _to_numpy(selection)
        if sel.shape != (nV,):
            raise ValueError(f"selection must have shape ({nV},), got {sel.shape}")
        sel = np.ascontiguousarray(sel.astype(np.bool_))
    A = None
    if attributes is not None:
        A = _to_numpy(attributes)
        if A.shape[:1] != (nV,) or A.ndim not in (1, 2):
            raise ValueError(f"attributes must have shape ({nV},) or ({nV}, k), got {A.shape}")
        if not np.issubdtype(A.dtype, np.floating):
            raise ValueError(f"attributes must be a float array, got dtype {A.dtype}")
    if nV and len(F) and (F.min() < 0 or F.max() >= nV):
        raise ValueError(f"faces index vertices outside [0, {nV})")

    opp0, vhe, val, vb = build_topology(F, nV)
    if iterations == 0 or not sel.any() or len(F) == 0:
        return _identity_result(V, F, sel, A)

    a_sel, lock = selected_area_and_lock(V, F, sel)
    Lv = _graded_at_border(V, F, sel, Lv)
    vstart, vfaces, vface, bout, bprev, bnext = input_maps(F, nV, opp0)
    # sharp boundary corners (turning by more than ~30 degrees) are kept where they are
    bv = np.nonzero(bout >= 0)[0]
    if len(bv):
        ho = bout[bv]
        hi = bprev[ho]
        nxt_v = F[ho // 3, (ho % 3 + 1) % 3]
        prv_v = F[hi // 3, hi % 3]
        e1 = V[bv] - V[prv_v]
        e2 = V[nxt_v] - V[bv]
        cosang = (e1 * e2).sum(1) / np.maximum(np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1),
                                               1e-300)
        lock[bv[cosang < _CORNER_COS]] = True

    # capacity from the selected area and the smallest target
    lmin = float(Lv[sel].min())
    est = int(min(a_sel / (0.433 * lmin ** 2), 5e7))  # faces of an ideal mesh at the target
    capF = len(F) + int(_CAPACITY * est) + 1024
    capV = nV + int(0.5 * _CAPACITY * est) + 512
    _check_room(capF)
    w = _work(V, F, opp0, vhe, val, vb, sel, lock, Lv, vface, bout, capV, capF, max(32, 2 * int(val.max())))
    surf = Surface(V, *(a.astype(_INDEX) for a in (F, opp0, vstart, vfaces, bprev, bnext)))

    holes = 0  # vertex slots freed by collapses since the last compact
    for _it in range(iterations):
        n_slots = int(w.cnt[1])
        while refine_long_edges(w, SPLIT_ABOVE, surf)[0] != 0:
            w = _grow(w)  # too small for all the splits (nothing changed yet)
        while split_long_edges(w, SPLIT_ABOVE, True, surf)[0] != 0:
            w = _grow(w)  # the arrays are full: the split resumes where it stopped
        if int(w.cnt[1]) - n_slots > _REORDER * n_slots:
            faces, keys = changed_face_keys(w)
            reorder(w, faces[radix_order(keys, 3 * MORTON_BITS)])
            holes = 0
        # midpoint survivors stay off the surface until the projection after smoothing (projecting each
        # at once cost 5-8% of the remesh and changed no fold test: docs/method.md)
        holes += collapse_short_edges(w, _COLLAPSE)
        if holes > _HOLES * w.cnt[0]:
            compact(w)
            holes = 0
        flip_valences(w, _FLIP)
        if smooth:
            for _s in range(_RELAX_SWEEPS):
                tangential_smooth(w, _RELAX_LAMBDA, _COS_SMOOTH)
        project_vertices(w, surf)

    # vertices are final (on the input surface); remove the very short edges projection can leave by
    # collapsing them onto an endpoint (no vertex moves), then flip what is still flat
    collapse_short_edges(w, _CLEANUP)
    flip_valences(w, _FLIP_QUALITY)
    remove_slivers(w, surf, _SLIVER_Q, _SLIVER_ROUNDS)
    Vo, Fo, So, vo, fo, bf, bo = assemble(w, F)
    Ao = None
    if A is not None:
        keep = vo >= 0
        Ao = np.empty((len(Vo),) + A.shape[1:], A.dtype)
        Ao[keep] = A[vo[keep]]
        rows = np.nonzero(~keep)[0]
        A2 = np.ascontiguousarray(A.reshape(nV, -1), dtype=np.float64)
        Ao.reshape(len(Vo), -1)[rows] = interpolate_rows(A2, F, bf, bo, rows)
    return RemeshResult(vertices=Vo, faces=Fo, selection=So, attributes=Ao, face_origin=fo,
                        vertex_origin=vo, bary=bo, bary_face=bf)
