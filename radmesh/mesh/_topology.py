"""Shared half-edge analysis used by check_manifold and manifold_report."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as _cc


@dataclass(frozen=True)
class TopologyAnalysis:
    """Edge/vertex manifoldness of a triangle list.

    Attributes: ``edges (k,2)`` unique undirected edges, ``edge_face_count (k,)``,
    ``nonmanifold_edges (a,2)`` edges used by more than two faces, ``nonmanifold_vertices (b,)``
    vertices whose incident faces form more than one fan, ``inconsistent_edges (c,2)`` interior
    edges traversed in the same direction by both faces (flipped orientation),
    ``boundary_edges (d,2)`` edges used by exactly one face.
    """

    edges: np.ndarray
    edge_face_count: np.ndarray
    nonmanifold_edges: np.ndarray
    nonmanifold_vertices: np.ndarray
    inconsistent_edges: np.ndarray
    boundary_edges: np.ndarray


def analyze_topology(F: np.ndarray, n_vertices: int) -> TopologyAnalysis:
    """Half-edge analysis of int64 faces ``F (m,3)`` over ``n_vertices`` vertices."""
    m = len(F)
    k = np.arange(3)
    start = F.reshape(-1)                      # half-edge h = 3f+k starts at F[f,k]
    end = F[:, (k + 1) % 3].reshape(-1)        # ... and ends at F[f,k+1]
    n = max(int(n_vertices), 1)
    key = np.minimum(start, end) * n + np.maximum(start, end)
    ukey, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    E = np.stack([ukey // n, ukey % n], axis=1).astype(np.int64)
    # pair the two half-edges of every interior (count 2) edge
    order = np.argsort(inv, kind="stable")
    sorted_inv = inv[order]
    first_of_edge = np.searchsorted(sorted_inv, np.arange(len(E)))
    two = np.flatnonzero(counts == 2)
    h1 = order[first_of_edge[two]]
    h2 = order[first_of_edge[two] + 1]
    same_dir = start[h1] == start[h2]
    c_start = np.arange(3 * m)                 # corner (f, k) has id 3f+k: same as the half-edge
    c_end = (np.arange(m)[:, None] * 3 + (k + 1) % 3).reshape(-1)
    a1 = np.where(same_dir, c_start[h2], c_end[h2])
    a2 = np.where(same_dir, c_end[h2], c_start[h2])
    rows = np.concatenate([c_start[h1], c_end[h1]])
    cols = np.concatenate([a1, a2])
    nc = 3 * m
    if nc:
        A = sp.coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(nc, nc))
        _, lab = _cc(A.tocsr(), directed=False)
        pairs = np.unique(start.astype(np.int64) * nc + lab)
        fans = np.bincount(pairs // nc, minlength=n_vertices)
        nm_vertices = np.flatnonzero(fans > 1).astype(np.int64)
    else:
        nm_vertices = np.zeros(0, dtype=np.int64)
    return TopologyAnalysis(
        edges=E,
        edge_face_count=counts.astype(np.int64),
        nonmanifold_edges=E[counts > 2],
        nonmanifold_vertices=nm_vertices,
        inconsistent_edges=E[two[same_dir]],
        boundary_edges=E[counts == 1],
    )
