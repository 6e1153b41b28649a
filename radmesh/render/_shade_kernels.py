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


@njit(parallel=True, cache=True, fastmath=False)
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


@njit(parallel=True, cache=True, fastmath=False)
def shade_backward_kernel(rast, tri, N, P, G, campos, lightpos, power, grad_out,
                          grad_uv, gN, gP, gG):
    """Gradients of the gray-albedo shading. ``grad_out`` (B,H,W,4); writes ``grad_uv``
    (B,H,W,2) and accumulates ``gN``/``gP`` (B,V,3), ``gG`` (B,F,3), all float64 zeroed."""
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
