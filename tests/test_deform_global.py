"""Global deformation (a component with no unselected vertex): no surface point is frozen, the
component's area-weighted centroid stays put, the gradient matches finite differences, and a
component with real pins behaves as a local edit (bit-identical outside the selection)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from conftest import icosphere
from radmesh.config import RunConfig
from radmesh.deform import Deformer, ScaleClamp
from radmesh.guidance import make_guidance
from radmesh.run import Run


def _area_centroid(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted centroid of a triangle surface (faces weighted by area, at their centroids)."""
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return (a[:, None] * V[F].mean(1)).sum(0) / a.sum()


def _two_spheres():
    V, F = icosphere(2)
    V2 = np.concatenate([V, V * 0.7 + [3.0, 0.0, 0.0]])
    F2 = np.concatenate([F, F + len(V)])
    sel = np.zeros(len(V2), dtype=bool)
    sel[:len(V)] = True          # the first sphere is deformable, the second is not
    return V, F, V2, F2, sel


def test_global_solve_pins_no_vertex_and_keeps_area_centroid():
    V, F = icosphere(3)
    d = Deformer(V, F, None, dtype=torch.float64)
    assert not d.pinned.any() and d.free.all()
    q = d.initial_quantity()
    s = np.array([2.0, 1.0, 0.5])
    q[:, 3:] = torch.as_tensor(s)
    X = d(q).numpy()
    c = _area_centroid(V, F)
    # a uniform per-axis scale of a closed sphere is the affine map about the centroid, exactly
    np.testing.assert_allclose(X, c + (V - c) * s, atol=1e-9)
    w = d.centroid_weights                            # barycentric vertex areas, summing to 1
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(w @ V, c, atol=1e-12)
    Xr = d(q + 0.2 * torch.randn(q.shape, generator=torch.Generator().manual_seed(0),
                                 dtype=q.dtype)).numpy()
    np.testing.assert_allclose(w @ Xr, c, atol=1e-12)     # any q: the centroid stays put
    assert np.linalg.norm(X[0] - V[0]) > 0.1        # the lowest-index vertex moves like the rest


def test_every_vertex_moves_in_global_target_fit(tmp_path):
    V, F = icosphere(3)
    target = tmp_path / "big.obj"
    trimesh.Trimesh(V * 1.1, F, process=False).export(target)
    cfg = RunConfig.preset("global").with_overrides(
        ["epochs=24", "remesh.every=12", "remesh.init_iterations=0", "render.resolution=48",
         "render.views=4", "render.elevation=[-60,60]", "optim.lr=0.01", "device=cpu", "seed=1", "guidance.kind=target",
         f"guidance.target={target}"])
    run = Run((V, F), None, cfg, make_guidance("target", **cfg.guidance_options()))
    pinned_after_remesh = []
    for _ in range(cfg.epochs):
        info = run.step()
        if info.remeshed:
            pinned_after_remesh.append(int(run.deformer.pinned.sum()))
    growth = np.linalg.norm(run.vertices, axis=1) - 1.0
    assert growth.mean() > 0.05
    assert growth.min() >= 0.5 * growth.mean(), (growth.min(), growth.mean(), int(growth.argmin()))
    assert pinned_after_remesh == [0, 0]              # a remesh never pins a vertex again


def test_global_gradient_matches_finite_differences():
    V, F = icosphere(1)
    d = Deformer(V, F, None, dtype=torch.float64, scale_clamp=ScaleClamp.preset("global"))
    g = torch.Generator().manual_seed(5)
    q = d.initial_quantity()
    q[:, :3] += 0.1 * torch.randn(q[:, :3].shape, generator=g, dtype=q.dtype)
    q[:, 3:] = 1.0 + 0.1 * torch.rand(q[:, 3:].shape, generator=g, dtype=q.dtype)
    q.requires_grad_(True)
    assert torch.autograd.gradcheck(d, (q,), eps=1e-6, atol=1e-6, rtol=1e-4)
    # the formerly pinned vertex 0 now depends on q
    d(q)[0].sum().backward()
    assert q.grad.abs().max() > 1e-3


def test_two_components_one_selected_one_not():
    V, F, V2, F2, sel = _two_spheres()
    d2 = Deformer(V2, F2, sel, dtype=torch.float64)
    d1 = Deformer(V, F, None, dtype=torch.float64)
    assert np.flatnonzero(d2.pinned).tolist() == list(range(len(V), len(V2)))
    g = torch.Generator().manual_seed(7)
    q2 = d2.initial_quantity()
    q2[:, :3] += 0.2 * torch.randn(q2[:, :3].shape, generator=g, dtype=q2.dtype)
    q2[:, 3:] += 0.2 * torch.randn(q2[:, 3:].shape, generator=g, dtype=q2.dtype)
    q2.requires_grad_(True)
    X2 = d2(q2)
    X1 = d1(q2.detach()[:len(V)])
    assert torch.equal(X2[len(V):], torch.as_tensor(V2[len(V):]))   # the unselected sphere: bit-identical
    assert (X2[:len(V)] - X1).abs().max() < 1e-12                    # the selected one: as if alone
    assert np.abs(X1.numpy() - V).max() > 1e-2
    X2.pow(2).sum().backward()
    assert torch.all(q2.grad[len(V):] == 0)
    assert torch.autograd.gradcheck(Deformer(*_small_two(), dtype=torch.float64), (_small_q(),),
                                    eps=1e-6, atol=1e-6, rtol=1e-4)


def _small_two():
    V, F = icosphere(1)
    V2 = np.concatenate([V, V + [3.0, 0.0, 0.0]])
    F2 = np.concatenate([F, F + len(V)])
    sel = np.ones(len(V2), dtype=bool)
    sel[len(V):] = V[:, 1] > 0.3      # the second sphere is a local edit with real pins
    return V2, F2, sel


def _small_q():
    V2, F2, sel = _small_two()
    d = Deformer(V2, F2, sel, dtype=torch.float64)
    g = torch.Generator().manual_seed(11)
    q = d.initial_quantity()
    q[:, :3] += 0.1 * torch.randn(q[:, :3].shape, generator=g, dtype=q.dtype)
    q[:, 3:] += 0.1 * torch.randn(q[:, 3:].shape, generator=g, dtype=q.dtype)
    return q.requires_grad_(True)


@pytest.mark.parametrize("solver", ["qdldl", "cholespy", "scipy"])
def test_local_edit_unchanged_by_the_gauge(solver):
    """A component with a real pin keeps hard pins: bit-identical outside the selection, and the
    same result whether or not another component of the mesh is global."""
    V2, F2, sel = _small_two()
    n = len(V2) // 2
    d = Deformer(V2, F2, sel, dtype=torch.float64, solver=solver)
    d_local = Deformer(V2[n:], F2[F2[:, 0] >= n] - n, sel[n:], dtype=torch.float64, solver=solver)
    q = _small_q().detach()
    X = d(q)
    XL = d_local(q[n:])
    pins = ~sel
    assert torch.equal(X[pins], torch.as_tensor(V2[pins]))
    assert (X[n:] - XL).abs().max() < 1e-12
