"""Curvature-adaptive per-vertex target edge lengths (Dunyach et al. 2013) for :func:`remesh`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from radmesh.errors import ConfigError
from radmesh.mesh._arrays import as_faces, as_vertices
from radmesh.mesh.principal_curvatures import principal_curvatures
from radmesh.mesh.voronoi_areas import voronoi_areas

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def curvature_sizing(V: ArrayLike, F: ArrayLike, target_length: float, *, selection: ArrayLike | None = None,
                     min_ratio: float = 0.5, max_ratio: float = 2.0) -> np.ndarray:
    """Per-vertex target edge lengths that follow the surface's curvature.

    As in Dunyach et al. 2013 (adaptive remeshing for real-time mesh deformation), a vertex with
    largest absolute principal curvature κᵢ gets Lᵢ = √(6ε/κᵢ − 3ε²): the longest edge whose chord
    stays within ε of a circle of radius 1/κᵢ. ε is chosen so that a vertex of the selection's
    area-weighted mean curvature κ̄ gets the uniform ``target_length`` L; since the face density
    1/Lᵢ² ≈ κᵢ/(6ε) is linear in κ, a remesh then has about as many faces as a uniform one at L.
    The targets are clipped to [min_ratio·L, max_ratio·L] (flat parts get max_ratio·L). A flat
    selection (κ̄ = 0) gets L everywhere. Vertices outside ``selection`` get L: the remesher never
    changes the faces around them, so the unselected region stays bit-identical whatever it gets.

    Parameters
    ----------
    V : (n,3) float array or tensor, the mesh to be remeshed.
    F : (m,3) int array or tensor.
    target_length : float > 0, the uniform target L of this remesh.
    selection : (n,) bool mask of remeshable vertices, or None for all.
    min_ratio, max_ratio : the clip range as multiples of L (0 < min_ratio <= 1 <= max_ratio).

    Returns
    -------
    (n,) float64 numpy array of positive target lengths (pass it as ``remesh``'s ``target_length``).

    Example
    -------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(3)
    >>> bool(np.allclose(curvature_sizing(s.vertices, s.faces, 0.1), 0.1, rtol=1e-4))   # constant κ
    True
    """
    L = float(target_length)
    if not (math.isfinite(L) and L > 0):
        raise ConfigError(f"target_length must be a positive finite number, got {target_length!r}")
    if not (0.0 < min_ratio <= 1.0 <= max_ratio and math.isfinite(max_ratio)):
        raise ConfigError(f"sizing ratios need 0 < min_ratio <= 1 <= max_ratio, got "
                          f"min_ratio={min_ratio!r}, max_ratio={max_ratio!r}")
    V = as_vertices(V)
    F = as_faces(F, len(V))
    n = len(V)
    sel = np.ones(n, dtype=bool) if selection is None else np.asarray(selection, dtype=bool)
    if sel.shape != (n,):
        raise ConfigError(f"selection must be a bool mask of shape ({n},), got {sel.shape}")
    out = np.full(n, L)
    kappa = np.abs(principal_curvatures(V, F)).max(1)
    area = voronoi_areas(V, F)
    w = area * sel
    if not w.sum() > 0:
        return out
    kbar = float((kappa * w).sum() / w.sum())
    if not kbar > 0:
        return out
    # L(κ̄) = L  ⇔  3ε² − 6ε/κ̄ + L² = 0. The smaller root lies on the branch ε < 1/κ̄, where a
    # larger tolerance gives longer edges. When L·κ̄ > √3 no ε reaches L, and ε = 1/κ̄ comes
    # closest (L(κ̄) = √3/κ̄).
    disc = 1.0 / kbar ** 2 - L * L / 3.0
    eps = 1.0 / kbar - math.sqrt(disc) if disc > 0 else 1.0 / kbar
    curved = kappa > 0
    sq = np.full(n, np.inf)                                     # flat: as long as allowed
    sq[curved] = 6.0 * eps / kappa[curved] - 3.0 * eps * eps
    Li = np.sqrt(np.maximum(sq, 0.0))
    Li = np.clip(Li, min_ratio * L, max_ratio * L)
    out[sel] = Li[sel]
    return out
