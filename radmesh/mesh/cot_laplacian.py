"""Cotangent Laplacian (libigl convention)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import igl
import scipy.sparse as sp

from radmesh.mesh._arrays import as_faces, as_vertices

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def cot_laplacian(V: ArrayLike, F: ArrayLike) -> sp.csr_matrix:
    """The cotangent Laplacian in libigl's convention: L_ij = ½(cot α_ij + cot β_ij) for an edge ij,
    L_ii = −Σ_j L_ij. It is symmetric and negative semi-definite, and its rows sum to zero.
    (The deformer's solver matrix is −2·L: full cot weights, positive semi-definite.)

    Parameters
    ----------
    V : (n,3) float array or tensor
    F : (m,3) int array or tensor

    Returns
    -------
    (n,n) scipy.sparse CSR float64 matrix.

    Example
    -------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(1)
    >>> L = cot_laplacian(s.vertices, s.faces)
    >>> bool(abs(L.sum(axis=1)).max() < 1e-12)
    True
    """
    V = as_vertices(V)
    F = as_faces(F, len(V))
    return sp.csr_matrix(igl.cotmatrix(V, F))
