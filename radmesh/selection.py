"""Vertex selections: loading, saving, growing, eroding, and their border.

A selection is a bool ``(V,)`` mask; True means deformable and remeshable.

In memory every mask goes through :func:`selection_mask`, the one validity check.

Files
-----
Files number the vertices as the user's mesh file does; :func:`load_selection` and
:func:`save_selection` map that numbering through the loaded mesh's weld map
(``Mesh.input_vertex_index``), so a mesh whose file repeats vertices gets the intended selection.

- ``.npy`` bool mask with one entry per file vertex (0/1 integer or float masks too; a mask with
  one entry per welded vertex is accepted as well);
- ``.npy`` integer array of file vertex indices (any other length, or values beyond 0/1);
- any other suffix: a text file of vertex indices separated by whitespace, commas or newlines,
  with ``#`` comments.

Example
-------
>>> import numpy as np
>>> F = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
>>> m = np.zeros(5, bool); m[0] = True
>>> int(grow_selection(F, m, 1).sum()), int(erode_selection(F, m, 1).sum())
(5, 0)
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from radmesh.errors import SelectionError
from radmesh.mesh._arrays import as_faces
from radmesh.mesh.edges import edges

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["load_selection", "save_selection", "selection_mask", "grow_selection",
           "erode_selection", "boundary_vertices"]


# --------------------------------------------------------------------------------------------
# Private mesh-graph helpers (also used by radmesh.preprocess)
# --------------------------------------------------------------------------------------------

def _faces_array(F: Any) -> np.ndarray:
    return as_faces(F, None, "faces")


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch tensor
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency (n, n) over the unique edges of F."""
    e = edges(F)
    if e.size and (e.min() < 0 or e.max() >= n):
        raise ValueError(f"faces index vertices outside [0, {n})")
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    A = sp.csr_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(n, n))
    A.sum_duplicates()
    A.data[:] = 1.0
    return A


def _uniform_smooth(A: sp.csr_matrix, x: np.ndarray, lam: float, iters: int) -> np.ndarray:
    """``iters`` rounds of x ← x + lam·L_u x with the uniform Laplacian L_u = D⁻¹A − I
    (pytorch3d convention: a vertex without neighbours has neighbour mean 0)."""
    deg = np.asarray(A.sum(axis=1)).ravel()
    inv = np.divide(1.0, deg, out=np.zeros_like(deg), where=deg > 0)
    W = sp.diags(inv) @ A
    x = np.array(x, dtype=np.float64, copy=True)
    for _ in range(int(iters)):
        x = x + lam * (W @ x - x)
    return x


def selection_mask(selection: Any, n: int | None = None, *, name: str = "selection",
                   require_nonempty: bool = False) -> np.ndarray:
    """The one check of an in-memory selection: a ``(V,)`` bool (or 0/1) mask, as a new array.

    Every function that takes a mask (the run, the deformer, preprocessing, the morphology here)
    goes through this, so they accept the same inputs and say the same thing about bad ones.

    Parameters
    ----------
    selection : (V,) bool or 0/1 array-like or tensor, or None (every vertex selected).
    n : int or None
        The vertex count V the mask must match (None: any length; then None is refused).
    name : str
        What the error messages call the mask.
    require_nonempty : bool
        Refuse a mask that selects nothing.

    Returns
    -------
    (V,) bool numpy array (never the input object).

    Raises
    ------
    SelectionError
        Not 1-D, values other than 0/1, a length other than ``n``, or (``require_nonempty``) empty.

    Example
    -------
    >>> selection_mask(np.array([0, 1, 1]), 3).tolist()
    [False, True, True]
    >>> selection_mask(None, 2).tolist()
    [True, True]
    """
    if selection is None:
        if n is None:
            raise SelectionError(f"{name} is None but no vertex count was given")
        return np.ones(int(n), dtype=bool)
    m = _to_numpy(selection)
    if m.ndim != 1:
        raise SelectionError(f"{name} must be a 1-D (V,) mask, got shape {m.shape}")
    if m.dtype != np.bool_:
        if m.size and not np.all((m == 0) | (m == 1)):
            raise SelectionError(f"{name} must be a bool mask (or 0/1 values), got dtype {m.dtype} "
                                 f"with other values")
        m = m.astype(bool)
    else:
        m = m.copy()
    if n is not None and m.shape[0] != int(n):
        raise SelectionError(f"{name} has {m.shape[0]} entries but the mesh has {int(n)} vertices; "
                             f"expected a bool mask of shape ({int(n)},)")
    if require_nonempty and not m.any():
        raise SelectionError(f"the {name} is empty: select at least one region to deform, or pass "
                             f"no selection for a global deformation")
    return m


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------

_TOKEN_SPLIT = re.compile(r"[\s,;]+")


@dataclass(frozen=True)
class _Numbering:
    """How a selection file numbers vertices: the file's vertices (``n_file`` of them, each mapped
    to a welded vertex by ``to_welded``, −1 for a dropped one) against the mesh's ``n`` vertices."""

    n: int
    n_file: int
    to_welded: np.ndarray | None  # None: the file's numbering is the mesh's

    @classmethod
    def of(cls, mesh: Any) -> "_Numbering":
        if isinstance(mesh, (int, np.integer)):
            n = int(mesh)
            if n < 1:
                raise SelectionError(f"n_vertices must be >= 1, got {mesh}")
            return cls(n, n, None)
        n = int(mesh.n_vertices)
        idx = getattr(mesh, "input_vertex_index", None)
        if idx is None or (len(idx) == n and np.array_equal(idx, np.arange(n))):
            return cls(n, n, None)
        return cls(n, int(len(idx)), np.asarray(idx, dtype=np.int64))

    def counts(self) -> str:
        if self.to_welded is None:
            return f"{self.n} vertices"
        return f"{self.n_file} vertices in the file ({self.n} after welding duplicates)"

    def from_indices(self, idx: np.ndarray, source: str) -> np.ndarray:
        idx = np.asarray(idx).ravel()
        bad = idx[(idx < 0) | (idx >= self.n_file)]
        if bad.size:
            shown = ", ".join(str(int(b)) for b in np.unique(bad)[:8])
            raise SelectionError(f"{source}: {bad.size} vertex index(es) out of range "
                                 f"[0, {self.n_file - 1}] (e.g. {shown}); the selection must index "
                                 f"the mesh it was made for")
        idx = idx.astype(np.int64)
        if self.to_welded is not None:
            w = self.to_welded[idx]
            if (w < 0).any():
                shown = ", ".join(str(int(b)) for b in np.unique(idx[w < 0])[:8])
                raise SelectionError(f"{source}: vertex {shown} of the mesh file is used by no face "
                                     f"(the loader drops such vertices); select vertices of the surface")
            idx = w
        mask = np.zeros(self.n, dtype=bool)
        mask[idx] = True
        return mask

    def from_mask(self, m: np.ndarray, source: str, what: str) -> np.ndarray:
        if m.shape[0] == self.n_file:
            if self.to_welded is None:
                return m.copy()
            out = np.zeros(self.n, dtype=bool)
            hit = m & (self.to_welded >= 0)
            out[self.to_welded[hit]] = True  # a welded vertex is selected if any copy is
            return out
        if m.shape[0] == self.n:  # the welded numbering (older RADmesh selections)
            return m.copy()
        raise SelectionError(f"{source}: {what} has {m.shape[0]} entries but the mesh has "
                             f"{self.counts()}")

    def to_file(self, mask: np.ndarray) -> np.ndarray:
        if self.to_welded is None:
            return mask
        ok = self.to_welded >= 0
        out = np.zeros(self.n_file, dtype=bool)
        out[ok] = mask[self.to_welded[ok]]
        return out


def _read_index_text(path: Path) -> np.ndarray:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise SelectionError(f"selection file {str(path)!r} is neither a .npy array nor a text file of "
                             f"vertex indices") from None
    idx: list[int] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        for tok in _TOKEN_SPLIT.split(body):
            if not tok:
                continue
            try:
                idx.append(int(tok))
            except ValueError:
                raise SelectionError(f"selection file {str(path)!r}, line {lineno}: {tok!r} is not an "
                                     f"integer vertex index (expected indices separated by spaces, "
                                     f"commas or newlines; '#' starts a comment)") from None
    return np.asarray(idx, dtype=np.int64)


def _array_to_mask(arr: np.ndarray, num: _Numbering, source: str) -> np.ndarray:
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise SelectionError(f"{source}: expected a 1-D mask or index array, got shape {arr.shape}")
    if arr.dtype == np.bool_:
        return num.from_mask(arr, source, "bool mask")
    if np.issubdtype(arr.dtype, np.integer):
        if arr.shape[0] in (num.n_file, num.n) and arr.size and np.all((arr == 0) | (arr == 1)):
            return num.from_mask(arr.astype(bool), source, "0/1 mask")
        return num.from_indices(arr, source)
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all((arr == 0) | (arr == 1)):
            raise SelectionError(f"{source}: a float array must be a 0/1 mask; save vertex indices "
                                 f"with an integer dtype instead")
        return num.from_mask(arr.astype(bool), source, "0/1 mask")
    raise SelectionError(f"{source}: unsupported dtype {arr.dtype}; use a bool mask or int indices")


def load_selection(path: str | os.PathLike[str], mesh: Any, *,
                   require_nonempty: bool = True) -> np.ndarray:
    """Read a vertex selection file for ``mesh`` (the one reader, for the CLI and the viewer).

    Selections number the vertices as the user's mesh file does. :func:`radmesh.mesh.load_mesh`
    welds duplicate vertices (and drops unused ones); its ``Mesh.input_vertex_index`` maps the
    file's numbering to the welded one, and this reader goes through it:

    - indices (a text file or an integer ``.npy``) are file vertex numbers, in
      ``[0, mesh.n_file_vertices)``; an index of a vertex used by no face is refused;
    - a mask with one entry per file vertex selects a welded vertex when any of its copies is
      selected (entries of dropped vertices are ignored);
    - a mask with one entry per welded vertex (``mesh.n_vertices``, as older RADmesh versions
      saved) is taken as it is. When both lengths are equal they are the same numbering.

    Parameters
    ----------
    path : str or PathLike
        A ``.npy`` file (bool mask, 0/1 int/float mask, or an integer index array) or a text file
        of vertex indices (whitespace/comma/newline separated, ``#`` comments). An integer array
        of mask length holding only 0s and 1s is read as a mask.
    mesh : radmesh.mesh.Mesh or int
        The loaded mesh (with its weld map), or a vertex count V when the file's numbering is the
        mesh's own.
    require_nonempty : bool
        Raise SelectionError when nothing is selected.

    Returns
    -------
    (V,) bool mask over ``mesh.vertices``.

    Raises
    ------
    SelectionError
        Unreadable files, wrong lengths, out-of-range, dropped or non-integer indices and (with
        ``require_nonempty``) empty selections.

    Example
    -------
    >>> mask = load_selection("cap.txt", load_mesh("cow.obj"))  # doctest: +SKIP
    """
    p = Path(path)
    if not p.is_file():
        raise SelectionError(f"selection file {str(p)!r} does not exist (or is not a file)")
    num = _Numbering.of(mesh)
    source = f"selection file {str(p)!r}"
    try:
        with open(p, "rb") as fh:
            magic = fh.read(6)
    except OSError as e:
        raise SelectionError(f"cannot read {source}: {e.strerror or e}") from None
    if magic == b"\x93NUMPY":
        try:
            arr = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise SelectionError(f"cannot read {source} as a numpy array: {e}") from None
        mask = _array_to_mask(arr, num, source)
    elif p.suffix.lower() in (".npy", ".npz"):
        raise SelectionError(f"{source} has a numpy suffix but is not a .npy array (save it with "
                             f"numpy.save(path, mask))")
    else:
        mask = num.from_indices(_read_index_text(p), source)
    if require_nonempty and not mask.any():
        raise SelectionError(f"{source} selects no vertices; select at least one region to deform, "
                             f"or omit the selection to deform the whole mesh")
    return mask


def save_selection(path: str | os.PathLike[str], mask: Any, mesh: Any = None) -> Path:
    """Write a selection atomically, numbered as the mesh file numbers its vertices, so that
    :func:`load_selection` (and other tools reading the user's file) get it back.

    ``.npy`` holds a bool mask with one entry per file vertex; any other suffix a text file of the
    selected file-vertex indices (one per line, after a ``#`` header).

    Parameters
    ----------
    path : str or PathLike
    mask : (V,) bool over ``mesh.vertices`` (the welded numbering).
    mesh : radmesh.mesh.Mesh, int or None
        The mesh with its weld map; None (or V) writes the mask's own numbering.

    Returns
    -------
    Path of the written file.

    Example
    -------
    >>> save_selection("cap.npy", mask, mesh)  # doctest: +SKIP
    """
    from radmesh.atomic import atomic_write

    num = _Numbering.of(mesh) if mesh is not None else None
    m = selection_mask(mask, None if num is None else num.n)
    m = m if num is None else num.to_file(m)
    p = Path(path)

    def write(fh) -> None:
        if p.suffix.lower() == ".npy":
            np.save(fh, m, allow_pickle=False)
        else:
            idx = np.flatnonzero(m)
            fh.write(f"# RADmesh vertex selection: {idx.size} of {m.size} vertices\n".encode())
            fh.write("".join(f"{i}\n" for i in idx).encode())

    atomic_write(p, write)
    return p


# --------------------------------------------------------------------------------------------
# Morphology
# --------------------------------------------------------------------------------------------

def grow_selection(F: ArrayLike, mask: ArrayLike, rings: int) -> np.ndarray:
    """Dilate a selection by ``rings`` edge rings.

    Parameters
    ----------
    F : (F,3) int faces. mask : (V,) bool. rings : >= 0.

    Returns
    -------
    (V,) bool: every vertex within graph distance ``rings`` of the selection.

    Example
    -------
    >>> grow_selection(F, mask, 2)  # doctest: +SKIP
    """
    m = selection_mask(mask)
    if int(rings) < 0:
        raise ValueError(f"rings must be >= 0, got {rings}")
    A = _adjacency(_faces_array(F), m.shape[0])
    out = m.copy()
    for _ in range(int(rings)):
        out = out | (A @ out.astype(np.float64) > 0)
    return out


def erode_selection(F: ArrayLike, mask: ArrayLike, iters: int, lam: float = 0.5,
                    threshold: float = 0.99) -> np.ndarray:
    """The official selection erosion (docs/method.md, "Preprocessing"): smooth the 0/1 mask σ with ``iters``
    rounds of σ ← σ + lam·L_u σ (uniform Laplacian) and keep σ > ``threshold``.

    With the defaults (2 rounds, λ = 0.5, 0.99) this removes about two rings along a border: the
    border vertices and the next ring. The result is always a subset of ``mask``.

    Parameters
    ----------
    F : (F,3) int faces. mask : (V,) bool. iters : >= 0. lam : in (0, 1]. threshold : in [0, 1).

    Returns
    -------
    (V,) bool eroded mask.

    Example
    -------
    >>> erode_selection(F, mask, 2)  # doctest: +SKIP
    """
    m = selection_mask(mask)
    if int(iters) < 0:
        raise ValueError(f"iters must be >= 0, got {iters}")
    if not 0.0 < lam <= 1.0:
        raise ValueError(f"lam must lie in (0, 1], got {lam}")
    A = _adjacency(_faces_array(F), m.shape[0])
    sigma = _uniform_smooth(A, m.astype(np.float64), float(lam), int(iters))
    return (sigma > threshold) & m


def boundary_vertices(F: ArrayLike, mask: ArrayLike) -> np.ndarray:
    """Selected vertices that share an edge with an unselected vertex (the selection's inner
    border).

    Parameters
    ----------
    F : (F,3) int faces. mask : (V,) bool.

    Returns
    -------
    (K,) int64 sorted vertex indices.

    Example
    -------
    >>> boundary_vertices(F, mask)  # doctest: +SKIP
    """
    m = selection_mask(mask)
    A = _adjacency(_faces_array(F), m.shape[0])
    touches_unselected = A @ (~m).astype(np.float64) > 0
    return np.flatnonzero(m & touches_unselected).astype(np.int64)
