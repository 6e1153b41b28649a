"""A small, deterministic, non-differentiable software renderer for evaluation pictures.

It draws shaded meshes (optionally with per-vertex colours and a wireframe overlay) from
:class:`~radmesh.evaluate.cameras.ViewCameras`. It exists so that reports and CLIP views render the
same way on any machine, with no GPU and no differentiable machinery; the run's own (differentiable)
renderer lives in ``radmesh.render``.
"""

from __future__ import annotations

import numba
import numpy as np

from radmesh.errors import RenderError
from radmesh.evaluate.cameras import ViewCameras
from radmesh.mesh import vertex_normals

#: Base colour of unselected geometry and highlight colour of the selection (RGB in [0,1]).
GRAY = (0.78, 0.78, 0.80)
HIGHLIGHT = (0.95, 0.55, 0.15)


@numba.njit(nogil=True, cache=True)
def _raster(px, py, pz, faces, vcol, edge_px, img, zbuf):  # pragma: no cover - compiled
    H, W = zbuf.shape
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        x0, y0, z0 = px[i0], py[i0], pz[i0]
        x1, y1, z1 = px[i1], py[i1], pz[i1]
        x2, y2, z2 = px[i2], py[i2], pz[i2]
        if not (np.isfinite(z0) and np.isfinite(z1) and np.isfinite(z2)):
            continue
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        l0 = np.sqrt((x2 - x1) ** 2 + (y2 - y1) ** 2)
        l1 = np.sqrt((x0 - x2) ** 2 + (y0 - y2) ** 2)
        l2 = np.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2)
        h0 = abs(area) / max(l0, 1e-12)
        h1 = abs(area) / max(l1, 1e-12)
        h2 = abs(area) / max(l2, 1e-12)
        cmin = max(int(np.floor(min(x0, min(x1, x2)))), 0)
        cmax = min(int(np.ceil(max(x0, max(x1, x2)))), W - 1)
        rmin = max(int(np.floor(min(y0, min(y1, y2)))), 0)
        rmax = min(int(np.ceil(max(y0, max(y1, y2)))), H - 1)
        for r in range(rmin, rmax + 1):
            cy = r + 0.5
            for c in range(cmin, cmax + 1):
                cx = c + 0.5
                w0 = ((x1 - cx) * (y2 - cy) - (x2 - cx) * (y1 - cy)) / area
                w1 = ((x2 - cx) * (y0 - cy) - (x0 - cx) * (y2 - cy)) / area
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = w0 * z0 + w1 * z1 + w2 * z2
                if z < -1.0 or z > 1.0 or z >= zbuf[r, c]:
                    continue
                zbuf[r, c] = z
                shade = 1.0
                if edge_px > 0.0:
                    d = min(w0 * h0, min(w1 * h1, w2 * h2))
                    if d < edge_px:
                        shade = 0.55 + 0.45 * d / edge_px
                for k in range(3):
                    img[r, c, k] = shade * (w0 * vcol[i0, k] + w1 * vcol[i1, k] + w2 * vcol[i2, k])


def shade_views(vertices: np.ndarray, faces: np.ndarray, cameras: ViewCameras, *,
                resolution: int | tuple[int, int] = 256,
                colors: np.ndarray | tuple[float, float, float] | None = None, background: float = 1.0,
                wireframe: bool = False, ambient: float = 0.25) -> np.ndarray:
    """Render ``len(cameras)`` shaded views of a mesh.

    Parameters: ``vertices (V,3)``, ``faces (F,3)`` integers; ``colors`` None (gray), an RGB triple,
    or ``(V,3)`` floats in [0,1]; ``resolution`` an int or ``(H,W)``; ``wireframe`` darkens pixels
    within ~1 px of a triangle edge. Shading is two-sided Lambert from a light at each camera plus
    ``ambient`` (a vertex with no area around it gets ``ambient`` only: its normal is zero, the
    rule of :func:`radmesh.mesh.vertex_normals`).

    Returns ``(n,H,W,3) uint8``, upright (row 0 is the top of the picture).

    Example: ``shade_views(V, F, orbit_cameras([20], [0, 90]), resolution=128)``.
    """
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise RenderError(f"shade_views: need vertices (V,3) and faces (F,3), got {V.shape}, {F.shape}")
    if not np.isfinite(V).all():
        raise RenderError(f"shade_views: {int((~np.isfinite(V)).any(1).sum())} vertices are NaN/inf")
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise RenderError(f"shade_views: face indices must lie in [0, {len(V)}), got [{F.min()}, {F.max()}]")
    H, W = (resolution, resolution) if np.isscalar(resolution) else tuple(int(x) for x in resolution)
    if colors is None:
        base = np.broadcast_to(np.asarray(GRAY), V.shape)
    else:
        base = np.asarray(colors, np.float64)
        base = np.broadcast_to(base, V.shape) if base.shape == (3,) else base
        if base.shape != V.shape:
            raise RenderError(f"shade_views: colors must be an RGB triple or (V,3), got {base.shape}")
    normals = vertex_normals(V, F)  # a vertex with no area around it has a zero normal: ambient only
    out = np.empty((len(cameras), H, W, 3), np.uint8)
    Vh = np.concatenate([V, np.ones((len(V), 1))], 1)
    Fi = np.ascontiguousarray(F)
    for i in range(len(cameras)):
        clip = Vh @ cameras.mvp[i].T
        w = clip[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            ndc = clip[:, :3] / w[:, None]
        ndc[w <= 1e-9] = np.nan
        px = np.ascontiguousarray((ndc[:, 0] + 1.0) * 0.5 * W)
        py = np.ascontiguousarray((1.0 - ndc[:, 1]) * 0.5 * H)
        pz = np.ascontiguousarray(ndc[:, 2])
        ldir = cameras.campos[i][None] - V
        ldir /= np.maximum(np.linalg.norm(ldir, axis=1, keepdims=True), 1e-12)
        lam = np.abs((normals * ldir).sum(1))
        vcol = np.ascontiguousarray(base * (ambient + (1.0 - ambient) * lam)[:, None])
        img = np.full((H, W, 3), float(background))
        zbuf = np.full((H, W), np.inf)
        _raster(px, py, pz, Fi, vcol, 1.0 if wireframe else 0.0, img, zbuf)
        out[i] = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    return out


def tile(images: np.ndarray, cols: int, pad: int = 0, value: int = 255) -> np.ndarray:
    """Tile ``(n,H,W,3) uint8`` images into a grid with ``cols`` columns. Returns ``(h,w,3) uint8``."""
    n, H, W, C = images.shape
    rows = -(-n // cols)
    grid = np.full((rows * H + (rows - 1) * pad, cols * W + (cols - 1) * pad, C), value, np.uint8)
    for k in range(n):
        r, c = divmod(k, cols)
        grid[r * (H + pad):r * (H + pad) + H, c * (W + pad):c * (W + pad) + W] = images[k]
    return grid
