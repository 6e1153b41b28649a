"""The spokes-and-rims right-hand side B(ΔM) of the global step, as a custom autograd Function.

For the free vertex a of face f = (a,b,c): b_a += (ΔM_a + ΔM_b + ΔM_c)·g_{f,a}, with the constant
per-corner vector g_{f,a} = κ_ab(v_a − v_b) + κ_ca(v_a − v_c), κ = ω/(faces on the edge)/3 (the
face-averaged Σ_f/3 of the research note §2.3). The map is linear in ΔM; its backward is the
transpose. CPU uses fused numba kernels, other devices torch gathers/scatters.
"""

from __future__ import annotations

import numba
import numpy as np
import torch


@numba.njit(cache=True)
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


@numba.njit(cache=True)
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
    def forward(ctx, dM, face_act, corner_face, corner_g, corner_row, n_free: int):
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
    def backward(ctx, gb):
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
