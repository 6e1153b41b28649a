"""The deformer's compiled set-up/solve kernels against reference implementations (numbers)."""

from __future__ import annotations

import importlib.util

import igl
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from conftest import icosphere
from radmesh.deform import Deformer
from radmesh.deform._setup_kernels import face_geometry, voronoi_areas
from radmesh.deform.rhs import RHSAssemble, TransformRHS
from radmesh.deform import solver as solver_mod
from radmesh.deform.solver import SPDSolver
from radmesh.errors import MeshError

HAS_QDLDL = importlib.util.find_spec("qdldl") is not None
needs_qdldl = pytest.mark.skipif(not HAS_QDLDL, reason="qdldl is not installed on this machine")


def _bumpy_sphere(seed: int = 1):
    V, F = icosphere(3)
    V = V * (1.0 + 0.15 * np.random.default_rng(seed).standard_normal((len(V), 1)))
    return V, F


def _laplacian_system(V, F):
    A = sp.csr_matrix(-igl.cotmatrix(V, F))
    return (A[1:, 1:] + sp.eye(A.shape[0] - 1) * 1e-3).tocsr()


def test_voronoi_areas_match_igl_with_obtuse_faces():
    V, F = _bumpy_sphere()
    d, l2, cr, area = face_geometry(V, F)
    cot = (l2.sum(1, keepdims=True) - 2.0 * l2) / (4.0 * area[:, None])
    assert (cot < 0).any(1).sum() > 20                  # the obtuse branch is exercised
    ref = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    got = voronoi_areas(F, l2, cot, area, len(V))
    assert np.abs(got - ref).max() <= 1e-13 * ref.max()
    np.testing.assert_allclose(area, 0.5 * np.linalg.norm(
        np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1), rtol=1e-13)


@needs_qdldl
@pytest.mark.parametrize("k", [1, 3, 4])
def test_qdldl_solver_matches_superlu(k):
    A = _laplacian_system(*_bumpy_sphere())
    b = np.random.default_rng(0).standard_normal((A.shape[0], k))
    s = SPDSolver(A, torch.device("cpu"), "qdldl")
    assert s.backend == "qdldl"
    x = s.solve(torch.from_numpy(b)).numpy()
    ref = spla.splu(sp.csc_matrix(A)).solve(b)
    assert np.abs(x - ref).max() <= 1e-10 * np.abs(ref).max()
    assert np.abs(A @ x - b).max() <= 1e-10 * np.abs(b).max()


@needs_qdldl
def test_auto_is_qdldl_on_small_cpu_systems_and_indefinite_matrix_errors(monkeypatch):
    A = _laplacian_system(*_bumpy_sphere())
    assert SPDSolver(A, torch.device("cpu")).backend == "qdldl"
    monkeypatch.setattr(solver_mod, "QDLDL_AUTO_MAX_N", A.shape[0] - 1)
    assert SPDSolver(A, torch.device("cpu")).backend == "cholespy"
    bad = sp.csr_matrix(np.diag([1.0, -2.0, 3.0]))
    with pytest.raises(MeshError, match="qdldl could not factorize"):
        SPDSolver(bad, torch.device("cpu"), "qdldl")


@needs_qdldl
@pytest.mark.parametrize("rotation", ["official", "textbook"])
def test_deformer_backends_agree(rotation):
    V, F = _bumpy_sphere(2)
    sel = V[:, 1] > -0.3
    g = torch.Generator().manual_seed(3)
    out = {}
    for backend in ("qdldl", "cholespy", "scipy"):
        d = Deformer(V, F, sel, rotation=rotation, dtype=torch.float64, solver=backend)
        assert d.solver_backend == backend
        q = (d.initial_quantity() + 0.1 * torch.randn(len(V), 6, generator=g.manual_seed(3),
                                                      dtype=torch.float64)).requires_grad_()
        X = d(q)
        (X * torch.linspace(-1, 1, 3 * len(V), dtype=torch.float64).reshape(-1, 3)).sum().backward()
        out[backend] = (X.detach().numpy(), q.grad.numpy())
        assert np.array_equal(X.detach().numpy()[~d.free], V[~d.free])   # pins bit-identical
    for backend in ("cholespy", "scipy"):
        assert np.abs(out[backend][0] - out["qdldl"][0]).max() < 1e-12
        assert np.abs(out[backend][1] - out["qdldl"][1]).max() < 1e-10


def _rhs_case(seed=0, n_act=40, n_faces=60):
    rng = np.random.default_rng(seed)
    face_act = torch.as_tensor(rng.integers(0, n_act + 1, (n_faces, 3)))       # n_act = pad
    per_face = rng.integers(0, 4, n_faces)
    corner_face = torch.as_tensor(np.repeat(np.arange(n_faces), per_face))
    C = len(corner_face)
    corner_g = torch.as_tensor(rng.standard_normal((C, 3)))
    corner_row = torch.as_tensor(rng.integers(0, 25, C))
    R = torch.as_tensor(rng.standard_normal((n_act, 3, 3)))
    s = torch.as_tensor(1.0 + 0.2 * rng.standard_normal((n_act, 3)))
    return R, s, face_act, corner_face, corner_g, corner_row


def test_fused_transform_rhs_matches_reference_and_gradcheck():
    R, s, fa, cf, cg, cr = _rhs_case()
    b = TransformRHS.apply(R, s, fa, cf, cg, cr, 25)
    dM = s[:, :, None] * R - torch.eye(3, dtype=torch.float64)
    dM = torch.cat([dM, dM.new_zeros(1, 3, 3)], 0)
    sig = dM[fa[:, 0]] + dM[fa[:, 1]] + dM[fa[:, 2]]
    ref = torch.zeros(25, 3, dtype=torch.float64).index_add(0, cr, (sig[cf] * cg[:, None]).sum(-1))
    assert torch.allclose(b, ref, rtol=0, atol=1e-12)
    assert torch.allclose(RHSAssemble.apply(dM, fa, cf, cg, cr, 25), ref, rtol=0, atol=1e-12)
    Rg, sg = R.clone().requires_grad_(), s.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda r, t: TransformRHS.apply(r, t, fa, cf, cg, cr, 25),
                                    (Rg, sg), eps=1e-6, atol=1e-8)
