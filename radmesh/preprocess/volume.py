"""Hole-closed volume of a vertex selection (the official code closes the holes with pymeshlab; this
closes each boundary loop with a fan, docs/method.md "Preprocessing")."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from radmesh.errors import MeshError
from radmesh.preprocess._ops import as_faces, as_selection, as_vertices

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def _signed_volume(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Σ a·(b×c)/6 over rows."""
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _boundary_loops(halfedges: np.ndarray) -> list[np.ndarray]:
    """Chain directed boundary edges (K,2) into closed vertex loops [v0, v1, ...] (edge vi→vi+1)."""
    outgoing: dict[int, list[int]] = {}
    for a, b in halfedges.tolist():
        outgoing.setdefault(a, []).append(b)
    loops: list[np.ndarray] = []
    while outgoing:
        start = next(iter(outgoing))
        loop = [start]
        cur = start
        while True:
            nxt_list = outgoing.get(cur)
            if not nxt_list:
                raise MeshError(f"selection boundary is not closed at vertex {cur}; the selected "
                                f"faces do not form a valid surface patch")
            nxt = nxt_list.pop()
            if not nxt_list:
                del outgoing[cur]
            if nxt == start:
                break
            loop.append(nxt)
            cur = nxt
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def selection_volume(V: ArrayLike, F: ArrayLike, selection: ArrayLike | None = None) -> float:
    """Volume enclosed by the selected surface after closing its holes.

    The selected faces are those whose 3 vertices are all selected. They are split into
    edge-connected components; every boundary loop of a component is closed by a fan from the
    loop's vertex centroid (exact for planar loops), and the component's volume is the absolute
    divergence-theorem volume Σ v1·(v2×v3)/6 of the closed surface. The result is the sum over
    components. A closed (watertight) selection gives the mesh's volume.

    Parameters
    ----------
    V : (V,3) float vertices. F : (F,3) int faces (consistently oriented).
    selection : (V,) bool mask, or None for the whole mesh.

    Returns
    -------
    float >= 0 (0.0 when no face is fully selected).

    Raises
    ------
    MeshError if a selected edge has more than two selected faces (non-manifold) or two selected
    faces traverse an edge in the same direction (inconsistent orientation).

    Example
    -------
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.]])
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> round(selection_volume(V, F), 12), round(selection_volume(V, F[[0, 1, 2]]), 12)
    (0.166666666667, 0.166666666667)
    """
    V = as_vertices(V)
    F = as_faces(F, V.shape[0])
    sel = as_selection(selection, V.shape[0])
    SF = F[sel[F].all(axis=1)] if F.shape[0] else F
    if SF.shape[0] == 0:
        return 0.0
    n = np.int64(V.shape[0])
    nf = SF.shape[0]
    he = np.concatenate([SF[:, [0, 1]], SF[:, [1, 2]], SF[:, [2, 0]]], axis=0)  # (3nf,2) directed
    he_face = np.tile(np.arange(nf), 3)
    und = np.sort(he, axis=1)
    ukey = und[:, 0] * n + und[:, 1]
    uniq, inv, counts = np.unique(ukey, return_inverse=True, return_counts=True)
    if np.any(counts > 2):
        k = uniq[np.flatnonzero(counts > 2)[0]]
        a, b = int(k // n), int(k % n)
        raise MeshError(f"selected faces are non-manifold: edge ({a}, {b}) has "
                        f"{int(counts[counts > 2][0])} selected faces; fix the mesh or the selection")
    dkey = he[:, 0] * n + he[:, 1]
    dk_sorted = np.sort(dkey)
    dup = dk_sorted[1:][dk_sorted[1:] == dk_sorted[:-1]]
    if dup.size:
        a, b = int(dup[0] // n), int(dup[0] % n)
        raise MeshError(f"selected faces are inconsistently oriented: two faces traverse edge "
                        f"({a}, {b}) in the same direction; reorient the mesh's faces")
    # face components over shared (manifold interior) edges
    interior = counts[inv] == 2
    order = np.argsort(inv[interior], kind="stable")
    paired_faces = he_face[interior][order].reshape(-1, 2)
    adj = sp.coo_matrix((np.ones(paired_faces.shape[0]), (paired_faces[:, 0], paired_faces[:, 1])),
                        shape=(nf, nf))
    n_comp, comp = connected_components(adj, directed=False)
    boundary = ~interior
    bd_he = he[boundary]
    bd_comp = comp[he_face[boundary]]
    total = 0.0
    for c in range(n_comp):
        faces_c = SF[comp == c]
        ref = V[np.unique(faces_c)].mean(axis=0)
        P = V - ref
        vol = _signed_volume(P[faces_c[:, 0]], P[faces_c[:, 1]], P[faces_c[:, 2]])
        for loop in _boundary_loops(bd_he[bd_comp == c]):
            centroid = P[loop].mean(axis=0)
            a = P[loop]
            b = P[np.roll(loop, -1)]
            # cap triangle (centroid, b, a) contains the twin b→a of each boundary edge a→b
            vol += _signed_volume(np.broadcast_to(centroid, a.shape), b, a)
        total += abs(vol)
    return float(total)
