"""Geometry operators of radmesh.mesh, checked against closed-form values."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from radmesh.errors import MeshError
from radmesh.mesh import (cot_laplacian, edges, face_areas, face_normals, face_quality,
                          mean_edge_length, normalize, Normalization, vertex_normals, voronoi_areas)

EQ = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])
T1 = np.array([[0, 1, 2]])


def test_face_quality_equilateral_is_one_and_degenerate_zero():
    assert face_quality(EQ, T1)[0] == pytest.approx(1.0, abs=1e-15)
    right = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    # A = 1/2, sum l^2 = 1 + 1 + 2 = 4 -> 4 sqrt3 * 0.5 / 4 = sqrt3/2
    assert face_quality(right, T1)[0] == pytest.approx(np.sqrt(3) / 2, rel=1e-14)
    flat = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    assert face_quality(flat, T1)[0] == 0.0
    assert face_quality(np.zeros((3, 3)), T1)[0] == 0.0
    q = face_quality(torch.tensor(right), T1)
    assert isinstance(q, torch.Tensor) and float(q[0]) == pytest.approx(np.sqrt(3) / 2, rel=1e-12)


def test_face_areas_normals():
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 3, 0]])
    assert face_areas(V, T1)[0] == pytest.approx(3.0)
    np.testing.assert_allclose(face_normals(V, T1), [[0, 0, 1]])
    np.testing.assert_allclose(face_normals(V, [[0, 2, 1]]), [[0, 0, -1]])
    Vt = torch.tensor(V, requires_grad=True)
    a = face_areas(Vt, T1)
    a.sum().backward()
    assert float(a[0].detach()) == pytest.approx(3.0)
    assert Vt.grad is not None and torch.isfinite(Vt.grad).all()


def test_vertex_normals_sphere_radial_and_area_weighted(ico3):
    V, F = ico3
    N = vertex_normals(V, F)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-12)
    assert np.max(np.linalg.norm(N - V, axis=1)) < 0.02   # unit sphere: normal ~ position
    # area weighting: a vertex touching one big and one tiny face follows the big one
    V2 = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 0.1], [0.1, 0, 0]])
    F2 = np.array([[0, 1, 2], [0, 3, 4]])   # normals +z (area 50) and +y-ish (area 0.005)
    n0 = vertex_normals(V2, F2)[0]
    c = np.cross(V2[1] - V2[0], V2[2] - V2[0]) + np.cross(V2[3] - V2[0], V2[4] - V2[0])
    np.testing.assert_allclose(n0, c / np.linalg.norm(c), atol=1e-14)
    Nt = vertex_normals(torch.tensor(V), F)
    np.testing.assert_allclose(Nt.numpy(), N, atol=1e-12)


def test_voronoi_areas_sum_to_area_and_equal_on_regular_patch(ico3):
    V, F = ico3
    A = voronoi_areas(V, F)
    assert A.sum() == pytest.approx(face_areas(V, F).sum(), rel=1e-12)
    # a single equilateral triangle: each vertex gets exactly a third
    np.testing.assert_allclose(voronoi_areas(EQ, T1), np.full(3, np.sqrt(3) / 12), rtol=1e-12)


def test_cot_laplacian_values():
    # unit right triangle: edge (1,2) opposite the right angle, cot 90 = 0; edges (0,1),(0,2)
    # opposite 45-degree angles: cot = 1 -> L_ij = 1/2
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    L = cot_laplacian(V, T1).toarray()
    np.testing.assert_allclose(L[0, 1], 0.5, atol=1e-14)
    np.testing.assert_allclose(L[0, 2], 0.5, atol=1e-14)
    np.testing.assert_allclose(L[1, 2], 0.0, atol=1e-14)
    np.testing.assert_allclose(L.sum(1), 0.0, atol=1e-14)
    np.testing.assert_allclose(L, L.T)


def test_edges_and_mean_edge_length():
    F = np.array([[0, 1, 2], [2, 1, 3]])
    E, c = edges(F, return_face_count=True)
    assert E.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    assert c.tolist() == [1, 1, 2, 1, 1]
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert mean_edge_length(V, T1) == pytest.approx((2 + np.sqrt(2)) / 3, rel=1e-15)
    s = trimesh.creation.icosphere(2)
    assert len(edges(s.faces)) == len(s.edges_unique)


def test_normalize_inverse_and_dict_roundtrip():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(50, 3)) * [3.0, 1.0, 0.5] + [10.0, -2.0, 7.0]
    Vn, nz = normalize(V)
    np.testing.assert_allclose(Vn.max(0) + Vn.min(0), 0.0, atol=1e-12)    # AABB centred
    assert (Vn.max(0) - Vn.min(0)).max() == pytest.approx(2.0, rel=1e-14)  # max extent 2
    assert np.max(np.abs(nz.inverse(Vn) - V)) < 1e-12
    nz2 = Normalization.from_dict(nz.to_dict())
    np.testing.assert_array_equal(nz2.center, nz.center)
    assert nz2.scale == nz.scale
    np.testing.assert_allclose(nz2.apply(V), Vn, atol=1e-14)
    Vt = torch.tensor(Vn)
    np.testing.assert_allclose(nz.inverse(Vt).numpy(), V, atol=1e-12)
    with pytest.raises(MeshError, match="same point"):
        normalize(np.ones((4, 3)))
    with pytest.raises(MeshError, match="scale"):
        Normalization.from_dict({"center": [0, 0, 0], "scale": -1})
    with pytest.raises(MeshError, match="center"):
        Normalization.from_dict({"scale": 1})


def test_voronoi_areas_has_one_entry_per_vertex_with_trailing_unused_vertices():
    # igl's mass matrix stops at the last vertex a face uses; the area array must still be (n,).
    from radmesh.mesh import voronoi_areas

    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [6, 6, 6]])
    F = np.array([[0, 1, 2]])
    a = voronoi_areas(V, F)
    assert a.shape == (5,)
    np.testing.assert_allclose(a[:3].sum(), 0.5, rtol=1e-12)
    assert a[3] == 0.0 and a[4] == 0.0
