"""``antialias``: analytic silhouette antialiasing (Laine et al. 2020) with position gradients.

For every horizontal or vertical neighbour pair of pixels with different triangle ids, the nearer
triangle (or the only one) is the occluder. If one of its silhouette edges crosses the segment
between the two pixel centres at distance ``d`` (pixels, measured from the outside pixel), the
coverage ``alpha = 0.5 - clamp(d, 0, 1)`` blends the pair: the outside pixel gains
``alpha·(C_occ - C_out)`` when the edge lies in its half, otherwise the occluder's pixel gets
the same expression (alpha < 0). The position gradient is ``d out/d d`` through the crossing
point of the edge; it vanishes where the crossing is clamped.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from radmesh.errors import RenderError
from radmesh.render import _kernels as K
from radmesh.render._validate import check_pos, check_rast, check_tri, hash_device_tri
from radmesh.render.backend import nvdiffrast_module, resolve_backend
from radmesh.render.topology import TopologyHash, topology_hash as build_topology_hash

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


class AntialiasCPU(torch.autograd.Function):
    """Numba antialias. ``flip_chw=True`` (used by ``render_views``) returns (B,C,H,W) with the
    rows flipped to top-down, saving a flip and a permute copy of the image."""

    @staticmethod
    def forward(ctx: Any, color: torch.Tensor, pos: torch.Tensor, rast_np: np.ndarray, tri_np: np.ndarray,
                opp: np.ndarray, boost: float, flip_chw: bool = False) -> torch.Tensor:
        c = np.ascontiguousarray(color.detach().numpy(), dtype=np.float32)
        p = pos.detach().contiguous().numpy()
        B, H, W, C = c.shape
        scr = np.empty((B, p.shape[1], 3), dtype=np.float64)
        K.screen_kernel(p, H, W, scr)
        sil = np.empty((B, tri_np.shape[0]), dtype=np.uint8)
        K.silhouette_kernel(scr, tri_np, opp, sil)
        out = np.empty((B, C, H, W) if flip_chw else (B, H, W, C), dtype=np.float32)
        K.aa_forward_kernel(c, rast_np, scr, tri_np, sil, out, flip_chw)
        ctx.c, ctx.p, ctx.scr, ctx.rast, ctx.tri, ctx.sil = c, p, scr, rast_np, tri_np, sil
        ctx.boost, ctx.flip_chw = boost, flip_chw
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        g = np.ascontiguousarray(grad_out.detach().numpy(), dtype=np.float32)
        grad_color = np.empty(ctx.c.shape, dtype=np.float32)
        grad_pos = np.zeros(ctx.p.shape, dtype=np.float64)
        K.aa_backward_kernel(ctx.c, ctx.rast, ctx.p, ctx.scr, ctx.tri, ctx.sil, g, grad_color,
                             grad_pos, float(ctx.boost), ctx.flip_chw)
        return (torch.from_numpy(grad_color), torch.from_numpy(grad_pos).to(torch.float32), None,
                None, None, None, None)


def antialias(color: torch.Tensor, rast: torch.Tensor, pos: torch.Tensor, tri: ArrayLike,
              topology_hash: TopologyHash | None = None, pos_gradient_boost: float = 1.0, *,
              backend: str = "auto") -> torch.Tensor:
    """Antialias silhouettes of ``color`` and give visibility gradients to ``pos``.

    Args:
        color: (B,H,W,C) floating image (any C), e.g. shaded colour composited on background;
            antialiased in float32 on both backends, as nvdiffrast requires.
        rast: (B,H,W,4) output of :func:`rasterize` for the same ``pos``/``tri``.
        pos: (B,V,4) float32 clip-space positions.
        tri: (F,3) triangles (the mesh must be welded: shared vertex indices).
        topology_hash: :func:`topology_hash` of ``tri``; built here when None. A hash built for
            other triangles raises :class:`RenderError` (stale after a remesh).
        pos_gradient_boost: multiplier of the position gradients.

    Returns:
        (B,H,W,C) antialiased colour; gradients flow to ``color`` and ``pos``.

    Example::

        h = topology_hash(tri)
        img = antialias(img, rast, pos, tri, topology_hash=h)
    """
    check_rast(rast)
    check_pos(pos)
    if not isinstance(color, torch.Tensor) or color.ndim != 4 or color.shape[:3] != rast.shape[:3]:
        raise RenderError(f"color must be (B,H,W,C) matching rast {tuple(rast.shape[:3])}, got "
                          f"{tuple(color.shape) if isinstance(color, torch.Tensor) else type(color)}")
    if pos.shape[0] != rast.shape[0]:
        raise RenderError(f"pos batch {pos.shape[0]} does not match rast batch {rast.shape[0]}")
    if not color.is_floating_point():
        raise RenderError(f"color must be a floating-point tensor, got {color.dtype}")
    if topology_hash is not None and not isinstance(topology_hash, TopologyHash):
        raise RenderError("topology_hash must come from radmesh.render.topology_hash(tri)")
    return _antialias(color, rast, pos, tri, topology_hash, pos_gradient_boost, backend=backend)


def _antialias(color: torch.Tensor, rast: torch.Tensor, pos: torch.Tensor, tri: ArrayLike,
               topology_hash: TopologyHash | None = None, pos_gradient_boost: float = 1.0, *,
               backend: str = "auto") -> torch.Tensor:
    """:func:`antialias` of inputs the caller has checked: ``pos`` through :func:`check_pos` (the
    finiteness read included) and ``color``/``rast`` of matching shapes (as :func:`rasterize`
    and a shading of its output give them); the triangles and the hash are checked here."""
    which = resolve_backend(backend, color.device)
    if which == "nvdiffrast":
        if topology_hash is None:
            topology_hash = build_topology_hash(check_tri(tri, pos.shape[1]))
        else:
            topology_hash.check(tri)
        tri_t = hash_device_tri(topology_hash, pos.shape[1], color.device)
        color = color.float()
        if tri_t.shape[0] == 0:  # nvdiffrast asserts on an empty triangle tensor; nothing to blend
            return color + pos.sum() * 0.0 if pos.requires_grad else color.clone()
        return nvdiffrast_module().antialias(color.contiguous(), rast.float().contiguous(), pos.contiguous(),
                                             tri_t, topology_hash=topology_hash.nvdiffrast_hash(tri_t),
                                             pos_gradient_boost=pos_gradient_boost)
    tri_np = check_tri(tri, pos.shape[1])
    if topology_hash is None:
        topology_hash = build_topology_hash(tri_np)
    else:
        topology_hash.check(tri_np)
    device = color.device
    rast_np = np.ascontiguousarray(rast.detach().cpu().numpy(), dtype=np.float32)
    out = AntialiasCPU.apply(color.float().cpu(), pos.cpu(), rast_np, tri_np,
                              topology_hash.opposite, float(pos_gradient_boost))
    return out.to(device) if device.type != "cpu" else out
