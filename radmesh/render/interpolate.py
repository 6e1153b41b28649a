"""``interpolate``: barycentric attribute interpolation over a ``rasterize`` output."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from radmesh.errors import RenderError
from radmesh.render._validate import check_rast, check_tri, device_tri
from radmesh.render.backend import nvdiffrast_module, resolve_backend
from radmesh.render.topology import TopologyHash

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import ArrayLike


def interpolate_pixels(attr: torch.Tensor, uv: torch.Tensor, face: torch.Tensor,
                       view: torch.Tensor | None, tri_long: torch.Tensor) -> torch.Tensor:
    """Interpolate on a compact list of covered pixels (the fast path of ``render_views``).

    Args:
        attr: (V,C) or (B,V,C) float attributes.
        uv: (N,2) barycentrics (u, v) of each pixel (differentiable).
        face: (N,) int64 triangle index of each pixel.
        view: (N,) int64 view index (only used with batched ``attr``).
        tri_long: (F,3) int64 triangles.

    Returns:
        (N,C): ``u·A[t0] + v·A[t1] + (1-u-v)·A[t2]``.
    """
    corners = tri_long[face]  # (N,3)
    if attr.ndim == 2:
        g = attr[corners]  # (N,3,C)
    else:
        g = attr[view[:, None], corners] if attr.shape[0] > 1 else attr[0][corners]
    u = uv[:, 0:1]
    v = uv[:, 1:2]
    return u * g[:, 0] + v * g[:, 1] + (1.0 - u - v) * g[:, 2]


def interpolate(attr: torch.Tensor, rast: torch.Tensor, tri: ArrayLike, rast_db: torch.Tensor | None = None,
                diff_attrs: str | Sequence[int] | None = None, *, backend: str = "auto",
                topology_hash: TopologyHash | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Interpolate vertex attributes at every covered pixel, nvdiffrast-style.

    Args:
        attr: (V,C) or (B,V,C) floating attributes (a leading 1 broadcasts over views); they are
            interpolated in float32 on both backends, as nvdiffrast requires.
        rast: (B,H,W,4) output of :func:`rasterize`.
        tri: (F,3) triangles.
        rast_db: (B,H,W,4) pixel derivatives from :func:`rasterize`; needed for ``diff_attrs``.
        diff_attrs: ``"all"`` or a list of attribute channels whose image-space derivatives are
            wanted.
        topology_hash: optional :func:`topology_hash` of ``tri`` (nvdiffrast: its cached device
            triangles are used).

    Returns:
        ``out`` (B,H,W,C) = ``u·A[t0] + v·A[t1] + (1-u-v)·A[t2]``, 0 on background; gradients
        flow to ``attr`` and to u, v of ``rast`` (hence to the positions). ``out_da``
        (B,H,W,2·len(diff_attrs)) holds (dA/dX, dA/dY) per listed channel, or an empty
        (B,H,W,0) tensor.

    Example::

        normals_img, _ = interpolate(vertex_normals, rast, tri)
    """
    check_rast(rast)
    if not isinstance(attr, torch.Tensor) or attr.ndim not in (2, 3):
        raise RenderError("attr must be a (V,C) or (B,V,C) tensor")
    if attr.ndim == 3 and attr.shape[0] not in (1, rast.shape[0]):
        raise RenderError(f"attr batch {attr.shape[0]} does not match rast batch {rast.shape[0]}")
    if diff_attrs is not None and rast_db is None:
        raise RenderError("diff_attrs needs rast_db (the second output of rasterize)")
    if not attr.is_floating_point():
        raise RenderError(f"attr must be a floating-point tensor, got {attr.dtype}")
    attr = attr.float()
    which = resolve_backend(backend, rast.device)
    if which == "nvdiffrast":
        tri_t = device_tri(tri, attr.shape[-2], rast.device, topology_hash)
        B, H, W, _ = rast.shape
        if tri_t.shape[0] == 0:  # nvdiffrast asserts on an empty triangle tensor; no pixel is covered
            n_da = 0 if diff_attrs is None else 2 * (attr.shape[-1] if diff_attrs == "all" else len(diff_attrs))
            out = attr.new_zeros(B, H, W, attr.shape[-1])
            if attr.requires_grad or rast.requires_grad:
                out = out + (attr.sum() + rast.sum()) * 0.0
            return out, attr.new_zeros(B, H, W, n_da)
        dr = nvdiffrast_module()
        rast = rast.float().contiguous()
        if diff_attrs is None:
            return dr.interpolate(attr.contiguous(), rast, tri_t)
        return dr.interpolate(attr.contiguous(), rast, tri_t, rast_db=rast_db.float().contiguous(),
                              diff_attrs=diff_attrs)
    B, H, W, _ = rast.shape
    C = attr.shape[-1]
    tri_long = torch.as_tensor(check_tri(tri, attr.shape[-2]), device=rast.device).long()
    flat = rast.reshape(-1, 4)
    ids = flat[:, 3].detach()
    idx = torch.nonzero(ids > 0).squeeze(1)
    face = ids[idx].long() - 1
    view = torch.div(idx, H * W, rounding_mode="floor")
    vals = interpolate_pixels(attr, flat[idx, :2], face, view, tri_long)
    out = torch.zeros(B * H * W, C, dtype=vals.dtype, device=rast.device)
    out = out.index_put((idx,), vals).reshape(B, H, W, C)
    if diff_attrs is None:
        return out, torch.zeros(B, H, W, 0, dtype=out.dtype, device=rast.device)
    chans = list(range(C)) if diff_attrs == "all" else [int(c) for c in diff_attrs]
    if any(c < 0 or c >= C for c in chans):
        raise RenderError(f"diff_attrs {diff_attrs!r} out of range for {C} attribute channels")
    corners = tri_long[face]
    a = attr if attr.ndim == 2 else attr[0] if attr.shape[0] == 1 else None
    g = a[corners][..., chans] if a is not None else attr[view[:, None], corners][..., chans]
    db = rast_db.reshape(-1, 4)[idx]  # (du/dX, du/dY, dv/dX, dv/dY)
    d0 = g[:, 0] - g[:, 2]
    d1 = g[:, 1] - g[:, 2]
    ddx = d0 * db[:, 0:1] + d1 * db[:, 2:3]
    ddy = d0 * db[:, 1:2] + d1 * db[:, 3:4]
    da = torch.stack([ddx, ddy], dim=-1).reshape(-1, 2 * len(chans))
    out_da = torch.zeros(B * H * W, 2 * len(chans), dtype=da.dtype, device=rast.device)
    out_da = out_da.index_put((idx,), da).reshape(B, H, W, 2 * len(chans))
    return out, out_da
