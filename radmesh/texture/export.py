"""Textured OBJ + MTL + PNG export and PNG texture loading."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from radmesh.atomic import atomic_write_bytes, atomic_write_text
from radmesh.errors import MeshError


def load_texture(path: str | Path) -> np.ndarray:
    """Read an image as ``(H,W,3|4) uint8`` (row 0 = top). Raises ``MeshError`` if unreadable."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im = im.convert("RGBA" if im.mode in ("RGBA", "LA", "P") and "A" in im.getbands() else "RGB")
            return np.asarray(im, dtype=np.uint8).copy()
    except (OSError, ValueError) as e:
        raise MeshError(f"cannot read texture image {path}: {e}") from None


def export_textured_obj(path: str | Path, V: np.ndarray, F: np.ndarray, corner_uvs: np.ndarray,
                        texture: np.ndarray, *, texture_name: str | None = None) -> tuple[Path, Path, Path]:
    """Write ``path`` (OBJ with ``vt`` corner UVs), ``path.mtl`` and a PNG next to it; the MTL
    names the PNG by a relative path, so the three files can be moved together.

    Args:
        path: the ``.obj`` to write.
        V: ``(V,3)``; F: ``(F,3)``; corner_uvs: ``(F,3,2)`` (written with 17 significant digits,
            so they reload bit-identical).
        texture: ``(H,W,3|4) uint8`` (row 0 = top).
        texture_name: the PNG's file name (default ``<stem>.png``).

    Returns:
        ``(obj_path, mtl_path, png_path)``.

    Example:
        >>> export_textured_obj("out/edited.obj", V, F, uv, tex)   # doctest: +SKIP
    """
    from PIL import Image

    from radmesh.mesh import save_mesh

    path = Path(path)
    if path.suffix.lower() != ".obj":
        raise MeshError(f"a textured export is an OBJ (+MTL+PNG); got {path.name}")
    tex = np.asarray(texture)
    if tex.ndim != 3 or tex.shape[2] not in (3, 4) or tex.dtype != np.uint8:
        raise MeshError(f"texture must be an (H,W,3|4) uint8 image, got {tex.shape} {tex.dtype}")
    path.parent.mkdir(parents=True, exist_ok=True)
    png = path.parent / (texture_name or f"{path.stem}.png")
    buf = io.BytesIO()
    Image.fromarray(tex).save(buf, format="PNG")
    atomic_write_bytes(png, buf.getvalue())
    save_mesh(path, V, F, corner_uvs=corner_uvs, texture_path=png)
    mtl = path.parent / f"{path.stem}.mtl"
    atomic_write_text(mtl, f"# written by radmesh\nnewmtl material0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\n"
                           f"illum 1\nmap_Kd {png.name}\n")
    return path, mtl, png
