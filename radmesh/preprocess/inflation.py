"""Initial inflation of the selection along its normals (docs/method.md, "Preprocessing")."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from radmesh.errors import ConfigError
from radmesh.preprocess._ops import area_weighted_normals, as_faces, as_selection, as_vertices
from radmesh.selection import _adjacency, _uniform_smooth, erode_selection

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def inflation_amount(volume: float, a: float = 4.3, b: float = 5.2, cap: float = 0.4) -> float:
    """The inflation length heuristic min(cap, a^(−b·∛volume)).

    Parameters
    ----------
    volume : hole-closed selection volume (>= 0, in normalized units).
    a, b, cap : heuristic constants (paper: 4.3, 5.2, 0.4).

    Returns
    -------
    float push length along the unit normals.

    Example
    -------
    >>> round(inflation_amount(0.01), 3), inflation_amount(0.001)
    (0.195, 0.4)
    """
    volume = float(volume)
    if not math.isfinite(volume) or volume < 0:
        raise ConfigError(f"selection volume must be finite and >= 0, got {volume!r}")
    if not a > 0 or not b >= 0 or not cap >= 0:
        raise ConfigError(f"inflation constants need a > 0, b >= 0, cap >= 0; got a={a}, b={b}, cap={cap}")
    return float(min(cap, a ** (-b * volume ** (1.0 / 3.0))))


def inflate(V: ArrayLike, F: ArrayLike, selection: ArrayLike | None, amount: float, *, erode_iters: int = 2,
            erode_lambda: float = 0.5, offset_smooth_iters: int = 1,
            offset_lambda: float = 0.5) -> np.ndarray:
    """Push the inner part of the selection outward along its normals.

    1. erode the selection (``erode_iters`` uniform-Laplacian rounds of weight ``erode_lambda``,
       threshold 0.99; see :func:`radmesh.selection.erode_selection`);
    2. offsets = ``amount`` · unit area-weighted vertex normal on the eroded vertices, 0 elsewhere;
    3. smooth the offsets ``offset_smooth_iters`` times: o ← o + ``offset_lambda``·L_u o;
    4. move the *selected* vertices by their offsets. Unselected vertices are copied bit for bit.

    Parameters
    ----------
    V : (V,3) float vertices. F : (F,3) int faces. selection : (V,) bool or None (whole mesh).
    amount : push length (e.g. :func:`inflation_amount` of :func:`selection_volume`).

    Returns
    -------
    (V,3) float64 new vertex array.

    Example
    -------
    >>> V2 = inflate(V, F, sel, inflation_amount(selection_volume(V, F, sel)))  # doctest: +SKIP
    """
    V = as_vertices(V)
    F = as_faces(F, V.shape[0])
    sel = as_selection(selection, V.shape[0])
    amount = float(amount)
    if not math.isfinite(amount):
        raise ConfigError(f"inflation amount must be finite, got {amount!r}")
    out = np.array(V, dtype=np.float64, copy=True)
    if amount == 0.0 or not sel.any():
        return out
    core = erode_selection(F, sel, erode_iters, erode_lambda, 0.99)
    normals = area_weighted_normals(V, F)
    offsets = np.where(core[:, None], amount * normals, 0.0)
    if offset_smooth_iters > 0:
        A = _adjacency(F, V.shape[0])
        offsets = _uniform_smooth(A, offsets, float(offset_lambda), int(offset_smooth_iters))
    out[sel] = V[sel] + offsets[sel]
    return out
