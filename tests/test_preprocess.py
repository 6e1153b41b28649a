"""radmesh.preprocess: hole-closed volume, inflation, remesh targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from radmesh.config import RunConfig
from radmesh.errors import ConfigError, MeshError, SelectionError
from radmesh.preprocess import (area_weighted_normals, inflate, inflation_amount, mean_edge_length,
                                reference_avglen, remesh_iterations, remesh_target_length, selection_volume)
from radmesh.selection import erode_selection, grow_selection


# ------------------------------------------------------------------ meshes
def _uv_sphere(n_lat: int = 60, n_lon: int = 120, r: float = 1.0):
    """UV sphere with latitude rings at θ_i = iπ/n_lat (so rings lie exactly on planes y = cos θ_i),
    consistently oriented outward."""
    th = np.arange(1, n_lat) * np.pi / n_lat
    ph = np.arange(n_lon) * 2 * np.pi / n_lon
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    V = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]]) * r
    top, bot = 0, len(V) - 1
    idx = lambda i, k: 1 + i * n_lon + (k % n_lon)  # noqa: E731
    F = []
    for k in range(n_lon):
        F.append([top, idx(0, k + 1), idx(0, k)])
        F.append([bot, idx(n_lat - 2, k), idx(n_lat - 2, k + 1)])
        for i in range(n_lat - 2):
            a, b, c, d = idx(i, k), idx(i, k + 1), idx(i + 1, k), idx(i + 1, k + 1)
            F.append([a, b, d])
            F.append([a, d, c])
    F = np.asarray(F, dtype=np.int64)
    m = trimesh.Trimesh(V, F, process=False)
    assert m.is_winding_consistent and m.is_watertight and m.volume > 0
    return V, F


def _cap_volume(d: float, r: float = 1.0) -> float:
    return math.pi * d * d * (3 * r - d) / 3


def _icosphere(level: int = 3):
    m = trimesh.creation.icosphere(level)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


# ------------------------------------------------------------------ volume
def test_volume_docstring_tetra_closed_and_open():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert selection_volume(V, F) == pytest.approx(1 / 6, abs=1e-15)
    for drop in range(4):  # any one face missing: the planar triangular hole is closed exactly
        keep = [i for i in range(4) if i != drop]
        assert selection_volume(V, F[keep]) == pytest.approx(1 / 6, abs=1e-15)


@pytest.mark.parametrize("ring", [30, 20, 40])  # y = 0, y = 0.5, y = -0.5
def test_volume_uv_sphere_caps_against_analytic(ring):
    n_lat = 60
    V, F = _uv_sphere(n_lat)
    h = math.cos(ring * math.pi / n_lat)
    sel = V[:, 1] >= h - 1e-12
    vol = selection_volume(V, F, sel)
    assert vol == pytest.approx(_cap_volume(1 - h), rel=4e-3)
    # the planar closure is exact: the two caps sharing the ring add up to the closed mesh volume
    other = selection_volume(V, F, V[:, 1] <= h + 1e-12)
    full = trimesh.Trimesh(V, F, process=False).volume
    assert vol + other == pytest.approx(full, rel=1e-12)


def test_volume_closed_selection_is_mesh_volume_and_translation_invariant():
    V, F = _icosphere(3)
    full = trimesh.Trimesh(V, F, process=False).volume
    assert selection_volume(V, F, None) == pytest.approx(full, rel=1e-12)
    assert selection_volume(V, F, np.ones(len(V), bool)) == pytest.approx(full, rel=1e-12)
    sel = V[:, 1] > 0.3
    a = selection_volume(V, F, sel)
    b = selection_volume(V + [100.0, -50.0, 3.0], F, sel)
    assert b == pytest.approx(a, rel=1e-9)
    assert 0 < a < _cap_volume(0.7)  # the zig-zag border lies above y = 0.3


def test_volume_open_box_half_is_exact():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    V, F = trimesh.remesh.subdivide(box.vertices, box.faces)
    V, F = trimesh.remesh.subdivide(V, F)
    sel = V[:, 1] >= -1e-12
    assert selection_volume(V, F, sel) == pytest.approx(4.0, abs=1e-12)
    assert selection_volume(V, F, V[:, 1] >= 0.5 - 1e-12) == pytest.approx(2.0, abs=1e-12)


def test_volume_flat_patch_and_empty():
    V, F = _uv_sphere(12, 24)
    P = V.copy()
    P[:, 1] = 0.0  # squash flat: any patch's closed volume is 0
    sel = V[:, 1] > 0.2
    assert selection_volume(P, F, sel) == pytest.approx(0.0, abs=1e-14)
    lone = np.zeros(len(V), bool)
    lone[[0, 5]] = True  # no face has all three vertices selected
    assert selection_volume(V, F, lone) == 0.0


def test_volume_sums_components_with_abs():
    V, F = _icosphere(2)
    full = trimesh.Trimesh(V, F, process=False).volume
    V2 = np.concatenate([V, V + [5.0, 0, 0]])
    F2 = np.concatenate([F, F[:, ::-1] + len(V)])  # second copy inside out
    assert selection_volume(V2, F2) == pytest.approx(2 * full, rel=1e-12)
    sel = np.concatenate([V[:, 1] > 0.0, V[:, 1] > 0.0])
    one = selection_volume(V, F, V[:, 1] > 0.0)
    assert selection_volume(V2, F2, sel) == pytest.approx(2 * one, rel=1e-12)


def test_volume_annulus_two_loops():
    V, F = _uv_sphere(60, 120)
    h1, h2 = math.cos(20 * math.pi / 60), math.cos(40 * math.pi / 60)  # 0.5, -0.5
    band = (V[:, 1] <= h1 + 1e-12) & (V[:, 1] >= h2 - 1e-12)
    # band closed at both planar rings = sphere minus the two caps
    full = trimesh.Trimesh(V, F, process=False).volume
    cap = selection_volume(V, F, V[:, 1] >= h1 - 1e-12)
    assert selection_volume(V, F, band) == pytest.approx(full - 2 * cap, rel=1e-10)


def test_volume_non_manifold_and_orientation_errors():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(MeshError, match=r"non-manifold: edge \(0, 1\) has 3 selected faces"):
        selection_volume(V, F)
    ok = np.array([True, True, True, True, False])  # the third face is not selected
    assert selection_volume(V, F, ok) == pytest.approx(0.0, abs=1e-15)
    with pytest.raises(MeshError, match=r"inconsistently oriented: .* edge \(0, 1\)"):
        selection_volume(V, np.array([[0, 1, 2], [0, 1, 3]]))
    with pytest.raises(MeshError, match="NaN"):
        selection_volume(np.full((3, 3), np.nan), np.array([[0, 1, 2]]))
    with pytest.raises(MeshError, match="outside"):
        selection_volume(V, np.array([[0, 1, 9]]))
    with pytest.raises(SelectionError, match="has 2 entries but the mesh has 5"):
        selection_volume(V, F, np.ones(2, bool))


# ------------------------------------------------------------------ inflation amount
@pytest.mark.parametrize("vol, m", [(0.001, 0.4), (0.005, 0.273), (0.01, 0.195), (0.02, 0.128),
                                    (0.05, 0.061), (0.1, 0.030)])
def test_inflation_table(vol, m):
    assert round(inflation_amount(vol), 3) == m


def test_inflation_formula_and_errors():
    assert inflation_amount(0.0) == 0.4
    assert inflation_amount(1.0) == pytest.approx(4.3 ** -5.2, rel=1e-14)
    assert inflation_amount(0.008, a=2.0, b=1.0, cap=10.0) == pytest.approx(2.0 ** -0.2, rel=1e-14)
    with pytest.raises(ConfigError, match="volume must be finite and >= 0"):
        inflation_amount(-1e-3)
    with pytest.raises(ConfigError, match="a > 0"):
        inflation_amount(0.1, a=0.0)


# ------------------------------------------------------------------ normals, edge length
def test_area_weighted_normals_and_mean_edge_length():
    V, F = _icosphere(2)
    n = area_weighted_normals(V, F)
    ref = np.zeros_like(V)
    for f in F:
        c = np.cross(V[f[1]] - V[f[0]], V[f[2]] - V[f[0]])
        for k in f:
            ref[k] += c
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    assert np.allclose(n, ref, atol=1e-14)
    assert np.all(np.einsum("ij,ij->i", n, V) > 0.99)  # outward on a sphere
    import igl
    Vq = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    Fq = np.array([[0, 1, 2], [1, 3, 2]])
    assert mean_edge_length(Vq, Fq) == pytest.approx((4 + math.sqrt(2)) / 5, abs=1e-15)
    assert mean_edge_length(V, F) == pytest.approx(igl.avg_edge_length(V, F), rel=1e-12)


# ------------------------------------------------------------------ inflate
def _reference_inflate(V, F, sel, amount, erode_iters, erode_lambda, smooth_iters, smooth_lambda):
    """Loop-based reference of the initial inflation (docs/method.md, "Preprocessing")."""
    n = len(V)
    nbrs = [set() for _ in range(n)]
    for a, b, c in F:
        for x, y in ((a, b), (b, c), (c, a)):
            nbrs[x].add(y)
            nbrs[y].add(x)
    s = sel.astype(float)
    for _ in range(erode_iters):
        s = np.array([s[i] + erode_lambda * (np.mean([s[j] for j in nbrs[i]]) - s[i]) for i in range(n)])
    core = (s > 0.99) & sel
    normals = area_weighted_normals(V, F)
    o = np.where(core[:, None], amount * normals, 0.0)
    for _ in range(smooth_iters):
        o = np.array([o[i] + smooth_lambda * (np.mean([o[j] for j in nbrs[i]], axis=0) - o[i])
                      for i in range(n)])
    out = V.copy()
    out[sel] += o[sel]
    return out, core


@pytest.mark.parametrize("params", [(2, 0.5, 1, 0.5), (1, 0.5, 2, 0.3), (0, 0.5, 0, 0.5)])
def test_inflate_matches_reference(params):
    V, F = _icosphere(3)
    sel = V[:, 1] > 0.2
    out = inflate(V, F, sel, 0.12, erode_iters=params[0], erode_lambda=params[1],
                  offset_smooth_iters=params[2], offset_lambda=params[3])
    ref, _ = _reference_inflate(V, F, sel, 0.12, *params)
    assert np.allclose(out, ref, atol=1e-13, rtol=0)


def test_inflate_unselected_bit_identical():
    V, F = _icosphere(3)
    V = V.copy()
    V[np.abs(V) < 1e-9] = -0.0  # negative zeros: x + 0.0 would turn them into +0.0
    sel = V[:, 1] > 0.1
    for params in [dict(), dict(erode_iters=0, offset_smooth_iters=3)]:  # 2nd: offsets spread out
        out = inflate(V, F, sel, 0.3, **params)
        assert out[~sel].tobytes() == V[~sel].tobytes()
        assert np.any(out[sel] != V[sel])
    out = inflate(V, F, sel, 0.0)
    assert out.tobytes() == V.tobytes() and out is not V


def test_inflate_geometry():
    V, F = _icosphere(4)
    sel = V[:, 1] > 0.0
    amount = 0.1
    plain = inflate(V, F, sel, amount, erode_iters=0, offset_smooth_iters=0)
    r = np.linalg.norm(plain, axis=1)
    assert np.allclose(r[sel], 1 + amount, atol=1e-3) and np.array_equal(r[~sel], np.linalg.norm(V[~sel], axis=1))
    out = inflate(V, F, sel, amount)
    d = np.linalg.norm(out - V, axis=1)
    core = erode_selection(F, sel, 2)
    moved = d > 0
    assert not (moved & ~grow_selection(F, core, 1)).any()  # offsets spread at most one ring
    assert d.max() <= amount + 1e-12
    deep = erode_selection(F, core, 1)
    assert np.all(d[deep] > 0.998 * amount)  # mean of neighbouring unit normals is a bit shorter
    assert selection_volume(out, F, sel) > selection_volume(V, F, sel) + 0.5 * amount * math.pi * 0.5


def test_inflate_errors():
    V, F = _icosphere(1)
    with pytest.raises(ConfigError, match="amount must be finite"):
        inflate(V, F, None, float("nan"))
    with pytest.raises(MeshError, match=r"shape \(V, 3\)"):
        inflate(V[:, :2], F, None, 0.1)


# ------------------------------------------------------------------ remesh schedule
LOCAL_TABLE = {0: 1.7444, 1: 1.7, 2: 1.6556, 3: 1.6111, 4: 1.5667, 5: 1.5222, 6: 1.4778, 7: 1.4333,
               8: 1.3889, 9: 1.3444, 10: 1.3, 11: 1.3, 12: 1.225, 13: 1.15, 14: 1.075,
               **{k: 1.0 for k in range(15, 27)}}


def test_local_multiplier_table():
    rc = RunConfig.preset("local").remesh
    for k, m in LOCAL_TABLE.items():
        assert round(remesh_target_length(rc, k, 1.0), 4) == m, k
    assert remesh_target_length(rc, -1, 1.0) == remesh_target_length(rc, 0, 1.0)
    assert remesh_target_length(rc, 12, 0.03) == pytest.approx(1.225 * 0.03, rel=1e-14)
    assert remesh_iterations(rc, -1) == remesh_iterations(rc, 0) == 5
    assert all(remesh_iterations(rc, k) == 2 for k in range(1, 27))


def test_global_multiplier_table():
    rc = RunConfig.preset("global").remesh
    assert round(remesh_target_length(rc, -1, 1.0), 4) == 1.4235
    for r in range(1, 19):
        assert remesh_target_length(rc, r, 1.0) == pytest.approx(1.4 - 0.4 * (r - 1) / 17, abs=1e-14)
    for r in range(19, 23):
        assert remesh_target_length(rc, r, 1.0) == 1.0
    assert remesh_iterations(rc, -1) == 2 and remesh_iterations(rc, 5) == 2


def test_init_multiplier_override_and_errors():
    rc = RunConfig.preset("local").with_overrides(["remesh.init_multiplier=2.5"]).remesh
    assert remesh_target_length(rc, -1, 0.02) == pytest.approx(0.05, rel=1e-14)
    assert remesh_target_length(rc, 1, 0.02) == pytest.approx(0.034, rel=1e-14)
    with pytest.raises(ConfigError, match="avglen must be a positive finite"):
        remesh_target_length(rc, 1, 0.0)
    with pytest.raises(ConfigError, match="remesh_index must be >= -1"):
        remesh_target_length(rc, -2, 0.1)
    with pytest.raises(ConfigError, match="remesh_index must be >= -1"):
        remesh_iterations(rc, -3)


def test_reference_avglen_modes():
    base = RunConfig.preset("local")
    kw = dict(original=0.03, post_init_remesh=0.05, latest=0.07)
    assert reference_avglen(base.remesh, **kw) == 0.03
    assert reference_avglen(base.with_overrides(["remesh.use_avglen=post_init_remesh"]).remesh, **kw) == 0.05
    latest = base.with_overrides(["remesh.use_avglen=latest"]).remesh
    assert reference_avglen(latest, **kw) == 0.07
    assert reference_avglen(latest, original=0.03) == 0.03  # unknown yet: falls back


# the preprocessing pipeline and the remesh schedule are the run's: tests/test_run_preprocess.py


# ------------------------------------------------------------------ properties
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

_ICO3 = _icosphere(3)


@settings(max_examples=25, deadline=None)
@given(h=st.floats(-0.9, 0.9), seed=st.integers(0, 10_000),
       shift=st.tuples(*[st.floats(-10, 10)] * 3), scale=st.floats(0.1, 5.0))
def test_volume_is_rigid_invariant_and_scales_cubically(h, seed, shift, scale):
    V, F = _ICO3
    sel = V[:, 1] > h
    base = selection_volume(V, F, sel)
    R = Rotation.random(random_state=seed).as_matrix()
    moved = selection_volume(scale * V @ R.T + np.asarray(shift), F, sel)
    assert moved == pytest.approx(base * scale ** 3, rel=1e-9, abs=1e-12)
    # the closed cap never exceeds the sphere's polyhedral volume
    assert 0.0 <= base <= selection_volume(V, F) * (1 + 1e-12)


def test_inflate_and_volume_accept_tensors():
    import torch
    V, F = _icosphere(2)
    sel = V[:, 1] > 0.2
    Vt = torch.tensor(V, dtype=torch.float64, requires_grad=True)
    out = inflate(Vt, torch.from_numpy(F), torch.from_numpy(sel), 0.1)
    assert isinstance(out, np.ndarray) and out.dtype == np.float64
    assert out.tobytes() == inflate(V, F, sel, 0.1).tobytes()
    assert selection_volume(Vt, torch.from_numpy(F), torch.from_numpy(sel)) == selection_volume(V, F, sel)


def test_volume_pinched_boundary_closes():
    """Two holes touching at one vertex give that vertex two outgoing boundary edges."""
    n = 9
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    V = np.stack([i.ravel(), j.ravel(), np.zeros(n * n)], axis=1).astype(np.float64)
    idx = lambda a, b: a * n + b  # noqa: E731
    F = np.asarray([f for a in range(n - 1) for b in range(n - 1)
                    for f in ([idx(a, b), idx(a + 1, b), idx(a + 1, b + 1)],
                              [idx(a, b), idx(a + 1, b + 1), idx(a, b + 1)])], dtype=np.int64)
    sel = np.ones(len(V), bool)
    sel[[idx(3, 4), idx(5, 4)]] = False  # their one-ring holes share vertex (4, 4)
    assert selection_volume(V, F, sel) == pytest.approx(0.0, abs=1e-12)  # flat: closes to 0
    # lifted onto a paraboloid the patch closes to a finite positive volume
    P = V.copy()
    P[:, 2] = 0.05 * ((V[:, 0] - 4) ** 2 + (V[:, 1] - 4) ** 2)
    vol = selection_volume(P, F, sel)
    full = selection_volume(P, F)
    assert math.isfinite(vol) and 0.0 < vol < full * 1.01
