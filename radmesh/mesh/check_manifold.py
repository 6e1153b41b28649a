"""Raise a precise MeshError for a non-manifold triangle mesh."""

from __future__ import annotations

from typing import TYPE_CHECKING

from radmesh.errors import MeshError
from radmesh.mesh._arrays import as_faces, format_indices
from radmesh.mesh._topology import analyze_topology

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def check_manifold(F: ArrayLike, n_vertices: int | None = None, *, oriented: bool = True) -> None:
    """Check that a triangle mesh is edge- and vertex-manifold (and, by default, consistently
    oriented). Returns None if it is; raises MeshError naming the offending elements otherwise.

    Parameters
    ----------
    F : (m,3) int array or tensor
    n_vertices : int, optional
        Number of vertices (default ``F.max()+1``).
    oriented : bool
        Also require that every interior edge is traversed in opposite directions by its two faces.

    Raises
    ------
    MeshError
        Listing the edges shared by more than two faces, the vertices whose faces form several
        fans (bow-ties), or the edges where the orientation flips.

    Example
    -------
    >>> import numpy as np
    >>> check_manifold(np.array([[0, 1, 2], [0, 2, 3]]))   # fine: returns None
    >>> check_manifold(np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]]))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    radmesh.errors.MeshError: non-manifold mesh: 1 edge(s) are shared by more than two faces: (0, 1); ...
    """
    F = as_faces(F)
    n = (int(F.max()) + 1 if F.size else 0) if n_vertices is None else int(n_vertices)
    as_faces(F, n)
    t = analyze_topology(F, n)
    problems = []
    if len(t.nonmanifold_edges):
        e = t.nonmanifold_edges
        shown = ", ".join(f"({a}, {b})" for a, b in e[:20])
        more = f", ... ({len(e)} in total)" if len(e) > 20 else ""
        problems.append(f"{len(e)} edge(s) are shared by more than two faces: {shown}{more}")
    if len(t.nonmanifold_vertices):
        problems.append(f"{len(t.nonmanifold_vertices)} vertex/vertices join several separate "
                        f"fans of faces (bow-tie): {format_indices(t.nonmanifold_vertices)}")
    if oriented and len(t.inconsistent_edges):
        e = t.inconsistent_edges
        shown = ", ".join(f"({a}, {b})" for a, b in e[:20])
        more = f", ... ({len(e)} in total)" if len(e) > 20 else ""
        problems.append(f"orientation flips across {len(e)} edge(s): {shown}{more}")
    if problems:
        raise MeshError("non-manifold mesh: " + "; ".join(problems) +
                        ". Repair it first (e.g. MeshLab 'Repair non manifold edges/vertices' and "
                        "'Re-Orient all faces coherently', or trimesh.repair.fix_normals).")
