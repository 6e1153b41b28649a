"""Pure-torch visibility pass: the zero-dependency reference of the numba z-buffer.

Same rules as :func:`radmesh.render._kernels.zbuffer_kernel` (pixel centres, inclusive edges,
z/w in [-1, 1], nearest wins, lower triangle index on exact ties), vectorised over
(triangle, bounding-box pixel) candidates in chunks. Used by tests and ``bench/render_bench.py``.
"""

from __future__ import annotations

import torch


def visibility_torch(pos: torch.Tensor, tri: torch.Tensor, H: int, W: int,
                     chunk: int = 4_000_000) -> torch.Tensor:
    """Triangle index per pixel (B,H,W) int64, -1 on background.

    ``pos`` (B,V,4) float clip space, ``tri`` (F,3) integer.
    """
    B = pos.shape[0]
    tri = tri.long()
    out = torch.full((B, H, W), -1, dtype=torch.long)
    if tri.shape[0] == 0:
        return out
    p = pos.detach().double().cpu()
    for b in range(B):
        c = p[b][tri]  # (F,3,4)
        w = c[..., 3]
        ok = (w > 1e-9).all(1)
        sx = (c[..., 0] / w + 1.0) * 0.5 * W
        sy = (c[..., 1] / w + 1.0) * 0.5 * H
        zw = c[..., 2] / w
        area = ((sx[:, 1] - sx[:, 0]) * (sy[:, 2] - sy[:, 0])
                - (sy[:, 1] - sy[:, 0]) * (sx[:, 2] - sx[:, 0]))
        x_lo = torch.ceil(sx.min(1).values - 0.5).clamp(min=0)
        x_hi = torch.floor(sx.max(1).values - 0.5).clamp(max=W - 1)
        y_lo = torch.ceil(sy.min(1).values - 0.5).clamp(min=0)
        y_hi = torch.floor(sy.max(1).values - 0.5).clamp(max=H - 1)
        ok &= (area != 0) & torch.isfinite(area) & (x_lo <= x_hi) & (y_lo <= y_hi)
        fid = torch.nonzero(ok).squeeze(1)
        bw = (x_hi - x_lo + 1)[fid].long()
        bh = (y_hi - y_lo + 1)[fid].long()
        cnt = bw * bh
        depth = torch.full((H * W,), float("inf"), dtype=torch.float64)
        cand_pix, cand_f, cand_z = [], [], []
        start = 0
        csum = torch.cumsum(cnt, 0)
        while start < fid.shape[0]:
            base = csum[start - 1] if start else torch.tensor(0)
            stop = int(torch.searchsorted(csum, base + chunk, right=True))
            stop = max(stop, start + 1)
            f = fid[start:stop]
            n = cnt[start:stop]
            rep = torch.repeat_interleave(torch.arange(f.shape[0]), n)
            local = torch.arange(int(n.sum())) - torch.repeat_interleave(torch.cumsum(n, 0) - n, n)
            fr = f[rep]
            px = x_lo[fr].long() + local % bw[start:stop][rep]
            py = y_lo[fr].long() + torch.div(local, bw[start:stop][rep], rounding_mode="floor")
            cx = px.double() + 0.5
            cy = py.double() + 0.5
            X, Y, Z, A = sx[fr], sy[fr], zw[fr], area[fr]
            e0 = (X[:, 1] - cx) * (Y[:, 2] - cy) - (Y[:, 1] - cy) * (X[:, 2] - cx)
            e1 = (X[:, 2] - cx) * (Y[:, 0] - cy) - (Y[:, 2] - cy) * (X[:, 0] - cx)
            e2 = (X[:, 0] - cx) * (Y[:, 1] - cy) - (Y[:, 0] - cy) * (X[:, 1] - cx)
            pos_in = (e0 >= 0) & (e1 >= 0) & (e2 >= 0)
            neg_in = (e0 <= 0) & (e1 <= 0) & (e2 <= 0)
            inside = torch.where(A > 0, pos_in, neg_in)
            z = (e0 * Z[:, 0] + e1 * Z[:, 1] + e2 * Z[:, 2]) * (1.0 / A)
            inside &= (z >= -1) & (z <= 1)
            pix = (py * W + px)[inside]
            cand_pix.append(pix)
            cand_f.append(fr[inside])
            cand_z.append(z[inside])
            start = stop
        pix = torch.cat(cand_pix)
        fr = torch.cat(cand_f)
        z = torch.cat(cand_z)
        depth.scatter_reduce_(0, pix, z, reduce="amin")
        win = z == depth[pix]
        ids = torch.full((H * W,), torch.iinfo(torch.long).max, dtype=torch.long)
        ids.scatter_reduce_(0, pix[win], fr[win], reduce="amin")
        ids[ids == torch.iinfo(torch.long).max] = -1
        out[b] = ids.view(H, W)
    return out
