"""The remesher's quality where the remeshed region meets the locked ring along the selection border.

The border edges between two locked vertices whose outer face touches an unselected vertex cannot change,
and at a fine target they are much longer than the target. Every face the remesher creates or changes must
still have face quality >= 0.5, while every face touching an unselected vertex stays bit-identical.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from radmesh.remesh import remesh
from tests.test_remesh import check_common, fq, mean_edge


def fibonacci_sphere(n: int, seed: int, jitter: float, stretch: float):
    """Convex hull of ``n`` Fibonacci points on the unit sphere, jittered, then stretched along y
    (``y *= 1 + 0.3 stretch (1 + tanh 3z)``, as ``tests/data/spot_18k_stretch.npz``): an irregular closed mesh
    whose edges vary in length."""
    rng = np.random.default_rng(seed)
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5 ** 0.5) * i
    X = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)
    X += jitter * (4 / np.sqrt(n)) * rng.standard_normal((n, 3))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    F = ConvexHull(X).simplices.astype(np.int64)
    nrm = np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]])
    out = (nrm * X[F].mean(1)).sum(1) < 0
    F[out] = F[out][:, ::-1]
    X[:, 1] *= 1 + 0.3 * stretch * (1 + np.tanh(3 * X[:, 2]))
    return X, F


# (points, seed, jitter, stretch, h as a multiple of the mean edge length); before the fix these gave a
# changed face of quality 0.48, 0.44 and 0.45 against a border edge 1.9-2.9x the target
CASES = [(300, 0, 0.0, 0.0, 0.5), (300, 2, 0.1, 1.0, 0.5), (600, 3, 0.1, 1.0, 0.5)]


@pytest.mark.parametrize("case", CASES, ids=[f"n{c[0]}-s{c[1]}-j{c[2]}-t{c[3]}-h{c[4]}" for c in CASES])
def test_no_sliver_along_selection_border(case):
    n, seed, jitter, stretch, mult = case
    V, F = fibonacci_sphere(n, seed, jitter, stretch)
    assert fq(V, F).min() > 0.5  # the input itself has no sliver
    sel = V[:, 1] >= np.quantile(V[:, 1], 0.4)
    A = np.random.default_rng(0).random((len(V), 2))
    r = remesh(V, F, mult * mean_edge(V, F), iterations=2, selection=sel, attributes=A)
    check_common(V, F, r, sel_in=sel, attrs=A)
    changed = (r.face_origin < 0) | (r.vertex_origin[r.faces] < 0).any(1)  # new faces, or a corner moved
    assert changed.sum() > len(F)  # the selection was refined
    q = fq(r.vertices, r.faces)[changed]
    assert q.min() >= 0.5, q.min()
    assert q.mean() >= 0.95, q.mean()
