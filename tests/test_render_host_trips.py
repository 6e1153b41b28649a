"""A shaded ``render_views`` on the nvdiffrast backend makes one host read: its finiteness flag.

CUDA is stood in for by the meta device (no data: any copy to the host raises) and
``nvdiffrast.torch`` by the recording double of ``test_render_nvdiffrast_double``, which asserts
nvdiffrast's preconditions. The finiteness checks, the renderer's only planned reads, all go
through ``_validate.all_finite`` and are counted there. The dense shading that route uses is
checked against the compact reference shading on the CPU, values and gradients.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from radmesh.errors import RenderError
from radmesh.render import antialias, default_lights, rasterize, render_views, sample_cameras, topology_hash
from radmesh.render import _validate
from radmesh.render import topology as T
from radmesh.render.shading import _render_device, render_mesh, shade_dense, shade_torch, vertex_normals
from tests.conftest import icosphere
from tests.test_render_nvdiffrast_double import META, dr  # noqa: F401  (the fixture)


NV = "nvdiffrast"


def _views(n=3, device=META):
    cams = sample_cameras(n, generator=torch.Generator().manual_seed(1))
    lights = default_lights(cams, generator=torch.Generator().manual_seed(2))
    return cams.to(device), lights.to(device)


@pytest.fixture
def reads(monkeypatch):
    """The shape of every tensor whose finiteness flag is read back (each read is a host sync on
    a GPU), in order."""
    seen: list[tuple[int, ...]] = []
    real = _validate.all_finite
    monkeypatch.setattr(_validate, "all_finite", lambda t: seen.append(tuple(t.shape)) or real(t))
    return seen


def test_a_shaded_render_views_call_on_the_device_reads_back_one_flag(dr, reads, monkeypatch):
    V, F = icosphere(1)
    h = topology_hash(F)
    tri = h.device_triangles(META)
    prints = []
    real = T.tri_fingerprint
    monkeypatch.setattr(T, "tri_fingerprint", lambda t: prints.append(1) or real(t))
    cams, lights = _views()
    x = torch.empty(len(V), 3, device=META, requires_grad=True)
    for _ in range(2):  # two epochs: the triangles are matched and uploaded once, never read
        img, alpha = render_views(x, tri, cams, lights, resolution=(12, 8), return_alpha=True,
                                  backend="nvdiffrast", topology_hash=h)
        assert img.shape == (3, 3, 12, 8) and alpha.shape == (3, 1, 12, 8) and img.device == META
        (img.sum() + alpha.sum()).backward()
    assert x.grad is not None and x.grad.device == META
    assert prints == []
    # one finiteness read per call, of the clip positions (rasterize's and antialias' checks of
    # the same pos are not repeated, the vertices are covered by it)
    assert reads == [(3, len(V), 4)] * 2
    assert [k for k, _ in dr.calls] == ["context"] + ["rasterize", "interpolate", "antialias"] * 2
    assert all(c["tri"] is tri for k, c in dr.calls if k != "context")
    assert dr.hashes_built == 1


def test_device_render_with_host_faces_or_no_hash_still_works(dr):
    V, F = icosphere(1)
    cams, lights = _views(2)
    x = torch.empty(len(V), 3, device=META)
    h = topology_hash(F)
    render_views(x, F, cams, lights, resolution=8, topology_hash=h, backend=NV)  # host faces: fingerprinted
    assert dr.of("rasterize")[-1]["tri"] is h.device_triangles(META)
    img = render_views(x, F, cams, lights, resolution=8, backend=NV)  # no hash: built here from host faces
    assert img.shape == (2, 3, 8, 8)
    with pytest.raises(RenderError, match="stale topology hash"):
        render_views(x, F[::-1].copy(), cams, lights, resolution=8, topology_hash=h, backend=NV)
    # no triangles: the background, nvdiffrast never called
    n = len(dr.calls)
    img, alpha = render_views(x, np.zeros((0, 3), np.int32), cams, lights, resolution=8,
                              return_alpha=True, background=(0.2, 0.3, 0.4), backend=NV)
    assert img.shape == (2, 3, 8, 8) and alpha.shape == (2, 1, 8, 8) and len(dr.calls) == n


def test_dense_shading_matches_the_compact_reference_on_the_cpu():
    V, F = icosphere(2)
    cams, lights = _views(3, torch.device("cpu"))
    lights.power[:] = torch.tensor([5.0, 9.0, 2.0])
    Vt = torch.as_tensor(V, dtype=torch.float32).requires_grad_(True)
    Ft = torch.as_tensor(F).long()
    col = torch.rand(len(V), 3, generator=torch.Generator().manual_seed(3)).requires_grad_(True)
    Vh = torch.cat([Vt, torch.ones_like(Vt[:, :1])], dim=1)
    pos = torch.einsum("bij,vj->bvi", cams.mvp, Vh).contiguous()
    rast, _ = rasterize(pos, F, (24, 20), backend="cpu")
    bg = torch.tensor([0.1, 0.5, 0.9])
    w = torch.rand(3, 24, 20, 4, generator=torch.Generator().manual_seed(4))
    out = []
    for c in (None, col):
        vn, fn = vertex_normals(Vt, Ft)
        ref = shade_torch(rast, Ft, vn, Vt, fn, cams.campos, lights.position, lights.power, bg, c)
        got = shade_dense(rast, Ft.int(), vn, Vt, fn, cams.campos, lights.position, lights.power,
                          bg, c, backend="cpu")
        assert (rast[..., 3] > 0).sum() > 300  # the mesh covers a good part of the views
        torch.testing.assert_close(got, ref, rtol=0, atol=2e-6)
        inputs = (Vt,) if c is None else (Vt, col)
        g_ref = torch.autograd.grad((ref * w).sum(), inputs, retain_graph=True)
        g_got = torch.autograd.grad((got * w).sum(), inputs, retain_graph=True)
        for a, b in zip(g_got, g_ref):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
        out.append(got)
    bgpix = rast[..., 3] == 0
    assert torch.equal(out[0][bgpix][:, :3], bg.expand(int(bgpix.sum()), 3))  # background exact


def test_nan_vertices_name_the_first_bad_rows():
    V, F = icosphere(1)
    V = V.copy()
    V[[3, 7]] = np.nan
    cams, lights = _views(1, torch.device("cpu"))
    with pytest.raises(RenderError, match=r"first bad vertex indices: \[3, 7\]"):
        render_mesh(torch.as_tensor(V), F, cams, lights, resolution=8)


def test_background_is_checked_on_the_host():
    V, F = icosphere(1)
    cams, lights = _views(1, torch.device("cpu"))
    for bad in (float("nan"), (0.1, 0.2), (0.1, float("inf"), 0.3)):
        with pytest.raises(RenderError, match="background must be"):
            render_mesh(V, F, cams, lights, resolution=8, background=bad)


def test_a_cpu_render_reads_the_vertices_finiteness_once(reads):
    V, F = icosphere(1)
    cams, lights = _views(2, torch.device("cpu"))
    col = torch.full((len(V), 3), 0.5, requires_grad=True)
    render_views(V, F, cams, lights, resolution=8)  # the fused numba render
    assert reads == [(len(V), 3)]
    reads.clear()
    render_mesh(V, F, cams, lights, resolution=8, colors=col)  # rasterize, shade_torch, antialias
    assert reads == [(len(V), 3)]


def test_the_public_primitives_still_check_pos_on_their_own(reads):
    V, F = icosphere(1)
    cams, _ = _views(2, torch.device("cpu"))
    Vh = torch.cat([torch.as_tensor(V, dtype=torch.float32), torch.ones(len(V), 1)], dim=1)
    pos = torch.einsum("bij,vj->bvi", cams.mvp, Vh).contiguous()
    rast, _ = rasterize(pos, F, 8, backend="cpu")
    color = torch.rand(2, 8, 8, 3, generator=torch.Generator().manual_seed(0))
    antialias(color, rast, pos, F, backend="cpu")
    assert reads == [tuple(pos.shape)] * 2
    bad = pos.clone()
    bad[1, 5, 0] = float("nan")
    for call in (lambda: rasterize(bad, F, 8, backend="cpu"),
                 lambda: antialias(color, rast, bad, F, backend="cpu")):
        with pytest.raises(RenderError, match="pos contains NaN or infinite coordinates"):
            call()


def test_the_device_route_names_the_vertices_or_the_cameras_from_its_one_read(reads):
    """The nvdiffrast route reads only the clip positions' flag; when it fails, the error still
    says whether the vertices (and which) or the camera matrices are to blame. The check runs
    before any nvdiffrast call, so CPU tensors show it."""
    V, F = icosphere(1)
    cams, lights = _views(2, torch.device("cpu"))
    bg = torch.ones(3)
    Vt = torch.as_tensor(V, dtype=torch.float32)
    bad = Vt.clone()
    bad[[4, 9], 1] = float("inf")
    with pytest.raises(RenderError, match=r"first bad vertex indices: \[4, 9\]"):
        _render_device(bad, F, cams, lights, 8, 8, bg, None, NV, None, True)
    cams.mvp[1, 0, 0] = float("nan")
    reads.clear()
    with pytest.raises(RenderError, match="pos contains NaN"):
        _render_device(Vt, F, cams, lights, 8, 8, bg, None, NV, None, True)
    assert reads == [(2, len(V), 4), (len(V), 3)]  # the failed read, then the vertices looked at
