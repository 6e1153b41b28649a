"""Hand-checked numbers for the evaluation metrics: FQ, topology, edges, locality, surface distance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from radmesh.errors import SelectionError
from radmesh.evaluate import (edge_length_metrics, face_quality_stats, growth_metrics, surface_distance,
                              topology_metrics, unselected_drift)
from radmesh.evaluate.quality import face_quality_values

EQUI = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, math.sqrt(3) / 2, 0]])
TET = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
TET_F = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])


def test_fq_equilateral_is_one_and_right_triangle_is_sqrt3_over_2():
    s = face_quality_stats(EQUI, np.array([[0, 1, 2]]))
    assert s["fq_mean"] == pytest.approx(1.0, abs=1e-12) and s["fq_min"] == pytest.approx(1.0, abs=1e-12)
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    q = face_quality_values(V, np.array([[0, 1, 2]]))
    assert q[0] == pytest.approx(4 * math.sqrt(3) * 0.5 / 4.0, abs=1e-12)  # = √3/2


def test_fq_stats_histogram_and_fraction():
    # faces: equilateral (1.0), right isoceles (0.866), a sliver (FQ ≈ 0.0577 for height 0.05) and a degenerate one
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, math.sqrt(3) / 2, 0], [0, 1, 0], [0.5, 0.05, 0], [2, 0, 0]])
    F = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4], [0, 1, 5]])
    s = face_quality_stats(V, F, bins=4)
    sliver = 4 * math.sqrt(3) * 0.025 / (1 + 2 * (0.25 + 0.0025))
    assert s["fq_min"] == 0.0
    assert s["fq_below_half"] == 0.5
    assert s["fq_mean"] == pytest.approx((1 + math.sqrt(3) / 2 + sliver) / 4, abs=1e-12)
    assert s["fq_histogram"] == [2, 0, 0, 2]  # [0,.25): sliver+degenerate, [.75,1]: the other two
    masked = face_quality_stats(V, F, mask=[True, False, False, False])
    assert masked["fq_mean"] == pytest.approx(1.0)


def test_topology_of_tetrahedron():
    t = topology_metrics(TET, TET_F)
    assert (t["vertices"], t["faces"], t["edges"]) == (4, 4, 6)
    assert t["euler_characteristic"] == 2 and t["genus"] == 0
    assert t["manifold"] and t["closed"] and t["oriented"]
    assert t["valence_histogram"] == {3: 4} and t["valence_mean"] == 3.0
    assert t["valence6_fraction"] == 0.0 and t["valence_max_deviation"] == 3
    flipped = TET_F.copy()
    flipped[0] = flipped[0, ::-1]
    assert not topology_metrics(TET, flipped)["oriented"]


def test_topology_of_torus_icosphere_and_open_square():
    tor = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=24, minor_sections=12)
    t = topology_metrics(tor.vertices, tor.faces)
    assert t["genus"] == 1 and t["euler_characteristic"] == 0 and t["components"] == 1
    ico = trimesh.creation.icosphere(2)
    t = topology_metrics(ico.vertices, ico.faces)
    assert t["genus"] == 0 and t["faces"] == 320 and t["vertices"] == 162
    assert t["valence_histogram"] == {5: 12, 6: 150}
    assert t["valence6_fraction"] == pytest.approx(150 / 162)
    sq = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]])  # one unreferenced vertex
    t = topology_metrics(sq, np.array([[0, 1, 2], [0, 2, 3]]))
    assert t["boundary_edges"] == 4 and t["boundary_loops"] == 1 and t["euler_characteristic"] == 1
    assert t["genus"] == 0 and not t["closed"] and t["unreferenced_vertices"] == 1
    two = topology_metrics(np.concatenate([TET, TET + 5]), np.concatenate([TET_F, TET_F + 4]))
    assert two["components"] == 2 and two["euler_characteristic"] == 4 and two["genus"] == 0


def test_nonmanifold_edge_and_vertex_are_counted():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]])
    fin = topology_metrics(V, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]))  # three faces on edge 0-1
    assert fin["nonmanifold_edges"] == 1 and not fin["manifold"] and fin["genus"] is None
    bow = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]])
    t = topology_metrics(bow, np.array([[0, 1, 2], [0, 3, 4]]))  # two triangles touching at vertex 0
    assert t["nonmanifold_vertices"] == 1 and t["nonmanifold_edges"] == 0 and not t["manifold"]


def test_edge_lengths_relative_to_target():
    e = edge_length_metrics(EQUI, np.array([[0, 1, 2]]), target_length=1.0)
    assert e["edge_mean_rel"] == pytest.approx(1.0) and e["edge_in_band"] == 1.0 and e["edge_cv"] == pytest.approx(0, abs=1e-12)
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    e = edge_length_metrics(V, np.array([[0, 1, 2]]), target_length=1.0)
    ln = np.array([1.0, 1.0, math.sqrt(2)])
    assert e["edge_mean"] == pytest.approx(ln.mean()) and e["edge_std"] == pytest.approx(ln.std())
    assert e["edge_in_band"] == pytest.approx(2 / 3)  # √2 > 4/3
    sel = edge_length_metrics(V, np.array([[0, 1, 2]]), 1.0, selection=[True, True, False])
    assert sel["edge_count"] == 1 and sel["edge_mean"] == pytest.approx(1.0)


def test_unselected_drift_is_zero_for_local_changes_and_measured_otherwise():
    rng = np.random.default_rng(0)
    V0 = rng.normal(size=(50, 3))
    s0 = np.zeros(50, bool)
    s0[:20] = True
    # the remeshed state: selected rows replaced and appended, unselected rows kept in order
    V1 = np.concatenate([V0[~s0][:10], rng.normal(size=(35, 3)), V0[~s0][10:]])
    s1 = np.r_[np.zeros(10, bool), np.ones(35, bool), np.zeros(20, bool)]
    d = unselected_drift(V0, s0, V1, s1)
    assert d == {"drift_max": 0.0, "drift_mean": 0.0, "drift_exact": True, "unselected": 30}
    V1[3] += [0.0, 0.003, 0.004]
    d = unselected_drift(V0, s0, V1, s1)
    assert d["drift_max"] == pytest.approx(0.005) and d["drift_mean"] == pytest.approx(0.005 / 30)
    assert not d["drift_exact"]
    with pytest.raises(SelectionError, match="changed size"):
        unselected_drift(V0, s0, V1[:-1], s1[:-1])


def test_growth_beyond_selection_bbox():
    V0 = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    F0 = np.array([[0, 1, 2], [1, 2, 3]])
    s0 = np.array([True, True, True, False])
    V1 = np.array([[0.0, 0, 0], [3, 0, 0], [0, 1, 2], [5, 5, 5]])  # x grew by 2, z by 2
    g = growth_metrics(V0, F0, s0, V1, F0, s0)
    assert g["growth_max"] == pytest.approx(2.0)
    assert g["growth_mean"] == pytest.approx(4.0 / 3)
    assert g["outside_fraction"] == pytest.approx(2 / 3)
    assert g["selected_area_original"] == pytest.approx(0.5)
    assert g["selected_area"] == pytest.approx(0.5 * np.linalg.norm(np.cross([3, 0, 0], [0, 1, 2])))
    assert g["extent_ratio"][:2] == [pytest.approx(3.0), pytest.approx(1.0)] and g["extent_ratio"][2] is None
    assert g["selection_bbox_original"] == [[0, 0, 0], [1, 1, 0]]


def test_chamfer_and_hausdorff_of_offset_planes():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    d = surface_distance(V, F, V + [0, 0, 0.1], F, n=20000, seed=3)
    assert d["chamfer"] == pytest.approx(0.1, abs=1e-3)
    assert 0.1 <= d["hausdorff"] < 0.115
    assert d["chamfer_l2"] == pytest.approx(0.02, rel=0.03)
    same = surface_distance(V, F, V, F, n=20000, seed=3)
    assert same["chamfer"] < 0.006 and same["hausdorff"] < 0.03
    assert surface_distance(V, F, V + [0, 0, 0.1], F, n=5000, seed=1) == surface_distance(
        V, F, V + [0, 0, 0.1], F, n=5000, seed=1)
