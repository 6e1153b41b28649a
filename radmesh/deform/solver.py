"""A factor-once sparse SPD solver with a one-solve backward (custom autograd Function)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from radmesh.errors import MeshError

SOLVERS = ("auto", "cholespy", "scipy")


class SPDSolver:
    """Factorizes a symmetric positive-definite sparse matrix once and solves many right-hand sides.

    Parameters
    ----------
    A : (n,n) scipy.sparse matrix, float64, SPD.
    device : torch.device of the right-hand sides.
    backend : ``"auto"`` (cholespy CholeskySolverD, falling back to scipy's SuperLU if the
        factorization fails), ``"cholespy"`` or ``"scipy"``.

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
        err = None
        if backend in ("auto", "cholespy"):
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
        if self._chol is None:
            try:
                self._lu = spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A")
            except RuntimeError as exc:
                raise MeshError(f"the {self.n}x{self.n} deformation system is singular ({exc}; "
                                f"cholespy: {err}); check for degenerate faces") from exc
            self.backend = "scipy"

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        """Solve A·x = b for b (n,k) float64 on ``device``; returns x (n,k)."""
        b = b.detach().to(torch.float64).contiguous()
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


class SymmetricSolve(torch.autograd.Function):
    """x = A⁻¹·b for symmetric A: the backward is one more solve with the same factor
    (∂ℓ/∂b = A⁻¹·∂ℓ/∂x). No gradient flows to A."""

    @staticmethod
    def forward(ctx, b: torch.Tensor, solver: SPDSolver) -> torch.Tensor:
        ctx.solver = solver
        return solver.solve(b)

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        return ctx.solver.solve(g), None
