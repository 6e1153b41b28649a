"""``render_views``: the differentiable shaded render of the optimization loop.

Per view: clip positions → :func:`rasterize` → smooth normals and world positions interpolated at
the covered pixels → two-sided Lambert (gray albedo 0.5, ``max(0, n·l)/π · power``, point light,
no ambient) → composited on the background → :func:`antialias` → rows flipped to top-down.

On the CPU backend the whole gray render is one autograd node (:class:`_RenderCPU`, numba forward
and backward); per-vertex colours, ``antialiased=False`` and CUDA/nvdiffrast go through the
modular path (public primitives + :func:`shade_torch`), which tests check against each other.
Cameras are square (aspect 1): a non-square ``resolution`` stretches the view.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from radmesh.errors import RenderError
from radmesh.render import _kernels as K
from radmesh.render import _shade_kernels as SK
from radmesh.render._validate import check_resolution, check_tri
from radmesh.render._workspace import Lease, scratch, scratch_zeros
from radmesh.render.antialias import AntialiasCPU, antialias
from radmesh.render.backend import resolve_backend
from radmesh.render.cameras import Cameras
from radmesh.render.interpolate import interpolate_pixels
from radmesh.render.lights import Lights, default_lights
from radmesh.render.rasterize import RasterizeCPU, rasterize, visibility_cpu
from radmesh.render.topology import TopologyHash, topology_hash as build_topology_hash

ALBEDO = 0.5
GRAZING = 0.1  # below this n·v the shading normal bends toward the geometric normal


#: The renderer's degenerate-normal rule (that of its fused CPU kernel): a vertex or face whose
#: summed cross product is no longer than this faces +z, so it still shades.
DEGENERATE_NORMAL = (0.0, 0.0, 1.0)
DEGENERATE_EPS = 1e-20


def vertex_normals(V: torch.Tensor, F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Area-weighted unit vertex normals (V,3) and unit face normals (F,3), differentiable:
    :func:`radmesh.mesh.vertex_normals` and :func:`radmesh.mesh.face_normals` with the renderer's
    rule for degenerate input (+z below ``DEGENERATE_EPS``). ``V`` (V,3) float, ``F`` (F,3) int64.

    Example
    -------
    >>> vn, fn = vertex_normals(torch.eye(3), torch.tensor([[0, 1, 2]]))  # doctest: +SKIP
    """
    from radmesh.mesh import face_normals, vertex_normals as mesh_vertex_normals

    return (mesh_vertex_normals(V, F, fallback=DEGENERATE_NORMAL, eps=DEGENERATE_EPS),
            face_normals(V, F, fallback=DEGENERATE_NORMAL, eps=DEGENERATE_EPS))


class _NormalsCPU(torch.autograd.Function):
    """Numba vertex + face normals (same maths as :func:`vertex_normals`)."""

    @staticmethod
    def forward(ctx, V, tri_np):
        Vn = np.ascontiguousarray(V.detach().numpy(), dtype=np.float64)
        vn = np.empty_like(Vn)
        fn = np.empty((tri_np.shape[0], 3))
        vl = np.empty(Vn.shape[0])
        fl = np.empty(tri_np.shape[0])
        SK.normals_forward_kernel(Vn, tri_np, vn, fn, vl, fl)
        ctx.arrs = (Vn, tri_np, vn, fn, vl, fl)
        return (torch.from_numpy(vn).to(torch.float32), torch.from_numpy(fn).to(torch.float32))

    @staticmethod
    def backward(ctx, g_vn, g_fn):
        Vn, tri_np, vn, fn, vl, fl = ctx.arrs
        gv = np.zeros_like(Vn)
        z = np.zeros
        a = np.ascontiguousarray(g_vn.numpy(), np.float64) if g_vn is not None else z(vn.shape)
        b = np.ascontiguousarray(g_fn.numpy(), np.float64) if g_fn is not None else z(fn.shape)
        SK.normals_backward_kernel(Vn, tri_np, vn, fn, vl, fl, a, b, gv)
        return torch.from_numpy(gv).to(torch.float32), None


class _RenderCPU(torch.autograd.Function):
    """The whole gray-albedo CPU render as one autograd node: normals → projection → z-buffer →
    barycentrics → fused shading → antialias, forward and backward in numba. Only the vertices
    get a gradient. Returns ``rgb`` (n,3,H,W) and ``alpha`` (n,1,H,W), top row first."""

    @staticmethod
    def forward(ctx, V, tri_np, opp, mvp, campos, lpos, lpow, bg, H, W):
        f32 = np.float32
        Vd = np.ascontiguousarray(V.detach().numpy(), dtype=np.float64)
        M = np.ascontiguousarray(mvp.detach().numpy(), dtype=np.float64)
        c, lp, pw, bgn = (np.ascontiguousarray(x.detach().numpy(), dtype=f32)
                          for x in (campos, lpos, lpow, bg))
        B, nv, nf = M.shape[0], Vd.shape[0], tri_np.shape[0]
        vn = np.empty_like(Vd)
        fn = np.empty((nf, 3))
        vl, fl = np.empty(nv), np.empty(nf)
        SK.normals_forward_kernel(Vd, tri_np, vn, fn, vl, fl)
        pos = np.empty((B, nv, 4), dtype=f32)
        SK.project_kernel(Vd, M, pos)
        ids = visibility_cpu(pos, tri_np, H, W, reuse=True)
        lease = Lease()  # image-sized arrays kept for the backward, recycled with the graph
        rast = lease.take((B, H, W, 4), f32)
        K.rast_from_ids_kernel(pos, tri_np, ids, rast, np.zeros((B, 1, 1, 4), f32), False)
        N, P, G = vn.astype(f32), Vd.astype(f32), fn.astype(f32)
        color = lease.take((B, H, W, 4), f32)
        SK.shade_forward_kernel(rast, tri_np, N, P, G, c, lp, pw, np.zeros((1, 3), f32), False,
                                bgn, color)
        scr = np.empty((B, nv, 3))
        K.screen_kernel(pos, H, W, scr)
        sil = np.empty((B, nf), dtype=np.uint8)
        K.silhouette_kernel(scr, tri_np, opp, sil)
        out = scratch("render_out", (B, 4, H, W), f32)
        K.aa_forward_kernel(color, rast, scr, tri_np, sil, out, True)
        ctx.arrs = (Vd, tri_np, sil, M, c, lp, pw, vn, fn, vl, fl, pos, rast, N, P, G, color,
                    scr)
        ctx.lease = lease
        rgb = np.ascontiguousarray(out[:, :3])
        alpha = np.ascontiguousarray(out[:, 3:])
        return torch.from_numpy(rgb), torch.from_numpy(alpha)

    @staticmethod
    def backward(ctx, g_rgb, g_alpha):
        (Vd, tri_np, sil, M, c, lp, pw, vn, fn, vl, fl, pos, rast, N, P, G, color,
         scr) = ctx.arrs
        B, H, W, _ = rast.shape
        g = scratch("render_g", (B, 4, H, W), np.float32)
        for sl, gi in ((slice(0, 3), g_rgb), (slice(3, 4), g_alpha)):
            if gi is None:
                g[:, sl] = 0.0
            else:
                g[:, sl] = gi.numpy()
        grad_color = scratch("render_grad_color", (B, H, W, 4), np.float32)
        grad_pos = np.zeros(pos.shape, dtype=np.float64)
        K.aa_backward_kernel(color, rast, pos, scr, tri_np, sil, g, grad_color, grad_pos, 1.0,
                             True)
        grad_rast = scratch_zeros("render_grad_rast", (B, H, W, 2), np.float32)
        gN = np.zeros((B,) + N.shape)
        gP = np.zeros((B,) + P.shape)
        gG = np.zeros((B,) + G.shape)
        SK.shade_backward_kernel(rast, tri_np, N, P, G, c, lp, pw, grad_color, grad_rast, gN, gP,
                                 gG)
        K.rast_backward_kernel(pos, tri_np, rast, grad_rast, grad_pos)
        gV = gP.sum(0)
        SK.project_backward_kernel(grad_pos, M, gV)
        SK.normals_backward_kernel(Vd, tri_np, vn, fn, vl, fl, gN.sum(0), gG.sum(0), gV)
        return (torch.from_numpy(gV.astype(np.float32)),) + (None,) * 9


def _as_vertices(vertices) -> torch.Tensor:
    if isinstance(vertices, torch.Tensor):
        v = vertices if vertices.dtype == torch.float32 else vertices.to(torch.float32)
    else:
        v = torch.as_tensor(np.asarray(vertices, dtype=np.float32))
    if v.ndim != 2 or v.shape[1] != 3:
        raise RenderError(f"vertices must have shape (V,3), got {tuple(v.shape)}")
    vn = v.detach().cpu().numpy()
    if not np.isfinite(vn).all():
        bad = np.flatnonzero(~np.isfinite(vn).all(axis=1))[:5].tolist()
        raise RenderError(f"vertices contain NaN or infinite coordinates (first bad vertex "
                          f"indices: {bad}); the geometry diverged or the input is corrupt")
    return v


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def shade_torch(rast, F, vn, V, fn, campos, lpos, lpow, bg, col=None) -> torch.Tensor:
    """Reference (pure torch autograd) shading + compositing, (B,H,W,4) bottom-up RGBA.

    Same maths as the fused numba kernels of :mod:`radmesh.render._shade_kernels`; used for
    CUDA/nvdiffrast, for differentiable per-vertex colours, and as the test oracle.
    """
    B, H, W, _ = rast.shape
    flat = rast.reshape(-1, 4)
    ids = flat[:, 3].detach()
    idx = torch.nonzero(ids > 0).squeeze(1)
    face = ids[idx].long() - 1
    view = torch.div(idx, H * W, rounding_mode="floor")
    attrs = [vn, V] + ([col] if col is not None else [])
    ip = interpolate_pixels(torch.cat(attrs, dim=1), flat[idx, :2], face, view, F)
    ns, p = ip[:, 0:3], ip[:, 3:6]
    ng = fn[face]
    vdir = _unit(campos[view] - p)
    # two-sided: flip both normals toward the viewer (by the geometric normal)
    flip = torch.where((ng * vdir).sum(1, keepdim=True).detach() < 0, -1.0, 1.0)
    ng = ng * flip
    ns = _unit(ns * flip)
    # bend toward the geometric normal where the smooth normal turns away from the viewer
    t = ((vdir * ns).sum(1, keepdim=True) / GRAZING).clamp(0.0, 1.0)
    nrm = _unit(ng + t * (ns - ng))
    ldir = _unit(lpos[view] - p)
    lam = (nrm * ldir).sum(1, keepdim=True).clamp_min(0.0)
    radiance = lam * (lpow[view] / math.pi)[:, None]
    shaded = ip[:, 6:9] * radiance if col is not None else (ALBEDO * radiance).expand(-1, 3)
    rgba = torch.cat([shaded, torch.ones_like(lam)], dim=1)
    canvas = torch.cat([bg, bg.new_zeros(1)]).expand(B * H * W, 4)
    return canvas.index_put((idx,), rgba).reshape(B, H, W, 4)


class _ShadeCPU(torch.autograd.Function):
    """Fused numba shading + compositing (see :mod:`radmesh.render._shade_kernels`)."""

    @staticmethod
    def forward(ctx, rast, vn, V, fn, campos, lpos, lpow, bg, tri_np, col):
        arrs = [np.ascontiguousarray(x.detach().numpy(), dtype=np.float32)
                for x in (rast, vn, V, fn, campos, lpos, lpow, bg)]
        r, N, P, G, c, lp, pw, bgn = arrs
        B, H, W, _ = r.shape
        out = np.empty((B, H, W, 4), dtype=np.float32)
        alb = (np.zeros((1, 3), np.float32) if col is None
               else np.ascontiguousarray(col.detach().numpy(), dtype=np.float32))
        SK.shade_forward_kernel(r, tri_np, N, P, G, c, lp, pw, alb, col is not None, bgn, out)
        ctx.arrs = (r, tri_np, N, P, G, c, lp, pw)
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, grad_out):
        r, tri_np, N, P, G, c, lp, pw = ctx.arrs
        B, H, W, _ = r.shape
        g = np.ascontiguousarray(grad_out.detach().numpy(), dtype=np.float32)
        grad_rast = np.zeros((B, H, W, 4), dtype=np.float32)
        gN = np.zeros((B,) + N.shape, dtype=np.float64)
        gP = np.zeros((B,) + P.shape, dtype=np.float64)
        gG = np.zeros((B,) + G.shape, dtype=np.float64)
        SK.shade_backward_kernel(r, tri_np, N, P, G, c, lp, pw, g, grad_rast, gN, gP, gG)
        f32 = torch.float32
        return (torch.from_numpy(grad_rast), torch.from_numpy(gN.sum(0)).to(f32),
                torch.from_numpy(gP.sum(0)).to(f32), torch.from_numpy(gG.sum(0)).to(f32),
                None, None, None, None, None, None)


def render_mesh(vertices, faces, cameras: Cameras, lights: Lights | None = None, *,
                resolution=512, background=1.0, colors=None, backend: str = "auto",
                topology_hash: TopologyHash | None = None, antialiased: bool = True):
    """Shared implementation of :func:`render_views` and :func:`turntable`.

    ``colors``: optional per-vertex albedo (V,3) replacing the gray 0.5. Returns
    ``(images (n,3,H,W), alpha (n,1,H,W))``, top row first.
    """
    if not isinstance(cameras, Cameras):
        raise RenderError(f"cameras must be a radmesh.render.Cameras, got {type(cameras)}")
    H, W = check_resolution(resolution)
    dev = cameras.device
    V = _as_vertices(vertices).to(dev)
    tri_np = check_tri(faces, V.shape[0])
    n = len(cameras)
    lights = default_lights(cameras) if lights is None else lights
    if len(lights) != n:
        raise RenderError(f"{len(lights)} lights for {n} cameras; pass one light per camera")
    bg = torch.as_tensor(background, dtype=torch.float32, device=dev).flatten()
    if bg.numel() not in (1, 3) or not bool(torch.isfinite(bg).all()):
        raise RenderError(f"background must be a float or an RGB triple, got {background!r}")
    bg = bg.expand(3)
    if tri_np.shape[0] == 0:
        img = bg.view(1, 3, 1, 1).expand(n, 3, H, W).clone()
        alpha = torch.zeros(n, 1, H, W, device=dev)
        if V.requires_grad:  # keep the graph: the gradient is zero, not missing
            z = V.sum() * 0.0
            img, alpha = img + z, alpha + z
        return img, alpha
    fused = resolve_backend(backend, dev) == "cpu" and (colors is None or not torch.is_grad_enabled())
    campos = cameras.campos.to(dev)
    lpos = lights.position.to(dev)
    lpow = lights.power.to(dev).to(torch.float32)
    if fused and antialiased and colors is None:
        if topology_hash is None:
            topology_hash = build_topology_hash(tri_np)
        topology_hash.check(tri_np)
        rgb, alpha = _RenderCPU.apply(V.cpu(), tri_np, topology_hash.opposite, cameras.mvp.cpu(),
                                      campos.cpu(), lpos.cpu(), lpow.cpu(), bg.cpu(), H, W)
        if float(lpow.max()) * 0.5 / math.pi > 1.0 or bg.min() < 0 or bg.max() > 1:
            rgb = rgb.clamp(0.0, 1.0)
        return rgb.to(dev), alpha.to(dev)
    F = torch.as_tensor(tri_np, device=dev).long()
    vn, fn = (_NormalsCPU.apply(V.cpu(), tri_np) if fused else vertex_normals(V, F))
    vn, fn = vn.to(dev), fn.to(dev)
    mvp = cameras.mvp.to(dev)
    Vh = torch.cat([V, torch.ones_like(V[:, :1])], dim=1)
    pos = torch.einsum("bij,vj->bvi", mvp, Vh).contiguous()
    if fused:
        rast = RasterizeCPU.apply(pos.cpu(), tri_np, H, W, False)[0].to(dev)
    else:
        rast, _ = rasterize(pos, tri_np, (H, W), backend=backend)
    col = None
    if colors is not None:
        col = torch.as_tensor(colors, dtype=torch.float32, device=dev)
        if col.shape != (V.shape[0], 3):
            raise RenderError(f"colors must be per-vertex RGB (V,3), got {tuple(col.shape)}")
    if fused:
        img = _ShadeCPU.apply(rast.cpu(), vn.cpu(), V.cpu(), fn.cpu(), campos.cpu(), lpos.cpu(),
                              lpow.cpu(), bg.cpu(), tri_np, None if col is None else col.cpu())
        img = img.to(dev)
    else:
        img = shade_torch(rast, F, vn, V, fn, campos, lpos, lpow, bg, col)
    if antialiased:
        if topology_hash is None:
            topology_hash = build_topology_hash(tri_np)
        if fused:  # numba antialias writing (n,4,H,W) top-down directly
            topology_hash.check(tri_np)
            rast_np = np.ascontiguousarray(rast.detach().cpu().numpy())
            img = AntialiasCPU.apply(img.cpu(), pos.cpu(), rast_np, tri_np,
                                     topology_hash.opposite, 1.0, True).to(dev)
        else:
            img = antialias(img, rast, pos, tri_np, topology_hash=topology_hash,
                            backend=backend).flip(1).permute(0, 3, 1, 2)
    else:
        img = img.flip(1).permute(0, 3, 1, 2)
    rgb = img[:, :3]
    if col is not None or float(lpow.max()) * 0.5 / math.pi > 1.0 or bg.min() < 0 or bg.max() > 1:
        rgb = rgb.clamp(0.0, 1.0)  # otherwise shading and blending already stay in [0, 1]
    return rgb, img[:, 3:4]


def render_views(vertices, faces, cameras: Cameras, lights: Lights | None = None, *,
                 resolution=512, background=1.0, return_alpha: bool = False,
                 backend: str = "auto", topology_hash: TopologyHash | None = None):
    """Render a mesh from every camera, differentiably in ``vertices``.

    Args:
        vertices: (V,3) numpy array or tensor (float32 on the cameras' device is used as is, so
            gradients reach it).
        faces: (F,3) any integer numpy array or tensor.
        cameras: :class:`Cameras` (n views).
        lights: :class:`Lights` (one per camera); None means :func:`default_lights` (seed 0).
        resolution: int or (H, W); default 512.
        background: float or RGB triple (default white).
        return_alpha: also return the differentiable (antialiased) coverage.
        backend: ``"auto"`` | ``"cpu"`` | ``"nvdiffrast"``.
        topology_hash: optional prebuilt :func:`topology_hash` of ``faces`` (built here if None).

    Returns:
        ``images`` (n,3,H,W) float32 in [0,1], upright (row 0 at the top); with
        ``return_alpha`` also ``alpha`` (n,1,H,W). An empty mesh renders the background.

    Raises:
        RenderError: NaN/inf vertices, bad shapes, out-of-range faces, unavailable backend.

    Example::

        cams = sample_cameras(8, generator=torch.Generator().manual_seed(0))
        imgs = render_views(V, F, cams, resolution=256)   # (8,3,256,256)
        imgs.mean().backward()
    """
    img, alpha = render_mesh(vertices, faces, cameras, lights, resolution=resolution,
                             background=background, backend=backend, topology_hash=topology_hash)
    return (img, alpha) if return_alpha else img
