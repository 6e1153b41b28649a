"""``resize_images``: separable, differentiable image resampling (Keys cubic or linear), with
antialiasing on downsampling (the kernel is widened by the scale factor), as the paper's
224² guidance resize."""

from __future__ import annotations

import math

import torch

from radmesh.errors import RenderError

_MODES = ("cubic", "linear")


def _kernel(x: torch.Tensor, mode: str) -> torch.Tensor:
    ax = x.abs()
    if mode == "linear":
        return (1 - ax).clamp_min(0)
    a = -0.5  # Keys (1981)
    w1 = (a + 2) * ax ** 3 - (a + 3) * ax ** 2 + 1
    w2 = a * ax ** 3 - 5 * a * ax ** 2 + 8 * a * ax - 4 * a
    return torch.where(ax <= 1, w1, torch.where(ax < 2, w2, torch.zeros_like(ax)))


def resize_matrix(n_in: int, n_out: int, mode: str = "cubic", antialias: bool = True,
                  dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> torch.Tensor:
    """(n_out, n_in) resampling matrix; rows sum to 1 (weights renormalised at the borders)."""
    scale = n_out / n_in
    stretch = 1.0 / scale if (antialias and scale < 1) else 1.0
    support = (2.0 if mode == "cubic" else 1.0) * stretch
    centers = (torch.arange(n_out, dtype=torch.float64) + 0.5) / scale - 0.5  # input coordinates
    j = torch.arange(n_in, dtype=torch.float64)
    dist = (j[None, :] - centers[:, None]) / stretch
    w = _kernel(dist, mode)
    w = torch.where((j[None, :] - centers[:, None]).abs() < support, w, torch.zeros_like(w))
    w = w / w.sum(1, keepdim=True)
    return w.to(dtype=dtype, device=device)


def resize_images(images: torch.Tensor, size: int | tuple[int, int], mode: str = "cubic",
                  antialias: bool = True) -> torch.Tensor:
    """Resize (B,C,H,W) images to ``size`` (int or (h, w)), differentiably.

    Args:
        images: (B,C,H,W) float tensor.
        size: output size.
        mode: ``"cubic"`` (Keys, a = -0.5) or ``"linear"``.
        antialias: widen the kernel when downsampling (area-consistent, no aliasing).

    Example: ``small = resize_images(renders, 224)`` → (B,3,224,224).
    """
    if mode not in _MODES:
        raise RenderError(f"resize mode must be one of {_MODES}, got {mode!r}")
    if not isinstance(images, torch.Tensor) or images.ndim != 4:
        raise RenderError("images must be a (B,C,H,W) tensor")
    h, w = (int(size), int(size)) if isinstance(size, (int, float)) else (int(size[0]), int(size[1]))
    if h <= 0 or w <= 0 or not math.isfinite(h):
        raise RenderError(f"size must be positive, got {size!r}")
    H, W = images.shape[-2:]
    if (h, w) == (H, W):
        return images
    mh = resize_matrix(H, h, mode, antialias, images.dtype, images.device)
    mw = resize_matrix(W, w, mode, antialias, images.dtype, images.device)
    return mh @ images @ mw.T
