"""A factor-once sparse SPD solver with a one-solve backward (custom autograd Function).

On CPU, for systems up to ``QDLDL_AUTO_MAX_N`` unknowns, the default route is qdldl's LDLᵀ (AMD
ordering; about 2× faster to factor than cholespy's CPU path) with compiled (numba)
multi-right-hand-side triangular solves; larger systems, other devices, or a machine without
qdldl use cholespy (double), whose solves are faster; scipy's SuperLU is the last resort.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from radmesh.errors import MeshError

SOLVERS = ("auto", "qdldl", "cholespy", "scipy")
#: ``"auto"`` on CPU uses qdldl up to this many unknowns and cholespy above: qdldl factors about
#: 2× faster, but once its factor (~40·n nonzeros, AMD ordering) outgrows the cache its solves
#: cost 2-3× cholespy's (bench/deform_bench.py, 2-core box: n = 9k: set-up 0.04 vs 0.08 s at
#: equal forward+backward; n = 29k: forward+backward 48 vs 39 ms, and the run loop pays that
#: every epoch, the set-up once per remesh).
QDLDL_AUTO_MAX_N = 15000


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _ldl_solve(Rp, Ri, Rx, Lp, Li, Lx, dinv, perm, b, x, w):
    """x = A⁻¹·b for A = P·(I+L)·D·(I+L)ᵀ·Pᵀ, P[perm[k], k] = 1, with L strictly lower given both
    by rows (Rp, Ri, Rx: CSR) and by columns (Lp, Li, Lx: CSC), so both triangular sweeps gather.
    b, x, w: (n,k) C-contiguous float64 (w is scratch)."""
    n, k = b.shape
    for i in range(n):                       # (I+L)·y = Pᵀ·b, row i of L
        pi = perm[i]
        for c in range(k):
            w[i, c] = b[pi, c]
        for p in range(Rp[i], Rp[i + 1]):
            j = Ri[p]
            v = Rx[p]
            for c in range(k):
                w[i, c] -= v * w[j, c]
    for j in range(n - 1, -1, -1):           # (I+L)ᵀ·z = D⁻¹·y, column j of L
        d = dinv[j]
        for c in range(k):
            w[j, c] *= d
        for p in range(Lp[j], Lp[j + 1]):
            i = Li[p]
            v = Lx[p]
            for c in range(k):
                w[j, c] -= v * w[i, c]
        pj = perm[j]
        for c in range(k):
            x[pj, c] = w[j, c]


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _ldl_solve3(Rp, Ri, Rx, Lp, Li, Lx, dinv, perm, b, x, w):
    """:func:`_ldl_solve` unrolled for k = 3 right-hand sides (the deformer's x, y, z)."""
    n = b.shape[0]
    for i in range(n):
        pi = perm[i]
        a0 = b[pi, 0]
        a1 = b[pi, 1]
        a2 = b[pi, 2]
        for p in range(Rp[i], Rp[i + 1]):
            j = Ri[p]
            v = Rx[p]
            a0 -= v * w[j, 0]
            a1 -= v * w[j, 1]
            a2 -= v * w[j, 2]
        w[i, 0] = a0
        w[i, 1] = a1
        w[i, 2] = a2
    for j in range(n - 1, -1, -1):
        d = dinv[j]
        a0 = w[j, 0] * d
        a1 = w[j, 1] * d
        a2 = w[j, 2] * d
        for p in range(Lp[j], Lp[j + 1]):
            i = Li[p]
            v = Lx[p]
            a0 -= v * w[i, 0]
            a1 -= v * w[i, 1]
            a2 -= v * w[i, 2]
        w[j, 0] = a0
        w[j, 1] = a1
        w[j, 2] = a2
        pj = perm[j]
        x[pj, 0] = a0
        x[pj, 1] = a1
        x[pj, 2] = a2


class SPDSolver:
    """Factorizes a symmetric positive-definite sparse matrix once and solves many right-hand sides.

    Parameters
    ----------
    A : (n,n) scipy.sparse matrix, float64, SPD.
    device : torch.device of the right-hand sides.
    backend : ``"auto"`` (CPU with n ≤ ``QDLDL_AUTO_MAX_N``: qdldl LDLᵀ if installed; otherwise
        cholespy CholeskySolverD; scipy's SuperLU if those fail), ``"qdldl"``, ``"cholespy"`` or
        ``"scipy"``.

    Attributes
    ----------
    backend : the backend actually used.

    Example
    -------
    >>> s = SPDSolver(sp.eye(3, format="csr") * 2.0, torch.device("cpu"))
    >>> s.solve(torch.ones(3, 1, dtype=torch.float64)).ravel().tolist()
    [0.5, 0.5, 0.5]
    """

    def __init__(self, A: sp.spmatrix, device: torch.device, backend: str = "auto") -> None:
        if backend not in SOLVERS:
            raise MeshError(f"unknown solver {backend!r}; use one of {SOLVERS}")
        self.n = A.shape[0]
        self.device = torch.device(device)
        A = sp.csr_matrix(A, dtype=np.float64)
        self._chol = None
        self._lu = None
        self._ldl = None
        err = None
        if backend == "qdldl" or (backend == "auto" and self.device.type == "cpu"
                                  and self.n <= QDLDL_AUTO_MAX_N):
            try:
                self._ldl = _qdldl_factor(A)
                self.backend = "qdldl"
            except Exception as exc:  # ImportError (not installed) or a singular/indefinite A
                err = exc
                if backend == "qdldl":
                    raise MeshError(f"qdldl could not factorize the {self.n}x{self.n} Laplacian "
                                    f"({exc}); the mesh may have degenerate faces or a free "
                                    f"component without a pinned vertex") from exc
        if self._ldl is None and backend in ("auto", "cholespy"):
            try:
                from cholespy import CholeskySolverD, MatrixType

                A.sort_indices()
                if self.device.type == "cpu":
                    ip, ix, data = (A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data)
                else:
                    ip = torch.as_tensor(A.indptr.astype(np.int32), device=self.device)
                    ix = torch.as_tensor(A.indices.astype(np.int32), device=self.device)
                    data = torch.as_tensor(A.data, device=self.device)
                self._chol = CholeskySolverD(self.n, ip, ix, data, MatrixType.CSR)
                self.backend = "cholespy"
            except Exception as exc:  # cholespy raises ValueError when not positive definite
                err = exc
                if backend == "cholespy":
                    raise MeshError(f"cholespy could not factorize the {self.n}x{self.n} Laplacian "
                                    f"({exc}); the mesh may have degenerate faces or a free "
                                    f"component without a pinned vertex") from exc
        if self._chol is None and self._ldl is None:
            try:
                self._lu = spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A")
            except RuntimeError as exc:
                raise MeshError(f"the {self.n}x{self.n} deformation system is singular ({exc}; "
                                f"previous backend: {err}); check for degenerate faces") from exc
            self.backend = "scipy"

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        """Solve A·x = b for b (n,k) float64 on ``device``; returns x (n,k)."""
        b = b.detach().to(torch.float64).contiguous()
        if self._ldl is not None:
            bn = b.cpu().numpy()
            x = np.empty_like(bn)
            (_ldl_solve3 if bn.shape[1] == 3 else _ldl_solve)(*self._ldl, bn, x, np.empty_like(bn))
            return torch.from_numpy(x).to(b.device)
        if self._chol is not None:
            if b.device.type == "cpu":
                bn = b.numpy()
                x = np.empty_like(bn)
                self._chol.solve(bn, x)
                return torch.from_numpy(x)
            x = torch.empty_like(b)
            self._chol.solve(b, x)
            return x
        x = self._lu.solve(b.cpu().numpy())
        return torch.from_numpy(np.ascontiguousarray(x)).to(b.device)


def _qdldl_factor(A: sp.csr_matrix):
    """qdldl's LDLᵀ of the SPD ``A`` as (CSR of L, CSC of L, 1/d, perm) arrays for :func:`_ldl_solve`.
    Raises ValueError when a pivot is not positive (A not positive definite)."""
    import qdldl

    upper = sp.triu(A, format="csc")
    L, d, perm = qdldl.Solver(upper, upper=True).factors()
    d = np.asarray(d, dtype=np.float64)
    if not np.all(d > 0) or not np.all(np.isfinite(d)):
        raise ValueError("non-positive pivot: the matrix is not positive definite")
    L = sp.csc_matrix(L)
    Lr = L.tocsr()
    # int32 indices: the solves stream L twice per call, so its size is what they cost
    return (Lr.indptr.astype(np.int64), Lr.indices.astype(np.int32), Lr.data,
            L.indptr.astype(np.int64), L.indices.astype(np.int32), np.ascontiguousarray(L.data),
            1.0 / d, np.asarray(perm, dtype=np.int64))


class SymmetricSolve(torch.autograd.Function):
    """x = A⁻¹·b for symmetric A: the backward is one more solve with the same factor
    (∂ℓ/∂b = A⁻¹·∂ℓ/∂x). No gradient flows to A."""

    @staticmethod
    def forward(ctx: Any, b: torch.Tensor, solver: SPDSolver) -> torch.Tensor:
        ctx.solver = solver
        return solver.solve(b)

    @staticmethod
    def backward(ctx: Any, g: torch.Tensor) -> tuple[torch.Tensor, None]:
        return ctx.solver.solve(g), None
