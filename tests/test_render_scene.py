"""Scene: cameras, lights, silhouettes, orientation, remesh (fresh topology), bad input, resize,
turntable."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from radmesh.errors import RenderError
from radmesh.render import (antialias, default_lights, orbit_cameras, rasterize, render_views,
                            resize_images, sample_cameras, topology_hash, turntable)
from radmesh.render.backend import nvdiffrast_status
from test_render_helpers import clip, sphere, spot


def test_sample_cameras_ranges_extent_and_reproducibility():
    g = torch.Generator().manual_seed(5)
    cams = sample_cameras(400, elevation=(0, 45), fov=(55, 80), generator=g, extent=1.7)
    d = cams.campos.double().norm(dim=1)
    assert d.min() >= 2.2 * 1.7 - 1e-4 and d.max() <= 2.8 * 1.7 + 1e-4
    torch.testing.assert_close(d.float(), cams.distance)
    elev = torch.rad2deg(torch.asin(cams.campos[:, 1].double() / d))
    assert elev.min() >= -1e-3 and elev.max() <= 45 + 1e-3 and elev.max() > 40  # y is up
    az = torch.rad2deg(torch.atan2(cams.campos[:, 2].double(), cams.campos[:, 0].double())) % 360
    torch.testing.assert_close(az, cams.azimuth.double() % 360, atol=1e-3, rtol=0)
    focal = cams.proj[:, 1, 1].double()
    torch.testing.assert_close(focal, 1 / torch.tan(torch.deg2rad(cams.fov.double()) / 2),
                               atol=1e-5, rtol=0)
    assert cams.fov.min() >= 55 and cams.fov.max() <= 80
    torch.testing.assert_close(cams.mvp, cams.proj @ cams.view)
    # the origin projects to the image centre
    c = cams.mvp @ torch.tensor([0.0, 0, 0, 1])
    assert float((c[:, :2] / c[:, 3:]).abs().max()) < 1e-5
    again = sample_cameras(400, elevation=(0, 45), fov=(55, 80),
                           generator=torch.Generator().manual_seed(5), extent=1.7)
    assert torch.equal(again.mvp, cams.mvp)
    assert not torch.equal(sample_cameras(8, generator=g).mvp, sample_cameras(8, generator=g).mvp)


def test_fov_truncation_bug_is_opt_in_and_gives_90_degrees():
    good = sample_cameras(4, fov=(60, 60))
    bug = sample_cameras(4, fov=(60, 60), fov_truncation_bug=True)
    assert float(good.proj[0, 0, 0]) == pytest.approx(1 / math.tan(math.radians(30)), abs=1e-6)
    assert float(bug.proj[0, 0, 0]) == 1.0 and float(bug.proj[0, 1, 1]) == 1.0  # 90° effective
    assert float(bug.proj[0, 2, 2]) == -1.0 and float(bug.proj[0, 2, 3]) == -1.0


def test_bad_camera_ranges_raise():
    with pytest.raises(RenderError, match="elevation"):
        sample_cameras(2, elevation=(50, 10))
    with pytest.raises(RenderError, match="extent"):
        sample_cameras(2, extent=0.0)


def test_default_lights_cosine_jitter_at_camera_distance():
    cams = sample_cameras(4000, generator=torch.Generator().manual_seed(1))
    lights = default_lights(cams, generator=torch.Generator().manual_seed(2))
    assert torch.all(lights.power == 5.0)
    dc = cams.campos.double().norm(dim=1)
    dl = lights.position.double().norm(dim=1)
    torch.testing.assert_close(dl, dc, atol=1e-4, rtol=0)
    cos = (lights.position.double() * cams.campos.double()).sum(1) / (dc * dl)
    assert cos.min() >= -1e-6  # upper hemisphere around the camera direction
    # cosine-weighted hemisphere: E[cos] = 2/3, E[cos^2] = 1/2
    assert abs(float(cos.mean()) - 2 / 3) < 0.015
    assert abs(float((cos ** 2).mean()) - 0.5) < 0.015


def test_sphere_silhouette_area_matches_analytic_projection():
    V, F = sphere(5)  # 20k faces
    R, dist, fov, res = 1.0, 3.2, 60.0, 200
    cams = orbit_cameras([0, 35], [0, 200], dist, fov)
    img, alpha = render_views(V, F, cams, resolution=res, return_alpha=True)
    focal = 1 / math.tan(math.radians(fov / 2))
    r_px = focal * R / math.sqrt(dist ** 2 - R ** 2) * res / 2
    analytic = math.pi * r_px ** 2
    area = alpha.sum(dim=(1, 2, 3)).double()
    assert torch.all((area / analytic - 1).abs() < 0.01), (area, analytic)
    # pixels far from the silhouette are pure background / pure foreground
    assert float(alpha[:, 0, 0, 0].max()) == 0.0 and float(alpha[:, 0, res // 2, res // 2].min()) == 1.0


def _marker_mesh():
    """A big box at the origin and a small box at +x, +y (an asymmetric shape)."""
    a = trimesh.creation.box((0.6, 0.6, 0.6))
    b = trimesh.creation.box((0.3, 0.3, 0.3))
    b.apply_translation((0.75, 0.55, 0.0))
    m = trimesh.util.concatenate([a, b])
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_orientation_not_mirrored_or_flipped():
    V, F = _marker_mesh()
    res = 64
    # camera on +z looking at the origin: +x is right, +y is up
    cams = orbit_cameras([0, 0], [90, 0], 3.0, 60)
    _, alpha = render_views(V, F, cams, resolution=res, return_alpha=True)
    a = alpha[:, 0] > 0.5
    # view 0 (from +z): the marker is in the top-right quadrant
    q = a[0, : res // 2 - 6, res // 2 + 6:]
    assert q.sum() > 20
    assert a[0, res // 2 + 6:, : res // 2 - 6].sum() == 0  # nothing bottom-left
    # view 1 (camera on +x looking toward -x): right is -z, so the marker (z = 0) is centred
    # horizontally but still up: top rows have foreground, and it is symmetric left/right
    top = a[1, : res // 2 - 6]
    assert top.sum() > 20
    cols1 = torch.nonzero(top, as_tuple=True)[1].double()
    assert abs(float(cols1.mean()) - (res - 1) / 2) < 1.5


def test_orientation_of_rasterize_rows_bottom_up():
    pos = torch.tensor([[[-0.5, 0.2, 0.0, 1.0], [0.5, 0.2, 0.0, 1.0], [0.0, 0.9, 0.0, 1.0]]])
    rast, _ = rasterize(pos, np.array([[0, 1, 2]], np.int32), (32, 32))
    rows = torch.nonzero(rast[0, ..., 3] > 0, as_tuple=True)[0]
    assert rows.min() >= 16  # NDC y > 0 lives in the upper half of the bottom-up array


def test_render_after_remesh_uses_fresh_topology():
    V, F = sphere(2)
    cams = orbit_cameras([20, 50], [30, 160], 2.8, 60)
    h_old = topology_hash(F)
    img0 = render_views(V, F, cams, resolution=64, topology_hash=h_old)
    m = trimesh.Trimesh(V, F, process=False)
    V2, F2 = trimesh.remesh.subdivide(m.vertices, m.faces)  # new topology, same surface
    h_new = topology_hash(F2)
    assert h_new.fingerprint != h_old.fingerprint and h_new.num_faces == 4 * len(F)
    img1 = render_views(V2, F2, cams, resolution=64, topology_hash=h_new)
    img2 = render_views(V2, F2, cams, resolution=64)  # built internally
    assert torch.equal(img1, img2)
    assert float((img1 - img0).abs().mean()) < 0.01
    with pytest.raises(RenderError, match="stale topology hash"):
        render_views(V2, F2, cams, resolution=64, topology_hash=h_old)
    pos = clip(V2, cams.mvp)
    rast, _ = rasterize(pos, F2.astype(np.int32), (32, 32))
    with pytest.raises(RenderError, match="rebuild"):
        antialias(torch.ones(2, 32, 32, 1), rast, pos, F2.astype(np.int32), topology_hash=h_old)


def test_topology_hash_adjacency():
    tri = np.array([[0, 1, 2], [2, 1, 3]])
    h = topology_hash(tri)
    # edge 0 of triangle 0 is (1,2), shared with triangle 1 whose far vertex is 3
    assert h.opposite.tolist() == [[3, -1, -1], [-1, -1, 0]]
    V, F = sphere(1)
    assert (topology_hash(F).opposite >= 0).all()  # closed mesh: no boundary edges


def test_bad_input_errors_and_empty_mesh():
    V, F = sphere(1)
    cams = orbit_cameras(10, 20, 3.0, 60)
    bad = V.copy()
    bad[3, 1] = np.nan
    with pytest.raises(RenderError, match="NaN"):
        render_views(bad, F, cams, resolution=16)
    with pytest.raises(RenderError, match="NaN"):
        render_views(torch.tensor(bad, dtype=torch.float32), F, cams, resolution=16)
    with pytest.raises(RenderError, match="out of range"):
        render_views(V, F + len(V), cams, resolution=16)
    with pytest.raises(RenderError, match="integer"):
        render_views(V, F.astype(np.float64), cams, resolution=16)
    with pytest.raises(RenderError, match=r"\(V,3\)"):
        render_views(V[:, :2], F, cams, resolution=16)
    with pytest.raises(RenderError, match="backend"):
        render_views(V, F, cams, resolution=16, backend="opengl")
    empty = render_views(np.zeros((0, 3)), np.zeros((0, 3), np.int64), cams, resolution=16)
    assert empty.shape == (1, 3, 16, 16) and torch.all(empty == 1.0)
    Vt = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    img = render_views(Vt, np.zeros((0, 3), np.int64), cams, resolution=8, background=0.25)
    assert torch.all(img == 0.25)
    img.sum().backward()
    assert torch.all(Vt.grad == 0)


def test_camera_inside_the_mesh_skips_triangles_behind_the_eye():
    V, F = sphere(3)
    cams = orbit_cameras([10, 0], [20, 90], [0.5, 3.0], 70)  # the first camera is inside
    Vt = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    img, alpha = render_views(Vt, F, cams, resolution=32, return_alpha=True)
    assert torch.isfinite(img).all() and torch.isfinite(alpha).all()
    assert float(alpha[0].detach().mean()) > 0.99  # surrounded by the (two-sided) sphere
    img.sum().backward()
    assert torch.isfinite(Vt.grad).all()


@pytest.mark.skipif(nvdiffrast_status()[0], reason="nvdiffrast is installed and usable here")
def test_missing_nvdiffrast_error_says_how_to_install():
    V, F = sphere(1)
    with pytest.raises(RenderError, match=r"pip install git\+https://github.com/NVlabs/nvdiffrast"):
        render_views(V, F, orbit_cameras(10, 20, 3.0, 60), resolution=16, backend="nvdiffrast")


def test_render_views_accepts_numpy_torch_and_int_types():
    V, F = spot()
    cams = sample_cameras(2, generator=torch.Generator().manual_seed(0))
    a = render_views(V, F.astype(np.int64), cams, resolution=48)
    b = render_views(torch.tensor(V, dtype=torch.float64), torch.tensor(F, dtype=torch.int32),
                     cams, resolution=48)
    c = render_views(V.astype(np.float32), F.astype(np.uint32), cams, resolution=48)
    assert torch.equal(a, b) and torch.equal(a, c)
    assert a.shape == (2, 3, 48, 48) and float(a.min()) >= 0 and float(a.max()) <= 1
    fg = a[:, 0] < 0.999
    assert 0.05 < float(fg.double().mean()) < 0.6
    # Lambert with albedo 0.5, power 5: never brighter than 0.5·5/π
    assert float(a[:, 0][a[:, 0] < 0.999].max()) <= 0.5 * 5 / math.pi + 1e-5


def test_resize_images_cubic_antialiased():
    x = torch.linspace(0, 1, 512)
    img = (x[None, None, None, :] * 0.5 + x[None, None, :, None] * 0.25).expand(2, 3, 512, 512)
    img = img.clone().requires_grad_(True)
    out = resize_images(img, 224)
    assert out.shape == (2, 3, 224, 224)
    # a linear ramp stays a linear ramp away from the borders
    xs = (torch.arange(224) + 0.5) / 224 * 512 - 0.5
    ref = (xs[None, :] / 511 * 0.5 + xs[:, None] / 511 * 0.25)
    assert float((out.detach()[0, 0, 4:-4, 4:-4] - ref[4:-4, 4:-4]).abs().max()) < 1e-4
    c = resize_images(torch.full((1, 3, 512, 512), 0.7), (224, 224))
    assert float((c - 0.7).abs().max()) < 1e-6
    # antialiasing: a pixel checkerboard averages out to gray instead of aliasing
    chk = ((torch.arange(512)[:, None] + torch.arange(512)[None, :]) % 2).float()[None, None]
    assert float((resize_images(chk, 224) - 0.5).abs().max()) < 0.08
    assert float((resize_images(chk, 224, antialias=False) - 0.5).abs().max()) > 0.2
    out.sum().backward()
    assert float(img.grad.sum()) == pytest.approx(2 * 3 * 224 * 224, rel=1e-4)


def test_turntable_grid_png_and_colors(tmp_path):
    V, F = spot()
    colors = np.tile([0.7, 0.7, 0.7], (len(V), 1))
    colors[V[:, 1] > 0.3] = [0.95, 0.2, 0.1]  # highlight the top
    path = tmp_path / "tt" / "turntable.png"
    grid = turntable(V, F, path, n=6, resolution=64, colors=colors)
    assert grid.shape == (128, 256, 3) and grid.dtype == np.uint8
    from PIL import Image
    assert np.array_equal(np.asarray(Image.open(path)), grid)
    red = (grid[..., 0].astype(int) - grid[..., 1]) > 60
    assert red.sum() > 50
    plain = turntable(V, F, n=1, resolution=64)
    assert plain.shape == (64, 64, 3)
    fg = plain.min(axis=2) < 250
    assert 0.1 < fg.mean() < 0.8  # the mesh is framed: neither tiny nor cropped
    assert not fg[0].any() and not fg[-1].any() and not fg[:, 0].any() and not fg[:, -1].any()
