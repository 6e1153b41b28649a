"""Input checks shared by the primitives: clear RenderErrors instead of kernel crashes."""

from __future__ import annotations

import numpy as np
import torch

from radmesh.errors import RenderError
from radmesh.render.topology import as_int32_numpy


def check_pos(pos: torch.Tensor, name: str = "pos") -> None:
    """``pos`` must be a float32 (B,V,4) tensor with finite entries."""
    if not isinstance(pos, torch.Tensor):
        raise RenderError(f"{name} must be a torch tensor of shape (B,V,4), got {type(pos)}")
    if pos.ndim != 3 or pos.shape[-1] != 4:
        raise RenderError(f"{name} must have shape (B,V,4) (clip space, instanced mode), got "
                          f"{tuple(pos.shape)}")
    if pos.dtype != torch.float32:
        raise RenderError(f"{name} must be float32, got {pos.dtype}")
    if not np.isfinite(pos.detach().cpu().numpy()).all():
        raise RenderError(f"{name} contains NaN or infinite coordinates; check the vertices and "
                          "the camera matrices")


def check_tri(tri, num_vertices: int) -> np.ndarray:
    """``tri`` as int32 (F,3) numpy, with every index in [0, num_vertices)."""
    t = as_int32_numpy(tri)
    if t.size and int(t.max()) >= num_vertices:
        raise RenderError(f"triangle index {int(t.max())} is out of range for {num_vertices} "
                          "vertices")
    return t


def check_resolution(resolution) -> tuple[int, int]:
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
