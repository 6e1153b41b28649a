"""Gradients: antialias silhouettes and the shaded render against finite differences; the fused
numba shading against the pure-torch reference."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from radmesh.render import (Lights, antialias, orbit_cameras, rasterize, render_views,
                            topology_hash)
from radmesh.render.shading import render_mesh, shade_torch, vertex_normals
from test_render_helpers import clip


def _cos(a, b):
    return float((a * b).sum() / (a.norm() * b.norm()))


def test_single_triangle_antialias_gradient_matches_fd():
    pos = torch.tensor([[[-0.6, -0.5, 0.1, 1.0], [0.7, -0.3, 0.2, 1.2], [0.1, 0.8, 0.0, 0.9]]])
    tri = np.array([[0, 1, 2]], np.int32)
    H = W = 16
    wimg = torch.rand(1, H, W, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    fg = torch.tensor([1.0, 0.3, 0.6])
    bg = torch.tensor([0.2, 0.2, 0.9])
    h = topology_hash(tri)

    def loss(p):
        r, _ = rasterize(p, tri, (H, W))
        col = torch.where(r[..., 3:4] > 0, fg, bg)
        return (antialias(col, r, p, tri, topology_hash=h).double() * wimg).sum()

    p = pos.clone().requires_grad_(True)
    loss(p).backward()
    fd = torch.zeros_like(pos, dtype=torch.float64)
    eps = 1e-3
    for i in range(3):
        for j in range(4):
            a, b = pos.clone(), pos.clone()
            a[0, i, j] += eps
            b[0, i, j] -= eps
            fd[0, i, j] = (loss(a) - loss(b)) / (2 * eps)
    g = p.grad.double()
    assert fd.abs().max() > 1.0  # the silhouette really moves the loss
    assert _cos(g, fd) > 0.999
    assert float((g - fd).norm() / fd.norm()) < 0.01
    # without antialias a flat colour has no position gradient at all
    r, _ = rasterize(p, tri, (H, W))
    assert r.requires_grad and not torch.where(r[..., 3:4] > 0, fg, bg).requires_grad


def test_antialias_only_touches_silhouette_pixels_and_boost_scales():
    V = trimesh.creation.icosphere(1).vertices
    F = trimesh.creation.icosphere(1).faces.astype(np.int32)
    cam = orbit_cameras(20, 30, 3.0, 50)
    pos = clip(V, cam.mvp).requires_grad_(True)
    r, _ = rasterize(pos, F, (64, 64))
    col = torch.where(r[..., 3:4] > 0, torch.tensor([1.0]), torch.tensor([0.0]))
    out = antialias(col, r, pos, F)
    changed = (out != col)[..., 0]
    ids = r[..., 3]
    # a changed pixel always borders the background (interior edges are not silhouettes)
    pad = torch.nn.functional.pad(ids, (1, 1, 1, 1), value=-1.0)
    nb_bg = torch.zeros_like(changed)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb_bg |= pad[:, dy:dy + 64, dx:dx + 64] == 0
    assert changed.sum() > 80  # 103 of the 188 background/foreground pairs are blended
    assert bool((nb_bg | (ids == 0))[changed].all())
    out.sum().backward()
    g1 = pos.grad.clone()
    pos.grad = None
    antialias(col, r, pos, F, pos_gradient_boost=3.0).sum().backward()
    torch.testing.assert_close(pos.grad, 3.0 * g1)


def _torus():
    m = trimesh.creation.torus(major_radius=0.7, minor_radius=0.3, major_sections=16,
                               minor_sections=10)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_shaded_torus_gradient_matches_fd():
    V, F = _torus()
    assert len(F) == 320
    cams = orbit_cameras([30, 55], [20, 200], 2.4, 60)
    lights = Lights(torch.tensor([[1.5, 2.0, 1.0], [-1.0, 2.0, -1.5]]), torch.tensor([5.0, 5.0]))
    res = 40
    wimg = torch.rand(2, 3, res, res, generator=torch.Generator().manual_seed(1),
                      dtype=torch.float64)

    def loss(Vt):
        return (render_views(Vt, F, cams, lights, resolution=res).double() * wimg).sum()

    Vt = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    loss(Vt).backward()
    rng = np.random.default_rng(0)
    coords = [(int(i), int(j)) for i, j in zip(rng.integers(0, len(V), 40), rng.integers(0, 3, 40))]
    eps = 3e-4
    an, fd, fd2 = [], [], []
    base = torch.tensor(V, dtype=torch.float32)

    def central(i, j, e):
        a, b = base.clone(), base.clone()
        a[i, j] += e
        b[i, j] -= e
        return float((loss(a) - loss(b)) / (2 * e))

    for i, j in coords:
        fd.append(central(i, j, eps))
        fd2.append(central(i, j, 2 * eps))
        an.append(float(Vt.grad[i, j]))
    an, fd, fd2 = torch.tensor(an), torch.tensor(fd), torch.tensor(fd2)
    # a coordinate whose FD changes with the step straddles a visibility event (FD is not a
    # derivative there); those are few, and everywhere else the gradient must agree
    smooth = (fd - fd2).abs() <= 0.05 * fd.abs().clamp_min(0.05)
    assert int(smooth.sum()) >= 34
    assert fd[smooth].abs().max() > 1.0
    assert _cos(an[smooth], fd[smooth]) > 0.99
    assert float((an[smooth] - fd[smooth]).norm() / fd[smooth].norm()) < 0.05


def test_fused_shading_matches_torch_reference():
    V, F = _torus()
    cams = orbit_cameras([30, 55, 10], [20, 200, 290], 2.4, [50, 60, 70])
    lights = Lights(torch.tensor([[1.5, 2.0, 1.0], [-1.0, 2.0, -1.5], [2.0, 0.5, 0.0]]),
                    torch.tensor([5.0, 4.0, 6.0]))
    Vt = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    img, alpha = render_mesh(Vt, F, cams, lights, resolution=48, antialiased=False)
    wimg = torch.rand(img.shape, generator=torch.Generator().manual_seed(2))
    (img * wimg).sum().backward()
    g_fused = Vt.grad.clone()
    # the same with the torch reference shader
    V2 = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    Fl = torch.as_tensor(F).long()
    vn, fn = vertex_normals(V2, Fl)
    pos = clip(V2, cams.mvp)
    r, _ = rasterize(pos, F.astype(np.int32), (48, 48))
    ref = shade_torch(r, Fl, vn, V2, fn, cams.campos, lights.position, lights.power,
                      torch.ones(3))
    ref_img = ref.flip(1).permute(0, 3, 1, 2)
    torch.testing.assert_close(img, ref_img[:, :3], atol=2e-6, rtol=0)
    torch.testing.assert_close(alpha, ref_img[:, 3:], atol=0, rtol=0)
    (ref_img[:, :3] * wimg).sum().backward()
    torch.testing.assert_close(g_fused, V2.grad, atol=1e-4 * float(V2.grad.abs().max()), rtol=0)
    assert float(V2.grad.abs().max()) > 0.1


def test_monolithic_cpu_render_matches_public_primitives():
    """render_views' one-node CPU path == rasterize + torch shading + antialias (public API)."""
    V, F = _torus()
    cams = orbit_cameras([30, 55], [20, 200], 2.4, [50, 65])
    lights = Lights(torch.tensor([[1.5, 2.0, 1.0], [-1.0, 2.0, -1.5]]), torch.tensor([5.0, 4.0]))
    Vt = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    img, alpha = render_views(Vt, F, cams, lights, resolution=40, return_alpha=True)
    w = torch.rand(2, 4, 40, 40, generator=torch.Generator().manual_seed(4))
    ((img * w[:, :3]).sum() + (alpha * w[:, 3:]).sum()).backward()
    V2 = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    Fl = torch.as_tensor(F).long()
    vn, fn = vertex_normals(V2, Fl)
    pos = clip(V2, cams.mvp)
    tri = F.astype(np.int32)
    r, _ = rasterize(pos, tri, (40, 40))
    col = shade_torch(r, Fl, vn, V2, fn, cams.campos, lights.position, lights.power,
                      torch.ones(3))
    ref = antialias(col, r, pos, tri).flip(1).permute(0, 3, 1, 2)
    # positions are projected in float64 here and in float32 by torch: 1e-5 slack
    torch.testing.assert_close(img, ref[:, :3], atol=1e-5, rtol=0)
    torch.testing.assert_close(alpha, ref[:, 3:], atol=1e-5, rtol=0)
    (ref * w).sum().backward()
    scale = float(V2.grad.abs().max())
    assert scale > 0.1
    torch.testing.assert_close(Vt.grad, V2.grad, atol=1e-4 * scale, rtol=0)


def test_live_graphs_keep_their_buffers():
    """Recycled image buffers are never reused while a graph that saved them is alive."""
    V, F = _torus()
    cams = orbit_cameras([30, 55], [20, 200], 2.4, 60)
    lights = Lights(torch.tensor([[1.5, 2.0, 1.0], [-1.0, 2.0, -1.5]]), torch.tensor([5.0, 5.0]))

    def grad_alone(Vn):
        Vt = torch.tensor(Vn, dtype=torch.float32, requires_grad=True)
        render_views(Vt, F, cams, lights, resolution=32).square().sum().backward()
        return Vt.grad

    ga, gb = grad_alone(V), grad_alone(V * 1.1)
    Va = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    Vb = torch.tensor(V * 1.1, dtype=torch.float32, requires_grad=True)
    ia = render_views(Va, F, cams, lights, resolution=32)
    ib = render_views(Vb, F, cams, lights, resolution=32)
    ib.square().sum().backward()
    ia.square().sum().backward(retain_graph=True)
    assert torch.equal(Va.grad, ga) and torch.equal(Vb.grad, gb)
    ia.square().sum().backward()  # the retained graph still has its own buffers
    assert torch.equal(Va.grad, 2 * ga)
