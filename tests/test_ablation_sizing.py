"""Adaptive (curvature) remeshing, the ``remesh.sizing = "curvature"`` ablation: the principal
curvatures it reads, the per-vertex targets, and what a remesh with them does."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

from radmesh.errors import ConfigError
from radmesh.mesh import principal_curvatures
from radmesh.remesh import remesh
from radmesh.remesh.sizing import curvature_sizing


def _bump(n: int, height: float = 0.35, width2: float = 0.12):
    """A square grid on [-1,1]² with a Gaussian bump in the middle: flat near the border, curved in
    the middle (an open mesh)."""
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
    z = height * np.exp(-(x ** 2 + y ** 2) / width2)
    V = np.c_[x.ravel(), y.ravel(), z.ravel()]
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    F = np.r_[np.c_[i, i + n, i + n + 1], np.c_[i, i + n + 1, i + 1]]
    return V, F.astype(np.int64)


def _vertex_edge_length(V, F):
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1), axis=0)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    total = np.bincount(E.ravel(), np.repeat(length, 2), len(V))
    return total / np.bincount(E.ravel(), minlength=len(V))


# ------------------------------------------------------------------ principal curvatures
def test_principal_curvatures_sphere_torus_plane():
    s = trimesh.creation.icosphere(4, radius=2.0)
    k = principal_curvatures(s.vertices, s.faces)
    assert k.shape == (len(s.vertices), 2) and k.dtype == np.float64
    assert np.abs(k - 0.5).max() < 1e-4
    # flipped orientation flips the sign
    assert np.abs(principal_curvatures(s.vertices, s.faces[:, ::-1]) + 0.5).max() < 1e-4
    # a torus (R=1, r=0.3): on the outer equator κ = (1/r, 1/(R+r)), on the inner one (1/r, −1/(R−r))
    t = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=96, minor_sections=48)
    k = principal_curvatures(t.vertices, t.faces)
    rho = np.hypot(t.vertices[:, 0], t.vertices[:, 1])
    outer, inner = k[rho > 1.29].mean(0), k[rho < 0.71].mean(0)
    assert outer == pytest.approx([1 / 0.3, 1 / 1.3], rel=0.01)
    assert inner == pytest.approx([1 / 0.3, -1 / 0.7], rel=0.01)
    # a flat open grid: zero, boundary included (filled from interior neighbours)
    V, F = _bump(9, height=0.0)
    assert np.abs(principal_curvatures(V, F)).max() < 1e-9
    # scaling by s scales curvature by 1/s
    k1 = principal_curvatures(*_bump(21))
    k3 = principal_curvatures(_bump(21)[0] * 3.0, _bump(21)[1])
    assert np.abs(k3 * 3.0 - k1).max() < 1e-9


def test_principal_curvatures_boundary_and_isolated_vertices():
    V, F = _bump(15)
    V = np.r_[V, [[5.0, 5.0, 5.0]]]                         # an unreferenced vertex
    k = principal_curvatures(V, F)
    assert np.all(np.isfinite(k)) and np.all(k[-1] == 0)
    corner = 0                                               # a boundary corner: mean of its interior neighbours
    assert k[corner, 0] == pytest.approx(k[16, 0])          # its only interior neighbour is (1,1)


# ------------------------------------------------------------------ sizing
def test_curvature_sizing_clips_and_matches_the_uniform_target():
    V, F = _bump(41)
    L = 0.05
    Ls = curvature_sizing(V, F, L, min_ratio=0.4, max_ratio=3.0)
    assert Ls.shape == (len(V),)
    assert Ls.min() >= 0.4 * L - 1e-15 and Ls.max() <= 3.0 * L + 1e-15
    assert Ls.max() == pytest.approx(3.0 * L)             # the flat border
    kappa = np.abs(principal_curvatures(V, F)).max(1)
    # a vertex at the area-weighted mean curvature gets L: the sizing is monotone in κ, so the
    # targets bracket L around it
    from radmesh.mesh import voronoi_areas

    a = voronoi_areas(V, F)
    kbar = (kappa * a).sum() / a.sum()
    assert np.all(Ls[kappa > kbar * 1.05] <= L) and np.all(Ls[kappa < kbar * 0.95] >= L)
    # the order of targets is the reverse order of curvature
    r = spearmanr(Ls, kappa)[0]
    assert r < -0.95
    # outside the selection: the uniform target
    sel = V[:, 0] > 0
    Lsel = curvature_sizing(V, F, L, selection=sel)
    assert np.all(Lsel[~sel] == L)
    # constant curvature and a flat selection give the uniform target
    s = trimesh.creation.icosphere(3)
    assert np.allclose(curvature_sizing(s.vertices, s.faces, 0.1), 0.1, rtol=1e-4)
    Vf, Ff = _bump(9, height=0.0)
    assert np.all(curvature_sizing(Vf, Ff, 0.1) == 0.1)
    with pytest.raises(ConfigError, match="min_ratio"):
        curvature_sizing(V, F, L, min_ratio=1.5)
    with pytest.raises(ConfigError, match="target_length"):
        curvature_sizing(V, F, 0.0)


def test_adaptive_remesh_edge_length_follows_curvature_and_keeps_unselected_exact():
    Vf, Ff = _bump(161)                                      # reference curvature of the true surface
    kf = np.abs(principal_curvatures(Vf, Ff)).max(1)
    tree = cKDTree(Vf)
    V, F = _bump(41)
    L = 0.06
    U = remesh(V, F, L, iterations=3)                        # start from an isotropic mesh
    V1, F1 = U.vertices, U.faces
    sel = V1[:, 0] > -0.7
    corr = {}
    for name, target in (("adaptive", curvature_sizing(V1, F1, L, selection=sel)), ("uniform", L)):
        R = remesh(V1, F1, target, iterations=4, selection=sel)
        el = _vertex_edge_length(R.vertices, R.faces)
        k = kf[tree.query(R.vertices)[1]]
        inner = R.selection & (np.abs(R.vertices[:, :2]).max(1) < 0.95)
        corr[name] = spearmanr(el[inner], k[inner])[0]
        # the unselected region is bit-identical: its vertices, in order, and every face touching it
        assert np.array_equal(R.vertices[~R.selection], V1[~sel])
        touch = (~sel)[F1].any(1)
        kept = np.flatnonzero(R.face_origin >= 0)
        assert set(np.flatnonzero(touch)) <= set(R.face_origin[kept])
        src = R.face_origin[kept]
        m = touch[src]
        assert np.array_equal(R.vertices[R.faces[kept[m]]], V1[F1[src[m]]])
    assert corr["adaptive"] < -0.8, corr
    assert corr["adaptive"] < corr["uniform"] - 0.5, corr
