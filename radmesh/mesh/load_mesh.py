"""Read a triangle mesh (OBJ, PLY, OFF, STL) into a validated, welded Mesh."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from radmesh.errors import MeshError
from radmesh.mesh._arrays import format_indices
from radmesh.mesh.check_manifold import check_manifold
from radmesh.mesh.degenerate_faces import degenerate_faces
from radmesh.mesh.mesh import Mesh

SUPPORTED_SUFFIXES = (".obj", ".ply", ".off", ".stl")
_PLY_STANDARD = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha", "s", "t",
                 "u", "v", "texture_u", "texture_v"}


def weld_vertices(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices with exactly equal coordinates, keeping first-occurrence order.

    Returns ``(keep, index)``: ``keep (V',)`` the input rows kept (ascending), and ``index (V,)``
    the welded index of every input vertex. If no duplicates exist, ``index`` is the identity.
    """
    if len(V) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first)
    rank = np.empty(len(first), dtype=np.int64)
    rank[order] = np.arange(len(first))
    return np.sort(first).astype(np.int64), rank[inverse]


def _obj_positions(path: Path) -> np.ndarray | None:
    """The positions of an OBJ's ``v`` lines, in the file's order, or None when a line has fewer
    than three coordinates (the file is then not numbered by this reader)."""
    rows: list[list[float]] = []
    try:
        with open(path, "rb") as fh:
            for line in fh:
                line = line.lstrip()
                if line[:2] not in (b"v ", b"v\t"):
                    continue
                parts = line.split()
                if len(parts) < 4:
                    return None
                rows.append([float(parts[1]), float(parts[2]), float(parts[3])])
    except (OSError, ValueError):
        return None
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def _index_by_position(P: np.ndarray, V: np.ndarray) -> np.ndarray:
    """For every row of ``P (n,3)``, the row of ``V (m,3)`` (unique rows) with exactly the same
    coordinates (−0.0 and 0.0 alike), or −1 where there is none. Returns ``(n,) int64``."""
    def keys(X: np.ndarray) -> list[bytes]:
        X = np.ascontiguousarray(np.asarray(X, dtype=np.float64) + 0.0)  # −0.0 + 0.0 is 0.0
        return X.view(np.dtype((np.void, 24))).ravel().tolist()

    row = {k: i for i, k in enumerate(keys(V))}
    return np.fromiter((row.get(k, -1) for k in keys(P)), dtype=np.int64, count=len(P))


def _texture_from_mtl(path: Path) -> Path | None:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.strip().split(maxsplit=1)
        if len(parts) == 2 and parts[0] == "mtllib":
            mtl = path.parent / parts[1].strip()
            try:
                for ml in mtl.read_text(errors="replace").splitlines():
                    mp = ml.strip().split()
                    if len(mp) >= 2 and mp[0] == "map_Kd":
                        tex = path.parent / mp[-1]
                        return tex if tex.exists() else None
            except OSError:
                return None
    return None


def _ply_attributes(tm) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    raw = getattr(tm, "metadata", {}).get("_ply_raw", {})
    data = raw.get("vertex", {}).get("data") if isinstance(raw, dict) else None
    if data is not None and getattr(data, "dtype", None) is not None and data.dtype.names:
        for name in data.dtype.names:
            if name in _PLY_STANDARD:
                continue
            col = np.asarray(data[name])
            if col.dtype == object or col.shape[0] != len(tm.vertices):
                continue
            out[name] = col.copy()
    # regroup columns written as name_0, name_1, ... back into one (V,k) attribute
    import re
    groups: dict[str, list[tuple[int, str]]] = {}
    for name in list(out):
        mt = re.fullmatch(r"(.+)_(\d+)", name)
        if mt:
            groups.setdefault(mt.group(1), []).append((int(mt.group(2)), name))
    for base, members in groups.items():
        idx = sorted(i for i, _ in members)
        if base not in out and idx == list(range(len(idx))) and len(idx) > 1:
            cols = [out.pop(nm) for _, nm in sorted(members)]
            out[base] = np.stack(cols, axis=1)
    for name, col in getattr(tm, "vertex_attributes", {}).items():
        col = np.asarray(col)
        if col.shape[:1] == (len(tm.vertices),) and name not in out:
            out[name] = col.copy()
    return out


def load_mesh(path: str | os.PathLike[str], *, check: bool = True) -> Mesh:
    """Load a triangle mesh through trimesh, keeping corner UVs and per-vertex attributes.

    Vertices with identical coordinates (duplicates in the file, or OBJ UV seams, which trimesh
    splits) are welded, and vertices used by no face are dropped. ``Mesh.input_vertex_index`` maps
    every vertex as numbered in the file (an OBJ's ``v`` lines, a PLY/OFF vertex list, STL facet
    corners) to its welded index, or −1 for a dropped one; selections are read through it (see
    :func:`radmesh.selection.load_selection`). Polygons are fan-triangulated by trimesh.

    Parameters
    ----------
    path : str or Path
        An ``.obj``, ``.ply``, ``.off`` or ``.stl`` file.
    check : bool
        Reject degenerate faces and non-manifold or inconsistently oriented input.

    Returns
    -------
    Mesh

    Raises
    ------
    MeshError
        If the file is missing, has an unsupported suffix, cannot be parsed, contains no faces,
        has degenerate faces (their indices are listed) or is non-manifold (the edges/vertices
        are listed, in the welded numbering).

    Example
    -------
    >>> m = load_mesh("spot_18k.obj")          # doctest: +SKIP
    >>> m.vertices.shape, m.faces.dtype        # doctest: +SKIP
    ((9021, 3), dtype('int64'))
    """
    import trimesh

    path = Path(path)
    if not path.exists():
        raise MeshError(f"mesh file not found: {path}")
    if path.is_dir():
        raise MeshError(f"{path} is a directory, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshError(f"unsupported mesh format {path.suffix!r} for {path}; use one of "
                        f"{', '.join(SUPPORTED_SUFFIXES)}")
    if os.path.getsize(path) == 0:
        raise MeshError(f"mesh file {path} is empty (0 bytes)")
    try:
        tm = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on malformed files
        raise MeshError(f"could not read {path} as {suffix[1:].upper()}: "
                        f"{type(exc).__name__}: {exc}") from exc
    V_in = np.asarray(getattr(tm, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    F_in = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(V_in) == 0 or len(F_in) == 0:
        raise MeshError(f"{path} contains no triangles ({len(V_in)} vertices, {len(F_in)} faces); "
                        f"point clouds and line sets are not supported")
    if not np.all(np.isfinite(V_in)):
        bad = np.flatnonzero(~np.all(np.isfinite(V_in), axis=1))
        raise MeshError(f"{path} has non-finite (NaN/inf) coordinates at vertices "
                        f"{format_indices(bad)}")

    corner_uvs = None
    uv = getattr(getattr(tm, "visual", None), "uv", None)
    if uv is not None and len(uv) == len(V_in):
        corner_uvs = np.asarray(uv, dtype=np.float64)[F_in]
    attrs = _ply_attributes(tm) if suffix == ".ply" else {}
    visual = getattr(tm, "visual", None)
    if getattr(visual, "kind", None) == "vertex":
        colors = np.asarray(visual.vertex_colors)
        if len(colors) == len(V_in):
            attrs.setdefault("color", colors.copy())

    keep, index = weld_vertices(V_in)
    F = index[F_in]
    # drop unreferenced welded vertices
    used = np.zeros(len(keep), dtype=bool)
    used[F.reshape(-1)] = True
    if not used.all():
        new = np.full(len(keep), -1, dtype=np.int64)
        new[used] = np.arange(int(used.sum()))
        keep = keep[used]
        index = new[index]
        F = index[F_in]
    V = V_in[keep]
    attrs = {k: a[keep] for k, a in attrs.items()}
    if suffix == ".obj":
        # trimesh renumbers OBJ vertices (it splits UV seams and drops unused ones); number them
        # as the file's `v` lines instead, each mapped to the welded vertex at its position
        P = _obj_positions(path)
        if P is not None and not (len(P) == len(V_in) and np.array_equal(P, V_in)):
            by_file = _index_by_position(P, V)
            if np.array_equal(np.unique(by_file[by_file >= 0]), np.arange(len(V))):
                index = by_file

    if check:
        bad = degenerate_faces(V, F)
        if len(bad):
            raise MeshError(f"{path} has {len(bad)} degenerate face(s) (zero area or a repeated "
                            f"vertex after welding): faces {format_indices(bad)}. Remove them "
                            f"(e.g. MeshLab 'Remove Zero Area Faces' / trimesh "
                            f"update_faces(nondegenerate_faces())) and retry")
        try:
            check_manifold(F, len(V))
        except MeshError as exc:
            raise MeshError(f"{path}: {exc} (vertex indices are 0-based, after welding duplicate "
                            f"vertices)") from None
    texture = _texture_from_mtl(path) if suffix == ".obj" else None
    return Mesh(vertices=V, faces=F, corner_uvs=corner_uvs, vertex_attributes=attrs,
                source_path=path, input_vertex_index=index, texture_path=texture)
