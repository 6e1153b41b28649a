"""Preprocessing's input checks and mesh helpers: the package's one implementation of each, under
the names (and error wording) the preprocessing modules use."""

from __future__ import annotations

from typing import Any

import numpy as np

from radmesh.mesh import _arrays
from radmesh.mesh.mean_edge_length import mean_edge_length
from radmesh.mesh.vertex_normals import vertex_normals
from radmesh.selection import selection_mask

#: Unit area-weighted vertex normals (pytorch3d's ``verts_normals``): :func:`radmesh.mesh.vertex_normals`.
area_weighted_normals = vertex_normals

__all__ = ["area_weighted_normals", "as_faces", "as_selection", "as_vertices", "mean_edge_length"]


def as_vertices(V: Any) -> np.ndarray:
    """(V,3) float64 vertices (a tensor is detached and copied); MeshError on a bad shape or
    NaN/inf coordinates."""
    return _arrays.as_vertices(V, "vertices")


def as_faces(F: Any, n_vertices: int) -> np.ndarray:
    """(F,3) int64 faces, checked against the vertex count."""
    return _arrays.as_faces(F, n_vertices, "faces")


def as_selection(selection: Any, n_vertices: int) -> np.ndarray:
    """(V,) bool mask; None means every vertex (:func:`radmesh.selection.selection_mask`)."""
    return selection_mask(selection, n_vertices)
