"""Surface distances between two meshes by uniform area sampling (Chamfer, Hausdorff)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from radmesh.errors import MeshError


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int,
                   generator: np.random.Generator) -> np.ndarray:
    """``n`` points uniformly distributed by area on a triangle mesh, ``(n,3) float64``."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    if not (a.sum() > 0):
        raise MeshError("cannot sample a mesh with zero total area")
    fi = generator.choice(len(F), size=n, p=a / a.sum())
    r1, r2 = generator.random(n), generator.random(n)
    s = np.sqrt(r1)
    u, v, w = 1.0 - s, s * (1.0 - r2), s * r2
    return u[:, None] * V[F[fi, 0]] + v[:, None] * V[F[fi, 1]] + w[:, None] * V[F[fi, 2]]


def surface_distance(vertices_a: np.ndarray, faces_a: np.ndarray, vertices_b: np.ndarray, faces_b: np.ndarray,
                     *, n: int = 20000, seed: int = 0) -> dict:
    """Chamfer and Hausdorff distances between two surfaces, estimated from ``n`` area-uniform samples
    on each (nearest sample on the other surface, via ``scipy.spatial.cKDTree``).

    Returns ``chamfer`` = ½(mean d(a→b) + mean d(b→a)), ``chamfer_l2`` = mean d(a→b)² + mean d(b→a)²,
    ``hausdorff`` = max(max d(a→b), max d(b→a)), the one-sided means/maxima ``a_to_b_mean`` ...,
    and ``samples``. Sampling is seeded, so results are reproducible.

    Example: identical meshes give distances of the order of the sample spacing (→ 0 as n grows).
    """
    g = np.random.default_rng(seed)
    Pa = sample_surface(vertices_a, faces_a, n, g)
    Pb = sample_surface(vertices_b, faces_b, n, g)
    dab = cKDTree(Pb).query(Pa)[0]
    dba = cKDTree(Pa).query(Pb)[0]
    return {"chamfer": float(0.5 * (dab.mean() + dba.mean())),
            "chamfer_l2": float((dab ** 2).mean() + (dba ** 2).mean()),
            "hausdorff": float(max(dab.max(), dba.max())),
            "a_to_b_mean": float(dab.mean()), "a_to_b_max": float(dab.max()),
            "b_to_a_mean": float(dba.mean()), "b_to_a_max": float(dba.max()), "samples": int(n)}
