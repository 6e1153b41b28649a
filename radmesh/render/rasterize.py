"""``rasterize``: nvdiffrast's rasterization contract, on the CPU (numba) or with nvdiffrast."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from radmesh.errors import RenderError
from radmesh.render import _kernels as K
from radmesh.render._workspace import scratch
from radmesh.render._validate import check_pos, check_resolution, check_tri, device_tri
from radmesh.render.backend import nvdiffrast_context, nvdiffrast_module, resolve_backend
from radmesh.render.topology import TopologyHash

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def visibility_cpu(pos: np.ndarray, tri: np.ndarray, H: int, W: int, *,
                   reuse: bool = False) -> np.ndarray:
    """Numba z-buffer only: triangle index per pixel, (B,H,W) int32, -1 on background.

    ``pos`` (B,V,4) float32 clip space, ``tri`` (F,3) int32. Row 0 is the bottom row.
    ``reuse=True`` returns a per-thread scratch array, overwritten by the next such call.
    """
    B = pos.shape[0]
    if not tri.shape[0]:
        return np.full((B, H, W), -1, dtype=np.int32)
    ids = scratch("ids", (B, H, W), np.int32) if reuse else np.empty((B, H, W), dtype=np.int32)
    depth = scratch("depth", (B, H, W), np.float64)
    K.zbuffer_kernel(np.ascontiguousarray(pos, dtype=np.float32), tri, H, W, ids, depth)
    return ids


class RasterizeCPU(torch.autograd.Function):
    """Forward: numba z-buffer, then per-pixel barycentrics. Backward: d(u,v)/d(pos) scatter.
    ``with_db=False`` (used by ``render_views``) skips the pixel derivatives (zeros)."""

    @staticmethod
    def forward(ctx: Any, pos: torch.Tensor, tri_np: np.ndarray, H: int, W: int,
                with_db: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        p = pos.detach().contiguous().numpy()
        ids = visibility_cpu(p, tri_np, H, W, reuse=True)
        B = p.shape[0]
        rast = np.zeros((B, H, W, 4), dtype=np.float32)
        rast_db = np.zeros((B, H, W, 4) if with_db else (B, 1, 1, 4), dtype=np.float32)
        if tri_np.shape[0]:
            K.rast_from_ids_kernel(p, tri_np, ids, rast, rast_db, with_db)
        ctx.save_for_backward(pos)
        ctx.tri = tri_np
        ctx.rast = rast
        rast_db_t = torch.from_numpy(rast_db)
        ctx.mark_non_differentiable(rast_db_t)
        return torch.from_numpy(rast), rast_db_t

    @staticmethod
    def backward(ctx: Any, grad_rast: torch.Tensor | None,
                 grad_db: torch.Tensor | None) -> tuple[torch.Tensor | None, ...]:
        (pos,) = ctx.saved_tensors
        grad_pos = np.zeros(tuple(pos.shape), dtype=np.float64)
        if grad_rast is not None and ctx.tri.shape[0]:
            guv = np.ascontiguousarray(grad_rast.detach().numpy(), dtype=np.float32)
            K.rast_backward_kernel(pos.detach().contiguous().numpy(), ctx.tri, ctx.rast, guv,
                                   grad_pos)
        return torch.from_numpy(grad_pos).to(torch.float32), None, None, None, None


def _empty_rast(pos: torch.Tensor, H: int, W: int) -> tuple[torch.Tensor, torch.Tensor]:
    """What the CPU path returns for no triangles: all-zero rast and rast_db, rast still in the
    graph of ``pos`` (its gradient is zero, not missing)."""
    B = pos.shape[0]
    rast = pos.new_zeros(B, H, W, 4)
    if pos.requires_grad:
        rast = rast + pos.sum() * 0.0
    return rast, pos.new_zeros(B, H, W, 4)


def rasterize(pos: torch.Tensor, tri: ArrayLike, resolution: int | tuple[int, int] = (512, 512), *,
              backend: str = "auto", grad_db: bool = True,
              topology_hash: TopologyHash | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Rasterize triangles, nvdiffrast-style.

    Args:
        pos: (B,V,4) float32 clip-space positions (instanced mode).
        tri: (F,3) triangles, int32 tensor/array (any integer dtype is accepted on the CPU).
        resolution: (H, W) or an int.
        backend: ``"auto"`` | ``"cpu"`` | ``"nvdiffrast"`` (see :mod:`radmesh.render.backend`).
        grad_db: nvdiffrast only: whether gradients flow through ``rast_db``.
        topology_hash: optional :func:`topology_hash` of ``tri``; on the nvdiffrast backend its
            cached int32 device copy of the triangles is used (checked and uploaded once).

    Returns:
        ``rast`` (B,H,W,4) float32 = (u, v, z/w, triangle_id + 1), all zeros on background, row 0
        at the bottom (NDC y = -1); pixel centres are sampled, the nearest z/w wins, no culling.
        Gradients reach ``pos`` through u and v only (interior derivative, id and pixel fixed).
        ``rast_db`` (B,H,W,4) = (du/dX, du/dY, dv/dX, dv/dY) in pixels; on the CPU backend it
        carries no gradient.

    Triangles with a vertex at w <= 0 (behind the eye) are skipped on the CPU (no near-plane
    clipping), which is fine for object-centred cameras.

    Example::

        rast, _ = rasterize(pos, tri, (256, 256))
        mask = rast[..., 3] > 0
    """
    check_pos(pos)
    H, W = check_resolution(resolution)
    return _rasterize(pos, tri, H, W, backend=backend, grad_db=grad_db, topology_hash=topology_hash)


def _rasterize(pos: torch.Tensor, tri: ArrayLike, H: int, W: int, *, backend: str = "auto",
               grad_db: bool = True,
               topology_hash: TopologyHash | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`rasterize` of a ``pos`` the caller has passed through :func:`check_pos` (the
    finiteness read included) and a checked ``(H, W)``; the triangles are checked here."""
    which = resolve_backend(backend, pos.device)
    if which == "nvdiffrast":
        tri_t = device_tri(tri, pos.shape[1], pos.device, topology_hash)
        if tri_t.shape[0] == 0:  # nvdiffrast asserts on an empty triangle tensor
            return _empty_rast(pos, H, W)
        return nvdiffrast_module().rasterize(nvdiffrast_context(pos.device), pos.contiguous(), tri_t,
                                             (H, W), grad_db=grad_db)
    tri_np = check_tri(tri, pos.shape[1])
    if tri_np.shape[0] >= 2 ** 24:
        raise RenderError(f"{tri_np.shape[0]} triangles: the CPU backend stores triangle ids as "
                          "float32 in rast and supports at most 2**24 - 1 of them")
    device = pos.device
    rast, rast_db = RasterizeCPU.apply(pos.cpu(), tri_np, H, W)
    if device.type != "cpu":
        rast, rast_db = rast.to(device), rast_db.to(device)
    return rast, rast_db
