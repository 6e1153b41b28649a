"""Rasterize UV triangles into texel grids (numba): per-texel face ids with barycentrics, and a
conservative occupancy mask (every texel a triangle touches).

Texel convention (same as OBJ + PNG): texel ``(row, col)`` of an ``(H, W)`` image covers
``u in [col/W, (col+1)/W]`` and ``v in [1-(row+1)/H, 1-row/H]`` (row 0 is the top of the image,
``v = 0`` the bottom). Its centre is sampled.
"""

from __future__ import annotations

import numba
import numpy as np


def uv_to_pixels(corner_uvs: np.ndarray, height: int, width: int) -> np.ndarray:
    """``(F,3,2)`` UVs -> ``(F,3,2)`` float64 pixel coordinates ``(x = u·W, y = (1-v)·H)``."""
    uv = np.asarray(corner_uvs, dtype=np.float64)
    out = np.empty_like(uv)
    out[..., 0] = uv[..., 0] * width
    out[..., 1] = (1.0 - uv[..., 1]) * height
    return out


@numba.njit(nogil=True, cache=True)
def _raster_ids(P, H, W):
    ids = np.full((H, W), -1, np.int64)
    bary = np.zeros((H, W, 3), np.float64)
    for f in range(P.shape[0]):
        x0, y0 = P[f, 0, 0], P[f, 0, 1]
        x1, y1 = P[f, 1, 0], P[f, 1, 1]
        x2, y2 = P[f, 2, 0], P[f, 2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0:
            continue
        cmin = max(0, int(np.floor(min(x0, x1, x2) - 0.5)))
        cmax = min(W - 1, int(np.ceil(max(x0, x1, x2) - 0.5)))
        rmin = max(0, int(np.floor(min(y0, y1, y2) - 0.5)))
        rmax = min(H - 1, int(np.ceil(max(y0, y1, y2) - 0.5)))
        for r in range(rmin, rmax + 1):
            py = r + 0.5
            for c in range(cmin, cmax + 1):
                px = c + 0.5
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                w2 = 1.0 - w0 - w1
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                    ids[r, c] = f
                    bary[r, c, 0] = w0
                    bary[r, c, 1] = w1
                    bary[r, c, 2] = w2
    return ids, bary


def rasterize_uv(corner_uvs: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Which triangle covers each texel centre.

    Args:
        corner_uvs: ``(F,3,2)`` UVs.
        height, width: the grid size in texels.

    Returns:
        ``ids (H,W) int64`` (face index, -1 for none; a later face wins a shared texel) and
        ``bary (H,W,3) float64`` (barycentrics of the texel centre in that face).

    Example:
        >>> ids, b = rasterize_uv(np.array([[[0, 0], [1, 0], [0, 1]]]), 4, 4)
        >>> int((ids == 0).sum())
        10
    """
    P = uv_to_pixels(corner_uvs, height, width)
    return _raster_ids(np.ascontiguousarray(P), int(height), int(width))


@numba.njit(nogil=True, cache=True)
def _occupancy(P, H, W):
    occ = np.zeros((H, W), np.bool_)
    for f in range(P.shape[0]):
        xs = P[f, :, 0]
        ys = P[f, :, 1]
        orient = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (xs[2] - xs[0]) * (ys[1] - ys[0])
        sgn = 1.0 if orient >= 0 else -1.0
        cmin = max(0, int(np.floor(xs.min())))
        cmax = min(W - 1, int(np.floor(xs.max())))
        rmin = max(0, int(np.floor(ys.min())))
        rmax = min(H - 1, int(np.floor(ys.max())))
        for r in range(rmin, rmax + 1):
            for c in range(cmin, cmax + 1):
                # separating-axis test of the texel box [c,c+1]x[r,r+1] against each edge line
                sep = False
                for e in range(3):
                    ax, ay = xs[e], ys[e]
                    bx, by = xs[(e + 1) % 3], ys[(e + 1) % 3]
                    allout = True
                    for k in range(4):
                        qx = c + (k & 1)
                        qy = r + (k >> 1)
                        s = sgn * ((bx - ax) * (qy - ay) - (by - ay) * (qx - ax))
                        if s >= 0.0:
                            allout = False
                            break
                    if allout:
                        sep = True
                        break
                if not sep:
                    occ[r, c] = True
    return occ


def uv_occupancy(corner_uvs: np.ndarray, height: int, width: int, *, dilate: int = 0) -> np.ndarray:
    """Conservative coverage: True for every texel whose square any triangle touches, grown by
    ``dilate`` texels (a square structuring element).

    Args:
        corner_uvs: ``(F,3,2)`` UVs (degenerate triangles still mark the texels they cross).
        height, width: the grid size in texels.
        dilate: the guard band in texels.

    Returns:
        ``(H,W) bool``.
    """
    P = uv_to_pixels(corner_uvs, height, width)
    occ = _occupancy(np.ascontiguousarray(P), int(height), int(width))
    if dilate > 0 and occ.any():
        from scipy.ndimage import binary_dilation

        occ = binary_dilation(occ, structure=np.ones((2 * dilate + 1, 2 * dilate + 1), bool))
    return occ
