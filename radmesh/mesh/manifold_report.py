"""Summary of a mesh's topology: manifoldness, boundary loops, Euler characteristic, genus."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as _cc

from radmesh.mesh._arrays import as_faces, as_vertices
from radmesh.mesh._topology import analyze_topology
from radmesh.mesh.connected_components import connected_components
from radmesh.mesh.degenerate_faces import degenerate_faces

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def manifold_report(V: ArrayLike, F: ArrayLike) -> dict:
    """A JSON-ready summary of a triangle mesh's topology.

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    dict with keys ``vertices, faces, edges`` (counts), ``manifold`` (edge- and vertex-manifold),
    ``oriented`` (consistent orientation), ``closed`` (no boundary), ``nonmanifold_edges``,
    ``nonmanifold_vertices``, ``inconsistent_edges``, ``degenerate_faces``,
    ``unreferenced_vertices`` (counts), ``boundary_edges``, ``boundary_loops``, ``euler``
    (V−E+F over referenced vertices), ``components`` (face-connected, unreferenced vertices
    excluded), and ``genus`` (total over components, only if manifold, else None).

    Example
    -------
    >>> import trimesh
    >>> t = trimesh.creation.torus(1.0, 0.3)
    >>> r = manifold_report(t.vertices, t.faces)
    >>> (r["manifold"], r["closed"], r["genus"], r["euler"])
    (True, True, 1, 0)
    """
    V = as_vertices(V)
    F = as_faces(F, len(V))
    n = len(V)
    t = analyze_topology(F, n)
    referenced = np.zeros(n, dtype=bool)
    referenced[F.reshape(-1)] = True
    n_ref = int(referenced.sum())
    euler = n_ref - len(t.edges) + len(F)
    k, labels = connected_components(F, n)
    comp_ids = np.unique(labels[referenced]) if n_ref else np.zeros(0, dtype=np.int64)
    # boundary loops: components of the boundary-edge graph
    B = t.boundary_edges
    if len(B):
        A = sp.coo_matrix((np.ones(len(B), dtype=np.int8), (B[:, 0], B[:, 1])), shape=(n, n))
        _, bl = _cc(A.tocsr(), directed=False)
        bverts = np.unique(B.reshape(-1))
        loop_ids = np.unique(bl[bverts])
        n_loops = len(loop_ids)
    else:
        bverts = np.zeros(0, dtype=np.int64)
        bl = np.zeros(n, dtype=np.int64)
        n_loops = 0
    manifold = len(t.nonmanifold_edges) == 0 and len(t.nonmanifold_vertices) == 0
    genus = None
    if manifold and n_ref:
        # per component: chi_c = V_c - E_c + F_c, genus_c = (2 - chi_c - b_c) / 2
        vc = np.bincount(labels[referenced], minlength=k)
        ec = np.bincount(labels[t.edges[:, 0]], minlength=k)
        fc = np.bincount(labels[F[:, 0]], minlength=k)
        bc = np.zeros(k, dtype=np.int64)
        if len(B):
            first_vertex_of_loop = {}
            for v in bverts:
                first_vertex_of_loop.setdefault(int(bl[v]), int(v))
            for v in first_vertex_of_loop.values():
                bc[labels[v]] += 1
        chi = vc - ec + fc
        g = (2 - chi - bc)[comp_ids]
        genus = int(g.sum() // 2)
    return {
        "vertices": n,
        "faces": int(len(F)),
        "edges": int(len(t.edges)),
        "manifold": bool(manifold),
        "oriented": bool(len(t.inconsistent_edges) == 0),
        "closed": bool(len(B) == 0),
        "nonmanifold_edges": int(len(t.nonmanifold_edges)),
        "nonmanifold_vertices": int(len(t.nonmanifold_vertices)),
        "inconsistent_edges": int(len(t.inconsistent_edges)),
        "degenerate_faces": int(len(degenerate_faces(V, F))),
        "unreferenced_vertices": int(n - n_ref),
        "boundary_edges": int(len(B)),
        "boundary_loops": int(n_loops),
        "euler": int(euler),
        "components": int(len(comp_ids)),
        "genus": genus,
    }
