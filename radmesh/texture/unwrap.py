"""Unwrap the faces an edit made (or moved) into a free region of the existing texture atlas."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radmesh.errors import MeshError
from radmesh.texture.free_region import largest_free_rect
from radmesh.texture.raster import rasterize_uv, uv_occupancy

NEUTRAL_RGB = (128, 128, 128)


@dataclass
class UnwrapReport:
    """What :func:`unwrap_new_faces` did: the atlas rectangle used (texels: top row, left column,
    height, width), the scale from xatlas texels to atlas texels, the number of xatlas charts and
    of re-unwrapped faces, and the fill mode."""

    rect: tuple[int, int, int, int]
    scale: float
    charts: int
    faces: int
    fill: str


def _xatlas(V: np.ndarray, F: np.ndarray, padding: int, resolution: int):
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.uint32))
    co = xatlas.ChartOptions()
    po = xatlas.PackOptions()
    po.padding = int(padding)
    po.bilinear = True
    po.resolution = int(resolution)
    atlas.generate(co, po)
    if atlas.atlas_count != 1:
        po.resolution = 0
        atlas = xatlas.Atlas()
        atlas.add_mesh(np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.uint32))
        atlas.generate(co, po)
    vmap, idx, uvs = atlas[0]
    return (np.asarray(vmap, np.int64), np.asarray(idx, np.int64).reshape(-1, 3),
            np.asarray(uvs, np.float64), float(atlas.width), float(atlas.height), int(atlas.chart_count))


def unwrap_new_faces(V: np.ndarray, F: np.ndarray, corner_uvs: np.ndarray | None, new_face_mask: np.ndarray,
                     texture: np.ndarray | None, *, fill: str = "nearest", padding: int = 2,
                     min_texels: int = 16, texture_size: int = 1024,
                     return_report: bool = False) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, UnwrapReport]:
    """Give the faces in ``new_face_mask`` fresh UVs in a free region of the atlas.

    The kept faces (``~new_face_mask``) keep their corner UVs bit for bit, and the texels they
    touch (plus a ``padding`` guard band) are never written. The new faces are parameterized with
    xatlas, packed by xatlas into one box, and that box is scaled into the largest free rectangle
    of the atlas (never overlapping the kept charts). The new texels are filled with the colour of
    the nearest kept surface point in 3D (``fill="nearest"``; neutral grey when nothing is kept) or
    neutral grey (``fill="neutral"``), bled ``padding`` texels past the chart borders.

    Args:
        V: ``(V,3) float`` vertices; F: ``(F,3) int`` faces.
        corner_uvs: ``(F,3,2)`` UVs of the current faces (rows of new faces are ignored), or
            None (every face is new).
        new_face_mask: ``(F,) bool``, True for faces to re-unwrap (remesh-made or edited).
        texture: ``(H,W,3|4) uint8`` atlas image (row 0 = top = ``v`` 1), or None (a neutral
            ``texture_size``² image is made).
        fill: ``"nearest"`` or ``"neutral"``.
        padding: guard band in texels between kept and new charts (and xatlas chart padding).
        min_texels: refuse (``MeshError``) when the free box would be smaller than this.
        return_report: also return an :class:`UnwrapReport`.

    Returns:
        ``(corner_uvs (F,3,2) float64, texture (H,W,C) uint8)``, plus the report if asked.

    Raises:
        MeshError: bad shapes, or the atlas has no free region big enough.

    Example:
        >>> uv2, tex2 = unwrap_new_faces(V, F, uv, face_origin < 0, tex)   # doctest: +SKIP
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    m = np.asarray(new_face_mask, bool)
    if m.shape != (len(F),):
        raise MeshError(f"new_face_mask must have shape ({len(F)},), got {m.shape}")
    if fill not in ("nearest", "neutral"):
        raise MeshError(f"fill must be 'nearest' or 'neutral', got {fill!r}")
    if corner_uvs is None:
        uv = np.zeros((len(F), 3, 2))
        m = np.ones(len(F), bool)
    else:
        uv = np.array(corner_uvs, dtype=np.float64, copy=True)
        if uv.shape != (len(F), 3, 2):
            raise MeshError(f"corner_uvs must have shape ({len(F)},3,2), got {uv.shape}")
    if texture is None:
        tex = np.empty((texture_size, texture_size, 3), np.uint8)
        tex[:] = NEUTRAL_RGB
    else:
        tex = np.array(texture, copy=True)
        if tex.ndim == 2:
            tex = np.repeat(tex[:, :, None], 3, axis=2)
        if tex.ndim != 3 or tex.shape[2] not in (3, 4) or tex.dtype != np.uint8:
            raise MeshError(f"texture must be an (H,W,3|4) uint8 image, got {tex.shape} {tex.dtype}")
    H, W = tex.shape[:2]
    if not m.any():
        out = (uv, tex)
        return (*out, UnwrapReport((0, 0, 0, 0), 0.0, 0, 0, fill)) if return_report else out

    kept = ~m
    occ = uv_occupancy(uv[kept], H, W, dilate=padding) if kept.any() else np.zeros((H, W), bool)
    # a 1-texel frame keeps new UVs strictly inside [0,1]
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True

    Fn = F[m]
    used, Fl = np.unique(Fn, return_inverse=True)
    Fl = Fl.reshape(-1, 3)
    Vl = V[used]
    r0, c0, h, w, s = largest_free_rect(occ, (1.0, 1.0))
    if s < min_texels:
        raise MeshError(f"the texture atlas ({W}x{H}) has no free region of at least {min_texels}x{min_texels} "
                        f"texels left (largest square: {int(s)}); use a larger texture image or a fresh atlas "
                        f"(unwrap every face with new_face_mask = all True)")
    vmap, idx, cuv, aw, ah, charts = _xatlas(Vl, Fl, padding, max(64, int(min(h, w))))
    if not np.array_equal(vmap[idx], Fl):
        raise MeshError("xatlas changed the face order or connectivity of the new faces; cannot map its UVs back")
    r0, c0, h, w, s = largest_free_rect(occ, (aw, ah))
    if s * min(aw, ah) < min_texels:
        raise MeshError(f"the texture atlas ({W}x{H}) is too full for the new faces (free box of "
                        f"{s * aw:.0f}x{s * ah:.0f} texels); use a larger texture image")
    # xatlas box (aw x ah texels, uv in [0,1]) -> the free rectangle, centred
    x0 = c0 + 0.5 * (w - s * aw)
    y0 = r0 + 0.5 * (h - s * ah)
    px = x0 + cuv[:, 0] * aw * s
    py = y0 + cuv[:, 1] * ah * s
    new_uv = np.stack([px / W, 1.0 - py / H], axis=1)[idx]          # (Fn,3,2)
    uv[m] = new_uv

    _fill(tex, V, F, uv, m, kept, fill, padding, (r0, c0, h, w))
    out = (uv, tex)
    rep = UnwrapReport((r0, c0, h, w), float(s), charts, int(m.sum()), fill)
    return (*out, rep) if return_report else out


def _fill(tex: np.ndarray, V: np.ndarray, F: np.ndarray, uv: np.ndarray, m: np.ndarray, kept: np.ndarray,
          fill: str, padding: int, rect: tuple[int, int, int, int]) -> None:
    """Write the texels of the new charts (inside ``rect`` only), in place."""
    from scipy.ndimage import distance_transform_edt

    H, W = tex.shape[:2]
    r0, c0, h, w = rect
    new_idx = np.flatnonzero(m)
    ids, bary = rasterize_uv(uv[new_idx], H, W)
    sub_ids = ids[r0:r0 + h, c0:c0 + w]
    sub_b = bary[r0:r0 + h, c0:c0 + w]
    cov = sub_ids >= 0
    if not cov.any():
        return
    # bleed: every free texel within `padding` of a chart takes its nearest chart texel
    dist, (ri, ci) = distance_transform_edt(~cov, return_indices=True)
    band = dist <= max(1, padding)
    src_r, src_c = ri[band], ci[band]
    f_loc = sub_ids[src_r, src_c]
    b = sub_b[src_r, src_c]
    faces = F[new_idx[f_loc]]
    P = np.einsum("nk,nkd->nd", b, V[faces])
    C = tex.shape[2]
    if fill == "nearest" and kept.any():
        from scipy.spatial import cKDTree

        Fk = F[kept]
        pts = np.concatenate([V[Fk].mean(axis=1), V[Fk].reshape(-1, 3)])
        puv = np.concatenate([uv[kept].mean(axis=1), uv[kept].reshape(-1, 2)])
        _, j = cKDTree(pts).query(P)
        tc = np.clip((puv[j, 0] * W).astype(np.int64), 0, W - 1)
        tr = np.clip(((1.0 - puv[j, 1]) * H).astype(np.int64), 0, H - 1)
        colours = tex[tr, tc]
    else:
        colours = np.empty((len(P), C), np.uint8)
        colours[:, :3] = NEUTRAL_RGB
        if C == 4:
            colours[:, 3] = 255
    band_r, band_c = np.nonzero(band)
    tex[r0 + band_r, c0 + band_c] = colours
