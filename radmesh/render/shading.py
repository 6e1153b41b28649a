"""``render_views``: the differentiable shaded render of the optimization loop.

Per view: clip positions → :func:`rasterize` → smooth normals and world positions interpolated at
the covered pixels → two-sided Lambert (gray albedo 0.5, ``max(0, n·l)/π · power``, point light,
no ambient) → composited on the background → :func:`antialias` → rows flipped to top-down.

On the CPU backend the whole gray render is one autograd node (:class:`_RenderCPU`, numba forward
and backward); per-vertex colours, ``antialiased=False`` and CUDA/nvdiffrast go through the
modular path (public primitives + :func:`shade_torch`), which tests check against each other.
On nvdiffrast the shading is :func:`shade_dense` (every pixel, no data-dependent shapes) and the
triangles are the topology hash's device copy, so a render makes no host round trip.
Cameras are square (aspect 1): a non-square ``resolution`` stretches the view.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from radmesh.errors import RenderError
from radmesh.render import _kernels as K
from radmesh.render import _shade_kernels as SK
from radmesh.render._validate import (check_pos, check_resolution, check_tri, check_vertices_finite,
                                      hash_device_tri)
from radmesh.render._workspace import Lease, scratch, scratch_zeros
from radmesh.render.antialias import AntialiasCPU, _antialias
from radmesh.render.backend import resolve_backend
from radmesh.render.cameras import Cameras
from radmesh.render.interpolate import interpolate, interpolate_pixels
from radmesh.render.lights import Lights, default_lights
from radmesh.render.rasterize import RasterizeCPU, _rasterize, visibility_cpu
from radmesh.render.topology import TopologyHash, topology_hash as build_topology_hash

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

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
    def forward(ctx: Any, V: torch.Tensor, tri_np: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        Vn = np.ascontiguousarray(V.detach().numpy(), dtype=np.float64)
        vn = np.empty_like(Vn)
        fn = np.empty((tri_np.shape[0], 3))
        vl = np.empty(Vn.shape[0])
        fl = np.empty(tri_np.shape[0])
        SK.normals_forward_kernel(Vn, tri_np, vn, fn, vl, fl)
        ctx.arrs = (Vn, tri_np, vn, fn, vl, fl)
        return (torch.from_numpy(vn).to(torch.float32), torch.from_numpy(fn).to(torch.float32))

    @staticmethod
    def backward(ctx: Any, g_vn: torch.Tensor | None,
                 g_fn: torch.Tensor | None) -> tuple[torch.Tensor | None, ...]:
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
    def forward(ctx: Any, V: torch.Tensor, tri_np: np.ndarray, opp: np.ndarray, mvp: torch.Tensor,
                campos: torch.Tensor, lpos: torch.Tensor, lpow: torch.Tensor, bg: torch.Tensor, H: int,
                W: int) -> tuple[torch.Tensor, torch.Tensor]:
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
    def backward(ctx: Any, g_rgb: torch.Tensor | None,
                 g_alpha: torch.Tensor | None) -> tuple[torch.Tensor | None, ...]:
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


def _as_vertices(vertices, check_finite: bool = True) -> torch.Tensor:
    """(V,3) float32 tensor of ``vertices``, checked finite unless ``check_finite=False`` (for a
    caller that checks positions derived from them instead)."""
    if isinstance(vertices, torch.Tensor):
        v = vertices if vertices.dtype == torch.float32 else vertices.to(torch.float32)
    else:
        v = torch.as_tensor(np.asarray(vertices, dtype=np.float32))
    if v.ndim != 2 or v.shape[1] != 3:
        raise RenderError(f"vertices must have shape (V,3), got {tuple(v.shape)}")
    if check_finite:
        check_vertices_finite(v)
    return v


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def shade_torch(rast: torch.Tensor, F: torch.Tensor, vn: torch.Tensor, V: torch.Tensor, fn: torch.Tensor,
                campos: torch.Tensor, lpos: torch.Tensor, lpow: torch.Tensor, bg: torch.Tensor,
                col: torch.Tensor | None = None) -> torch.Tensor:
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
    rgba = _shade_pixels(ip, fn[face], campos[view], lpos[view], lpow[view], col is not None)
    canvas = torch.cat([bg, bg.new_zeros(1)]).expand(B * H * W, 4)
    return canvas.index_put((idx,), rgba).reshape(B, H, W, 4)


def shade_dense(rast: torch.Tensor, tri_t: torch.Tensor, vn: torch.Tensor, V: torch.Tensor, fn: torch.Tensor,
                campos: torch.Tensor, lpos: torch.Tensor, lpow: torch.Tensor, bg: torch.Tensor,
                col: torch.Tensor | None = None, *, backend: str = "auto",
                topology_hash: TopologyHash | None = None) -> torch.Tensor:
    """:func:`shade_torch` evaluated on every pixel and composited with ``torch.where``.

    The same maths, with no data-dependent shapes: nothing waits for the device to count the
    covered pixels, so on a GPU the shading makes no host round trip. The attributes are
    interpolated by :func:`interpolate` (nvdiffrast's on that backend). Background pixels are
    shaded as if they showed triangle 0 and then replaced, so they get a zero gradient.

    Parameters
    ----------
    rast : (B,H,W,4) float32 output of :func:`rasterize`.
    tri_t : (F,3) int32 triangles on the device, F >= 1.
    vn, V, fn : (V,3) vertex normals, (V,3) positions, (F,3) face normals.
    campos, lpos : (B,3) camera and light positions; ``lpow`` (B,) light powers.
    bg : (3,) background colour; ``col`` optional (V,3) per-vertex albedo.

    Returns
    -------
    (B,H,W,4) float32 bottom-up RGBA.

    Example
    -------
    >>> img = shade_dense(rast, tri_t, vn, V, fn, cams.campos, lights.position,
    ...                   lights.power, bg)  # doctest: +SKIP
    """
    B, H, W, _ = rast.shape
    attrs = torch.cat([vn, V] + ([col] if col is not None else []), dim=1)
    ip, _ = interpolate(attrs, rast, tri_t, backend=backend, topology_hash=topology_hash)
    ids = rast[..., 3].detach().reshape(-1)
    face = (ids.long() - 1).clamp_min(0)
    view = torch.arange(B, device=rast.device).repeat_interleave(H * W)
    rgba = _shade_pixels(ip.reshape(B * H * W, -1), fn[face], campos[view], lpos[view], lpow[view],
                         col is not None)
    canvas = torch.cat([bg, bg.new_zeros(1)])
    return torch.where((ids > 0)[:, None], rgba, canvas).reshape(B, H, W, 4)


def _shade_pixels(ip, ng, campos, lpos, lpow, with_col: bool) -> torch.Tensor:
    """Two-sided Lambert of N pixels: ``ip`` (N,6|9) interpolated smooth normal, position and
    (with ``with_col``) albedo; ``ng`` (N,3) face normals; ``campos``/``lpos`` (N,3); ``lpow``
    (N,). Returns (N,4) RGBA with alpha 1."""
    ns, p = ip[:, 0:3], ip[:, 3:6]
    vdir = _unit(campos - p)
    # two-sided: flip both normals toward the viewer (by the geometric normal)
    flip = torch.where((ng * vdir).sum(1, keepdim=True).detach() < 0, -1.0, 1.0)
    ng = ng * flip
    ns = _unit(ns * flip)
    # bend toward the geometric normal where the smooth normal turns away from the viewer
    t = ((vdir * ns).sum(1, keepdim=True) / GRAZING).clamp(0.0, 1.0)
    nrm = _unit(ng + t * (ns - ng))
    ldir = _unit(lpos - p)
    lam = (nrm * ldir).sum(1, keepdim=True).clamp_min(0.0)
    radiance = lam * (lpow / math.pi)[:, None]
    shaded = ip[:, 6:9] * radiance if with_col else (ALBEDO * radiance).expand(-1, 3)
    return torch.cat([shaded, torch.ones_like(lam)], dim=1)


class _ShadeCPU(torch.autograd.Function):
    """Fused numba shading + compositing (see :mod:`radmesh.render._shade_kernels`)."""

    @staticmethod
    def forward(ctx: Any, rast: torch.Tensor, vn: torch.Tensor, V: torch.Tensor, fn: torch.Tensor,
                campos: torch.Tensor, lpos: torch.Tensor, lpow: torch.Tensor, bg: torch.Tensor,
                tri_np: np.ndarray, col: torch.Tensor | None) -> torch.Tensor:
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
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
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


def render_mesh(vertices: ArrayLike, faces: ArrayLike, cameras: Cameras, lights: Lights | None = None, *,
                resolution: int | tuple[int, int] = 512, background: float | tuple[float, float, float] = 1.0,
                colors: ArrayLike | None = None, backend: str = "auto",
                topology_hash: TopologyHash | None = None,
                antialiased: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Shared implementation of :func:`render_views` and :func:`turntable`.

    ``colors``: optional per-vertex albedo (V,3) replacing the gray 0.5. Returns
    ``(images (n,3,H,W), alpha (n,1,H,W))``, top row first.
    """
    if not isinstance(cameras, Cameras):
        raise RenderError(f"cameras must be a radmesh.render.Cameras, got {type(cameras)}")
    H, W = check_resolution(resolution)
    dev = cameras.device
    on_device = resolve_backend(backend, dev) == "nvdiffrast"
    # a render reads finiteness back once: the vertices here, or on nvdiffrast the clip positions
    V = _as_vertices(vertices, check_finite=not on_device).to(dev)
    n = len(cameras)
    lights = default_lights(cameras) if lights is None else lights
    if len(lights) != n:
        raise RenderError(f"{len(lights)} lights for {n} cameras; pass one light per camera")
    # the background is checked on the host and uploaded once (no device read-back)
    bg = torch.as_tensor(background, dtype=torch.float32).detach().cpu().flatten()
    if bg.numel() not in (1, 3) or not bool(torch.isfinite(bg).all()):
        raise RenderError(f"background must be a float or an RGB triple, got {background!r}")
    bg_outside = bool(bg.min() < 0 or bg.max() > 1)
    bg = bg.to(dev).expand(3)
    if on_device:
        return _render_device(V, faces, cameras, lights, H, W, bg, colors, backend, topology_hash,
                              antialiased)
    tri_np = check_tri(faces, V.shape[0])
    if tri_np.shape[0] == 0:
        return _background_only(V, bg, n, H, W)
    fused = colors is None or not torch.is_grad_enabled()
    campos = cameras.campos.to(dev)
    lpos = lights.position.to(dev)
    lpow = lights.power.to(dev).to(torch.float32)
    if fused and antialiased and colors is None:
        if topology_hash is None:
            topology_hash = build_topology_hash(tri_np)
        topology_hash.check(tri_np)
        rgb, alpha = _RenderCPU.apply(V.cpu(), tri_np, topology_hash.opposite, cameras.mvp.cpu(),
                                      campos.cpu(), lpos.cpu(), lpow.cpu(), bg.cpu(), H, W)
        if float(lpow.max()) * 0.5 / math.pi > 1.0 or bg_outside:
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
        rast, _ = _rasterize(pos, tri_np, H, W, backend=backend)  # V was checked finite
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
            img = _antialias(img, rast, pos, tri_np, topology_hash=topology_hash,
                             backend=backend).flip(1).permute(0, 3, 1, 2)
    else:
        img = img.flip(1).permute(0, 3, 1, 2)
    rgb = img[:, :3]
    if col is not None or float(lpow.max()) * 0.5 / math.pi > 1.0 or bg_outside:
        rgb = rgb.clamp(0.0, 1.0)  # otherwise shading and blending already stay in [0, 1]
    return rgb, img[:, 3:4]


def _background_only(V: torch.Tensor, bg: torch.Tensor, n: int, H: int, W: int):
    """The render of no triangles: the background, alpha 0, still in the graph of ``V``."""
    img = bg.view(1, 3, 1, 1).expand(n, 3, H, W).clone()
    alpha = torch.zeros(n, 1, H, W, device=V.device)
    if V.requires_grad:  # keep the graph: the gradient is zero, not missing
        z = V.sum() * 0.0
        img, alpha = img + z, alpha + z
    return img, alpha


def _render_device(V, faces, cameras, lights, H, W, bg, colors, backend, topology_hash, antialiased):
    """:func:`render_mesh` on the nvdiffrast backend, with no host round trip once the topology
    hash is known: the triangles are the hash's cached int32 device copy (matched without a
    read-back when ``faces`` is that copy or a tensor verified before), the shading is
    :func:`shade_dense`, and the colours are always clamped to [0, 1] (an identity, gradient
    included, on values already inside, so no device value decides it)."""
    dev = V.device
    if topology_hash is None or not topology_hash.matches(faces):
        if topology_hash is not None and antialiased:
            topology_hash.check(faces)  # a hash of other triangles: the stale-hash error
        topology_hash = build_topology_hash(check_tri(faces, V.shape[0]))
    tri_t = hash_device_tri(topology_hash, V.shape[0], dev)
    if tri_t.shape[0] == 0:
        return _background_only(V, bg, len(cameras), H, W)
    vn, fn = vertex_normals(V, tri_t.long())
    Vh = torch.cat([V, torch.ones_like(V[:, :1])], dim=1)
    pos = torch.einsum("bij,vj->bvi", cameras.mvp.to(dev), Vh).contiguous()
    # the render's one finiteness read: a non-finite vertex makes its clip positions non-finite
    if pos.shape[0]:
        try:
            check_pos(pos)
        except RenderError:
            check_vertices_finite(V)  # the vertices are the cause: name their bad rows
            raise
    else:
        check_vertices_finite(V)
    rast, _ = _rasterize(pos, tri_t, H, W, backend=backend, topology_hash=topology_hash)
    col = None
    if colors is not None:
        col = torch.as_tensor(colors, dtype=torch.float32, device=dev)
        if col.shape != (V.shape[0], 3):
            raise RenderError(f"colors must be per-vertex RGB (V,3), got {tuple(col.shape)}")
    img = shade_dense(rast, tri_t, vn, V, fn, cameras.campos.to(dev), lights.position.to(dev),
                      lights.power.to(dev).to(torch.float32), bg, col, backend=backend,
                      topology_hash=topology_hash)
    if antialiased:
        img = _antialias(img, rast, pos, tri_t, topology_hash=topology_hash, backend=backend)
    img = img.flip(1).permute(0, 3, 1, 2)
    return img[:, :3].clamp(0.0, 1.0), img[:, 3:4]


def render_views(vertices: ArrayLike, faces: ArrayLike, cameras: Cameras, lights: Lights | None = None, *,
                 resolution: int | tuple[int, int] = 512,
                 background: float | tuple[float, float, float] = 1.0, return_alpha: bool = False,
                 backend: str = "auto",
                 topology_hash: TopologyHash | None = None) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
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
