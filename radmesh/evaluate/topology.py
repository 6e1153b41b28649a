"""Combinatorial mesh metrics: counts, manifoldness, components, Euler characteristic, genus, valence."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from radmesh.errors import MeshError
from radmesh.mesh import edges


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges of a triangle mesh: ``(E,2) int64`` sorted pairs and ``(E,)`` face counts
    (:func:`radmesh.mesh.edges`)."""
    return edges(faces, return_face_count=True)


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    return connected_components(g, directed=False)[1]


def topology_metrics(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Counts and topology of a triangle mesh.

    Returns a dict with ``vertices`` (referenced), ``faces``, ``edges``, ``unreferenced_vertices``,
    ``boundary_edges``, ``nonmanifold_edges`` (edges with > 2 faces), ``nonmanifold_vertices``
    (vertices whose incident faces form more than one fan), ``manifold``, ``oriented`` (every
    interior edge is used once in each direction), ``closed``, ``components``, ``boundary_loops``,
    ``euler_characteristic`` χ = V − E + F, ``genus`` (for manifold meshes, summed over components:
    g = (2C − χ − B)/2; None otherwise), ``valence_histogram`` ({valence: count}), ``valence_mean``,
    ``valence6_fraction`` and ``valence_max_deviation`` (interior vertices, |valence − 6|).

    Example: a closed icosphere has ``genus 0``, χ = 2, and every valence is 5 or 6.
    """
    V = np.asarray(vertices)
    F = np.asarray(faces, np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MeshError(f"topology_metrics: need a non-empty (F,3) face array, got shape {F.shape}")
    nV = len(V)
    used = np.zeros(nV, bool)
    used[F.ravel()] = True
    E, ecount = unique_edges(F)
    n_used = int(used.sum())
    chi = n_used - len(E) + len(F)

    # Orientation: each directed half-edge of an interior edge must appear exactly once.
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    _, he_counts = np.unique(he, axis=0, return_counts=True)
    interior = ecount == 2
    oriented = bool((he_counts == 1).all()) and not (ecount > 2).any()

    # Vertex fans: union the two corners of a vertex across each interior (2-face) edge.
    nF = len(F)
    corner_v = F.ravel()  # corner id = 3*f + k
    und = np.sort(he, axis=1)
    he_face = np.tile(np.arange(nF), 3)
    order = np.lexsort((und[:, 1], und[:, 0]))
    su, sf = und[order], he_face[order]
    same = (su[1:] == su[:-1]).all(1)
    # edges with exactly two faces: consecutive equal pairs not part of a larger group
    grp_start = np.r_[True, ~same]
    grp_id = np.cumsum(grp_start) - 1
    grp_size = np.bincount(grp_id)
    pair = same & (grp_size[grp_id[1:]] == 2)
    fa, fb, ev = sf[:-1][pair], sf[1:][pair], su[:-1][pair]

    def corner(f, v):
        k = np.argmax(F[f] == v[:, None], axis=1)
        return 3 * f + k

    a = np.concatenate([corner(fa, ev[:, 0]), corner(fa, ev[:, 1])])
    b = np.concatenate([corner(fb, ev[:, 0]), corner(fb, ev[:, 1])])
    lab = _components(3 * nF, a, b)
    fans = np.unique(np.stack([corner_v, lab], 1), axis=0)
    fans_per_v = np.bincount(fans[:, 0], minlength=nV)
    nm_vertices = int((fans_per_v > 1).sum())

    comp = _components(nV, E[:, 0], E[:, 1])
    n_comp = len(np.unique(comp[used]))
    bnd = E[ecount == 1]
    if len(bnd):
        bl = _components(nV, bnd[:, 0], bnd[:, 1])
        n_loops = len(np.unique(bl[np.unique(bnd)]))
    else:
        n_loops = 0
    nm_edges = int((ecount > 2).sum())
    manifold = nm_edges == 0 and nm_vertices == 0
    genus = None
    if manifold:
        g2 = 2 * n_comp - chi - n_loops
        genus = int(g2 // 2) if g2 % 2 == 0 else float(g2 / 2)

    nbr = np.concatenate([E[:, 0], E[:, 1]])
    valence = np.bincount(nbr, minlength=nV)
    on_bnd = np.zeros(nV, bool)
    on_bnd[bnd.ravel()] = True
    inner = used & ~on_bnd
    vals, cnts = np.unique(valence[used], return_counts=True)
    return {
        "vertices": n_used, "faces": int(nF), "edges": int(len(E)),
        "unreferenced_vertices": int(nV - n_used),
        "boundary_edges": int((ecount == 1).sum()), "nonmanifold_edges": nm_edges,
        "nonmanifold_vertices": nm_vertices, "manifold": bool(manifold), "oriented": oriented,
        "closed": bool(interior.all()), "components": int(n_comp), "boundary_loops": int(n_loops),
        "euler_characteristic": int(chi), "genus": genus,
        "valence_histogram": {int(v): int(c) for v, c in zip(vals, cnts)},
        "valence_mean": float(valence[used].mean()),
        "valence6_fraction": float((valence[inner] == 6).mean()) if inner.any() else None,
        "valence_max_deviation": int(np.abs(valence[inner] - 6).max()) if inner.any() else None,
    }
