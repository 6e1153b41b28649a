"""The spokes-and-rims right-hand side B(ΔM) of the global step, as a custom autograd Function.

For the free vertex a of face f = (a,b,c): b_a += (ΔM_a + ΔM_b + ΔM_c)·g_{f,a}, with the constant
per-corner vector g_{f,a} = κ_ab(v_a − v_b) + κ_ca(v_a − v_c), κ = ω/(faces on the edge)/3 (the
face-averaged Σ_f/3 of the official spokes-and-rims right-hand side, docs/method.md "The global
step"). The map is linear in ΔM; its backward is the
transpose. CPU uses fused numba kernels, other devices torch gathers/scatters.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import torch


@numba.njit(nogil=True, cache=True)
def _rhs_forward(dM, face_act, corner_face, corner_g, corner_row, b):
    for k in range(corner_face.shape[0]):
        f = corner_face[k]
        a0 = face_act[f, 0]
        a1 = face_act[f, 1]
        a2 = face_act[f, 2]
        row = corner_row[k]
        for r in range(3):
            acc = 0.0
            for s in range(3):
                acc += (dM[a0, r, s] + dM[a1, r, s] + dM[a2, r, s]) * corner_g[k, s]
            b[row, r] += acc


@numba.njit(nogil=True, cache=True)
def _rhs_backward(gb, face_act, corner_face, corner_g, corner_row, gdM):
    for k in range(corner_face.shape[0]):
        f = corner_face[k]
        row = corner_row[k]
        for j in range(3):
            a = face_act[f, j]
            for r in range(3):
                gr = gb[row, r]
                for s in range(3):
                    gdM[a, r, s] += gr * corner_g[k, s]


class RHSAssemble(torch.autograd.Function):
    """b (n_free,3) = B(ΔM) for ΔM (k+1,3,3) float64 (the last row a zero pad)."""

    @staticmethod
    def forward(ctx: Any, dM: torch.Tensor, face_act: torch.Tensor, corner_face: torch.Tensor,
                corner_g: torch.Tensor, corner_row: torch.Tensor, n_free: int) -> torch.Tensor:
        ctx.consts = (face_act, corner_face, corner_g, corner_row)
        ctx.n_in = dM.shape[0]
        if dM.device.type == "cpu":
            b = np.zeros((n_free, 3))
            _rhs_forward(dM.detach().contiguous().numpy(), face_act.numpy(), corner_face.numpy(),
                         corner_g.numpy(), corner_row.numpy(), b)
            return torch.from_numpy(b)
        sig = dM[face_act[:, 0]] + dM[face_act[:, 1]] + dM[face_act[:, 2]]
        y = (sig[corner_face] * corner_g[:, None, :]).sum(-1)
        return torch.zeros(n_free, 3, dtype=dM.dtype, device=dM.device).index_add(0, corner_row, y)

    @staticmethod
    def backward(ctx: Any, gb: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        face_act, corner_face, corner_g, corner_row = ctx.consts
        if gb.device.type == "cpu":
            gdM = np.zeros((ctx.n_in, 3, 3))
            _rhs_backward(gb.detach().contiguous().numpy(), face_act.numpy(), corner_face.numpy(),
                          corner_g.numpy(), corner_row.numpy(), gdM)
            gdM = torch.from_numpy(gdM)
        else:
            outer = gb[corner_row][:, :, None] * corner_g[:, None, :]        # (C,3,3)
            gsig = torch.zeros(face_act.shape[0], 3, 3, dtype=gb.dtype, device=gb.device)
            gsig = gsig.index_add(0, corner_face, outer)
            gdM = torch.zeros(ctx.n_in, 3, 3, dtype=gb.dtype, device=gb.device)
            for j in range(3):
                gdM = gdM.index_add(0, face_act[:, j], gsig)
        return gdM, None, None, None, None, None


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _transform_rhs_forward(R, s, face_act, corner_face, corner_g, corner_row, n_act, b):
    """b[row_k] += (Σ_j ΔM_{a_j})·g_k with ΔM_a = diag(s_a)·R_a − I; corners grouped by face
    (``corner_face`` non-decreasing), so each face's sum is formed once, in registers."""
    sig = np.empty((3, 3))
    nc = corner_face.shape[0]
    k = 0
    for f in range(face_act.shape[0]):
        for r in range(3):
            for c in range(3):
                sig[r, c] = 0.0
        for j in range(3):
            a = face_act[f, j]
            if a == n_act:
                continue
            for r in range(3):
                sr = s[a, r]
                for c in range(3):
                    sig[r, c] += sr * R[a, r, c]
                sig[r, r] -= 1.0
        while k < nc and corner_face[k] == f:
            row = corner_row[k]
            g0 = corner_g[k, 0]
            g1 = corner_g[k, 1]
            g2 = corner_g[k, 2]
            for r in range(3):
                b[row, r] += sig[r, 0] * g0 + sig[r, 1] * g1 + sig[r, 2] * g2
            k += 1


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _transform_rhs_backward(gb, R, s, face_act, corner_face, corner_g, corner_row, n_act, gR, gs):
    """The transpose of :func:`_transform_rhs_forward`: fills gR (k,3,3) and gs (k,3)."""
    gsig = np.empty((3, 3))
    gdM = np.zeros((n_act, 3, 3))
    nc = corner_face.shape[0]
    k = 0
    for f in range(face_act.shape[0]):
        for r in range(3):
            for c in range(3):
                gsig[r, c] = 0.0
        while k < nc and corner_face[k] == f:
            row = corner_row[k]
            for r in range(3):
                gr = gb[row, r]
                for c in range(3):
                    gsig[r, c] += gr * corner_g[k, c]
            k += 1
        for j in range(3):
            a = face_act[f, j]
            if a == n_act:
                continue
            for r in range(3):
                for c in range(3):
                    gdM[a, r, c] += gsig[r, c]
    for a in range(n_act):                   # ΔM = diag(s)·R − I: one sequential pass
        for r in range(3):
            sr = s[a, r]
            acc = 0.0
            for c in range(3):
                gR[a, r, c] = sr * gdM[a, r, c]
                acc += gdM[a, r, c] * R[a, r, c]
            gs[a, r] = acc


class TransformRHS(torch.autograd.Function):
    """b (n_free,3) = B(ΔM) with ΔM_a = diag(s_a)·R_a − I built inside (one fused pass on CPU).

    Inputs: R (k,3,3) and s (k,3) float64 (the active vertices' rotations and clamped scales) and
    the constant index arrays of :class:`RHSAssemble` (``face_act`` uses k as the zero pad; the
    corners must be grouped by face, ``corner_face`` non-decreasing, as the deformer builds them).
    Differentiable in R and s; other devices go through torch ops and :class:`RHSAssemble`.
    """

    @staticmethod
    def forward(ctx: Any, R: torch.Tensor, s: torch.Tensor, face_act: torch.Tensor, corner_face: torch.Tensor,
                corner_g: torch.Tensor, corner_row: torch.Tensor, n_free: int) -> torch.Tensor:
        ctx.consts = (face_act, corner_face, corner_g, corner_row)
        ctx.save_for_backward(R, s)
        b = np.zeros((n_free, 3))
        _transform_rhs_forward(R.detach().contiguous().numpy(), s.detach().contiguous().numpy(),
                               face_act.numpy(), corner_face.numpy(), corner_g.numpy(),
                               corner_row.numpy(), R.shape[0], b)
        return torch.from_numpy(b)

    @staticmethod
    def backward(ctx: Any, gb: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        face_act, corner_face, corner_g, corner_row = ctx.consts
        R, s = ctx.saved_tensors
        gR = np.empty((R.shape[0], 3, 3))
        gs = np.empty((R.shape[0], 3))
        _transform_rhs_backward(gb.detach().contiguous().numpy(), R.detach().contiguous().numpy(),
                                s.detach().contiguous().numpy(), face_act.numpy(),
                                corner_face.numpy(), corner_g.numpy(), corner_row.numpy(),
                                R.shape[0], gR, gs)
        # fixed scales (deform.scale = false: ones without a gradient) get None, not zeros
        gs_out = torch.from_numpy(gs) if ctx.needs_input_grad[1] else None
        return torch.from_numpy(gR), gs_out, None, None, None, None, None


def transform_rhs(R: torch.Tensor, s: torch.Tensor, face_act: torch.Tensor,
                  corner_face: torch.Tensor, corner_g: torch.Tensor, corner_row: torch.Tensor,
                  n_free: int) -> torch.Tensor:
    """The global-step RHS b (n_free,3) float64 from rotations R (k,3,3) and scales s (k,3).

    CPU: the fused :class:`TransformRHS`; elsewhere ΔM = s·R − I (plus a zero pad row) in torch
    and :class:`RHSAssemble`. Same value either way, differentiable in R and s.
    """
    if R.device.type == "cpu":
        return TransformRHS.apply(R, s, face_act, corner_face, corner_g, corner_row, n_free)
    dM = s[:, :, None] * R - torch.eye(3, dtype=R.dtype, device=R.device)
    dM = torch.cat([dM, dM.new_zeros(1, 3, 3)], 0)
    return RHSAssemble.apply(dM, face_act, corner_face, corner_g, corner_row, n_free)
