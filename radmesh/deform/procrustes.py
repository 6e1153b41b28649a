"""The one-step spokes-and-rims Procrustes local step: per-vertex rotations from the target normals.

For a vertex i with constant edge covariance E_i (3×3, symmetric) and normal term c_i = λ·A_i·n_i,
the covariance is S_i = E_i + c_i·t_iᵀ (t_i the unit target normal). With S = U·Σ·Vᵀ:

* ``official``: E_i is built with the negative solver-Laplacian weights and R = U·diag(−1,−1,1)·Vᵀ
  (the official code's convention, docs/method.md "Sign convention"); no reflection fix.
* ``textbook``: positive weights and R = V·diag(1,1,d)·Uᵀ with d = det(V·Uᵀ) (a proper rotation).

Both are written as R₀ = Ũ·Vᵀ with Ũ = U·diag(σ-signs) and signed singular values s̃, which gives
one closed-form backward: with H = Ũᵀ·G·V (G = ∂ℓ/∂R₀), ∂ℓ/∂S = Ũ·K·Vᵀ where
K_ij = (H_ij − H_ji)/(s̃_i + s̃_j) off the diagonal. On CPU the 3×3 SVDs run in a compiled (numba)
Jacobi kernel; elsewhere ``torch.linalg.svd`` is used with the same backward.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import torch

DEGENERATE_TOL = 1e-9


@numba.njit(nogil=True, cache=True, fastmath=False, error_model="numpy")
def _jacobi_eig3(B, W, Q):
    """Eigen-decomposition of the symmetric 3×3 ``B`` (overwritten): eigenvalues in W, vectors in
    the columns of Q."""
    for r in range(3):
        for s in range(3):
            Q[r, s] = 1.0 if r == s else 0.0
    for _sweep in range(40):
        off = B[0, 1] * B[0, 1] + B[0, 2] * B[0, 2] + B[1, 2] * B[1, 2]
        diag = B[0, 0] * B[0, 0] + B[1, 1] * B[1, 1] + B[2, 2] * B[2, 2]
        if off <= 1e-32 * diag or off == 0.0:
            break
        for pq in range(3):
            if pq == 0:
                p, q = 0, 1
            elif pq == 1:
                p, q = 0, 2
            else:
                p, q = 1, 2
            apq = B[p, q]
            if abs(apq) <= 1e-18 * (abs(B[p, p]) + abs(B[q, q])):
                continue
            theta = (B[q, q] - B[p, p]) / (2.0 * apq)
            t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
            if theta < 0.0:
                t = -t
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            # B <- Jᵀ B J with J = I except J_pp = J_qq = c, J_pq = s, J_qp = -s
            for k in range(3):
                bkp = B[k, p]
                bkq = B[k, q]
                B[k, p] = c * bkp - s * bkq
                B[k, q] = s * bkp + c * bkq
            for k in range(3):
                bpk = B[p, k]
                bqk = B[q, k]
                B[p, k] = c * bpk - s * bqk
                B[q, k] = s * bpk + c * bqk
            for k in range(3):
                qkp = Q[k, p]
                qkq = Q[k, q]
                Q[k, p] = c * qkp - s * qkq
                Q[k, q] = s * qkp + c * qkq
    for k in range(3):
        W[k] = B[k, k]


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _svd3(A, U, sig, V, B, W, V0, Q, AV, av):
    """A = U·diag(sig)·Vᵀ, sig descending ≥ 0, U and V orthogonal (via the eigenvectors of AᵀA).
    ``V0`` is a warm start (an orthogonal guess of V, e.g. the rest shape's): the Jacobi sweeps run
    on V0ᵀ·AᵀA·V0, which is nearly diagonal when the guess is good. ``av`` is (3,) scratch."""
    for r in range(3):
        for s in range(3):
            AV[r, s] = A[r, 0] * V0[0, s] + A[r, 1] * V0[1, s] + A[r, 2] * V0[2, s]
    for r in range(3):
        for s in range(3):
            acc = 0.0
            for k in range(3):
                acc += AV[k, r] * AV[k, s]
            B[r, s] = acc
    _jacobi_eig3(B, W, Q)
    for r in range(3):
        for s in range(3):
            V[r, s] = V0[r, 0] * Q[0, s] + V0[r, 1] * Q[1, s] + V0[r, 2] * Q[2, s]
    # sort descending
    for i in range(2):
        m = i
        for j in range(i + 1, 3):
            if W[j] > W[m]:
                m = j
        if m != i:
            tmp = W[i]
            W[i] = W[m]
            W[m] = tmp
            for k in range(3):
                tmp = V[k, i]
                V[k, i] = V[k, m]
                V[k, m] = tmp
    # u1
    for r in range(3):
        av[r] = A[r, 0] * V[0, 0] + A[r, 1] * V[1, 0] + A[r, 2] * V[2, 0]
    n1 = np.sqrt(av[0] ** 2 + av[1] ** 2 + av[2] ** 2)
    if n1 > 1e-300:
        for r in range(3):
            U[r, 0] = av[r] / n1
    else:
        U[0, 0], U[1, 0], U[2, 0] = 1.0, 0.0, 0.0
    sig[0] = n1
    # u2: A v2 orthogonalised against u1
    for r in range(3):
        av[r] = A[r, 0] * V[0, 1] + A[r, 1] * V[1, 1] + A[r, 2] * V[2, 1]
    d = av[0] * U[0, 0] + av[1] * U[1, 0] + av[2] * U[2, 0]
    for r in range(3):
        av[r] -= d * U[r, 0]
    n2 = np.sqrt(av[0] ** 2 + av[1] ** 2 + av[2] ** 2)
    if n2 > 1e-14 * n1 and n2 > 1e-300:
        for r in range(3):
            U[r, 1] = av[r] / n2
    else:  # any unit vector orthogonal to u1
        ax = 0 if abs(U[0, 0]) < 0.6 else 1
        for r in range(3):
            av[r] = 1.0 if r == ax else 0.0
        d = av[0] * U[0, 0] + av[1] * U[1, 0] + av[2] * U[2, 0]
        for r in range(3):
            av[r] -= d * U[r, 0]
        ne = np.sqrt(av[0] ** 2 + av[1] ** 2 + av[2] ** 2)
        for r in range(3):
            U[r, 1] = av[r] / ne
        n2 = 0.0
    sig[1] = n2
    # u3 = u1 x u2, sign matched to A v3
    U[0, 2] = U[1, 0] * U[2, 1] - U[2, 0] * U[1, 1]
    U[1, 2] = U[2, 0] * U[0, 1] - U[0, 0] * U[2, 1]
    U[2, 2] = U[0, 0] * U[1, 1] - U[1, 0] * U[0, 1]
    for r in range(3):
        av[r] = A[r, 0] * V[0, 2] + A[r, 1] * V[1, 2] + A[r, 2] * V[2, 2]
    s3 = av[0] * U[0, 2] + av[1] * U[1, 2] + av[2] * U[2, 2]
    if s3 < 0.0:
        for r in range(3):
            U[r, 2] = -U[r, 2]
        s3 = -s3
    sig[2] = s3


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _det3(M):
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
            - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _forward_kernel(E, c, t, V0, official, R, Ut, Vo, st, degenerate):
    n = E.shape[0]
    Q = np.empty((3, 3))
    AV = np.empty((3, 3))
    A = np.empty((3, 3))
    U = np.empty((3, 3))
    V = np.empty((3, 3))
    B = np.empty((3, 3))
    W = np.empty(3)
    sig = np.empty(3)
    av = np.empty(3)
    for i in range(n):
        for r in range(3):
            for s in range(3):
                A[r, s] = E[i, r, s] + c[i, r] * t[i, s]
        _svd3(A, U, sig, V, B, W, V0[i], Q, AV, av)
        degenerate[i] = abs(sig[0] - sig[1]) <= 1e-9
        if official:
            sg0, sg1, sg2 = -1.0, -1.0, 1.0
        else:
            d = _det3(U) * _det3(V)
            sg0, sg1, sg2 = 1.0, 1.0, (1.0 if d >= 0.0 else -1.0)
        for r in range(3):
            Ut[i, r, 0] = sg0 * U[r, 0]
            Ut[i, r, 1] = sg1 * U[r, 1]
            Ut[i, r, 2] = sg2 * U[r, 2]
            for s in range(3):
                Vo[i, r, s] = V[r, s]
        st[i, 0] = sg0 * sig[0]
        st[i, 1] = sg1 * sig[1]
        st[i, 2] = sg2 * sig[2]
        # R0 = Ut V^T ; official R = R0, textbook R = R0^T
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Ut[i, r, k] * V[s, k]
                if official:
                    R[i, r, s] = acc
                else:
                    R[i, s, r] = acc


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _backward_kernel(G, Ut, Vo, st, c, official, dt):
    n = G.shape[0]
    G0 = np.empty((3, 3))
    H = np.empty((3, 3))
    T = np.empty((3, 3))
    K = np.empty((3, 3))
    dS = np.empty((3, 3))
    for i in range(n):
        for r in range(3):
            for s in range(3):
                G0[r, s] = G[i, r, s] if official else G[i, s, r]
        scale = max(abs(st[i, 0]), abs(st[i, 1]), abs(st[i, 2]), 1e-300)
        # H = Ut^T G0 V
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += G0[r, k] * Vo[i, k, s]
                T[r, s] = acc
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Ut[i, k, r] * T[k, s]
                H[r, s] = acc
        for r in range(3):
            for s in range(3):
                if r == s:
                    K[r, s] = 0.0
                else:
                    den = st[i, r] + st[i, s]
                    K[r, s] = (H[r, s] - H[s, r]) / den if abs(den) > 1e-12 * scale else 0.0
        # dS = Ut K V^T
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += K[r, k] * Vo[i, s, k]
                T[r, s] = acc
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Ut[i, r, k] * T[k, s]
                dS[r, s] = acc
        for s in range(3):
            dt[i, s] = dS[0, s] * c[i, 0] + dS[1, s] * c[i, 1] + dS[2, s] * c[i, 2]


def _forward_torch(E, c, t, official: bool):
    S = E + c[:, :, None] * t[:, None, :]
    U, sig, Vh = torch.linalg.svd(S)
    V = Vh.transpose(1, 2)
    degenerate = (sig[:, 0] - sig[:, 1]).abs() <= DEGENERATE_TOL
    if official:
        sg = torch.tensor([-1.0, -1.0, 1.0], dtype=S.dtype, device=S.device).expand(len(S), 3)
    else:
        d = torch.sign(torch.linalg.det(U) * torch.linalg.det(V))
        d = torch.where(d == 0, torch.ones_like(d), d)
        sg = torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1)
    Ut = U * sg[:, None, :]
    st = sig * sg
    R0 = Ut @ Vh
    R = R0 if official else R0.transpose(1, 2)
    return R, Ut, V, st, degenerate


def _backward_torch(G, Ut, V, st, c, official: bool):
    G0 = G if official else G.transpose(1, 2)
    H = Ut.transpose(1, 2) @ G0 @ V
    den = st[:, :, None] + st[:, None, :]
    scale = st.abs().amax(dim=1).clamp_min(1e-300)[:, None, None]
    ok = den.abs() > 1e-12 * scale
    K = torch.where(ok, (H - H.transpose(1, 2)) / torch.where(ok, den, torch.ones_like(den)),
                    torch.zeros_like(H))
    K = K - torch.diag_embed(torch.diagonal(K, dim1=1, dim2=2))
    dS = Ut @ K @ V.transpose(1, 2)
    return (dS * c[:, :, None]).sum(dim=1)


def procrustes_svd(E: torch.Tensor, c: torch.Tensor, t: torch.Tensor, official: bool,
                   V0: torch.Tensor | None = None,
                   use_numba: bool = True) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The rotation and its signed SVD factors for S = E + c·tᵀ, without autograd.

    Returns tensors ``(R (k,3,3), Ut (k,3,3), V (k,3,3), st (k,3), degenerate (k,) bool)`` with
    R₀ = Ut·Vᵀ (R = R₀ for official, R₀ᵀ for textbook) and st the signed singular values.
    """
    if use_numba and t.device.type == "cpu":
        tn = t.detach().to(torch.float64).contiguous().numpy()
        n = len(tn)
        V0n = np.broadcast_to(np.eye(3), (n, 3, 3)) if V0 is None else V0.numpy()
        R = np.empty((n, 3, 3))
        Ut = np.empty((n, 3, 3))
        Vo = np.empty((n, 3, 3))
        st = np.empty((n, 3))
        deg = np.empty(n, dtype=np.bool_)
        _forward_kernel(E.numpy(), c.numpy(), tn, V0n, bool(official), R, Ut, Vo, st, deg)
        return tuple(torch.from_numpy(a) for a in (R, Ut, Vo, st, deg))
    return _forward_torch(E, c, t.detach(), bool(official))


class ProcrustesRotation(torch.autograd.Function):
    """R(t) for S = E + c·tᵀ (see the module docstring). Inputs float64: t (n,3), E (n,3,3),
    c (n,3); returns R (n,3,3) and a bool mask (n,) of degenerate SVDs (|σ₁−σ₂| ≤ 1e-9), where
    the caller should substitute the axis–angle rotation. Differentiable in t only."""

    @staticmethod
    def forward(ctx: Any, t: torch.Tensor, E: torch.Tensor, c: torch.Tensor, official: bool, use_numba: bool,
                V0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        R, Ut, Vo, st, deg = procrustes_svd(E, c, t, official, V0, use_numba)
        ctx.save_for_backward(Ut, Vo, st, c)
        ctx.official = bool(official)
        ctx.use_numba = bool(use_numba) and t.device.type == "cpu"
        ctx.mark_non_differentiable(deg)
        return R, deg

    @staticmethod
    def backward(ctx: Any, gR: torch.Tensor | None,
                 _gdeg: torch.Tensor | None) -> tuple[torch.Tensor | None, ...]:
        Ut, Vo, st, c = ctx.saved_tensors
        if gR is None:
            return None, None, None, None, None, None
        if ctx.use_numba:
            dt = np.empty((len(Ut), 3))
            _backward_kernel(gR.detach().contiguous().numpy(), Ut.numpy(), Vo.numpy(), st.numpy(),
                             c.numpy(), ctx.official, dt)
            dt = torch.from_numpy(dt)
        else:
            dt = _backward_torch(gR, Ut, Vo, st, c, ctx.official)
        return dt, None, None, None, None, None


def axis_angle_rotation(n: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """The rotation taking unit ``n`` to unit ``t`` about n×t, in closed form
    R = c·I + [v]× + v·vᵀ/(1 + c + 1e-6), v = n×t, c = n·t (the official fallback).
    Shapes (k,3) → (k,3,3); differentiable in both."""
    v = torch.cross(n, t, dim=1)
    cth = (n * t).sum(1)
    z = torch.zeros_like(cth)
    vx = torch.stack([torch.stack([z, -v[:, 2], v[:, 1]], 1),
                      torch.stack([v[:, 2], z, -v[:, 0]], 1),
                      torch.stack([-v[:, 1], v[:, 0], z], 1)], 1)
    eye = torch.eye(3, dtype=n.dtype, device=n.device)
    return (cth[:, None, None] * eye + vx
            + v[:, :, None] * v[:, None, :] / (1.0 + cth + 1e-6)[:, None, None])


def procrustes_rotations(E: torch.Tensor, c: torch.Tensor, t: torch.Tensor, n: torch.Tensor, *,
                         official: bool = True, always_axis_angle: torch.Tensor | None = None,
                         use_numba: bool = True, warm_start: torch.Tensor | None = None
                         ) -> torch.Tensor:
    """Per-vertex rotations of the local step, with both guards.

    Parameters
    ----------
    E : (k,3,3) float64, the constant edge covariances (signed per mode).
    c : (k,3) float64, λ·A_i·n_i.
    t : (k,3) float64 unit target normals (differentiable).
    n : (k,3) float64 unit rest normals (for the axis–angle fallback).
    official : the official (U·diag(−1,−1,1)·Vᵀ) or the textbook convention.
    always_axis_angle : (k,) bool, vertices that always use the axis–angle rotation (the rest
        guard: where R(t = n) ≠ I).
    warm_start : (k,3,3) float64 CPU tensor, optional guess of the right singular vectors (speeds
        up the CPU kernel; the result does not depend on it beyond round-off).

    Returns
    -------
    (k,3,3) float64 rotations, differentiable in t.

    Example
    -------
    >>> R = procrustes_rotations(E, c, n, n)   # doctest: +SKIP  (≈ identity at rest)
    """
    R, deg = ProcrustesRotation.apply(t, E, c, official, use_numba, warm_start)
    mask = deg if always_axis_angle is None else (deg | always_axis_angle)
    idx = torch.nonzero(mask).reshape(-1)
    if idx.numel():
        R = R.index_copy(0, idx, axis_angle_rotation(n[idx], t[idx]))
    return R
