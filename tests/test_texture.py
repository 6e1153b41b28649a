"""radmesh.texture: xatlas unwrap of new faces into a free atlas region (UVs in [0,1], no overlap
with kept charts on a 1024² raster checked by an independent rasterizer), kept UVs bit-identical
through a real local run with target guidance, and OBJ+MTL+PNG export that reloads exactly."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from radmesh.errors import MeshError
from radmesh.mesh import load_mesh, save_mesh
from radmesh.texture import (export_textured_obj, largest_free_rect, load_texture, rasterize_uv,
                             unwrap_new_faces, uv_occupancy)

FAST = ["render.resolution=40", "render.views=2", "device=cpu", "remesh.every=3",
        "remesh.init_iterations=2", "optim.lr=0.01", "seed=3"]


def make_textured_sphere(d, subdivisions=3, tex_size=256):
    """An icosphere with an xatlas atlas squeezed into the left 60% of the texture (so the right
    part is free), a generated checker PNG, written as OBJ+MTL+PNG into ``d``."""
    import xatlas
    from PIL import Image

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, np.int64)
    vmap, idx, uvs = xatlas.parametrize(V.astype(np.float32), F.astype(np.uint32))
    assert np.array_equal(np.asarray(vmap)[np.asarray(idx)], F)
    uv = 0.02 + 0.58 * np.asarray(uvs, np.float64)[np.asarray(idx, np.int64)]
    yy, xx = np.mgrid[0:tex_size, 0:tex_size]
    tex = np.zeros((tex_size, tex_size, 3), np.uint8)
    tex[..., 0] = 40 + 200 * (((yy // 16) + (xx // 16)) % 2)
    tex[..., 1] = xx * 255 // tex_size
    tex[..., 2] = yy * 255 // tex_size
    Image.fromarray(tex).save(d / "sphere.png")
    save_mesh(d / "sphere.obj", V, F, corner_uvs=uv, texture_path=d / "sphere.png")
    (d / "sphere.mtl").write_text("newmtl material0\nKd 1 1 1\nmap_Kd sphere.png\n")
    return d / "sphere.obj"


def coverage(corner_uvs, res):
    """Independent reference rasterizer (pixel centres, numpy per triangle): count of triangles
    covering each pixel of a res x res grid (row 0 = v 1)."""
    cnt = np.zeros((res, res), np.int32)
    P = np.empty_like(np.asarray(corner_uvs, np.float64))
    P[..., 0] = corner_uvs[..., 0] * res
    P[..., 1] = (1 - corner_uvs[..., 1]) * res
    for (ax, ay), (bx, by), (cx, cy) in P:
        x0, x1 = int(max(0, np.floor(min(ax, bx, cx)))), int(min(res - 1, np.ceil(max(ax, bx, cx))))
        y0, y1 = int(max(0, np.floor(min(ay, by, cy)))), int(min(res - 1, np.ceil(max(ay, by, cy))))
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1] + 0.5
        d1 = (bx - ax) * (ys - ay) - (by - ay) * (xs - ax)
        d2 = (cx - bx) * (ys - by) - (cy - by) * (xs - bx)
        d3 = (ax - cx) * (ys - cy) - (ay - cy) * (xs - cx)
        inside = ((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))
        cnt[y0:y1 + 1, x0:x1 + 1] += inside
    return cnt


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    d = tmp_path_factory.mktemp("tex")
    return load_mesh(make_textured_sphere(d)), d


def test_raster_and_free_rect_small_cases():
    ids, b = rasterize_uv(np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]]), 4, 4)
    # lower-left triangle: texel centres with x + y' <= 1 (y' from the bottom): 10 of 16
    assert int((ids == 0).sum()) == 10 and ids[0, 3] == -1 and ids[3, 0] == 0
    np.testing.assert_allclose(b[ids == 0].sum(1), 1.0)
    occ = uv_occupancy(np.array([[[0.13, 0.13], [0.15, 0.13], [0.13, 0.15]]]), 10, 10)
    assert occ.sum() == 1 and occ[8, 1]                      # a sliver inside one texel
    occ = np.zeros((8, 8), bool)
    occ[:, :4] = True
    assert largest_free_rect(occ) == (0, 4, 8, 4, 4.0)
    assert largest_free_rect(occ, (1.0, 2.0)) == (0, 4, 8, 4, 4.0)
    assert largest_free_rect(np.ones((3, 3), bool))[4] == 0.0


def test_unwrap_new_faces_in_unit_square_without_overlap(sphere):
    mesh, _ = sphere
    V, F, uv = mesh.vertices, mesh.faces, mesh.corner_uvs
    tex = load_texture(mesh.texture_path)
    new = V[F].mean(1)[:, 1] > 0.5
    assert 50 < new.sum() < len(F) - 50
    uv2, tex2, rep = unwrap_new_faces(V, F, uv, new, tex, return_report=True)
    assert uv2.shape == uv.shape and rep.faces == int(new.sum())
    assert np.array_equal(uv2[~new], uv[~new])               # kept UVs bit-identical
    assert np.all(uv2[new] >= 0) and np.all(uv2[new] <= 1)
    # every new triangle is a proper (non-degenerate) triangle in UV space, same winding per chart
    e1, e2 = uv2[new, 1] - uv2[new, 0], uv2[new, 2] - uv2[new, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert area.min() > 0
    old_cov = coverage(uv2[~new], 1024)
    new_cov = coverage(uv2[new], 1024)
    assert (new_cov > 0).sum() > 5000                         # the new charts really are there
    assert not np.any((old_cov > 0) & (new_cov > 0))          # and never on top of kept charts
    assert new_cov.max() == 1                                 # xatlas charts do not overlap each other
    # texels of kept charts are untouched; the new region got nearest kept colours, not neutral
    occ = uv_occupancy(uv[~new], *tex.shape[:2])
    assert np.array_equal(tex2[occ], tex[occ])
    ids, _ = rasterize_uv(uv2[new], *tex.shape[:2])
    changed = np.any(tex2 != tex, axis=2)
    assert changed[ids >= 0].mean() > 0.5
    # the nearest fill copies texture colours that exist in the kept charts
    kept_cols = {tuple(c) for c in tex[occ].reshape(-1, 3)}
    sample = tex2[ids >= 0][::7]
    assert np.mean([tuple(c) in kept_cols for c in sample]) > 0.95
    # neutral fill
    _, tex3 = unwrap_new_faces(V, F, uv, new, tex, fill="neutral")
    assert np.all(tex3[ids >= 0] == 128)


def test_unwrap_refuses_a_full_atlas_and_bad_shapes(sphere):
    mesh, _ = sphere
    V, F = mesh.vertices, mesh.faces
    full = np.concatenate([np.tile([[[0, 0], [1, 0], [0, 1]]], (len(F) // 2, 1, 1)),
                           np.tile([[[1, 0], [1, 1], [0, 1]]], (len(F) - len(F) // 2, 1, 1))]).astype(float)
    new = np.zeros(len(F), bool)
    new[:10] = True
    full[:10] = 0.0
    with pytest.raises(MeshError, match="no free region"):
        unwrap_new_faces(V, F, full, new, np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(MeshError, match="new_face_mask"):
        unwrap_new_faces(V, F, None, new[:5], None)
    # no UVs at all: everything is unwrapped into a fresh neutral atlas
    uv, tex = unwrap_new_faces(V, F, None, new, None, texture_size=256)
    assert tex.shape == (256, 256, 3) and uv.min() >= 0 and uv.max() <= 1
    assert coverage(uv, 512).max() == 1


def test_export_textured_obj_reloads_same_uvs(sphere, tmp_path):
    mesh, _ = sphere
    V, F = mesh.vertices, mesh.faces
    new = V[F].mean(1)[:, 0] > 0.6
    uv2, tex2 = unwrap_new_faces(V, F, mesh.corner_uvs, new, load_texture(mesh.texture_path))
    obj, mtl, png = export_textured_obj(tmp_path / "out" / "edited.obj", V * 3.0, F, uv2, tex2)
    assert "map_Kd edited.png" in mtl.read_text()
    back = load_mesh(obj)
    assert back.texture_path is not None and back.texture_path.resolve() == png.resolve()
    assert np.array_equal(load_texture(back.texture_path), tex2)
    # same faces (corner by corner, matched through positions) with bit-identical UVs
    assert np.array_equal(back.vertices[back.faces], (V * 3.0)[F])
    assert np.array_equal(back.corner_uvs, uv2)
    with pytest.raises(MeshError, match="OBJ"):
        export_textured_obj(tmp_path / "x.ply", V, F, uv2, tex2)


def test_uvs_outside_edit_bit_identical_after_real_local_run(sphere, tmp_path):
    from radmesh.session import Session

    mesh, d = sphere
    target = trimesh.Trimesh(mesh.vertices * (1 + 0.4 * np.exp(-(np.linalg.norm(mesh.vertices - [0, 1, 0], axis=1)
                                                                  / 0.45) ** 2))[:, None], mesh.faces, process=False)
    target.export(tmp_path / "target.obj")
    sel = mesh.vertices[:, 1] > 0.55
    s = Session(mesh, tmp_path / "session")
    assert s.has_texture
    node = s.new_edit("original", 0, selection=sel, preset="local", guidance="target",
                      target=str(tmp_path / "target.obj"), epochs=7, overrides=FAST)
    w = s.start(node.id, torch_threads=1)
    t0 = time.perf_counter()
    while w.alive:
        w.poll()
        time.sleep(0.05)
        assert time.perf_counter() - t0 < 240
    assert w.error is None, w.error
    g = s.geometry(node.id, -1)
    assert len(g.faces) != len(mesh.faces)                   # the remesher really changed the region
    kept = g.uv_origin >= 0
    # kept faces: not selected, preserved by the remesh, and untouched in position
    assert kept.sum() > 0.5 * len(mesh.faces) and (~kept).sum() > 50
    assert not g.selection[g.faces[kept]].any()
    assert np.array_equal(g.vertices[g.faces[kept]], mesh.vertices[mesh.faces[g.uv_origin[kept]]])
    t = s.textured(node.id, -1)
    assert np.array_equal(t.corner_uvs[kept], mesh.corner_uvs[g.uv_origin[kept]])
    assert np.all((t.corner_uvs[~kept] >= 0) & (t.corner_uvs[~kept] <= 1))
    old, newc = coverage(t.corner_uvs[kept], 1024), coverage(t.corner_uvs[~kept], 1024)
    assert (newc > 0).sum() > 1000 and not np.any((old > 0) & (newc > 0))
    obj, _, _ = s.export_textured(node.id, tmp_path / "export" / "edited.obj")
    back = load_mesh(obj)
    assert np.array_equal(back.corner_uvs, t.corner_uvs)
    assert np.array_equal(back.corner_uvs[kept], mesh.corner_uvs[g.uv_origin[kept]])
    # the session remembers its texture after a reload
    s2 = Session.open(tmp_path / "session")
    assert s2.has_texture and np.array_equal(s2.texture(), load_texture(mesh.texture_path))
