"""The deformation engine: rest state, pinning, gradients, scaling, rotation response, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from conftest import icosphere
from radmesh.deform import Deformer, ScaleClamp, procrustes_rotations
from radmesh.deform.procrustes import procrustes_svd
from radmesh.errors import ConfigError, MeshError, SelectionError
from radmesh.mesh import load_mesh

MODES = ["official", "textbook"]


def _bbox_diag(V):
    return float(np.linalg.norm(V.max(0) - V.min(0)))


@pytest.mark.parametrize("rotation", MODES)
def test_rest_state_is_identity_sphere_and_open_grid(rotation, ico3, grid):
    V, F = ico3
    d = Deformer(V, F, rotation=rotation)
    X = d(d.initial_quantity())
    assert X.dtype == torch.float32 and X.shape == V.shape
    assert np.abs(X.double().numpy() - V).max() / _bbox_diag(V) < 1e-6
    # an open grid (boundary edges) with a partial selection, in float64
    Vg, Fg = grid
    sel = Vg[:, 0] > 0.3
    dg = Deformer(Vg, Fg, sel, rotation=rotation, dtype=torch.float64)
    Xg = dg(dg.initial_quantity())
    assert np.abs(Xg.numpy() - Vg).max() < 1e-12


@pytest.mark.parametrize("rotation", MODES)
def test_rest_state_spot(rotation, spot_path):
    m = load_mesh(spot_path)
    sel = m.vertices[:, 2] > 0.0
    for s in (None, sel):
        d = Deformer(m.vertices, m.faces, s, rotation=rotation)
        X = d(d.initial_quantity()).double().numpy()
        assert np.abs(X - m.vertices).max() / _bbox_diag(m.vertices) < 1e-6


def _random_q(d, seed, tilt=0.3, scale=0.2):
    g = torch.Generator().manual_seed(seed)
    q = d.initial_quantity().clone()
    q[:, :3] += tilt * torch.randn(q[:, :3].shape, generator=g, dtype=q.dtype)
    q[:, 3:] += scale * torch.randn(q[:, 3:].shape, generator=g, dtype=q.dtype)
    return q


@pytest.mark.parametrize("rotation", MODES)
def test_pinned_vertices_bit_identical(rotation, ico3):
    V, F = ico3
    sel = V[:, 1] > 0.2
    d = Deformer(V, F, sel, rotation=rotation)
    q = _random_q(d, 0).requires_grad_(True)
    X = d(q)
    base = torch.as_tensor(V, dtype=torch.float32)
    assert torch.equal(X[~torch.as_tensor(sel)], base[~torch.as_tensor(sel)])
    moved = (X[torch.as_tensor(sel)] - base[torch.as_tensor(sel)]).norm(dim=1)
    assert moved.max() > 1e-2        # the selected region really deforms
    assert torch.equal(d.base_vertices, base)
    X.pow(2).sum().backward()
    assert torch.all(q.grad[~torch.as_tensor(sel)] == 0)
    assert q.grad[torch.as_tensor(sel)].abs().sum() > 0


@pytest.mark.parametrize("rotation", MODES)
def test_gradcheck_double(rotation, ico1):
    V, F = ico1
    sel = V[:, 2] > -0.5
    d = Deformer(V, F, sel, rotation=rotation, dtype=torch.float64,
                 scale_clamp=ScaleClamp.preset("local"))
    q = _random_q(d, 1, tilt=0.15, scale=0.1).requires_grad_(True)
    assert torch.autograd.gradcheck(d, (q,), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_gradcheck_whole_mesh_global_preset(ico1):
    V, F = ico1
    d = Deformer(V, F, None, dtype=torch.float64, scale_clamp=ScaleClamp.preset("global"))
    q = _random_q(d, 2, tilt=0.1, scale=0.0)
    q[:, 3:] = 1.0 + 0.1 * torch.rand(q[:, 3:].shape, generator=torch.Generator().manual_seed(3),
                                      dtype=q.dtype)
    assert torch.autograd.gradcheck(d, (q.requires_grad_(True),), eps=1e-6, atol=1e-6, rtol=1e-4)


@pytest.mark.parametrize("rotation", MODES)
def test_world_axis_scale_scales_closed_sphere(rotation):
    V, F = icosphere(3)
    d = Deformer(V, F, None, rotation=rotation, dtype=torch.float64)
    q = d.initial_quantity()
    q[:, 3:] = torch.tensor([2.0, 1.0, 0.5], dtype=torch.float64)
    X = d(q).numpy()
    ext0 = V.max(0) - V.min(0)
    ext = X.max(0) - X.min(0)
    np.testing.assert_allclose(ext / ext0, [2.0, 1.0, 0.5], rtol=1e-9)
    assert not d.pinned.any() and np.flatnonzero(d.anchors).tolist() == [0]
    c = d.centroid_weights @ V                               # the area-weighted centroid stays put
    np.testing.assert_allclose(X, c + (V - c) * [2.0, 1.0, 0.5], atol=1e-9)


def _rotation_angles_deg(rotation, tilt_deg, lam=8.0):
    V, F = icosphere(4)
    d = Deformer(V, F, None, rotation=rotation, lam=lam, dtype=torch.float64)
    n = d.rest_normals.numpy()
    # tilt every normal by tilt_deg about a tangent axis
    a = np.cross(n, [0.0, 0.0, 1.0])
    a[np.linalg.norm(a, axis=1) < 1e-3] = [1.0, 0.0, 0.0]
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    th = math.radians(tilt_deg)
    t = n * math.cos(th) + np.cross(a, n) * math.sin(th)
    q = d.initial_quantity()
    q[:, :3] = torch.as_tensor(t)
    R = d.rotations(q).numpy()
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return ang[~d.rest_guarded], d


def test_official_rotation_response_matches_note():
    # the official convention over-rotates and saturates near 40° (docs/method.md, "Sign convention"):
    # 5° → ≈9.8°, 15° → ≈25.7°, 30° → ≈38°, 60° → ≈41°
    for tilt, expect in [(5, 9.8), (15, 25.7), (30, 38.0), (60, 41.0)]:
        ang, _ = _rotation_angles_deg("official", tilt)
        assert abs(np.median(ang) - expect) < 1.5, (tilt, np.median(ang))
    ang60, _ = _rotation_angles_deg("official", 60)
    ang30, _ = _rotation_angles_deg("official", 30)
    assert np.median(ang60) - np.median(ang30) < 6.0          # saturates


def test_textbook_rotation_response_matches_note():
    # "a standard positive-weight Procrustes with the same λ gives ≈ 2°, 6°, 12° and 23°"
    for tilt, expect in [(5, 2.0), (15, 6.0), (30, 12.0), (60, 23.0)]:
        ang, _ = _rotation_angles_deg("textbook", tilt)
        assert abs(np.median(ang) - expect) < 1.5, (tilt, np.median(ang))


def test_rest_guard_kicks_in_for_large_lambda():
    # λ = 16 on an icosphere breaks the official rest state (note: 180° flips): the guard must
    # switch those vertices to axis–angle so the rest state stays exact
    V, F = icosphere(3)
    d = Deformer(V, F, None, lam=16.0, dtype=torch.float64)
    assert d.rest_guarded.mean() > 0.5
    X = d(d.initial_quantity()).numpy()
    assert np.abs(X - V).max() < 1e-10
    R = d.rotations(d.initial_quantity()).numpy()
    np.testing.assert_allclose(R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


def test_official_reflection_passes_through_textbook_is_proper():
    g = np.random.default_rng(5)
    E = torch.as_tensor(g.normal(size=(500, 3, 3)))
    E = E + E.transpose(1, 2)
    c = torch.as_tensor(g.normal(size=(500, 3)))
    t = torch.nn.functional.normalize(torch.as_tensor(g.normal(size=(500, 3))), dim=1)
    R_off = procrustes_svd(E, c, t, True)[0]
    R_tb = procrustes_svd(E, c, t, False)[0]
    det_off = torch.linalg.det(R_off)
    det_tb = torch.linalg.det(R_tb)
    assert torch.allclose(det_tb, torch.ones_like(det_tb), atol=1e-10)
    assert (det_off < 0).any() and (det_off > 0).any()       # reflections are not fixed
    RtR = R_off.transpose(1, 2) @ R_off
    assert torch.allclose(RtR, torch.eye(3, dtype=RtR.dtype).expand_as(RtR), atol=1e-10)


@pytest.mark.parametrize("official", [True, False])
def test_numba_and_torch_paths_agree(official):
    g = np.random.default_rng(6)
    E = torch.as_tensor(g.normal(size=(300, 3, 3)))
    E = E + E.transpose(1, 2)
    c = torch.as_tensor(g.normal(size=(300, 3)))
    t = torch.nn.functional.normalize(torch.as_tensor(g.normal(size=(300, 3))), dim=1)
    n = torch.nn.functional.normalize(torch.as_tensor(g.normal(size=(300, 3))), dim=1)
    outs = []
    for nb in (True, False):
        tt = t.clone().requires_grad_(True)
        R = procrustes_rotations(E, c, tt, n, official=official, use_numba=nb)
        (R * torch.arange(9, dtype=R.dtype).reshape(3, 3)).sum().backward()
        outs.append((R.detach(), tt.grad))
    assert torch.allclose(outs[0][0], outs[1][0], atol=1e-10)
    assert torch.allclose(outs[0][1], outs[1][1], atol=1e-7)


def test_disconnected_components_each_anchored_and_isolated_vertex():
    s = trimesh.creation.icosphere(2)
    V = np.concatenate([s.vertices, s.vertices + 3.0, [[10.0, 10.0, 10.0]]])
    F = np.concatenate([s.faces, s.faces + len(s.vertices)])
    d = Deformer(V, F, None, dtype=torch.float64)
    assert d.n_components == 3
    assert np.flatnonzero(d.pinned).tolist() == [len(V) - 1]          # unreferenced only
    assert np.flatnonzero(d.anchors).tolist() == [0, len(s.vertices)]
    X = d(d.initial_quantity()).numpy()
    assert np.abs(X - V).max() < 1e-10
    q = d.initial_quantity()
    q[:, 3:] = 1.5
    X = d(q).numpy()
    assert np.all(np.isfinite(X))
    np.testing.assert_array_equal(X[-1], V[-1])
    k = len(s.vertices)
    for part in (slice(0, k), slice(k, 2 * k)):            # each scales about its own centroid
        c = d.centroid_weights[part] @ V[part]
        np.testing.assert_allclose(X[part], c + 1.5 * (V[part] - c), atol=1e-9)


def test_errors_are_specific(ico2):
    V, F = ico2
    Vd = V.copy()
    Vd[F[7, 1]] = Vd[F[7, 0]]          # collapse an edge of face 7 → zero area faces
    with pytest.raises(MeshError, match=r"degenerate \(zero-area\) face\(s\): .*\b7\b"):
        Deformer(Vd, F)
    Fn = np.concatenate([F, [[F[0, 0], F[0, 1], 5]]])
    with pytest.raises(MeshError, match=r"shared by more than two faces"):
        Deformer(V, Fn)
    with pytest.raises(SelectionError, match=r"shape \(162,\)"):
        Deformer(V, F, np.ones(10, dtype=bool))
    with pytest.raises(ConfigError, match="rotation"):
        Deformer(V, F, rotation="svd")
    with pytest.raises(ConfigError, match="lam"):
        Deformer(V, F, lam=-1.0)
    d = Deformer(V, F)
    with pytest.raises(ConfigError, match=r"q must have shape \(162, 6\)"):
        d(torch.zeros(5, 6))
    with pytest.raises(MeshError, match="outside"):
        Deformer(V, F + 500)


def test_empty_selection_is_identity(ico2):
    V, F = ico2
    d = Deformer(V, F, np.zeros(len(V), dtype=bool))
    q = d.initial_quantity().requires_grad_(True)
    X = d(q)
    assert torch.equal(X, d.base_vertices)


def test_attribute_layers(ico2):
    V, F = ico2
    sel = V[:, 0] > 0
    d = Deformer(V, F, sel, scale_clamp=ScaleClamp.preset("global"))
    q = d.initial_quantity()
    q[:, 3] = 0.5
    s = d.scales(q)
    assert torch.allclose(s[torch.as_tensor(sel), 0], torch.tensor(0.98 - 0.001 * 0.48), atol=1e-6)
    assert torch.all(s[~torch.as_tensor(sel)] == 1)
    M = d.transforms(q)
    assert M.shape == (len(V), 3, 3)
    assert d.selection.dtype == bool and d.selection.sum() == sel.sum()
