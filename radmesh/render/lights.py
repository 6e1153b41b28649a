"""Point lights: one per camera, cosine-jittered around the camera direction (the paper's
``aug_light``), at the camera's distance, no falloff."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from radmesh.errors import RenderError
from radmesh.render.cameras import Cameras, _generator


@dataclass
class Lights:
    """Attributes: ``position`` (n,3) float32 world-space point lights; ``power`` (n,) float32."""

    position: torch.Tensor
    power: torch.Tensor

    def __len__(self) -> int:
        return int(self.position.shape[0])

    def to(self, device: torch.device | str) -> "Lights":
        return Lights(self.position.to(device), self.power.to(device))


def camera_lights(cameras: Cameras, *, power: float = 5.0) -> Lights:
    """Headlights: each light sits exactly at its camera (no jitter)."""
    return Lights(cameras.campos.clone(),
                  torch.full((len(cameras),), float(power), device=cameras.device))


def default_lights(cameras: Cameras, *, power: float = 5.0,
                   generator: torch.Generator | int | None = None) -> Lights:
    """One point light per camera: a direction drawn with a cosine-weighted density in the
    hemisphere around the camera direction, placed at the camera distance.

    Args:
        cameras: the views.
        power: light power (the paper uses 5); shading is albedo · max(0, n·l) / π · power.
        generator: CPU ``torch.Generator`` or int seed (None: seed 0).

    Example: ``lights = default_lights(cams, generator=g)``; ``lights.position`` is (n,3).
    """
    if not (isinstance(power, (int, float)) and math.isfinite(power) and power >= 0):
        raise RenderError(f"light power must be a finite number >= 0, got {power!r}")
    g = _generator(generator)
    n = len(cameras)
    c = cameras.campos.detach().cpu().double()
    dist = c.norm(dim=1, keepdim=True)
    axis = c / dist.clamp_min(1e-12)
    r1 = torch.rand(n, generator=g, dtype=torch.float64)
    r2 = torch.rand(n, generator=g, dtype=torch.float64)
    phi = 2 * math.pi * r1
    sin_t = r2.sqrt()
    cos_t = (1 - r2).sqrt()
    # orthonormal frame around the axis
    helper = torch.where(axis[:, 1:2].abs() < 0.9, torch.tensor([[0.0, 1.0, 0.0]], dtype=c.dtype),
                         torch.tensor([[1.0, 0.0, 0.0]], dtype=c.dtype))
    t1 = torch.linalg.cross(helper, axis)
    t1 = t1 / t1.norm(dim=1, keepdim=True)
    t2 = torch.linalg.cross(axis, t1)
    d = (t1 * (phi.cos() * sin_t)[:, None] + t2 * (phi.sin() * sin_t)[:, None]
         + axis * cos_t[:, None])
    pos = (d * dist).to(torch.float32).to(cameras.device)
    return Lights(pos, torch.full((n,), float(power), device=cameras.device))
