"""Numba kernels of the CPU backend: z-buffer visibility, the per-pixel barycentric pass and its
backward, and the antialias discontinuity scan (forward and backward).

All kernels take float32 clip-space positions ``pos (B,V,4)`` and int32 triangles ``tri (F,3)``,
compute in float64 and are parallel over views (``prange``): every view writes only its own image
slice and its own ``grad_pos[b]`` slice, so no atomics are needed.

Screen convention (shared by every kernel): pixel ``(px, py)`` has its centre at NDC
``((2px+1)/W - 1, (2py+1)/H - 1)``, i.e. at screen coordinates ``(px+0.5, py+0.5)`` where
``sx = (x/w + 1)·W/2``. Row 0 is NDC y = -1 (the bottom row), as in OpenGL and nvdiffrast.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_W_EPS = 1e-9  # vertices with w below this are behind the eye: their triangles are skipped


@njit(nogil=True, parallel=True, cache=True, fastmath=False)
def zbuffer_kernel(pos, tri, H, W, ids, depth):
    """Fill ``ids (B,H,W) int32`` (triangle index, -1 background) and ``depth (B,H,W) float64``
    (z/w, +inf background; both are initialised here) by a nearest-z/w test. Inclusive edges, no culling, z/w clipped to
    [-1, 1]; on exact depth ties the lower triangle index wins."""
    B = pos.shape[0]
    F = tri.shape[0]
    for b in prange(B):
        for py in range(H):
            for px in range(W):
                ids[b, py, px] = -1
                depth[b, py, px] = np.inf
        for f in range(F):
            i0 = tri[f, 0]
            i1 = tri[f, 1]
            i2 = tri[f, 2]
            w0 = np.float64(pos[b, i0, 3])
            w1 = np.float64(pos[b, i1, 3])
            w2 = np.float64(pos[b, i2, 3])
            if w0 <= _W_EPS or w1 <= _W_EPS or w2 <= _W_EPS:
                continue
            sx0 = (pos[b, i0, 0] / w0 + 1.0) * 0.5 * W
            sy0 = (pos[b, i0, 1] / w0 + 1.0) * 0.5 * H
            sx1 = (pos[b, i1, 0] / w1 + 1.0) * 0.5 * W
            sy1 = (pos[b, i1, 1] / w1 + 1.0) * 0.5 * H
            sx2 = (pos[b, i2, 0] / w2 + 1.0) * 0.5 * W
            sy2 = (pos[b, i2, 1] / w2 + 1.0) * 0.5 * H
            area = (sx1 - sx0) * (sy2 - sy0) - (sy1 - sy0) * (sx2 - sx0)
            if area == 0.0 or not np.isfinite(area):
                continue
            z0 = pos[b, i0, 2] / w0
            z1 = pos[b, i1, 2] / w1
            z2 = pos[b, i2, 2] / w2
            xmin = min(sx0, min(sx1, sx2))
            xmax = max(sx0, max(sx1, sx2))
            ymin = min(sy0, min(sy1, sy2))
            ymax = max(sy0, max(sy1, sy2))
            x_lo = max(int(np.ceil(xmin - 0.5)), 0)
            x_hi = min(int(np.floor(xmax - 0.5)), W - 1)
            y_lo = max(int(np.ceil(ymin - 0.5)), 0)
            y_hi = min(int(np.floor(ymax - 0.5)), H - 1)
            if x_lo > x_hi or y_lo > y_hi:
                continue
            inv_area = 1.0 / area
            for py in range(y_lo, y_hi + 1):
                cy = py + 0.5
                for px in range(x_lo, x_hi + 1):
                    cx = px + 0.5
                    e0 = (sx1 - cx) * (sy2 - cy) - (sy1 - cy) * (sx2 - cx)
                    e1 = (sx2 - cx) * (sy0 - cy) - (sy2 - cy) * (sx0 - cx)
                    e2 = (sx0 - cx) * (sy1 - cy) - (sy0 - cy) * (sx1 - cx)
                    if area > 0.0:
                        if e0 < 0.0 or e1 < 0.0 or e2 < 0.0:
                            continue
                    else:
                        if e0 > 0.0 or e1 > 0.0 or e2 > 0.0:
                            continue
                    zw = (e0 * z0 + e1 * z1 + e2 * z2) * inv_area
                    if zw < -1.0 or zw > 1.0:
                        continue
                    if zw < depth[b, py, px]:
                        depth[b, py, px] = zw
                        ids[b, py, px] = f


@njit(nogil=True, parallel=True, cache=True, fastmath=False)
def rast_from_ids_kernel(pos, tri, ids, rast, rast_db, with_db):
    """Per pixel with a triangle: perspective-correct barycentrics from clip-space edge functions
    at the pixel centre (nvdiffrast's formula), z/w, id+1, and the pixel-space derivatives
    (du/dX, du/dY, dv/dX, dv/dY). Every ``rast`` pixel is written (background: zeros);
    ``rast_db`` (B,H,W,4) must be zeroed and is only written when ``with_db``."""
    B, H, W = ids.shape
    for b in prange(B):
        for py in range(H):
            fy = (2.0 * py + 1.0) / H - 1.0
            for px in range(W):
                f = ids[b, py, px]
                if f < 0:
                    rast[b, py, px, 0] = 0.0
                    rast[b, py, px, 1] = 0.0
                    rast[b, py, px, 2] = 0.0
                    rast[b, py, px, 3] = 0.0
                    continue
                fx = (2.0 * px + 1.0) / W - 1.0
                i0 = tri[f, 0]
                i1 = tri[f, 1]
                i2 = tri[f, 2]
                x0 = np.float64(pos[b, i0, 0]); y0 = np.float64(pos[b, i0, 1])
                z0 = np.float64(pos[b, i0, 2]); w0 = np.float64(pos[b, i0, 3])
                x1 = np.float64(pos[b, i1, 0]); y1 = np.float64(pos[b, i1, 1])
                z1 = np.float64(pos[b, i1, 2]); w1 = np.float64(pos[b, i1, 3])
                x2 = np.float64(pos[b, i2, 0]); y2 = np.float64(pos[b, i2, 1])
                z2 = np.float64(pos[b, i2, 2]); w2 = np.float64(pos[b, i2, 3])
                q0x = x0 - fx * w0; q0y = y0 - fy * w0
                q1x = x1 - fx * w1; q1y = y1 - fy * w1
                q2x = x2 - fx * w2; q2y = y2 - fy * w2
                a0 = q1x * q2y - q1y * q2x
                a1 = q2x * q0y - q2y * q0x
                a2 = q0x * q1y - q0y * q1x
                s = a0 + a1 + a2
                if s == 0.0:
                    s = 1e-30
                u = a0 / s
                v = a1 / s
                # forward clamp (the backward is straight-through, as in nvdiffrast)
                uc = min(max(u, 0.0), 1.0)
                vc = min(max(v, 0.0), 1.0)
                t = uc + vc
                if t > 1.0:
                    uc = uc / t
                    vc = vc / t
                wc = 1.0 - uc - vc
                num = uc * z0 + vc * z1 + wc * z2
                den = uc * w0 + vc * w1 + wc * w2
                zw = num / den if den != 0.0 else 0.0
                zw = min(max(zw, -1.0), 1.0)
                rast[b, py, px, 0] = uc
                rast[b, py, px, 1] = vc
                rast[b, py, px, 2] = zw
                rast[b, py, px, 3] = f + 1
                if not with_db:
                    continue
                # derivatives w.r.t. the NDC pixel centre, then to pixels (dfx/dX = 2/W)
                da0x = -w1 * q2y + w2 * q1y; da0y = -w2 * q1x + w1 * q2x
                da1x = -w2 * q0y + w0 * q2y; da1y = -w0 * q2x + w2 * q0x
                da2x = -w0 * q1y + w1 * q0y; da2y = -w1 * q0x + w0 * q1x
                dsx = da0x + da1x + da2x
                dsy = da0y + da1y + da2y
                dudx = (da0x - u * dsx) / s * (2.0 / W)
                dudy = (da0y - u * dsy) / s * (2.0 / H)
                dvdx = (da1x - v * dsx) / s * (2.0 / W)
                dvdy = (da1y - v * dsy) / s * (2.0 / H)
                rast_db[b, py, px, 0] = dudx
                rast_db[b, py, px, 1] = dudy
                rast_db[b, py, px, 2] = dvdx
                rast_db[b, py, px, 3] = dvdy


@njit(nogil=True, parallel=True, cache=True, fastmath=False)
def rast_backward_kernel(pos, tri, rast, grad_uv, grad_pos):
    """Scatter d loss/d(u,v) of every covered pixel into ``grad_pos (B,V,4) float64`` (x, y, w;
    z gets nothing), holding the triangle id (``rast[..., 3] - 1``) and the pixel fixed.
    ``grad_uv`` is (B,H,W,C>=2) (channels 0 and 1 are read: the rast gradient can be passed)."""
    B, H, W, _ = rast.shape
    for b in prange(B):
        for py in range(H):
            fy = (2.0 * py + 1.0) / H - 1.0
            for px in range(W):
                f = int(rast[b, py, px, 3]) - 1
                if f < 0:
                    continue
                gu = np.float64(grad_uv[b, py, px, 0])
                gv = np.float64(grad_uv[b, py, px, 1])
                if gu == 0.0 and gv == 0.0:
                    continue
                fx = (2.0 * px + 1.0) / W - 1.0
                i0 = tri[f, 0]
                i1 = tri[f, 1]
                i2 = tri[f, 2]
                w0 = np.float64(pos[b, i0, 3])
                w1 = np.float64(pos[b, i1, 3])
                w2 = np.float64(pos[b, i2, 3])
                q0x = pos[b, i0, 0] - fx * w0; q0y = pos[b, i0, 1] - fy * w0
                q1x = pos[b, i1, 0] - fx * w1; q1y = pos[b, i1, 1] - fy * w1
                q2x = pos[b, i2, 0] - fx * w2; q2y = pos[b, i2, 1] - fy * w2
                a0 = q1x * q2y - q1y * q2x
                a1 = q2x * q0y - q2y * q0x
                a2 = q0x * q1y - q0y * q1x
                s = a0 + a1 + a2
                s = s + (1e-12 if s >= 0.0 else -1e-12)
                u = a0 / s
                v = a1 / s
                gs = -(gu * u + gv * v) / s
                g0 = gu / s + gs  # d loss / d a0
                g1 = gv / s + gs  # d loss / d a1
                g2 = gs           # d loss / d a2
                # a0 = q1 x q2, a1 = q2 x q0, a2 = q0 x q1
                gq0x = g1 * (-q2y) + g2 * q1y
                gq0y = g1 * q2x + g2 * (-q1x)
                gq1x = g0 * q2y + g2 * (-q0y)
                gq1y = g0 * (-q2x) + g2 * q0x
                gq2x = g0 * (-q1y) + g1 * q0y
                gq2y = g0 * q1x + g1 * (-q0x)
                grad_pos[b, i0, 0] += gq0x
                grad_pos[b, i0, 1] += gq0y
                grad_pos[b, i0, 3] += -fx * gq0x - fy * gq0y
                grad_pos[b, i1, 0] += gq1x
                grad_pos[b, i1, 1] += gq1y
                grad_pos[b, i1, 3] += -fx * gq1x - fy * gq1y
                grad_pos[b, i2, 0] += gq2x
                grad_pos[b, i2, 1] += gq2y
                grad_pos[b, i2, 3] += -fx * gq2x - fy * gq2y


# --------------------------------------------------------------------------------------------
# Antialias (Laine et al. 2020, analytic silhouette antialiasing)
# --------------------------------------------------------------------------------------------

_AA_TOL = 1.0 / 16.0  # how far (in pixels) beyond the pixel segment a crossing is still accepted


@njit(nogil=True, cache=True, fastmath=False)  # tiny: serial beats a thread-pool wake-up
def screen_kernel(pos, H, W, scr):
    """``scr (B,V,3) float64`` = (sx, sy, w) of every vertex (sx, sy undefined where w <= 0)."""
    B, V, _ = pos.shape
    for b in range(B):
        for i in range(V):
            w = np.float64(pos[b, i, 3])
            ww = w if w > _W_EPS else 1.0
            scr[b, i, 0] = (pos[b, i, 0] / ww + 1.0) * 0.5 * W
            scr[b, i, 1] = (pos[b, i, 1] / ww + 1.0) * 0.5 * H
            scr[b, i, 2] = w


@njit(nogil=True, cache=True, fastmath=False)  # tiny: serial beats a thread-pool wake-up
def silhouette_kernel(scr, tri, opp, sil):
    """``sil (B,F) uint8``: bit k set when edge k of the triangle is a silhouette in view b
    (boundary edge, or the neighbour's far vertex projects on the same side as ours)."""
    B = scr.shape[0]
    F = tri.shape[0]
    for b in range(B):
        for t in range(F):
            m = 0
            for k in range(3):
                o = opp[t, k]
                if o < 0:
                    m |= 1 << k
                    continue
                ow = scr[b, o, 2]
                if ow <= _W_EPS:
                    m |= 1 << k
                    continue
                ia = tri[t, (k + 1) % 3]
                ib = tri[t, (k + 2) % 3]
                ic = tri[t, k]
                ax = scr[b, ia, 0]; ay = scr[b, ia, 1]
                ex = scr[b, ib, 0] - ax
                ey = scr[b, ib, 1] - ay
                sc = ex * (scr[b, ic, 1] - ay) - ey * (scr[b, ic, 0] - ax)
                so = ex * (scr[b, o, 1] - ay) - ey * (scr[b, o, 0] - ax)
                if sc * so > 0.0:
                    m |= 1 << k
            sil[b, t] = m


@njit(nogil=True, cache=True, inline="always")
def _screen(scr, b, i):
    return scr[b, i, 0], scr[b, i, 1], scr[b, i, 2]


@njit(nogil=True, cache=True)
def _find_edge(scr, tri, sil, b, t, horizontal, c_across, o_along, dirsign):
    """For occluder triangle ``t`` find the silhouette edge crossing the segment between the
    two pixel centres. ``c_across`` is the segment's fixed coordinate (y for a horizontal pair),
    ``o_along`` the outside pixel centre's moving coordinate, ``dirsign`` +1 if the occluder's
    pixel lies at larger coordinate. Returns (k, d) with k the edge index (edge k is opposite
    vertex k) or -1, and d the crossing distance from the outside pixel centre, in pixels."""
    m = sil[b, t]
    for k in range(3):
        if not (m >> k) & 1:
            continue
        ia = tri[t, (k + 1) % 3]
        ib = tri[t, (k + 2) % 3]
        ax, ay, aw = _screen(scr, b, ia)
        bx, by, bw = _screen(scr, b, ib)
        if horizontal:
            a_al = ax; a_ac = ay; b_al = bx; b_ac = by
        else:
            a_al = ay; a_ac = ax; b_al = by; b_ac = bx
        dac = b_ac - a_ac
        dal = b_al - a_al
        # the edge must be steeper than 45 degrees against the pixel segment
        if abs(dac) <= abs(dal) or dac == 0.0:
            continue
        X = a_al + (c_across - a_ac) * dal / dac
        d = (X - o_along) * dirsign
        if d < -_AA_TOL or d > 1.0 + _AA_TOL:
            continue
        return k, d
    return -1, 0.0


@njit(nogil=True, cache=True)
def _pair(scr, tri, sil, rast, b, p0y, p0x, p1y, p1x, horizontal):
    """Classify one neighbour pair. Returns (ok, tpix_y, tpix_x, opix_y, opix_x, t, k, d)."""
    id0 = int(rast[b, p0y, p0x, 3])
    id1 = int(rast[b, p1y, p1x, 3])
    if id0 == id1:
        return False, 0, 0, 0, 0, 0, 0, 0.0
    if id0 == 0:
        first_is_t = False
    elif id1 == 0:
        first_is_t = True
    else:
        first_is_t = rast[b, p0y, p0x, 2] <= rast[b, p1y, p1x, 2]
    if first_is_t:
        t = id0 - 1; ty = p0y; tx = p0x; oy = p1y; ox = p1x
        dirsign = -1.0  # occluder pixel is at the smaller coordinate
    else:
        t = id1 - 1; ty = p1y; tx = p1x; oy = p0y; ox = p0x
        dirsign = 1.0
    if sil[b, t] == 0:  # no silhouette edge: an interior discontinuity, nothing to blend
        return False, 0, 0, 0, 0, 0, 0, 0.0
    i0 = tri[t, 0]; i1 = tri[t, 1]; i2 = tri[t, 2]
    if scr[b, i0, 2] <= _W_EPS or scr[b, i1, 2] <= _W_EPS or scr[b, i2, 2] <= _W_EPS:
        return False, 0, 0, 0, 0, 0, 0, 0.0
    if horizontal:
        c_across = oy + 0.5
        o_along = ox + 0.5
    else:
        c_across = ox + 0.5
        o_along = oy + 0.5
    k, d = _find_edge(scr, tri, sil, b, t, horizontal, c_across, o_along, dirsign)
    if k < 0:
        return False, 0, 0, 0, 0, 0, 0, 0.0
    return True, ty, tx, oy, ox, t, k, d


@njit(nogil=True, parallel=True, cache=True, fastmath=False)
def aa_forward_kernel(color, rast, scr, tri, sil, out, flip_chw):
    """Write ``color`` (B,H,W,C) float32 plus the analytic coverage blend into ``out``: (B,H,W,C)
    or, with ``flip_chw``, (B,C,H,W) with rows flipped (top row first). The backward rescans."""
    B, H, W, C = color.shape
    for b in prange(B):
        for py in range(H):
            for px in range(W):
                for c in range(C):
                    if flip_chw:
                        out[b, c, H - 1 - py, px] = color[b, py, px, c]
                    else:
                        out[b, py, px, c] = color[b, py, px, c]
        for py in range(H):
            for px in range(W):
                for dirn in range(2):
                    if dirn == 0:
                        if px + 1 >= W:
                            continue
                        qy = py; qx = px + 1; horizontal = True
                    else:
                        if py + 1 >= H:
                            continue
                        qy = py + 1; qx = px; horizontal = False
                    if rast[b, py, px, 3] == rast[b, qy, qx, 3]:
                        continue
                    ok, ty, tx, oy, ox, t, k, d = _pair(scr, tri, sil, rast, b, py, px, qy, qx,
                                                        horizontal)
                    if not ok:
                        continue
                    alpha = 0.5 - min(max(d, 0.0), 1.0)
                    if alpha > 0.0:
                        my = oy; mx = ox
                    else:
                        my = ty; mx = tx
                    for c in range(C):
                        delta = alpha * (color[b, ty, tx, c] - color[b, oy, ox, c])
                        if flip_chw:
                            out[b, c, H - 1 - my, mx] += delta
                        else:
                            out[b, my, mx, c] += delta


@njit(nogil=True, parallel=True, cache=True, fastmath=False)
def aa_backward_kernel(color, rast, pos, scr, tri, sil, grad_out, grad_color, grad_pos, boost,
                       flip_chw):
    """Rescan the pairs of the forward. ``grad_out`` has the layout of the forward's ``out``;
    ``grad_color`` (B,H,W,C) float32 is filled here; ``grad_pos (B,V,4) float64`` zeroed.
    Position gradients reach x, y, w of the chosen edge's two vertices and vanish where the
    crossing is clamped (|alpha| = 0.5)."""
    B, H, W, C = color.shape
    for b in prange(B):
        for py in range(H):
            for px in range(W):
                for c in range(C):
                    if flip_chw:
                        grad_color[b, py, px, c] = grad_out[b, c, H - 1 - py, px]
                    else:
                        grad_color[b, py, px, c] = grad_out[b, py, px, c]
        for py in range(H):
            for px in range(W):
                for dirn in range(2):
                    if dirn == 0:
                        if px + 1 >= W:
                            continue
                        qy = py; qx = px + 1; horizontal = True
                    else:
                        if py + 1 >= H:
                            continue
                        qy = py + 1; qx = px; horizontal = False
                    if rast[b, py, px, 3] == rast[b, qy, qx, 3]:
                        continue
                    ok, ty, tx, oy, ox, t, k, d = _pair(scr, tri, sil, rast, b, py, px, qy, qx,
                                                        horizontal)
                    if not ok:
                        continue
                    alpha = 0.5 - min(max(d, 0.0), 1.0)
                    if alpha > 0.0:
                        my = oy; mx = ox
                    else:
                        my = ty; mx = tx
                    galpha = 0.0
                    for c in range(C):
                        if flip_chw:
                            g = np.float64(grad_out[b, c, H - 1 - my, mx])
                        else:
                            g = np.float64(grad_out[b, my, mx, c])
                        grad_color[b, ty, tx, c] += alpha * g
                        grad_color[b, oy, ox, c] -= alpha * g
                        galpha += g * (color[b, ty, tx, c] - color[b, oy, ox, c])
                    if d <= 0.0 or d >= 1.0 or galpha == 0.0:
                        continue
                    # alpha = 0.5 - d, d = (X - o_along)*dirsign, X = a_al + (c - a_ac)*dal/dac
                    dirsign = 1.0 if (tx > ox or ty > oy) else -1.0
                    gX = -galpha * dirsign * boost
                    ia = tri[t, (k + 1) % 3]
                    ib = tri[t, (k + 2) % 3]
                    ax, ay, aw = _screen(scr, b, ia)
                    bx, by, bw = _screen(scr, b, ib)
                    if horizontal:
                        a_al = ax; a_ac = ay; b_al = bx; b_ac = by
                        c_ac = oy + 0.5
                    else:
                        a_al = ay; a_ac = ax; b_al = by; b_ac = bx
                        c_ac = ox + 0.5
                    dac = b_ac - a_ac
                    dal = b_al - a_al
                    tt = (c_ac - a_ac) / dac
                    g_a_al = gX * (1.0 - tt)
                    g_b_al = gX * tt
                    g_a_ac = gX * dal * (tt - 1.0) / dac
                    g_b_ac = gX * (-dal * tt / dac)
                    if horizontal:
                        g_ax = g_a_al; g_ay = g_a_ac; g_bx = g_b_al; g_by = g_b_ac
                    else:
                        g_ax = g_a_ac; g_ay = g_a_al; g_bx = g_b_ac; g_by = g_b_al
                    # screen s = (x/w + 1)·W/2: ds/dx = W/(2w), ds/dw = -x·W/(2w²)
                    xa = np.float64(pos[b, ia, 0]); ya = np.float64(pos[b, ia, 1])
                    xb = np.float64(pos[b, ib, 0]); yb = np.float64(pos[b, ib, 1])
                    grad_pos[b, ia, 0] += g_ax * 0.5 * W / aw
                    grad_pos[b, ia, 1] += g_ay * 0.5 * H / aw
                    grad_pos[b, ia, 3] += -(g_ax * xa * 0.5 * W + g_ay * ya * 0.5 * H) / (aw * aw)
                    grad_pos[b, ib, 0] += g_bx * 0.5 * W / bw
                    grad_pos[b, ib, 1] += g_by * 0.5 * H / bw
                    grad_pos[b, ib, 3] += -(g_bx * xb * 0.5 * W + g_by * yb * 0.5 * H) / (bw * bw)
