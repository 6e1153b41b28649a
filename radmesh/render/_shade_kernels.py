"""Numba kernels of the fused per-pixel shading of ``render_views`` (CPU backend).

Forward, per covered pixel (view b, triangle f, barycentrics u, v, w = 1-u-v):
    ns~ = u·N[i0] + v·N[i1] + w·N[i2]          (interpolated smooth normal)
    p   = u·P[i0] + v·P[i1] + w·P[i2]          (world position)
    vd  = unit(campos_b - p), s = sign(G[f]·vd) (two-sided: flip toward the viewer)
    ng  = s·G[f], ns = unit(s·ns~)
    t   = clamp((vd·ns)/0.1, 0, 1), n = unit(ng + t·(ns - ng))   (grazing bend)
    ld  = unit(light_b - p), lam = max(0, n·ld)
    rgb = albedo · lam · power_b / π, alpha = 1
Background pixels get (bg, 0). The backward rescans the covered pixels and writes d/du, d/dv
(into a (B,H,W,2) buffer for the rasterize backward) and per-view vertex/face gradient buffers
(summed over views by the caller, so views run in parallel without races).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

GRAZING = 0.1


@njit(nogil=True, parallel=True, cache=True, fastmath=False)
def shade_forward_kernel(rast, tri, N, P, G, campos, lightpos, power, albedo, use_colors, bg,
                         out):
    """``rast`` (B,H,W,4) f32; ``N``,``P`` (V,3) f32; ``G`` (F,3) unit face normals;
    ``campos``/``lightpos`` (B,3); ``power`` (B,); ``albedo`` (V,3) (used if ``use_colors``);
    ``bg`` (3,); ``out`` (B,H,W,4) f32."""
    B, H, W, _ = rast.shape
    inv_pi = 1.0 / math.pi
    for b in prange(B):
        cx = campos[b, 0]; cy = campos[b, 1]; cz = campos[b, 2]
        lx = lightpos[b, 0]; ly = lightpos[b, 1]; lz = lightpos[b, 2]
        k = power[b] * inv_pi
        for py in range(H):
            for px in range(W):
                fid = int(rast[b, py, px, 3]) - 1
                if fid < 0:
                    out[b, py, px, 0] = bg[0]
                    out[b, py, px, 1] = bg[1]
                    out[b, py, px, 2] = bg[2]
                    out[b, py, px, 3] = 0.0
                    continue
                u = np.float64(rast[b, py, px, 0])
                v = np.float64(rast[b, py, px, 1])
                w = 1.0 - u - v
                i0 = tri[fid, 0]; i1 = tri[fid, 1]; i2 = tri[fid, 2]
                nx = u * N[i0, 0] + v * N[i1, 0] + w * N[i2, 0]
                ny = u * N[i0, 1] + v * N[i1, 1] + w * N[i2, 1]
                nz = u * N[i0, 2] + v * N[i1, 2] + w * N[i2, 2]
                qx = u * P[i0, 0] + v * P[i1, 0] + w * P[i2, 0]
                qy = u * P[i0, 1] + v * P[i1, 1] + w * P[i2, 1]
                qz = u * P[i0, 2] + v * P[i1, 2] + w * P[i2, 2]
                vx = cx - qx; vy = cy - qy; vz = cz - qz
                vl = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-12)
                vx /= vl; vy /= vl; vz /= vl
                gx = G[fid, 0]; gy = G[fid, 1]; gz = G[fid, 2]
                s = 1.0 if (gx * vx + gy * vy + gz * vz) >= 0.0 else -1.0
                gx *= s; gy *= s; gz *= s
                nx *= s; ny *= s; nz *= s
                nl = max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
                nx /= nl; ny /= nl; nz /= nl
                t = min(max((vx * nx + vy * ny + vz * nz) / GRAZING, 0.0), 1.0)
                mx = gx + t * (nx - gx); my = gy + t * (ny - gy); mz = gz + t * (nz - gz)
                ml = max(math.sqrt(mx * mx + my * my + mz * mz), 1e-12)
                mx /= ml; my /= ml; mz /= ml
                ax = lx - qx; ay = ly - qy; az = lz - qz
                al = max(math.sqrt(ax * ax + ay * ay + az * az), 1e-12)
                lam = max((mx * ax + my * ay + mz * az) / al, 0.0) * k
                if use_colors:
                    for c in range(3):
                        out[b, py, px, c] = (u * albedo[i0, c] + v * albedo[i1, c]
                                             + w * albedo[i2, c]) * lam
                else:
                    out[b, py, px, 0] = 0.5 * lam
                    out[b, py, px, 1] = 0.5 * lam
                    out[b, py, px, 2] = 0.5 * lam
                out[b, py, px, 3] = 1.0


@njit(nogil=True, parallel=True, cache=True, fastmath=False)
def shade_backward_kernel(rast, tri, N, P, G, campos, lightpos, power, grad_out,
                          grad_uv, gN, gP, gG):
    """Gradients of the gray-albedo shading. ``grad_out`` (B,H,W,4); writes channels 0, 1 of
    ``grad_uv`` (B,H,W,C>=2, zeroed) and accumulates ``gN``/``gP`` (B,V,3), ``gG`` (B,F,3), all float64 zeroed."""
    B, H, W, _ = rast.shape
    inv_pi = 1.0 / math.pi
    for b in prange(B):
        cx = campos[b, 0]; cy = campos[b, 1]; cz = campos[b, 2]
        lx = lightpos[b, 0]; ly = lightpos[b, 1]; lz = lightpos[b, 2]
        k = power[b] * inv_pi
        for py in range(H):
            for px in range(W):
                fid = int(rast[b, py, px, 3]) - 1
                if fid < 0:
                    continue
                g_lam = 0.5 * k * (np.float64(grad_out[b, py, px, 0]) + grad_out[b, py, px, 1]
                                   + grad_out[b, py, px, 2])
                if g_lam == 0.0:
                    continue
                u = np.float64(rast[b, py, px, 0])
                v = np.float64(rast[b, py, px, 1])
                w = 1.0 - u - v
                i0 = tri[fid, 0]; i1 = tri[fid, 1]; i2 = tri[fid, 2]
                # ---- recompute the forward
                rnx = u * N[i0, 0] + v * N[i1, 0] + w * N[i2, 0]
                rny = u * N[i0, 1] + v * N[i1, 1] + w * N[i2, 1]
                rnz = u * N[i0, 2] + v * N[i1, 2] + w * N[i2, 2]
                qx = u * P[i0, 0] + v * P[i1, 0] + w * P[i2, 0]
                qy = u * P[i0, 1] + v * P[i1, 1] + w * P[i2, 1]
                qz = u * P[i0, 2] + v * P[i1, 2] + w * P[i2, 2]
                vx = cx - qx; vy = cy - qy; vz = cz - qz
                vl = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-12)
                vx /= vl; vy /= vl; vz /= vl
                gx = G[fid, 0]; gy = G[fid, 1]; gz = G[fid, 2]
                s = 1.0 if (gx * vx + gy * vy + gz * vz) >= 0.0 else -1.0
                gx *= s; gy *= s; gz *= s
                nx = rnx * s; ny = rny * s; nz = rnz * s
                nl = max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
                nx /= nl; ny /= nl; nz /= nl
                dv = (vx * nx + vy * ny + vz * nz) / GRAZING
                t = min(max(dv, 0.0), 1.0)
                mx0 = gx + t * (nx - gx); my0 = gy + t * (ny - gy); mz0 = gz + t * (nz - gz)
                ml = max(math.sqrt(mx0 * mx0 + my0 * my0 + mz0 * mz0), 1e-12)
                mx = mx0 / ml; my = my0 / ml; mz = mz0 / ml
                ax = lx - qx; ay = ly - qy; az = lz - qz
                al = max(math.sqrt(ax * ax + ay * ay + az * az), 1e-12)
                ax /= al; ay /= al; az /= al
                dl = mx * ax + my * ay + mz * az
                if dl <= 0.0:
                    continue
                # ---- backward
                # lam = dl·k: g_m_unit = g_lam·ld, g_ld = g_lam·m
                gmx = g_lam * ax; gmy = g_lam * ay; gmz = g_lam * az
                gax = g_lam * mx; gay = g_lam * my; gaz = g_lam * mz
                # ld = unit(L - p)
                d = ax * gax + ay * gay + az * gaz
                gpx = -(gax - ax * d) / al
                gpy = -(gay - ay * d) / al
                gpz = -(gaz - az * d) / al
                # m = unit(m0)
                d = mx * gmx + my * gmy + mz * gmz
                g0x = (gmx - mx * d) / ml; g0y = (gmy - my * d) / ml; g0z = (gmz - mz * d) / ml
                # m0 = ng + t (ns - ng)
                ggx = g0x * (1.0 - t); ggy = g0y * (1.0 - t); ggz = g0z * (1.0 - t)
                gnx = g0x * t; gny = g0y * t; gnz = g0z * t
                gvx = 0.0; gvy = 0.0; gvz = 0.0
                if dv > 0.0 and dv < 1.0:
                    gt = (g0x * (nx - gx) + g0y * (ny - gy) + g0z * (nz - gz)) / GRAZING
                    gnx += gt * vx; gny += gt * vy; gnz += gt * vz
                    gvx = gt * nx; gvy = gt * ny; gvz = gt * nz
                # ns = unit(s·ns~)
                d = nx * gnx + ny * gny + nz * gnz
                grx = s * (gnx - nx * d) / nl
                gry = s * (gny - ny * d) / nl
                grz = s * (gnz - nz * d) / nl
                # vd = unit(c - p)
                d = vx * gvx + vy * gvy + vz * gvz
                gpx -= (gvx - vx * d) / vl
                gpy -= (gvy - vy * d) / vl
                gpz -= (gvz - vz * d) / vl
                gG[b, fid, 0] += s * ggx
                gG[b, fid, 1] += s * ggy
                gG[b, fid, 2] += s * ggz
                # interpolation: attributes and barycentrics
                gN[b, i0, 0] += u * grx; gN[b, i0, 1] += u * gry; gN[b, i0, 2] += u * grz
                gN[b, i1, 0] += v * grx; gN[b, i1, 1] += v * gry; gN[b, i1, 2] += v * grz
                gN[b, i2, 0] += w * grx; gN[b, i2, 1] += w * gry; gN[b, i2, 2] += w * grz
                gP[b, i0, 0] += u * gpx; gP[b, i0, 1] += u * gpy; gP[b, i0, 2] += u * gpz
                gP[b, i1, 0] += v * gpx; gP[b, i1, 1] += v * gpy; gP[b, i1, 2] += v * gpz
                gP[b, i2, 0] += w * gpx; gP[b, i2, 1] += w * gpy; gP[b, i2, 2] += w * gpz
                gu = 0.0
                gv = 0.0
                for c in range(3):
                    gu += (grx if c == 0 else (gry if c == 1 else grz)) * (N[i0, c] - N[i2, c])
                    gv += (grx if c == 0 else (gry if c == 1 else grz)) * (N[i1, c] - N[i2, c])
                    gq = gpx if c == 0 else (gpy if c == 1 else gpz)
                    gu += gq * (P[i0, c] - P[i2, c])
                    gv += gq * (P[i1, c] - P[i2, c])
                grad_uv[b, py, px, 0] = gu
                grad_uv[b, py, px, 1] = gv


@njit(nogil=True, cache=True, fastmath=False)
def normals_forward_kernel(V, F, vn, fn, vsum_len, fn_len):
    """Unit area-weighted vertex normals ``vn`` (V,3) and unit face normals ``fn`` (F,3)
    (degenerate → (0,0,1)); also the norms needed by the backward."""
    nv = V.shape[0]
    acc = np.zeros((nv, 3))
    for f in range(F.shape[0]):
        i0 = F[f, 0]; i1 = F[f, 1]; i2 = F[f, 2]
        e1x = V[i1, 0] - V[i0, 0]; e1y = V[i1, 1] - V[i0, 1]; e1z = V[i1, 2] - V[i0, 2]
        e2x = V[i2, 0] - V[i0, 0]; e2y = V[i2, 1] - V[i0, 1]; e2z = V[i2, 2] - V[i0, 2]
        cx = e1y * e2z - e1z * e2y
        cy = e1z * e2x - e1x * e2z
        cz = e1x * e2y - e1y * e2x
        for i in (i0, i1, i2):
            acc[i, 0] += cx; acc[i, 1] += cy; acc[i, 2] += cz
        ln = math.sqrt(cx * cx + cy * cy + cz * cz)
        fn_len[f] = ln
        if ln > 1e-20:
            fn[f, 0] = cx / ln; fn[f, 1] = cy / ln; fn[f, 2] = cz / ln
        else:
            fn[f, 0] = 0.0; fn[f, 1] = 0.0; fn[f, 2] = 1.0
    for i in range(nv):
        ln = math.sqrt(acc[i, 0] ** 2 + acc[i, 1] ** 2 + acc[i, 2] ** 2)
        vsum_len[i] = ln
        if ln > 1e-20:
            vn[i, 0] = acc[i, 0] / ln; vn[i, 1] = acc[i, 1] / ln; vn[i, 2] = acc[i, 2] / ln
        else:
            vn[i, 0] = 0.0; vn[i, 1] = 0.0; vn[i, 2] = 1.0


@njit(nogil=True, cache=True, fastmath=False)
def normals_backward_kernel(V, F, vn, fn, vsum_len, fn_len, g_vn, g_fn, g_V):
    """Backward of :func:`normals_forward_kernel`; accumulates into ``g_V`` (V,3) float64."""
    nv = V.shape[0]
    gs = np.zeros((nv, 3))
    for i in range(nv):
        ln = vsum_len[i]
        if ln > 1e-20:
            d = vn[i, 0] * g_vn[i, 0] + vn[i, 1] * g_vn[i, 1] + vn[i, 2] * g_vn[i, 2]
            for c in range(3):
                gs[i, c] = (g_vn[i, c] - vn[i, c] * d) / ln
    for f in range(F.shape[0]):
        i0 = F[f, 0]; i1 = F[f, 1]; i2 = F[f, 2]
        gcx = gs[i0, 0] + gs[i1, 0] + gs[i2, 0]
        gcy = gs[i0, 1] + gs[i1, 1] + gs[i2, 1]
        gcz = gs[i0, 2] + gs[i1, 2] + gs[i2, 2]
        ln = fn_len[f]
        if ln > 1e-20:
            d = fn[f, 0] * g_fn[f, 0] + fn[f, 1] * g_fn[f, 1] + fn[f, 2] * g_fn[f, 2]
            gcx += (g_fn[f, 0] - fn[f, 0] * d) / ln
            gcy += (g_fn[f, 1] - fn[f, 1] * d) / ln
            gcz += (g_fn[f, 2] - fn[f, 2] * d) / ln
        e1x = V[i1, 0] - V[i0, 0]; e1y = V[i1, 1] - V[i0, 1]; e1z = V[i1, 2] - V[i0, 2]
        e2x = V[i2, 0] - V[i0, 0]; e2y = V[i2, 1] - V[i0, 1]; e2z = V[i2, 2] - V[i0, 2]
        # c = e1 x e2: g_e1 = e2 x g_c, g_e2 = g_c x e1
        g1x = e2y * gcz - e2z * gcy; g1y = e2z * gcx - e2x * gcz; g1z = e2x * gcy - e2y * gcx
        g2x = gcy * e1z - gcz * e1y; g2y = gcz * e1x - gcx * e1z; g2z = gcx * e1y - gcy * e1x
        g_V[i1, 0] += g1x; g_V[i1, 1] += g1y; g_V[i1, 2] += g1z
        g_V[i2, 0] += g2x; g_V[i2, 1] += g2y; g_V[i2, 2] += g2z
        g_V[i0, 0] -= g1x + g2x; g_V[i0, 1] -= g1y + g2y; g_V[i0, 2] -= g1z + g2z


@njit(nogil=True, cache=True, fastmath=False)
def project_kernel(V, mvp, pos):
    """``pos[b, i] = mvp[b] @ [V[i], 1]`` as float32 (B,V,4); V (V,3) float64, mvp (B,4,4)."""
    B = mvp.shape[0]
    for b in range(B):
        for i in range(V.shape[0]):
            for r in range(4):
                pos[b, i, r] = (mvp[b, r, 0] * V[i, 0] + mvp[b, r, 1] * V[i, 1]
                                + mvp[b, r, 2] * V[i, 2] + mvp[b, r, 3])


@njit(nogil=True, cache=True, fastmath=False)
def project_backward_kernel(grad_pos, mvp, gV):
    """``gV[i, c] += Σ_b Σ_r grad_pos[b, i, r] · mvp[b, r, c]`` (c < 3)."""
    B = mvp.shape[0]
    for b in range(B):
        for i in range(gV.shape[0]):
            for r in range(4):
                g = grad_pos[b, i, r]
                if g != 0.0:
                    gV[i, 0] += g * mvp[b, r, 0]
                    gV[i, 1] += g * mvp[b, r, 1]
                    gV[i, 2] += g * mvp[b, r, 2]
