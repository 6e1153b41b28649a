"""Vertex selections: loading, saving, growing, eroding, and their border.

A selection is a bool ``(V,)`` mask; True means deformable and remeshable.

Files
-----
- ``.npy`` bool mask of length V (0/1 integer or float masks of length V are accepted too);
- ``.npy`` integer array of vertex indices (any other length, or values beyond 0/1);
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
import tempfile
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from radmesh.errors import SelectionError

__all__ = ["load_selection", "save_selection", "grow_selection", "erode_selection",
           "boundary_vertices"]


# --------------------------------------------------------------------------------------------
# Private mesh-graph helpers (also used by radmesh.preprocess)
# --------------------------------------------------------------------------------------------

def _faces_array(F) -> np.ndarray:
    F = _to_numpy(F)
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {F.shape}")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"faces must hold integers, got dtype {F.dtype}")
    return F.astype(np.int64, copy=False)


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch tensor without importing torch
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _unique_edges(F: np.ndarray) -> np.ndarray:
    """Undirected edges (E,2) int64 with e[:,0] < e[:,1], sorted, unique."""
    if F.shape[0] == 0:
        return np.zeros((0, 2), np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=0)
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def _adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency (n, n) over the unique edges of F."""
    e = _unique_edges(F)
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


def _check_mask(mask, n: int | None = None, name: str = "selection") -> np.ndarray:
    m = _to_numpy(mask)
    if m.ndim != 1:
        raise SelectionError(f"{name} must be a 1-D (V,) mask, got shape {m.shape}")
    if m.dtype != np.bool_:
        if not np.all((m == 0) | (m == 1)):
            raise SelectionError(f"{name} must be a bool mask (or 0/1 values), got dtype {m.dtype} "
                                 f"with other values")
        m = m.astype(bool)
    if n is not None and m.shape[0] != n:
        raise SelectionError(f"{name} has {m.shape[0]} entries but the mesh has {n} vertices")
    return m


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------

_TOKEN_SPLIT = re.compile(r"[\s,;]+")


def _indices_to_mask(idx: np.ndarray, n_vertices: int, source: str) -> np.ndarray:
    idx = np.asarray(idx).ravel()
    bad = idx[(idx < 0) | (idx >= n_vertices)]
    if bad.size:
        shown = ", ".join(str(int(b)) for b in np.unique(bad)[:8])
        raise SelectionError(f"{source}: {bad.size} vertex index(es) out of range [0, {n_vertices - 1}] "
                             f"(e.g. {shown}); the selection must index the mesh it was made for")
    mask = np.zeros(n_vertices, dtype=bool)
    mask[idx.astype(np.int64)] = True
    return mask


def _read_index_text(path: Path, n_vertices: int) -> np.ndarray:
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
    return _indices_to_mask(np.asarray(idx, dtype=np.int64), n_vertices, f"selection file {str(path)!r}")


def _array_to_mask(arr: np.ndarray, n_vertices: int, source: str) -> np.ndarray:
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise SelectionError(f"{source}: expected a 1-D mask or index array, got shape {arr.shape}")
    if arr.dtype == np.bool_:
        if arr.shape[0] != n_vertices:
            raise SelectionError(f"{source}: bool mask has {arr.shape[0]} entries but the mesh has "
                                 f"{n_vertices} vertices")
        return arr.copy()
    if np.issubdtype(arr.dtype, np.integer):
        if arr.shape[0] == n_vertices and arr.size and np.all((arr == 0) | (arr == 1)):
            return arr.astype(bool)
        return _indices_to_mask(arr, n_vertices, source)
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all((arr == 0) | (arr == 1)):
            raise SelectionError(f"{source}: a float array must be a 0/1 mask; save vertex indices "
                                 f"with an integer dtype instead")
        if arr.shape[0] != n_vertices:
            raise SelectionError(f"{source}: 0/1 mask has {arr.shape[0]} entries but the mesh has "
                                 f"{n_vertices} vertices")
        return arr.astype(bool)
    raise SelectionError(f"{source}: unsupported dtype {arr.dtype}; use a bool mask or int indices")


def load_selection(path: str | os.PathLike[str], n_vertices: int, *,
                   require_nonempty: bool = True) -> np.ndarray:
    """Read a vertex selection for a mesh with ``n_vertices`` vertices.

    Parameters
    ----------
    path : a ``.npy`` file (bool mask of length V, 0/1 int/float mask of length V, or an integer
        index array) or a text file of vertex indices (whitespace/comma/newline separated, ``#``
        comments). An integer array of length V holding only 0s and 1s is read as a mask.
    n_vertices : the mesh's vertex count V.
    require_nonempty : raise SelectionError when nothing is selected.

    Returns
    -------
    (V,) bool mask.

    Raises
    ------
    SelectionError for unreadable files, wrong lengths, out-of-range or non-integer indices and
    (with ``require_nonempty``) empty selections.

    Example
    -------
    >>> mask = load_selection("cap.txt", 642)  # doctest: +SKIP
    """
    p = Path(path)
    if not p.is_file():
        raise SelectionError(f"selection file {str(p)!r} does not exist (or is not a file)")
    if int(n_vertices) < 1:
        raise SelectionError(f"n_vertices must be >= 1, got {n_vertices}")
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
        mask = _array_to_mask(arr, int(n_vertices), source)
    elif p.suffix.lower() in (".npy", ".npz"):
        raise SelectionError(f"{source} has a numpy suffix but is not a .npy array (save it with "
                             f"numpy.save(path, mask))")
    else:
        mask = _read_index_text(p, int(n_vertices))
    if require_nonempty and not mask.any():
        raise SelectionError(f"{source} selects no vertices; select at least one region to deform, "
                             f"or omit the selection to deform the whole mesh")
    return mask


def save_selection(path: str | os.PathLike[str], mask) -> Path:
    """Write a selection atomically: ``.npy`` as a bool mask, anything else as a text file of the
    selected vertex indices (one per line, with a ``#`` header). Returns the path.

    Example
    -------
    >>> save_selection("cap.npy", mask)  # doctest: +SKIP
    """
    m = _check_mask(mask)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=str(p.parent))
    try:
        with os.fdopen(fd, "wb") as fh:
            if p.suffix.lower() == ".npy":
                np.save(fh, m, allow_pickle=False)
            else:
                idx = np.flatnonzero(m)
                header = f"# RADmesh vertex selection: {idx.size} of {m.size} vertices\n"
                fh.write(header.encode())
                fh.write("".join(f"{i}\n" for i in idx).encode())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


# --------------------------------------------------------------------------------------------
# Morphology
# --------------------------------------------------------------------------------------------

def grow_selection(F, mask, rings: int) -> np.ndarray:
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
    m = _check_mask(mask)
    if int(rings) < 0:
        raise ValueError(f"rings must be >= 0, got {rings}")
    A = _adjacency(_faces_array(F), m.shape[0])
    out = m.copy()
    for _ in range(int(rings)):
        out = out | (A @ out.astype(np.float64) > 0)
    return out


def erode_selection(F, mask, iters: int, lam: float = 0.5, threshold: float = 0.99) -> np.ndarray:
    """The official selection erosion (research note §4.2): smooth the 0/1 mask σ with ``iters``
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
    m = _check_mask(mask)
    if int(iters) < 0:
        raise ValueError(f"iters must be >= 0, got {iters}")
    if not 0.0 < lam <= 1.0:
        raise ValueError(f"lam must lie in (0, 1], got {lam}")
    A = _adjacency(_faces_array(F), m.shape[0])
    sigma = _uniform_smooth(A, m.astype(np.float64), float(lam), int(iters))
    return (sigma > threshold) & m


def boundary_vertices(F, mask) -> np.ndarray:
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
    m = _check_mask(mask)
    A = _adjacency(_faces_array(F), m.shape[0])
    touches_unselected = A @ (~m).astype(np.float64) > 0
    return np.flatnonzero(m & touches_unselected).astype(np.int64)
