"""Input checks shared by the primitives: clear RenderErrors instead of kernel crashes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from radmesh.errors import RenderError
from radmesh.render.topology import TopologyHash, as_int32_numpy

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def all_finite(t: torch.Tensor) -> bool:
    """Whether every entry of ``t`` is finite.

    The reduction runs on the tensor's own device and only the one resulting flag reaches the
    host: on a GPU this is a synchronisation, so every finiteness check of the renderer goes
    through here (a meta tensor has no values and counts as finite).

    Parameters
    ----------
    t : torch.Tensor of any shape and floating dtype.

    Returns
    -------
    bool

    Example
    -------
    >>> all_finite(torch.tensor([0.0, float("nan")]))
    False
    """
    return t.device.type == "meta" or bool(torch.isfinite(t.detach()).all())


def check_pos(pos: torch.Tensor, name: str = "pos") -> None:
    """``pos`` must be a float32 (B,V,4) tensor with finite entries.

    The layout is checked on the host, the finiteness with one :func:`all_finite` read."""
    if not isinstance(pos, torch.Tensor):
        raise RenderError(f"{name} must be a torch tensor of shape (B,V,4), got {type(pos)}")
    if pos.ndim != 3 or pos.shape[-1] != 4:
        raise RenderError(f"{name} must have shape (B,V,4) (clip space, instanced mode), got "
                          f"{tuple(pos.shape)}")
    if pos.dtype != torch.float32:
        raise RenderError(f"{name} must be float32, got {pos.dtype}")
    if not all_finite(pos):
        raise RenderError(f"{name} contains NaN or infinite coordinates; check the vertices and "
                          "the camera matrices")


def check_vertices_finite(v: torch.Tensor) -> None:
    """(V,3) vertices must be finite: one :func:`all_finite` read; the bad rows are looked up
    (on the host) only once the check has failed, and the error names the first five."""
    if not all_finite(v):
        vn = v.detach().cpu().numpy()
        bad = np.flatnonzero(~np.isfinite(vn).all(axis=1))[:5].tolist()
        raise RenderError(f"vertices contain NaN or infinite coordinates (first bad vertex "
                          f"indices: {bad}); the geometry diverged or the input is corrupt")


def check_tri(tri: ArrayLike, num_vertices: int) -> np.ndarray:
    """``tri`` as int32 (F,3) numpy, with every index in [0, num_vertices)."""
    t = as_int32_numpy(tri)
    if t.size and int(t.max()) >= num_vertices:
        raise RenderError(f"triangle index {int(t.max())} is out of range for {num_vertices} "
                          "vertices")
    return t


def hash_device_tri(topology_hash: TopologyHash, num_vertices: int, device: torch.device) -> torch.Tensor:
    """The cached int32 device triangles of a topology hash the caller has matched to its ``tri``,
    after checking its largest index against ``num_vertices`` (no device access)."""
    if topology_hash.max_index >= num_vertices:
        raise RenderError(f"triangle index {topology_hash.max_index} is out of range for "
                          f"{num_vertices} vertices")
    return topology_hash.device_triangles(device)


def device_tri(tri: ArrayLike, num_vertices: int, device: torch.device,
               topology_hash: TopologyHash | None = None) -> torch.Tensor:
    """``tri`` as the contiguous int32 (F,3) tensor on ``device`` that nvdiffrast takes, checked.

    With a ``topology_hash`` of the same triangles the hash's cached device copy is returned and
    nothing is read back or uploaded again. An integer tensor already on ``device`` is range-checked
    there (one read-back of its min and max) and used as is when it is int32 and contiguous.
    Anything else goes through :func:`check_tri` on the host and is uploaded.
    """
    if topology_hash is not None and topology_hash.matches(tri):
        return hash_device_tri(topology_hash, num_vertices, device)
    if isinstance(tri, torch.Tensor) and tri.device == device:
        if tri.dtype.is_floating_point or tri.dtype.is_complex or tri.dtype == torch.bool:
            raise RenderError(f"triangles must be an integer tensor, got {tri.dtype}")
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise RenderError(f"triangles must have shape (F,3), got {tuple(tri.shape)}")
        if tri.numel() and device.type != "meta":
            lo, hi = (int(x) for x in torch.stack(torch.aminmax(tri)).tolist())
            if lo < 0 or hi > np.iinfo(np.int32).max:
                raise RenderError("triangle indices must be non-negative and fit in int32")
            if hi >= num_vertices:
                raise RenderError(f"triangle index {hi} is out of range for {num_vertices} vertices")
        return tri.to(torch.int32).contiguous()
    return torch.as_tensor(check_tri(tri, num_vertices), device=device)


def check_resolution(resolution: int | tuple[int, int]) -> tuple[int, int]:
    """(H, W) from an int or a pair; both positive."""
    if isinstance(resolution, (int, np.integer)):
        h = w = int(resolution)
    else:
        try:
            h, w = (int(r) for r in resolution)
        except (TypeError, ValueError) as exc:
            raise RenderError(f"resolution must be an int or (H, W), got {resolution!r}") from exc
    if h <= 0 or w <= 0:
        raise RenderError(f"resolution must be positive, got {(h, w)}")
    return h, w


def check_rast(rast: torch.Tensor) -> None:
    """``rast`` must be the (B,H,W,4) float32 output of :func:`rasterize`."""
    if not isinstance(rast, torch.Tensor) or rast.ndim != 4 or rast.shape[-1] != 4:
        shape = tuple(rast.shape) if isinstance(rast, torch.Tensor) else type(rast)
        raise RenderError(f"rast must be the (B,H,W,4) output of rasterize, got {shape}")
