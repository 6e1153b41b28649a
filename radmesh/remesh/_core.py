"""Selection-restricted Botsch–Kobbelt isotropic remeshing with barycentric attribute transfer."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radmesh.remesh._assemble import assemble, input_maps, selected_area_and_lock
from radmesh.remesh._ops import collapse_short_edges, flip_valences, split_long_edges, tangential_smooth
from radmesh.remesh._project import interpolate_rows, project_vertices
from radmesh.remesh._topology import build_topology

#: Spare room in the working arrays, in faces of an ideal mesh at the target (they grow if needed).
_CAPACITY = 1.6
#: Botsch–Kobbelt bounds relative to the target length.
SPLIT_ABOVE = 4.0 / 3.0
COLLAPSE_BELOW = 4.0 / 5.0
#: A collapse or smoothing move may turn a face normal by at most acos(this).
_COS_COLLAPSE = 0.5
_COLLAPSE_PASSES = 1  # one sweep over the edges per iteration (BK); later iterations catch the rest
#: After the last iteration, edges shorter than this (x L) are collapsed onto an endpoint.
_CLEANUP_BELOW = 0.4
#: ... unless that makes an edge longer than this (x L): a slightly long edge beats a needle.
_CLEANUP_MAX = 1.6
_COS_SMOOTH = 0.0
#: Input boundary vertices whose boundary turns by more than acos(this) are kept as corners.
_CORNER_COS = 0.866
#: Relaxation sweeps per smoothing step and their step size.
_RELAX_SWEEPS = 6
_RELAX_SWEEPS_EARLY = 6  # in iterations before the last
_RELAX_LAMBDA = 1.0
#: A valence flip may not make the worse of its two triangles worse than this fraction of before.
_FLIP_Q_RATIO = 0.0
#: Sweeps over the edges in each flip step (later sweeps only revisit where flips happened).
_FLIP_PASSES = 4
#: Edges whose worse triangle is below this face quality are flipped when that improves it.
_FIX_Q = 0.5
_FIX_Q_LOOP = 0.5
#: Valence excess measured as the sum of squared (True) or absolute (False) deviations.
_VALENCE_SQ = True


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


class _State:
    """Working arrays with spare capacity (grown on demand by the split step)."""

    _V = ("P", "vhe", "val", "vb", "sel", "lock", "Lv", "vface", "vbe", "moved", "alive", "mark", "tch", "bary",
          "Q", "W")
    _F = ("F", "forig")

    def __init__(self, V, F, opp, vhe, val, vb, sel, lock, Lv, vface, vbe, capV, capF):
        nV, nF = len(V), len(F)

        def grow(a, cap, fill):
            out = np.empty((cap,) + a.shape[1:], a.dtype)
            out[: len(a)] = a
            out[len(a):] = fill
            return out

        self.P = grow(V, capV, 0.0)
        self.Q = np.empty((capV, 3))
        self.W = np.empty((capV, 7))
        self.vhe = grow(vhe, capV, -1)
        self.val = grow(val, capV, 0)
        self.vb = grow(vb, capV, False)
        self.sel = grow(sel, capV, False)
        self.lock = grow(lock, capV, False)
        self.Lv = grow(Lv, capV, 0.0)
        self.vface = grow(vface, capV, -1)
        self.vbe = grow(vbe, capV, -1)
        self.moved = np.zeros(capV, np.bool_)
        self.alive = np.zeros(capV, np.bool_)
        self.alive[:nV] = True
        self.mark = np.zeros(capV, np.int64)
        self.tch = np.zeros(capV, np.int64)
        self.bary = np.zeros((capV, 3))
        self.F = grow(F, capF, -1)
        self.forig = grow(np.arange(nF, dtype=np.int64), capF, -1)
        self.opp = grow(opp, 3 * capF, -1)
        # n_vertices, n_faces, stamp, and the resume point of an interrupted split call (face, pass, n)
        self.cnt = np.array([nV, nF, 1, 0, 0, 0], np.int64)

    def grow(self):
        capV = int(self.P.shape[0] * 1.6) + 64
        capF = int(self.F.shape[0] * 1.6) + 128
        for name in self._V:
            a = getattr(self, name)
            b = np.zeros((capV,) + a.shape[1:], a.dtype)
            b[: len(a)] = a
            if name in ("vhe", "vface", "vbe"):
                b[len(a):] = -1
            setattr(self, name, b)
        for name in self._F:
            a = getattr(self, name)
            b = np.full((capF,) + a.shape[1:], -1, a.dtype)
            b[: len(a)] = a
            setattr(self, name, b)
        b = np.full(3 * capF, -1, np.int64)
        b[: len(self.opp)] = self.opp
        self.opp = b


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


def remesh(vertices, faces, target_length, *, iterations: int = 2, selection=None, attributes=None,
           smooth: bool = True) -> RemeshResult:
    """Isotropic Botsch–Kobbelt remeshing restricted to a vertex selection, carrying attributes.

    Each iteration: split every eligible edge longer than 4/3·L (until none is left), collapse edges
    shorter than 4/5·L (rejecting collapses that would create an edge longer than 4/3·L, flip a face,
    break manifoldness or drop a valence below 3), flip edges towards valence 6 (4 on a boundary),
    smooth tangentially (area-weighted centroids) and project the moved vertices onto the input surface
    (boundary vertices onto the input boundary) by a local walk.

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
    S = _State(V, F, opp0, vhe, val, vb, sel, lock, Lv, vface, bout, capV, capF)
    maxval = max(32, 2 * int(val.max()))
    buf = np.empty(2 * maxval + 16, np.int64)
    buf2 = np.empty(2 * maxval + 16, np.int64)

    for it in range(iterations):
        while True:
            status, _n = split_long_edges(S.P, S.F, S.opp, S.vhe, S.val, S.vb, S.sel, S.lock, S.Lv,
                                          S.vface, S.vbe, S.moved, S.forig, S.alive, S.cnt, SPLIT_ABOVE,
                                          S.tch)
            if status == 0:
                break
            S.grow()
        collapse_short_edges(S.P, S.F, S.opp, S.vhe, S.val, S.vb, S.sel, S.lock, S.Lv, S.moved,
                             S.forig, S.alive, S.mark, S.cnt, COLLAPSE_BELOW, SPLIT_ABOVE, _COS_COLLAPSE,
                             maxval, buf, buf2, _COLLAPSE_PASSES, S.tch, True)
        flip_valences(S.P, S.F, S.opp, S.vhe, S.val, S.vb, S.sel, S.forig, S.cnt, buf, _FLIP_PASSES,
                      _FLIP_Q_RATIO, _FIX_Q_LOOP, True, S.tch, _VALENCE_SQ)
        if smooth:
            for _s in range(_RELAX_SWEEPS if it == iterations - 1 else _RELAX_SWEEPS_EARLY):
                tangential_smooth(S.P, S.F, S.opp, S.vhe, S.vb, S.sel, S.lock, S.alive, S.moved, S.cnt,
                                  buf, S.Q, S.W, _RELAX_LAMBDA, _COS_SMOOTH)
        project_vertices(S.P, S.vb, S.sel, S.alive, S.moved, S.vface, S.vbe, S.bary, S.cnt, V, F, opp0,
                         vstart, vfaces, bprev, bnext)

    # vertices are final (on the input surface); remove the very short edges projection can leave by
    # collapsing them onto an endpoint (no vertex moves), then flip what is still flat
    collapse_short_edges(S.P, S.F, S.opp, S.vhe, S.val, S.vb, S.sel, S.lock, S.Lv, S.moved, S.forig,
                         S.alive, S.mark, S.cnt, _CLEANUP_BELOW, _CLEANUP_MAX, _COS_COLLAPSE, maxval, buf,
                         buf2, 2, S.tch, False)
    flip_valences(S.P, S.F, S.opp, S.vhe, S.val, S.vb, S.sel, S.forig, S.cnt, buf, _FLIP_PASSES,
                  _FLIP_Q_RATIO, _FIX_Q, False, S.tch, _VALENCE_SQ)
    Vo, Fo, So, vo, fo, bf, bo = assemble(S.P, S.F, S.sel, S.alive, S.moved, S.forig, S.vface, S.bary,
                                          S.cnt, nV, F)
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
