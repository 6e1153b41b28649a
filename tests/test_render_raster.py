"""rasterize / interpolate: visibility vs ray casting, barycentrics, layout, oracle agreement."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from radmesh.errors import RenderError
from radmesh.render import interpolate, orbit_cameras, rasterize, visibility_cpu
from radmesh.render._torch_raster import visibility_torch
from test_render_helpers import clip, sphere, spot


def _pixel_rays(cam, px, py, H, W):
    """World-space rays through pixel centres (row py counted from the bottom)."""
    inv = torch.linalg.inv(cam.mvp[0].double()).numpy()
    fx = (2 * px + 1) / W - 1
    fy = (2 * py + 1) / H - 1
    near = np.stack([fx, fy, -np.ones_like(fx), np.ones_like(fx)], 1) @ inv.T
    far = np.stack([fx, fy, np.ones_like(fx), np.ones_like(fx)], 1) @ inv.T
    near = near[:, :3] / near[:, 3:]
    far = far[:, :3] / far[:, 3:]
    d = far - near
    return near, d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("which", ["sphere", "spot"])
def test_depth_and_ids_match_ray_casting(which):
    V, F = sphere(3) if which == "sphere" else spot()
    H = W = 96
    cam = orbit_cameras(25.0, 40.0, 2.6, 60.0)
    pos = clip(V, cam.mvp)
    rast, _ = rasterize(pos, F.astype(np.int32), (H, W), backend="cpu")
    ids = rast[0, ..., 3].long().numpy() - 1
    zw = rast[0, ..., 2].numpy()
    # pixels away from edges: foreground with every barycentric > 0.02, background whose 3x3
    # neighbourhood is all background
    u, v = rast[0, ..., 0].numpy(), rast[0, ..., 1].numpy()
    interior = (ids >= 0) & (np.minimum(np.minimum(u, v), 1 - u - v) > 0.02)
    pad = np.pad(ids, 1, constant_values=-1)
    bg = np.ones_like(ids, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            bg &= pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] < 0
    rng = np.random.default_rng(0)
    fg_c, bg_c = np.argwhere(interior), np.argwhere(bg)
    pick = np.concatenate([fg_c[rng.choice(len(fg_c), 300, replace=False)],
                           bg_c[rng.choice(len(bg_c), 100, replace=False)]])
    py, px = pick[:, 0].astype(np.float64), pick[:, 1].astype(np.float64)
    o, d = _pixel_rays(cam, px, py, H, W)
    mesh = trimesh.Trimesh(V, F, process=False)
    hit_tri = RayMeshIntersector(mesh).intersects_first(o, d)
    got = ids[pick[:, 0], pick[:, 1]]
    assert (got == hit_tri).mean() > 0.999
    assert (hit_tri >= 0).sum() >= 299 and (hit_tri < 0).sum() >= 99
    # depth: z/w of the ray hit point
    fg = hit_tri >= 0
    locs, ray_idx, tri_idx = RayMeshIntersector(mesh).intersects_location(o[fg], d[fg],
                                                                           multiple_hits=False)
    P = np.c_[locs, np.ones(len(locs))] @ cam.mvp[0].double().numpy().T
    ref = P[:, 2] / P[:, 3]
    sel = pick[fg][ray_idx]
    np.testing.assert_allclose(zw[sel[:, 0], sel[:, 1]], ref, atol=2e-5)


def test_numba_and_torch_visibility_identical():
    V, F = spot()
    cams = orbit_cameras([10, 40, 60], [0, 130, 250], 2.4, [55, 70, 80])
    pos = clip(V, cams.mvp)
    a = visibility_cpu(pos.numpy(), F.astype(np.int32), 64, 80)
    b = visibility_torch(pos, torch.as_tensor(F), 64, 80).numpy()
    assert (a >= 0).mean() > 0.1
    np.testing.assert_array_equal(a, b)


def test_barycentrics_are_perspective_correct_and_layout():
    pos = torch.tensor([[[-0.8, -0.7, 0.2, 1.0], [1.5, -0.9, 0.9, 2.0], [0.1, 1.2, -0.3, 1.3]]])
    H, W = 40, 56
    rast, db = rasterize(pos, np.array([[0, 1, 2]], np.int32), (H, W))
    assert rast.shape == (1, H, W, 4) and rast.dtype == torch.float32
    cov = rast[0, ..., 3] > 0
    assert cov.sum() > 300
    assert (rast[0][~cov] == 0).all()  # background zero in all channels
    assert set(rast[0, ..., 3][cov].unique().tolist()) == {1.0}
    u, v = rast[0, ..., 0].double(), rast[0, ..., 1].double()
    w = 1 - u - v
    p = pos[0].double()
    X = u * p[0, 0] + v * p[1, 0] + w * p[2, 0]
    Y = u * p[0, 1] + v * p[1, 1] + w * p[2, 1]
    Z = u * p[0, 2] + v * p[1, 2] + w * p[2, 2]
    Wc = u * p[0, 3] + v * p[1, 3] + w * p[2, 3]
    py, px = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    fx = (2 * px + 1) / W - 1
    fy = (2 * py + 1) / H - 1  # row 0 is the bottom (NDC y = -1)
    np.testing.assert_allclose((X / Wc)[cov], fx[cov], atol=1e-5)
    np.testing.assert_allclose((Y / Wc)[cov], fy[cov], atol=1e-5)
    np.testing.assert_allclose((Z / Wc)[cov], rast[0, ..., 2].double()[cov], atol=1e-6)
    # rast_db: du/dX equals the forward difference of u between neighbouring interior pixels
    inner = cov[:, :-1] & cov[:, 1:]
    dudx = (u[:, 1:] - u[:, :-1])[inner]
    ref = 0.5 * (db[0, :, 1:, 0] + db[0, :, :-1, 0]).double()[inner]
    np.testing.assert_allclose(dudx, ref, atol=2e-4)


def test_rasterize_position_gradient_matches_fd():
    # a triangle larger than the viewport: coverage never changes, u,v are smooth in pos
    pos = torch.tensor([[[-3.0, -2.0, 0.1, 1.0], [4.0, -2.5, 0.2, 1.4], [0.3, 3.5, 0.0, 1.1]]],
                       dtype=torch.float32)
    tri = np.array([[0, 1, 2]], np.int32)
    attr = torch.tensor([[1.0, 0.0], [0.0, 2.0], [0.5, -1.0]])
    wimg = torch.rand(1, 16, 16, 2, generator=torch.Generator().manual_seed(3))

    def loss(p):
        r, _ = rasterize(p, tri, (16, 16))
        out, _ = interpolate(attr, r, tri)
        return (out.double() * wimg).sum()

    p = pos.clone().requires_grad_(True)
    loss(p).backward()
    fd = torch.zeros_like(pos)
    eps = 1e-3
    for i in range(3):
        for j in range(4):
            a, b = pos.clone(), pos.clone()
            a[0, i, j] += eps
            b[0, i, j] -= eps
            fd[0, i, j] = (loss(a) - loss(b)) / (2 * eps)
    assert torch.allclose(p.grad[..., 2], torch.zeros(1, 3))  # z gets nothing
    cos = (p.grad * fd).sum() / (p.grad.norm() * fd.norm())
    assert cos > 0.9999
    assert (p.grad - fd).abs().max() < 2e-2 * fd.abs().max()


def test_interpolate_values_batched_and_derivatives():
    V, F = sphere(2)
    cams = orbit_cameras([0, 30], [0, 90], 2.5, 60)
    pos = clip(V, cams.mvp)
    rast, db = rasterize(pos, F.astype(np.int32), (48, 48))
    attr = torch.as_tensor(V, dtype=torch.float32)
    out, da = interpolate(attr, rast, F.astype(np.int32), rast_db=db, diff_attrs="all")
    assert out.shape == (2, 48, 48, 3) and da.shape == (2, 48, 48, 6)
    cov = rast[..., 3] > 0
    assert (out[~cov] == 0).all()
    # interpolated positions lie on the unit sphere's inscribed polytope: radius in (0.95, 1]
    r = out[cov].norm(dim=1)
    assert r.max() <= 1.0 + 1e-5 and r.min() > 0.95
    # batched attributes (B,V,C) broadcast the same way
    out_b, _ = interpolate(attr[None].expand(2, -1, -1), rast, F.astype(np.int32))
    assert torch.equal(out, out_b)
    # dA/dX vs forward differences inside one triangle
    same = (rast[..., :-1, 3] == rast[..., 1:, 3]) & cov[..., :-1]
    fdx = (out[..., 1:, :] - out[..., :-1, :])[same]
    ref = 0.5 * (da[..., 1:, 0::2] + da[..., :-1, 0::2])[same]
    assert (fdx - ref).abs().max() < 1e-3
    with pytest.raises(RenderError, match="rast_db"):
        interpolate(attr, rast, F, diff_attrs="all")


def test_interpolate_attribute_gradient_is_the_barycentric_scatter():
    V, F = sphere(1)
    cams = orbit_cameras([20], [60], 2.5, 60)
    rast, _ = rasterize(clip(V, cams.mvp), F.astype(np.int32), (24, 24))
    attr = torch.rand(len(V), 2, generator=torch.Generator().manual_seed(0), requires_grad=True)
    w = torch.rand(1, 24, 24, 2, generator=torch.Generator().manual_seed(1))
    out, _ = interpolate(attr, rast, F.astype(np.int32))
    (out * w).sum().backward()
    ref = torch.zeros(len(V), 2, dtype=torch.float64)
    r = rast[0].reshape(-1, 4).double()
    ww = w[0].reshape(-1, 2).double()
    for p in torch.nonzero(r[:, 3] > 0).flatten().tolist():
        t = F[int(r[p, 3]) - 1]
        u, v = float(r[p, 0]), float(r[p, 1])
        for corner, bary in zip(t, (u, v, 1 - u - v)):
            ref[corner] += bary * ww[p]
    assert float(ref.abs().max()) > 1.0
    torch.testing.assert_close(attr.grad.double(), ref, atol=1e-5, rtol=1e-5)
