"""One implementation per geometric primitive: vertex/face normals with their degenerate-input rule,
face quality, mean edge length and device resolution, as every caller sees them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from radmesh.errors import ConfigError, MeshError
from radmesh.mesh import face_normals, face_quality, mean_edge_length, vertex_normals

# vertex 3 is isolated; face 1 (0, 4, 5) has zero area, so vertices 4 and 5 touch only it
V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [2, 0, 0], [4, 0, 0]])
F = np.array([[0, 1, 2], [0, 4, 5]])


def test_vertex_normals_degenerate_rule_numpy_and_torch():
    N = vertex_normals(V, F)
    np.testing.assert_array_equal(N[[0, 1, 2]], [[0, 0, 1]] * 3)
    np.testing.assert_array_equal(N[[3, 4, 5]], np.zeros((3, 3)))  # default: a zero normal
    Nz = vertex_normals(V, F, fallback=(0.0, 0.0, 1.0))
    np.testing.assert_array_equal(Nz[[3, 4, 5]], [[0, 0, 1]] * 3)
    Vt = torch.tensor(V, requires_grad=True)
    Nt = vertex_normals(Vt, torch.as_tensor(F), fallback=(0.0, 1.0, 0.0))
    np.testing.assert_array_equal(Nt.detach().numpy()[[3, 4, 5]], [[0, 1, 0]] * 3)
    np.testing.assert_array_equal(Nt.detach().numpy()[:3], N[:3])
    Nt.sum().backward()
    assert torch.isfinite(Vt.grad).all()
    # eps: a sum shorter than eps counts as degenerate
    tiny = np.array([[0.0, 0, 0], [1e-11, 0, 0], [0, 1e-11, 0]])
    assert np.abs(vertex_normals(tiny, F[:1])[0]).tolist() == [0, 0, 1]
    assert vertex_normals(tiny, F[:1], eps=1e-20)[0].tolist() == [0, 0, 0]


def test_face_normals_degenerate_rule():
    np.testing.assert_array_equal(face_normals(V, F), [[0, 0, 1], [0, 0, 0]])
    np.testing.assert_array_equal(face_normals(V, F, fallback=(0.0, 0.0, 1.0)), [[0, 0, 1]] * 2)
    ft = face_normals(torch.tensor(V), F, fallback=(1.0, 0.0, 0.0))
    np.testing.assert_array_equal(ft.numpy(), [[0, 0, 1], [1, 0, 0]])


def test_render_normals_are_the_mesh_function_with_plus_z():
    from radmesh.render.shading import _NormalsCPU, vertex_normals as render_normals

    Vt = torch.tensor(V, dtype=torch.float32, requires_grad=True)
    vn, fn = render_normals(Vt, torch.as_tensor(F))
    # the renderer's rule, pinned: degenerate vertices and faces face +z
    np.testing.assert_array_equal(vn.detach().numpy()[[3, 4, 5]], [[0, 0, 1]] * 3)
    np.testing.assert_array_equal(fn.detach().numpy()[1], [0, 0, 1])
    torch.testing.assert_close(vn, vertex_normals(Vt, F, fallback=(0.0, 0.0, 1.0), eps=1e-20),
                               rtol=0, atol=0)
    torch.testing.assert_close(fn, face_normals(Vt, F, fallback=(0.0, 0.0, 1.0), eps=1e-20),
                               rtol=0, atol=0)
    # and the fused CPU kernel agrees on the same input
    vk, fk = _NormalsCPU.apply(Vt.detach(), F.astype(np.int32))
    torch.testing.assert_close(vk, vn.detach(), rtol=0, atol=1e-7)
    torch.testing.assert_close(fk, fn.detach(), rtol=0, atol=1e-7)
    (vn.sum() + fn.sum()).backward()
    assert torch.isfinite(Vt.grad).all()


def test_preprocess_and_evaluation_use_the_one_normals():
    from radmesh.evaluate import raster
    from radmesh.preprocess import area_weighted_normals

    assert area_weighted_normals is vertex_normals
    assert raster.vertex_normals is vertex_normals  # imported, not a second copy


def test_face_quality_one_copy():
    from radmesh.evaluate.quality import face_quality_values

    rng = np.random.default_rng(1)
    P = rng.normal(size=(30, 3))
    T = rng.integers(0, 30, size=(40, 3))
    T = T[(T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 0] != T[:, 2])]
    np.testing.assert_array_equal(face_quality_values(P, T), face_quality(P, T))
    assert face_quality(V, F)[1] == 0.0  # zero area scores 0


def test_mean_edge_length_one_copy_and_empty_mesh():
    from radmesh.preprocess import mean_edge_length as pre_mel

    assert pre_mel is mean_edge_length
    assert mean_edge_length(V, F[:1]) == pytest.approx((2 + np.sqrt(2)) / 3, rel=1e-15)
    with pytest.raises(MeshError, match="no edges"):
        mean_edge_length(V, np.zeros((0, 3), np.int64))


def test_resolve_device_one_copy(monkeypatch):
    from radmesh import device
    from radmesh.guidance import base
    from radmesh.run import run

    assert run.resolve_device is device.resolve_device
    assert base.resolve_device is device.resolve_device
    assert device.resolve_device("cpu") == torch.device("cpu")
    assert device.resolve_device(None) == device.resolve_device("auto")
    assert device.resolve_device(torch.device("cpu")) == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert device.resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ConfigError, match="'cuda' was requested but CUDA is not available"):
        device.resolve_device("cuda")
    with pytest.raises(ConfigError, match="not a torch device"):
        device.resolve_device("gpu0")
    from radmesh.config import RunConfig

    assert RunConfig.preset("local").with_overrides(["device=auto"]).resolved_device() == "cpu"
