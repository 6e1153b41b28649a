"""Write a mesh to OBJ, PLY, OFF or STL (chosen by suffix), atomically."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from radmesh.atomic import atomic_write_bytes
from radmesh.errors import MeshError
from radmesh.mesh._arrays import as_faces, as_vertices
from radmesh.mesh.mesh import Mesh

if TYPE_CHECKING:
    import os

    from numpy.typing import ArrayLike


def _fmt_rows(prefix: str, A: np.ndarray, fmt: str) -> str:
    if len(A) == 0:
        return ""
    row = prefix + " " + " ".join([fmt] * A.shape[1]) + "\n"
    return (row * len(A)) % tuple(A.reshape(-1).tolist())


def _obj_bytes(V, F, corner_uvs, mtl_name: str | None) -> bytes:
    parts = ["# written by radmesh\n"]
    if mtl_name:
        parts.append(f"mtllib {mtl_name}\nusemtl material0\n")
    parts.append(_fmt_rows("v", V, "%.17g"))
    if corner_uvs is not None:
        uv_flat = corner_uvs.reshape(-1, 2)
        uniq, inv = np.unique(uv_flat, axis=0, return_inverse=True)
        parts.append(_fmt_rows("vt", uniq, "%.17g"))
        vt = inv.reshape(-1, 3) + 1
        fv = F + 1
        inter = np.stack([fv, vt], axis=2).reshape(len(F), 6)
        row = "f %d/%d %d/%d %d/%d\n"
        parts.append((row * len(F)) % tuple(inter.reshape(-1).tolist()))
    else:
        parts.append(_fmt_rows("f", F + 1, "%d"))
    return "".join(parts).encode()


_PLY_TYPES = {np.dtype(np.float64): "double", np.dtype(np.float32): "float",
              np.dtype(np.int32): "int", np.dtype(np.int64): "int", np.dtype(np.uint8): "uchar",
              np.dtype(np.int8): "char", np.dtype(np.int16): "short", np.dtype(np.uint16): "ushort",
              np.dtype(np.uint32): "uint", np.dtype(bool): "uchar"}
_PLY_NP = {"double": "<f8", "float": "<f4", "int": "<i4", "uchar": "u1", "char": "i1",
           "short": "<i2", "ushort": "<u2", "uint": "<u4"}


def _ply_bytes(V, F, attrs: dict[str, np.ndarray]) -> bytes:
    cols: list[tuple[str, str, np.ndarray]] = [("x", "double", V[:, 0]), ("y", "double", V[:, 1]),
                                               ("z", "double", V[:, 2])]
    for name, a in attrs.items():
        a = np.asarray(a)
        if a.dtype not in _PLY_TYPES:
            raise MeshError(f"vertex attribute {name!r} has dtype {a.dtype}, which PLY cannot store")
        t = _PLY_TYPES[a.dtype]
        if a.ndim == 1:
            cols.append((name, t, a))
        elif a.ndim == 2:
            cols.extend((f"{name}_{j}", t, a[:, j]) for j in range(a.shape[1]))
        else:
            raise MeshError(f"vertex attribute {name!r} must be (V,) or (V,k), got {a.shape}")
    names = [c[0] for c in cols]
    if len(set(names)) != len(names):
        raise MeshError(f"duplicate PLY vertex property names: {names}")
    header = ["ply", "format binary_little_endian 1.0", "comment written by radmesh",
              f"element vertex {len(V)}"]
    header += [f"property {t} {n}" for n, t, _ in cols]
    header += [f"element face {len(F)}", "property list uchar int vertex_indices", "end_header"]
    vdt = np.dtype([(n, _PLY_NP[t]) for n, t, _ in cols])
    vrec = np.empty(len(V), dtype=vdt)
    for n, _, a in cols:
        vrec[n] = a
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    frec = np.empty(len(F), dtype=fdt)
    frec["n"] = 3
    frec["i"] = F
    return ("\n".join(header) + "\n").encode() + vrec.tobytes() + frec.tobytes()


def save_mesh(path: str | os.PathLike[str], mesh_or_V: Mesh | ArrayLike, F: ArrayLike | None = None, *,
              corner_uvs: np.ndarray | None = None, vertex_attributes: dict[str, np.ndarray] | None = None,
              texture_path: str | os.PathLike[str] | None = None) -> Path:
    """Write a triangle mesh, choosing the format by suffix. Writes are atomic (temporary file +
    rename). OBJ keeps corner UVs (and a ``map_Kd`` material if a texture is given); PLY (binary)
    keeps per-vertex attributes as vertex properties (a (V,k) attribute ``a`` becomes ``a_0..``;
    bool becomes uchar); OFF and STL keep geometry only.

    Parameters
    ----------
    path : str or Path with suffix .obj, .ply, .off or .stl
    mesh_or_V : Mesh, or (V,3) vertices (numpy or tensor) together with ``F``
    F : (F,3) faces, when ``mesh_or_V`` is an array
    corner_uvs, vertex_attributes, texture_path : override / supply the Mesh's fields

    Returns
    -------
    The path written.

    Example
    -------
    >>> save_mesh("out.ply", V, F, vertex_attributes={"selection": sel})   # doctest: +SKIP
    """
    path = Path(path)
    if isinstance(mesh_or_V, Mesh):
        m = mesh_or_V
        V, Fa = m.vertices, m.faces
        corner_uvs = m.corner_uvs if corner_uvs is None else corner_uvs
        vertex_attributes = m.vertex_attributes if vertex_attributes is None else vertex_attributes
        texture_path = m.texture_path if texture_path is None else texture_path
    else:
        if F is None:
            raise MeshError("save_mesh(path, V, F): faces F are required when passing vertices")
        V = as_vertices(mesh_or_V)
        Fa = as_faces(F, len(V))
    vertex_attributes = dict(vertex_attributes or {})
    for k, a in vertex_attributes.items():
        a = np.asarray(a.detach().cpu().numpy() if hasattr(a, "detach") else a)
        if a.ndim == 0 or a.shape[0] != len(V):
            raise MeshError(f"vertex attribute {k!r} needs {len(V)} rows, got shape {a.shape}")
        vertex_attributes[k] = a
    if corner_uvs is not None:
        corner_uvs = np.asarray(corner_uvs, dtype=np.float64)
        if corner_uvs.shape != (len(Fa), 3, 2):
            raise MeshError(f"corner_uvs must have shape ({len(Fa)},3,2), got {corner_uvs.shape}")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        mtl_name = None
        if texture_path is not None:
            mtl_name = path.stem + ".mtl"
            tex = Path(texture_path)
            atomic_write_bytes(path.parent / mtl_name,
                                f"newmtl material0\nKd 1 1 1\nmap_Kd {tex.resolve()}\n".encode())
        atomic_write_bytes(path, _obj_bytes(V, Fa, corner_uvs, mtl_name))
    elif suffix == ".ply":
        atomic_write_bytes(path, _ply_bytes(V, Fa, vertex_attributes))
    elif suffix in (".off", ".stl"):
        import trimesh
        tm = trimesh.Trimesh(V, Fa, process=False)
        atomic_write_bytes(path, tm.export(file_type=suffix[1:]) if suffix == ".stl"
                            else tm.export(file_type="off").encode())
    else:
        raise MeshError(f"unsupported mesh format {path.suffix!r} for {path}; use .obj, .ply, "
                        f".off or .stl")
    return path
