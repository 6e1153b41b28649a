"""Tests for radmesh.remesh: the selection-restricted Botsch-Kobbelt remesher."""
from __future__ import annotations

import igl
import numpy as np
import pytest

from radmesh.errors import MeshError
from radmesh.remesh import RemeshResult, remesh
from radmesh.remesh._topology import build_topology
from tests.conftest import spot_stretch as _spot_stretch


# ----------------------------------------------------------------------------- helpers / fixtures
@pytest.fixture(scope="module")
def spot_stretch():
    V, F = _spot_stretch()
    return np.ascontiguousarray(V), np.ascontiguousarray(F)


def icosphere(n=2):
    import trimesh
    m = trimesh.creation.icosphere(n)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def grid(n=12, stretch=1.0):
    """An open (n x n) square grid in the xz plane, bent a little so it is not flat."""
    x, z = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, stretch, n))
    V = np.stack([x.ravel(), 0.2 * np.sin(2 * x.ravel()) * np.cos(z.ravel()), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return V, F.astype(np.int64)


def mean_edge(V, F):
    E = igl.edges(F)
    return float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())


def fq(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    A = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    s = ((b - a) ** 2).sum(1) + ((c - b) ** 2).sum(1) + ((a - c) ** 2).sum(1)
    return 4 * np.sqrt(3) * A / s


def euler(V, F):
    used = np.unique(F)
    return len(used) - len(igl.edges(F)) + len(F)


def boundary_edges(F):
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1)
    u, c = np.unique(E, axis=0, return_counts=True)
    return u[c == 1]


def seg_dist(P, A, B):
    """Distance of each point P (n,3) to the closest of the segments A-B (m,3)."""
    ab = B - A
    t = np.einsum("nmk,mk->nm", P[:, None, :] - A[None], ab) / np.maximum((ab * ab).sum(1), 1e-300)
    t = np.clip(t, 0, 1)
    Q = A[None] + t[..., None] * ab[None]
    return np.linalg.norm(Q - P[:, None, :], axis=2).min(1)


def check_common(Vin, Fin, r: RemeshResult, sel_in=None, attrs=None):
    """Invariants every remesh must satisfy."""
    V, F = r.vertices, r.faces
    assert V.dtype == np.float64 and F.dtype == np.int64
    assert np.unique(F).size == len(V) or len(np.unique(Fin)) < len(Vin)
    build_topology(F, len(V))  # raises MeshError if non-manifold / inconsistently oriented
    assert euler(V, F) == euler(Vin, Fin)
    assert np.all(fq(V, F) > 0)
    # on the input surface, and where bary says
    d = np.sqrt(igl.point_mesh_squared_distance(V, Vin, Fin)[0])
    assert d.max() < 1e-9
    ref = r.bary_face >= 0
    Pb = np.einsum("nk,nkd->nd", r.bary[ref], Vin[Fin[r.bary_face[ref]]])
    assert np.abs(Pb - V[ref]).max() < 1e-12
    assert np.all(r.bary >= 0) and np.allclose(r.bary.sum(1)[ref], 1.0)
    # maps
    vo, fo = r.vertex_origin, r.face_origin
    keep = vo >= 0
    assert np.array_equal(V[keep], Vin[vo[keep]])
    assert np.all(np.diff(vo[keep]) > 0), "surviving input vertices keep their relative order"
    assert np.all(np.diff(fo[fo >= 0]) > 0), "untouched faces keep their relative order"
    kf = fo >= 0
    assert np.all(keep[F[kf]].all(1) | r.selection[F[kf]].any(1))
    if sel_in is None:
        sel_in = np.ones(len(Vin), bool)
    unsel = np.nonzero(~sel_in)[0]
    # every unselected input vertex survives bit-identically, in order
    assert np.array_equal(np.isin(unsel, vo[keep]), np.ones(len(unsel), bool))
    pos = {int(v): i for i, v in enumerate(vo) if v >= 0}
    out_unsel = np.array([pos[int(u)] for u in unsel], dtype=np.int64)
    assert np.all(np.diff(out_unsel) > 0)
    assert not r.selection[out_unsel].any()
    # exact selection: output selected iff from a selected input vertex or new
    assert r.selection.sum() == len(V) - len(unsel)
    # faces touching an unselected vertex are untouched input faces with the same vertices
    touch = ~sel_in[Fin].all(1)
    tf = np.nonzero(touch)[0]
    assert np.isin(tf, fo).all()
    rows = np.nonzero(np.isin(fo, tf))[0]
    assert np.array_equal(vo[F[rows]], Fin[fo[rows]])
    if attrs is not None:
        assert r.attributes.dtype == attrs.dtype and r.attributes.shape[1:] == attrs.shape[1:]
        assert np.array_equal(r.attributes[keep], attrs[vo[keep]])
    return d


def no_flipped_faces(Vin, Fin, r):
    """Check output face orientation against the input faces its three vertices lie on.

    Returns ``(worst, worst_smooth)``: the smallest over faces of the best-agreeing cosine (a flipped
    face disagrees with all three), and the smallest cosine over faces lying on a smooth part of the
    input (the three input normals agree within ~25 degrees); a fold would make either negative.
    """
    V, F = r.vertices, r.faces
    Nin = igl.per_face_normals(Vin, Fin, np.array([0.0, 0.0, 1.0]))[r.bary_face[F]]  # (F,3,3)
    Nout = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    Nout /= np.linalg.norm(Nout, axis=1, keepdims=True)
    dots = np.einsum("fkd,fd->fk", Nin, Nout)
    smooth = np.einsum("fkd,fjd->fkj", Nin, Nin).min((1, 2)) > 0.9
    return float(dots.max(1).min()), float(dots[smooth].min())


# ----------------------------------------------------------------------------- the stretched Spot
@pytest.mark.parametrize("mult", [1.0, 0.5])
def test_spot_stretch_quality_and_surface(spot_stretch, mult):
    V, F = spot_stretch
    h = mult * mean_edge(V, F)
    lin = np.stack([V @ [1.0, 2.0, -3.0] + 0.5, V @ [-0.3, 0.1, 0.7]], 1)
    r = remesh(V, F, h, iterations=2, attributes=lin)
    check_common(V, F, r, attrs=lin)
    q = fq(r.vertices, r.faces)
    assert q.mean() >= 0.97, q.mean()
    assert q.min() >= 0.5, q.min()
    worst, worst_smooth = no_flipped_faces(V, F, r)
    assert worst > 0.0 and worst_smooth > 0.5, (worst, worst_smooth)
    # a linear function of position is reproduced exactly at every output vertex
    want = np.stack([r.vertices @ [1.0, 2.0, -3.0] + 0.5, r.vertices @ [-0.3, 0.1, 0.7]], 1)
    assert np.abs(r.attributes - want).max() < 1e-9
    # face count follows the area: ~ A / (sqrt(3)/4 h^2)
    area = igl.doublearea(V, F).sum() / 2
    assert 0.6 < len(r.faces) / (area / (np.sqrt(3) / 4 * h * h)) < 1.4


def test_five_iterations_edge_lengths_in_band(spot_stretch):
    V, F = spot_stretch
    L = mean_edge(V, F)
    r = remesh(V, F, L, iterations=5)
    E = igl.edges(r.faces)
    le = np.linalg.norm(r.vertices[E[:, 0]] - r.vertices[E[:, 1]], axis=1) / L
    inband = np.mean((le >= 0.8) & (le <= 4 / 3))
    assert inband >= 0.95, inband


def test_input_edges_are_not_in_band_before(spot_stretch):
    # guards the previous test: the stretched input is clearly outside the band
    V, F = spot_stretch
    L = mean_edge(V, F)
    E = igl.edges(F)
    le = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1) / L
    assert np.mean((le >= 0.8) & (le <= 4 / 3)) < 0.9


def test_partial_selection_bit_identical(spot_stretch):
    V, F = spot_stretch
    sel = V[:, 1] > 0.2
    rng = np.random.default_rng(1)
    attrs = rng.standard_normal((len(V), 18)).astype(np.float32)
    L = 0.6 * mean_edge(V, F)
    r = remesh(V, F, L, iterations=3, selection=sel, attributes=attrs)
    check_common(V, F, r, sel_in=sel, attrs=attrs)
    assert len(r.faces) > len(F) * 1.3  # the selected part was refined
    # the unselected part (vertices, attribute rows, faces) is bit-identical, same relative order
    unsel = np.nonzero(~sel)[0]
    pos = np.full(len(V), -1)
    pos[r.vertex_origin[r.vertex_origin >= 0]] = np.nonzero(r.vertex_origin >= 0)[0]
    assert np.array_equal(r.vertices[pos[unsel]], V[unsel])
    assert np.array_equal(r.attributes[pos[unsel]], attrs[unsel])
    out_faces = np.nonzero(r.face_origin >= 0)[0]
    touch = np.nonzero(~sel[F].all(1))[0]
    assert np.array_equal(r.face_origin[out_faces][np.isin(r.face_origin[out_faces], touch)], touch)
    # selected-only edges are remeshed towards L
    inner = r.selection[r.faces].all(1) & (r.face_origin < 0)
    E = igl.edges(r.faces[inner])
    le = np.linalg.norm(r.vertices[E[:, 0]] - r.vertices[E[:, 1]], axis=1) / L
    assert np.mean((le >= 0.8) & (le <= 4 / 3)) > 0.9


def test_corner_attributes_survive_outside_selection(spot_stretch):
    V, F = spot_stretch
    sel = V[:, 0] < 0.0
    corner_uv = np.random.default_rng(2).random((len(F), 3, 2))
    r = remesh(V, F, mean_edge(V, F) * 0.7, selection=sel)
    touch = np.nonzero(~sel[F].all(1))[0]
    rows = np.nonzero(np.isin(r.face_origin, touch))[0]
    assert len(rows) == len(touch)
    # those faces keep their corners (same input vertices, same order, same positions), so per-corner
    # UVs carry over as corner_uv[face_origin]
    assert np.array_equal(r.vertex_origin[r.faces[rows]], F[r.face_origin[rows]])
    assert np.array_equal(r.vertices[r.faces[rows]], V[F[touch]])
    assert np.array_equal(corner_uv[r.face_origin[rows]], corner_uv[touch])
    # everything else is remeshed: far from the border, fully selected faces are new
    assert (r.face_origin < 0).sum() > 0.5 * sel[F].all(1).sum()


# ----------------------------------------------------------------------------- small built cases
def test_open_mesh_boundary_stays_on_boundary_curve():
    V, F = grid(10, stretch=1.5)
    Bin = boundary_edges(F)
    L = 0.35 * mean_edge(V, F)
    lin = V @ [0.3, -1.0, 2.0]
    r = remesh(V, F, L, iterations=3, attributes=lin)
    check_common(V, F, r)
    Bout = boundary_edges(r.faces)
    assert len(Bout) > 2 * len(Bin)  # boundary edges were split too
    bv = np.unique(Bout)
    d = seg_dist(r.vertices[bv], V[Bin[:, 0]], V[Bin[:, 1]])
    assert d.max() < 1e-12
    assert np.abs(r.attributes - r.vertices @ [0.3, -1.0, 2.0]).max() < 1e-9
    # the four corners are kept exactly (they are the only boundary vertices of valence 2)
    corners = V[[0, 9, 90, 99]]
    assert all(np.min(np.linalg.norm(r.vertices - c, axis=1)) == 0.0 for c in corners)


def test_selection_touching_boundary():
    V, F = grid(12)
    sel = V[:, 0] < 0.5
    r = remesh(V, F, 0.4 * mean_edge(V, F), iterations=2, selection=sel)
    check_common(V, F, r, sel_in=sel)
    Bin = boundary_edges(F)
    bv = np.unique(boundary_edges(r.faces))
    assert seg_dist(r.vertices[bv], V[Bin[:, 0]], V[Bin[:, 1]]).max() < 1e-12
    assert len(r.faces) > 2 * len(F) * 0.4


def test_several_components():
    V1, F1 = icosphere(2)
    V = np.concatenate([V1, V1 * 0.5 + [3.0, 0, 0]])
    F = np.concatenate([F1, F1 + len(V1)])
    r = remesh(V, F, 0.12, iterations=2)
    check_common(V, F, r)
    assert euler(r.vertices, r.faces) == 4
    assert r.vertices[:, 0].max() > 2.0 and r.vertices[:, 0].min() < -0.9
    assert fq(r.vertices, r.faces).mean() > 0.9


def test_coarsening_reduces_faces_and_keeps_topology():
    V, F = icosphere(4)
    r = remesh(V, F, 3 * mean_edge(V, F), iterations=3)
    check_common(V, F, r)
    assert len(r.faces) < len(F) / 4
    assert fq(r.vertices, r.faces).min() > 0.3


def test_per_vertex_target_length():
    V, F = icosphere(3)
    L = np.where(V[:, 0] > 0, 0.06, 0.2)
    r = remesh(V, F, L, iterations=3)
    check_common(V, F, r)
    right = (r.vertices[r.faces][:, :, 0] > 0.2).all(1).sum()
    left = (r.vertices[r.faces][:, :, 0] < -0.2).all(1).sum()
    assert right > 4 * left


def test_array_growth_gives_identical_result(monkeypatch):
    import radmesh.remesh._core as core
    V, F = icosphere(2)
    sel = V[:, 1] > -0.3
    A = V[:, :2].copy()
    ref = remesh(V, F, 0.06, iterations=3, selection=sel, attributes=A)
    monkeypatch.setattr(core, "_CAPACITY", 0.0)  # start with almost no spare room: forces growth
    r = remesh(V, F, 0.06, iterations=3, selection=sel, attributes=A)
    assert len(ref.faces) > 4 * len(F)
    for name in ("vertices", "faces", "selection", "attributes", "face_origin", "vertex_origin", "bary",
                 "bary_face"):
        assert np.array_equal(getattr(r, name), getattr(ref, name)), name
    check_common(V, F, r, sel_in=sel, attrs=A)


def test_smooth_false_and_zero_iterations():
    V, F = icosphere(2)
    r0 = remesh(V, F, 0.1, iterations=0)
    assert np.array_equal(r0.vertices, V) and np.array_equal(r0.faces, F)
    r = remesh(V, F, 0.1, smooth=False)
    check_common(V, F, r)
    assert len(r.faces) > len(F)


def test_attribute_shapes_and_tensor_input():
    import torch
    V, F = icosphere(2)
    a1 = V[:, 0].copy()
    r = remesh(torch.tensor(V), torch.tensor(F), 0.15, attributes=a1)
    assert r.attributes.shape == (len(r.vertices),)
    assert np.abs(r.attributes - r.vertices[:, 0]).max() < 1e-9


def test_unselected_vertices_never_smoothed():
    V, F = icosphere(3)
    sel = V[:, 2] > 0.3
    r = remesh(V, F, 0.08, iterations=2, selection=sel)
    check_common(V, F, r, sel_in=sel)
    moved = r.vertex_origin < 0
    assert r.selection[moved].all()


# ----------------------------------------------------------------------------- bad input
def test_empty_selection_returns_input():
    V, F = icosphere(2)
    A = np.random.default_rng(0).random((len(V), 4))
    r = remesh(V, F, 0.05, selection=np.zeros(len(V), bool), attributes=A)
    assert np.array_equal(r.vertices, V) and np.array_equal(r.faces, F)
    assert np.array_equal(r.attributes, A)
    assert np.array_equal(r.vertex_origin, np.arange(len(V)))
    assert np.array_equal(r.face_origin, np.arange(len(F)))
    assert not r.selection.any()
    P = np.einsum("nk,nkd->nd", r.bary, V[F[r.bary_face]])
    assert np.array_equal(P, V)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_target_length(bad):
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="target_length"):
        remesh(V, F, bad)


def test_bad_per_vertex_target_and_shapes():
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="target_length"):
        remesh(V, F, np.ones(len(V) + 1))
    with pytest.raises(ValueError, match="selection"):
        remesh(V, F, 0.1, selection=np.ones(3, bool))
    with pytest.raises(ValueError, match="attributes"):
        remesh(V, F, 0.1, attributes=np.ones((3, 2)))


def test_non_manifold_edge_raises_naming_it():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(MeshError, match=r"edge \(0, 1\)"):
        remesh(V, F, 0.1)


def test_non_manifold_vertex_raises_naming_it():
    # two triangles touching only at vertex 0 (a bowtie)
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], float)
    F = np.array([[0, 1, 2], [0, 3, 4]])
    with pytest.raises(MeshError, match="vertex 0"):
        remesh(V, F, 0.1)


def test_inconsistent_orientation_raises():
    # two faces using the directed edge 0->1 (one of them is flipped)
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0]], float)
    F = np.array([[0, 1, 2], [0, 1, 3]])
    with pytest.raises(MeshError, match="vertex 0|vertex 1"):
        remesh(V, F, 0.1)
    # with a third face on the reverse direction it is a non-manifold edge
    V = np.vstack([V, [0, 0, 1]])
    F = np.array([[0, 1, 2], [0, 1, 3], [1, 0, 4]])
    with pytest.raises(MeshError, match=r"edge \(0, 1\)"):
        remesh(V, F, 0.1)


def test_degenerate_face_raises():
    V, F = icosphere(1)
    F = F.copy()
    F[5, 1] = F[5, 0]
    with pytest.raises(MeshError, match="face 5"):
        remesh(V, F, 0.1)


# ----------------------------------------------------------------------------- property test
def test_random_selection_property():
    from hypothesis import given, settings, strategies as st

    V, F = icosphere(2)
    rng0 = np.random.default_rng(0)
    V = V * (1 + 0.3 * rng0.random((len(V), 1)))  # bumpy, so projection matters

    @settings(max_examples=12, deadline=None, derandomize=True)
    @given(seed=st.integers(0, 2**31 - 1), frac=st.floats(0.0, 1.0), mult=st.sampled_from([0.5, 1.0, 1.7]),
           iters=st.integers(1, 3), smooth=st.booleans())
    def prop(seed, frac, mult, iters, smooth):
        rng = np.random.default_rng(seed)
        # a random blob: vertices closer than a random radius to a random point
        c = V[rng.integers(len(V))]
        sel = np.linalg.norm(V - c, axis=1) < frac * 2.5
        if rng.random() < 0.3:
            sel ^= rng.random(len(V)) < 0.1  # ragged selections too
        A = rng.standard_normal((len(V), 3))
        r = remesh(V, F, mult * mean_edge(V, F), iterations=iters, selection=sel, attributes=A,
                   smooth=smooth)
        check_common(V, F, r, sel_in=sel, attrs=A)
        if not sel.any():
            assert np.array_equal(r.vertices, V)

    prop()


@pytest.mark.parametrize("seed", [3, 5])
def test_no_folds_at_thin_features_whatever_the_face_order(spot_stretch, seed):
    """At h = 0.5x the stretched Spot has a thin, sharp tip; the projection after smoothing used to start
    from an endpoint's input face and land on the far side of it, folding faces, depending on the input
    face order (these two orders folded: worst cosine -0.13 and -0.19)."""
    V, F = spot_stretch
    Fp = np.ascontiguousarray(F[np.random.default_rng(seed).permutation(len(F))])
    r = remesh(V, Fp, 0.5 * mean_edge(V, F), iterations=2)
    worst, worst_smooth = no_flipped_faces(V, Fp, r)
    assert worst > 0.0 and worst_smooth > 0.5, (worst, worst_smooth)


def test_working_arrays_beyond_the_index_range_are_refused():
    """The working arrays hold 4-byte half-edge indices: room for more faces than they can index is
    refused with a message, never wrapped around."""
    import radmesh.remesh._core as core

    core._check_room(10**6)
    limit = np.iinfo(core._INDEX).max // 3
    core._check_room(limit)
    with pytest.raises(ValueError, match="target_length"):
        core._check_room(limit + 1)


@pytest.mark.parametrize("open_grid", [False, True])
def test_half_edge_between_matches_the_fan_search(open_grid):
    """The early-stopping edge search returns what listing a vertex's whole fan and searching it
    returns (the same half-edge, as refinement splits it), -1 for a non-edge, -2 past its limit."""
    from radmesh.remesh._ops import _half_edge_between, _src, _tgt, fan, prv

    V, F = grid(6) if open_grid else icosphere(2)
    opp, vhe, _val, _vb = build_topology(F, len(V))
    buf = np.empty(64, np.int64)
    E = {tuple(sorted(e)) for e in igl.edges(F).tolist()}
    checked = 0
    for a in range(len(V)):
        n = fan(a, opp, vhe, buf)
        for b in range(len(V)):
            if a == b:
                continue
            want = -1
            for g in buf[:n]:
                if _tgt(F, g) == b:
                    want = g
                    break
                if _src(F, prv(g)) == b:
                    want = prv(g)
                    break
            got = _half_edge_between(a, b, F, opp, vhe, 64)
            assert got == want, (a, b, got, want)
            assert (got >= 0) == ((min(a, b), max(a, b)) in E)
            if got >= 0:
                assert {int(_src(F, got)), int(_tgt(F, got))} == {a, b}
                checked += 1
    assert checked == 2 * len(E)
    a = int(np.argmax(_val))
    far = int(np.argmax(np.linalg.norm(V - V[a], axis=1)))
    assert _half_edge_between(a, far, F, opp, vhe, 2) == -2  # a walk past its limit says so
