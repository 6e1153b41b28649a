"""The nvdiffrast route of the public render wrappers, without a GPU.

``nvdiffrast.torch`` is replaced by a recording double that asserts what nvdiffrast requires of
its inputs (float32 positions, attributes and colours, int32 triangles, all contiguous, on the
context's device, with matching shapes, and at least one triangle: an empty triangle tensor trips
an assert in nvdiffrast), and CUDA by the meta device: meta tensors carry shapes, dtypes and a
device but no data, so any copy of an input to the host raises, which is how these tests see that
the route makes no host round trip.
"""

from __future__ import annotations

import sys
import types
import warnings

import numpy as np
import pytest
import torch

from radmesh.errors import RenderError
from radmesh.render import antialias, interpolate, rasterize, topology_hash
from radmesh.render import backend as B
from radmesh.render._validate import check_pos, device_tri
from radmesh.render.rasterize import _empty_rast

META = torch.device("meta")


class Double:
    """A stand-in for ``nvdiffrast.torch`` that checks every call's preconditions and records it."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, dict]] = []
        self.hashes_built = 0
        double = self

        class RasterizeCudaContext:
            def __init__(self, device=None):
                self.device = torch.device(device)
                double.calls.append(("context", {"device": self.device}))

        class TopologyHash:
            def __init__(self, tri):
                self.tri = tri

        self.RasterizeCudaContext = RasterizeCudaContext
        self.TopologyHash = TopologyHash

    @staticmethod
    def _f32(name, t, device):
        assert isinstance(t, torch.Tensor), f"{name} must be a tensor"
        assert t.dtype == torch.float32, f"{name} must be float32, got {t.dtype}"
        assert t.is_contiguous(), f"{name} must be contiguous"
        assert t.device == device, f"{name} on {t.device}, expected {device}"

    @staticmethod
    def _tri(tri, device):
        assert tri.dtype == torch.int32, f"tri must be int32, got {tri.dtype}"
        assert tri.is_contiguous(), "tri must be contiguous"
        assert tri.device == device, f"tri on {tri.device}, expected {device}"
        assert tri.ndim == 2 and tri.shape[1] == 3, f"tri must be [F,3], got {tuple(tri.shape)}"
        assert tri.shape[0] > 0, "nvdiffrast asserts on an empty triangle tensor"

    def rasterize(self, glctx, pos, tri, resolution, ranges=None, grad_db=True):
        assert isinstance(glctx, self.RasterizeCudaContext)
        self._f32("pos", pos, glctx.device)
        assert pos.ndim == 3 and pos.shape[-1] == 4, f"pos must be [B,V,4], got {tuple(pos.shape)}"
        self._tri(tri, glctx.device)
        assert ranges is None
        H, W = resolution
        assert isinstance(H, int) and isinstance(W, int) and H > 0 and W > 0
        self.calls.append(("rasterize", {"pos": pos, "tri": tri, "resolution": (H, W), "grad_db": grad_db}))
        rast = pos.new_zeros(pos.shape[0], H, W, 4) + pos.sum() * 0.0
        return rast, pos.new_zeros(pos.shape[0], H, W, 4)

    def interpolate(self, attr, rast, tri, rast_db=None, diff_attrs=None):
        dev = rast.device
        self._f32("attr", attr, dev)
        self._f32("rast", rast, dev)
        assert rast.ndim == 4 and rast.shape[-1] == 4
        assert attr.ndim == 2 or (attr.ndim == 3 and attr.shape[0] in (1, rast.shape[0]))
        self._tri(tri, dev)
        if diff_attrs is not None:
            self._f32("rast_db", rast_db, dev)
        self.calls.append(("interpolate", {"attr": attr, "tri": tri}))
        n_da = 0 if diff_attrs is None else 2 * (attr.shape[-1] if diff_attrs == "all" else len(diff_attrs))
        out = attr.new_zeros(*rast.shape[:3], attr.shape[-1]) + attr.sum() * 0.0
        return out, attr.new_zeros(*rast.shape[:3], n_da)

    def antialias(self, color, rast, pos, tri, topology_hash=None, pos_gradient_boost=1.0):
        dev = color.device
        for name, t in (("color", color), ("rast", rast), ("pos", pos)):
            self._f32(name, t, dev)
        assert color.ndim == 4 and rast.shape[:3] == color.shape[:3] and pos.shape[0] == color.shape[0]
        self._tri(tri, dev)
        assert isinstance(topology_hash, self.TopologyHash) and topology_hash.tri is tri
        self.calls.append(("antialias", {"color": color, "tri": tri, "hash": topology_hash}))
        return color + pos.sum() * 0.0

    def antialias_construct_topology_hash(self, tri):
        self._tri(tri, tri.device)
        self.hashes_built += 1
        return self.TopologyHash(tri)

    def of(self, kind: str) -> list[dict]:
        return [c for k, c in self.calls if k == kind]


@pytest.fixture
def dr(monkeypatch):
    """nvdiffrast.torch replaced by the double, and torch told that CUDA is there."""
    d = Double()
    pkg = types.ModuleType("nvdiffrast")
    mod = types.ModuleType("nvdiffrast.torch")
    for name in ("RasterizeCudaContext", "rasterize", "interpolate", "antialias",
                 "antialias_construct_topology_hash"):
        setattr(mod, name, getattr(d, name))
    pkg.torch = mod
    monkeypatch.setitem(sys.modules, "nvdiffrast", pkg)
    monkeypatch.setitem(sys.modules, "nvdiffrast.torch", mod)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    B.reset_nvdiffrast_status()
    yield d
    B.reset_nvdiffrast_status()


def _mesh():
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]], dtype=np.int64)
    return F, 4


def _pos(device, batch=2, V=4, requires_grad=True):
    # a non-contiguous view, as an einsum or a transpose produces
    p = torch.empty(batch, 4, V, device=device).transpose(1, 2)
    return p.requires_grad_(requires_grad)


def test_meta_tensors_cannot_reach_the_host():
    # the premise of the no-round-trip checks below
    with pytest.raises(NotImplementedError):
        torch.empty(3, device=META).cpu()
    with pytest.raises(RuntimeError):
        bool(torch.empty(3, device=META).isfinite().all())


def test_rasterize_gives_nvdiffrast_what_it_requires_and_uploads_triangles_once(dr):
    F, V = _mesh()
    h = topology_hash(F)
    pos = _pos(META)
    rast, db = rasterize(pos, F, (16, 8), backend="nvdiffrast", topology_hash=h)
    rasterize(pos, F.astype(np.int32), 16, backend="nvdiffrast", topology_hash=h)
    calls = dr.of("rasterize")
    assert len(calls) == 2 and calls[0]["resolution"] == (16, 8)
    assert calls[0]["tri"] is calls[1]["tri"] is h.device_triangles(META)  # one device copy, reused
    assert rast.shape == db.shape == (2, 16, 8, 4) and rast.dtype == torch.float32
    assert len(dr.of("context")) == 1  # one context per device
    # without a hash the int64 host triangles are still converted and uploaded as int32
    rasterize(pos, F, 4, backend="nvdiffrast")
    assert dr.of("rasterize")[-1]["tri"].dtype == torch.int32


def test_interpolate_casts_attributes_to_float32(dr):
    F, V = _mesh()
    h = topology_hash(F)
    rast, db = rasterize(_pos(META), F, 8, backend="nvdiffrast", topology_hash=h)
    for dtype in (torch.float64, torch.float16, torch.bfloat16):
        attr = torch.empty(V, 3, dtype=dtype, device=META)
        out, da = interpolate(attr, rast, h.device_triangles(META), backend="nvdiffrast", topology_hash=h)
        assert out.dtype == torch.float32 and out.shape == (2, 8, 8, 3) and da.shape == (2, 8, 8, 0)
    out, da = interpolate(torch.empty(1, V, 2, dtype=torch.float64, device=META), rast, F, db, diff_attrs="all",
                          backend="nvdiffrast")
    assert da.shape == (2, 8, 8, 4)
    with pytest.raises(RenderError, match="floating-point"):
        interpolate(torch.zeros(V, 3, dtype=torch.int64, device=META), rast, F, backend="nvdiffrast")


def test_antialias_casts_colour_to_float32_and_builds_nvdiffrasts_hash_once(dr):
    F, V = _mesh()
    h = topology_hash(F)
    pos = _pos(META)
    rast, _ = rasterize(pos, F, 8, backend="nvdiffrast", topology_hash=h)
    for dtype in (torch.float64, torch.float16):
        color = torch.empty(2, 8, 8, 3, dtype=dtype, device=META)
        out = antialias(color, rast, pos, F, topology_hash=h, backend="nvdiffrast")
        assert out.dtype == torch.float32 and out.shape == (2, 8, 8, 3)
    calls = dr.of("antialias")
    assert len(calls) == 2 and calls[0]["tri"] is calls[1]["tri"] is h.device_triangles(META)
    assert dr.hashes_built == 1
    # a hash of other triangles is refused, as on the CPU
    with pytest.raises(RenderError, match="stale topology hash"):
        antialias(color, rast, pos, F[::-1].copy(), topology_hash=h, backend="nvdiffrast")


def test_a_full_nvdiffrast_chain_makes_no_host_round_trip(dr):
    F, V = _mesh()
    h = topology_hash(F)
    tri = h.device_triangles(META)
    pos = _pos(META)
    rast, _ = rasterize(pos, tri, 8, backend="nvdiffrast", topology_hash=h)
    col, _ = interpolate(torch.empty(V, 3, device=META, requires_grad=True), rast, tri, backend="nvdiffrast",
                         topology_hash=h)
    img = antialias(col, rast, pos, tri, topology_hash=h, backend="nvdiffrast")
    img.sum().backward()
    assert pos.grad is not None and pos.grad.device == META
    assert [k for k, _ in dr.calls] == ["context", "rasterize", "interpolate", "antialias"]


def test_empty_triangles_behave_as_on_the_cpu(dr):
    none = np.zeros((0, 3), dtype=np.int32)
    cpu_pos = torch.rand(2, 5, 4, generator=torch.Generator().manual_seed(0))
    cpu_pos[..., 3] = 1.0
    cpu_pos.requires_grad_(True)
    r_cpu, db_cpu = rasterize(cpu_pos, none, (6, 4), backend="cpu")
    i_cpu, da_cpu = interpolate(torch.rand(5, 3, dtype=torch.float64), r_cpu, none, backend="cpu")
    col = torch.rand(2, 6, 4, 3)
    a_cpu = antialias(col, r_cpu, cpu_pos, none, backend="cpu")

    pos = _pos(META, V=5)
    r, db = rasterize(pos, torch.zeros(0, 3, dtype=torch.int64, device=META), (6, 4), backend="nvdiffrast")
    i, da = interpolate(torch.empty(5, 3, dtype=torch.float64, device=META), r, none, backend="nvdiffrast")
    a = antialias(torch.empty(2, 6, 4, 3, device=META), r, pos, none, backend="nvdiffrast")
    assert dr.of("rasterize") == dr.of("interpolate") == dr.of("antialias") == []  # nvdiffrast never sees F = 0
    for got, ref in ((r, r_cpu), (db, db_cpu), (i, i_cpu), (da, da_cpu), (a, a_cpu)):
        assert got.shape == ref.shape and got.dtype == ref.dtype
    (r.sum() + a.sum()).backward()
    assert pos.grad is not None  # in the graph, as the CPU route's outputs are
    # the values: what the nvdiffrast route returns for no triangles is what the CPU route renders
    zr, zdb = _empty_rast(cpu_pos, 6, 4)
    assert torch.equal(zr, r_cpu) and torch.equal(zdb, db_cpu) and torch.equal(a_cpu, col)


def test_auto_warns_once_when_nvdiffrast_cannot_be_imported(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setitem(sys.modules, "nvdiffrast", None)  # the import fails, as with a broken install
    monkeypatch.delitem(sys.modules, "nvdiffrast.torch", raising=False)
    B.reset_nvdiffrast_status()
    try:
        with pytest.warns(RuntimeWarning) as rec:
            assert B.resolve_backend("auto", torch.device("cuda")) == "cpu"
        assert len(rec) == 1
        msg = str(rec[0].message)
        assert "nvdiffrast cannot be imported (ModuleNotFoundError" in msg and B.NVDIFFRAST_INSTALL in msg
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert B.resolve_backend("auto", torch.device("cuda")) == "cpu"  # once only
            assert B.resolve_backend("auto", torch.device("cpu")) == "cpu"
        with pytest.raises(RenderError, match="nvdiffrast cannot be imported"):
            B.resolve_backend("nvdiffrast", torch.device("cuda"))
    finally:
        B.reset_nvdiffrast_status()


def test_no_warning_without_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    B.reset_nvdiffrast_status()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert B.resolve_backend("auto", torch.device("cpu")) == "cpu"


def test_finiteness_and_index_checks_on_the_device():
    pos = torch.zeros(1, 3, 4)
    pos[0, 1, 2] = float("nan")
    with pytest.raises(RenderError, match="NaN or infinite"):
        check_pos(pos)
    check_pos(torch.empty(1, 3, 4, device=META))  # no values to check
    cpu = torch.device("cpu")
    with pytest.raises(RenderError, match="index 5 is out of range for 3"):
        device_tri(torch.tensor([[0, 1, 5]]), 3, cpu)
    with pytest.raises(RenderError, match="non-negative"):
        device_tri(torch.tensor([[0, -1, 2]]), 3, cpu)
    with pytest.raises(RenderError, match="integer"):
        device_tri(torch.tensor([[0.0, 1.0, 2.0]]), 3, cpu)
    t = device_tri(torch.tensor([[0, 1, 2]], dtype=torch.int64), 3, cpu)
    assert t.dtype == torch.int32 and t.is_contiguous()
    h = topology_hash(np.array([[0, 1, 4]]))
    with pytest.raises(RenderError, match="index 4 is out of range for 4"):
        device_tri(h.triangles, 4, cpu, h)


def test_topology_hash_remembers_verified_tensors_until_they_change():
    F, _ = _mesh()
    h = topology_hash(F)
    t = torch.as_tensor(F, dtype=torch.int32)
    assert h.matches(t) and h.matches(t)
    assert len(h._verified) == 1
    t[0, 0] = 3  # an in-place edit bumps the version counter: the tensor is fingerprinted again
    assert not h.matches(t)
    assert h.matches(h.triangles) and not h.triangles.flags.writeable
    assert h.matches(h.device_triangles(META))
    assert not h.matches(torch.as_tensor(F, dtype=torch.int32, device=META))  # unreadable, unknown
