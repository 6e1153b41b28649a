"""``turntable``: a non-differentiable grid of orbit views, for evaluation and the viewer."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from radmesh.errors import RenderError
from radmesh.render.cameras import orbit_cameras
from radmesh.render.lights import camera_lights
from radmesh.render.shading import _as_vertices, render_mesh

if TYPE_CHECKING:
    import os

    from numpy.typing import ArrayLike


def turntable(vertices: ArrayLike, faces: ArrayLike, path: str | os.PathLike[str] | None = None, *,
              n: int = 8, elevation: float = 20.0, resolution: int = 256, colors: ArrayLike | None = None,
              columns: int | None = None, distance: float | None = None, fov: float = 40.0,
              light_power: float = math.pi, background: float | tuple[float, float, float] = 1.0,
              backend: str = "auto") -> np.ndarray:
    """Render ``n`` views at evenly spaced azimuths around the mesh and tile them in a grid.

    Cameras orbit the bounding-box centre. With ``distance=None`` the mesh is framed: the
    camera sits where the bounding sphere (around the box centre) fills 90% of the view; else
    ``distance`` is in multiples of that sphere's radius. Lights sit at the cameras.

    Args:
        vertices: (V,3), faces: (F,3) any integer type.
        path: if given, the grid is written there as a PNG (atomically).
        n: number of views; elevation: degrees; resolution: per-view size in pixels.
        colors: optional per-vertex RGB in [0,1] (V,3) (e.g. a selection highlight); else gray.
        columns: grid columns (default min(n, 4)).
        light_power: headlight power (π shows albedo at normal incidence).

    Returns:
        (rows·resolution, columns·resolution, 3) uint8 image.

    Example: ``turntable(V, F, "renders/turntable.png", colors=highlight)``.
    """
    if not isinstance(n, (int, np.integer)) or n <= 0:
        raise RenderError(f"n must be a positive int, got {n!r}")
    V = _as_vertices(vertices).detach()
    if V.shape[0]:
        lo, hi = V.min(0).values, V.max(0).values
        center = ((lo + hi) / 2).numpy()
        radius = max(float((V - (lo + hi) / 2).norm(dim=1).max()), 1e-6)
    else:
        center, radius = np.zeros(3), 1.0
    if distance is None:
        distance = 1.0 / (0.9 * math.sin(math.radians(fov) / 2))
    az = 90.0 + np.arange(n) * 360.0 / n  # first view from +z (front, +x to the right)
    cams = orbit_cameras(elevation, az, distance * radius, fov, target=center)
    col = None
    if colors is not None:
        col = np.asarray(colors, dtype=np.float32)
        if col.shape != (V.shape[0], 3):
            raise RenderError(f"colors must be (V,3) RGB, got {col.shape}")
        if col.max(initial=0) > 1.0:
            col = col / 255.0
    with torch.no_grad():
        img, _ = render_mesh(V, faces, cams, camera_lights(cams, power=light_power),
                             resolution=resolution, background=background, colors=col,
                             backend=backend)
    views = (img.clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)
    cols = min(n, 4) if columns is None else max(1, int(columns))
    rows = math.ceil(n / cols)
    bgv = np.asarray(np.broadcast_to(np.asarray(background, dtype=np.float64), (3,)) * 255 + 0.5,
                     dtype=np.uint8)
    grid = np.empty((rows * resolution, cols * resolution, 3), dtype=np.uint8)
    grid[:] = bgv
    for i, v in enumerate(views):
        r, c = divmod(i, cols)
        grid[r * resolution:(r + 1) * resolution, c * resolution:(c + 1) * resolution] = v
    if path is not None:
        _write_png(Path(path), grid)
    return grid


def _write_png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    from radmesh.atomic import atomic_write

    atomic_write(path, lambda fh: Image.fromarray(image).save(fh, format="PNG"))
