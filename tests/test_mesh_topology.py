"""Topology checks of radmesh.mesh: manifoldness, components, genus."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from radmesh.errors import MeshError
from radmesh.mesh import check_manifold, connected_components, degenerate_faces, manifold_report


def test_check_manifold_accepts_sphere(ico2):
    V, F = ico2
    assert check_manifold(F, len(V)) is None


def test_nonmanifold_edge_named():
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(MeshError, match=r"1 edge\(s\) are shared by more than two faces: \(0, 1\)"):
        check_manifold(F)


def test_bowtie_vertex_named():
    # two triangles sharing only vertex 2
    F = np.array([[0, 1, 2], [2, 3, 4]])
    with pytest.raises(MeshError, match=r"bow-tie\): 2\b"):
        check_manifold(F)


def test_inconsistent_orientation_named():
    F = np.array([[0, 1, 2], [0, 1, 3]])    # both traverse 0->1
    with pytest.raises(MeshError, match=r"orientation flips across 1 edge\(s\): \(0, 1\)"):
        check_manifold(F)
    assert check_manifold(F, oriented=False) is None


def test_connected_components_labels():
    k, lab = connected_components(np.array([[3, 4, 5], [0, 1, 2]]), 7)
    assert k == 3
    assert lab.tolist() == [0, 0, 0, 1, 1, 1, 2]
    assert lab.dtype == np.int64


def test_manifold_report_sphere_torus_disk_two_spheres(grid):
    s = trimesh.creation.icosphere(2)
    r = manifold_report(s.vertices, s.faces)
    assert (r["manifold"], r["closed"], r["genus"], r["euler"], r["components"]) == (True, True, 0, 2, 1)
    t = trimesh.creation.torus(1.0, 0.3)
    r = manifold_report(t.vertices, t.faces)
    assert (r["genus"], r["euler"]) == (1, 0)
    V, F = grid
    r = manifold_report(V, F)
    assert (r["closed"], r["boundary_loops"], r["boundary_edges"], r["genus"], r["euler"]) == \
        (False, 1, 16, 0, 1)
    V2 = np.concatenate([s.vertices, s.vertices + 3.0])
    F2 = np.concatenate([s.faces, s.faces + len(s.vertices)])
    r = manifold_report(V2, F2)
    assert (r["components"], r["genus"], r["euler"]) == (2, 0, 4)
    bow = manifold_report(np.random.default_rng(0).random((5, 3)), np.array([[0, 1, 2], [2, 3, 4]]))
    assert (bow["manifold"], bow["nonmanifold_vertices"], bow["genus"]) == (False, 1, None)


def test_degenerate_faces_found():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]])
    assert degenerate_faces(V, np.array([[0, 1, 2], [0, 1, 3], [0, 0, 2]])).tolist() == [1, 2]
