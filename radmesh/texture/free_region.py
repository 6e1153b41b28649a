"""The largest free axis-aligned rectangle of an occupancy grid, for a given aspect ratio."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(nogil=True, cache=True)
def _best_rect(occ, aw, ah):
    H, W = occ.shape
    heights = np.zeros(W + 1, np.int64)
    stack = np.zeros(W + 2, np.int64)
    best = -1.0
    br, bc, bh, bw = 0, 0, 0, 0
    for r in range(H):
        for c in range(W):
            heights[c] = heights[c] + 1 if not occ[r, c] else 0
        heights[W] = 0
        top = 0
        for c in range(W + 1):
            while top > 0 and heights[stack[top - 1]] >= heights[c]:
                h = heights[stack[top - 1]]
                top -= 1
                left = stack[top - 1] + 1 if top > 0 else 0
                w = c - left
                if h > 0 and w > 0:
                    s = min(w / aw, h / ah)
                    if s > best or (s == best and h * w > bh * bw):
                        best = s
                        br, bc, bh, bw = r - h + 1, left, h, w
            stack[top] = c
            top += 1
    return best, br, bc, bh, bw


def largest_free_rect(occupied: np.ndarray, aspect: tuple[float, float] = (1.0, 1.0)) -> tuple[int, int, int, int, float]:
    """The free rectangle that holds the largest box of the given aspect.

    Args:
        occupied: ``(H,W) bool``, True where texels are taken.
        aspect: ``(width, height)`` of the box to fit (any positive scale).

    Returns:
        ``(row, col, height, width, scale)``: the rectangle's top-left texel and size, and the
        largest ``scale`` with ``aspect * scale`` fitting in it (0 when nothing is free).

    Example:
        >>> occ = np.zeros((8, 8), bool); occ[:, :4] = True
        >>> largest_free_rect(occ)
        (0, 4, 8, 4, 4.0)
    """
    aw, ah = float(aspect[0]), float(aspect[1])
    if aw <= 0 or ah <= 0:
        raise ValueError(f"aspect must be positive, got {aspect}")
    s, r, c, h, w = _best_rect(np.ascontiguousarray(occupied, dtype=np.bool_), aw, ah)
    return int(r), int(c), int(h), int(w), float(max(s, 0.0))
