"""The Mesh container."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from radmesh.errors import MeshError
from radmesh.mesh._arrays import as_faces, as_vertices

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


@dataclass
class Mesh:
    """A triangle mesh with optional corner UVs and per-vertex attributes.

    Attributes
    ----------
    vertices : (V,3) float64
    faces : (F,3) int64
    corner_uvs : (F,3,2) float64 or None
        UV of each face corner (seams need no vertex duplication).
    vertex_attributes : dict[str, ndarray]
        Per-vertex arrays, each with first dimension V (e.g. ``"selection"`` (V,) or a colour (V,4)).
    source_path : Path or None
        The file it was loaded from.
    input_vertex_index : (V_in,) int64 or None
        For every vertex as numbered in the file (an OBJ's ``v`` lines), its index in
        ``vertices`` after welding duplicates, or −1 if it was dropped (used by no face).
        None means the file's numbering is ``vertices``' own.
    texture_path : Path or None
        The diffuse texture named by the OBJ material (``map_Kd``), if any.

    Example
    -------
    >>> m = Mesh(np.eye(3), np.array([[0, 1, 2]]))
    >>> m.n_vertices, m.n_faces
    (3, 1)
    """

    vertices: np.ndarray
    faces: np.ndarray
    corner_uvs: np.ndarray | None = None
    vertex_attributes: dict[str, np.ndarray] = field(default_factory=dict)
    source_path: Path | None = None
    input_vertex_index: np.ndarray | None = None
    texture_path: Path | None = None

    def __post_init__(self) -> None:
        self.vertices = as_vertices(self.vertices, "vertices")
        self.faces = as_faces(self.faces, len(self.vertices), "faces")
        if self.corner_uvs is not None:
            uv = np.asarray(self.corner_uvs, dtype=np.float64)
            if uv.shape != (len(self.faces), 3, 2):
                raise MeshError(f"corner_uvs must have shape (F,3,2) = ({len(self.faces)},3,2), "
                                f"got {uv.shape}")
            self.corner_uvs = uv
        attrs = {}
        for name, a in dict(self.vertex_attributes).items():
            a = np.asarray(a)
            if a.ndim == 0 or a.shape[0] != len(self.vertices):
                raise MeshError(f"vertex attribute {name!r} must have first dimension "
                                f"{len(self.vertices)} (one row per vertex), got shape {a.shape}")
            attrs[str(name)] = a
        self.vertex_attributes = attrs
        if self.source_path is not None:
            self.source_path = Path(self.source_path)
        if self.texture_path is not None:
            self.texture_path = Path(self.texture_path)
        if self.input_vertex_index is not None:
            self.input_vertex_index = np.asarray(self.input_vertex_index, dtype=np.int64)

    @property
    def n_vertices(self) -> int:
        """Number of vertices V."""
        return int(len(self.vertices))

    @property
    def n_faces(self) -> int:
        """Number of faces F."""
        return int(len(self.faces))

    @property
    def n_file_vertices(self) -> int:
        """Number of vertices as numbered in the file (``len(input_vertex_index)``; V without a
        weld map)."""
        return self.n_vertices if self.input_vertex_index is None else int(len(self.input_vertex_index))

    @property
    def welded_duplicates(self) -> int:
        """How many of the file's vertices were merged into another one at the same position."""
        if self.input_vertex_index is None:
            return 0
        return int((self.input_vertex_index >= 0).sum()) - self.n_vertices

    def weld_note(self) -> str | None:
        """One line saying that duplicate (or unused) vertices of the file were merged (dropped),
        for the CLI and viewer to print once after loading; None when the numbering is the file's.

        Example
        -------
        >>> Mesh(np.eye(3), np.array([[0, 1, 2]]), input_vertex_index=np.array([0, 1, 2, 0])).weld_note()
        "welded 1 duplicate vertex: the file's 4 vertices are 3 here; selections still number the file's vertices"
        """
        n_in = self.n_file_vertices
        if self.input_vertex_index is None or (n_in == self.n_vertices and np.array_equal(
                self.input_vertex_index, np.arange(n_in))):
            return None
        parts = []
        d = self.welded_duplicates
        if d:
            parts.append(f"welded {d} duplicate vert{'ex' if d == 1 else 'ices'}")
        unused = int((self.input_vertex_index < 0).sum())
        if unused:
            parts.append(f"dropped {unused} vert{'ex' if unused == 1 else 'ices'} used by no face")
        if not parts:
            parts.append("renumbered the vertices")
        return (f"{' and '.join(parts)}: the file's {n_in} vertices are {self.n_vertices} here; "
                f"selections still number the file's vertices")

    def copy(self) -> "Mesh":
        """A deep copy."""
        return Mesh(self.vertices.copy(), self.faces.copy(),
                    None if self.corner_uvs is None else self.corner_uvs.copy(),
                    {k: v.copy() for k, v in self.vertex_attributes.items()}, self.source_path,
                    None if self.input_vertex_index is None else self.input_vertex_index.copy(),
                    self.texture_path)

    def with_vertices(self, vertices: ArrayLike) -> "Mesh":
        """The same mesh (faces, UVs, attributes shared by copy) with new vertex positions."""
        m = self.copy()
        V = as_vertices(vertices, "vertices")
        if V.shape != self.vertices.shape:
            raise MeshError(f"new vertices must have shape {self.vertices.shape}, got {V.shape}")
        m.vertices = V
        return m
