"""Lasso selection: the gesture state machine, the polygon test and the occlusion test.

The gesture is Ctrl+left-drag (add) or Shift+left-drag (subtract). Polyscope ignores Ctrl+drag
for its camera; for Shift+drag (which pans) the viewer asks imgui to own the mouse while lassoing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.camera import CameraView, project_to_screen


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test.

    Args:
        points: (N,2) query points.
        polygon: (M,2) polygon vertices (closed implicitly), M >= 3.

    Returns:
        (N,) bool.

    Example:
        >>> sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
        >>> points_in_polygon(np.array([[0.5, 0.5], [2, 2]]), sq).tolist()
        [True, False]
    """
    P = np.asarray(points, dtype=np.float64)
    poly = np.asarray(polygon, dtype=np.float64)
    inside = np.zeros(len(P), dtype=bool)
    if len(poly) < 3 or len(P) == 0:
        return inside
    x, y = P[:, 0], P[:, 1]
    a = poly
    b = np.roll(poly, -1, axis=0)
    # bounding-box prefilter keeps big polygons cheap
    lo, hi = poly.min(0), poly.max(0)
    cand = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
    idx = np.nonzero(cand)[0]
    xs, ys = x[idx][:, None], y[idx][:, None]
    ay, by = a[None, :, 1], b[None, :, 1]
    ax, bx = a[None, :, 0], b[None, :, 0]
    crosses = (ay > ys) != (by > ys)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = ax + (ys - ay) * (bx - ax) / (by - ay)
    hit = crosses & (xs < xint)
    inside[idx] = (np.count_nonzero(hit, axis=1) % 2) == 1
    return inside


def visible_vertices(V: np.ndarray, F: np.ndarray, cam: CameraView, *, scale: float = 0.5,
                     tolerance: float = 2e-3) -> np.ndarray:
    """Which vertices are visible from the camera (not hidden by other faces).

    A small software z-buffer: every triangle is covered by a barycentric point grid dense enough
    for its pixel footprint, the nearest depth per pixel is kept, and a vertex is visible when its
    depth is within ``tolerance`` (relative) of the buffer's depth around its pixel (3×3 max, which
    keeps silhouette vertices).

    Args:
        V: (N,3) float vertices, F: (K,3) int faces.
        cam: the camera.
        scale: buffer resolution relative to the window.
        tolerance: relative depth tolerance.

    Returns:
        (N,) bool — True where the vertex is in front of the camera, inside the window and unoccluded.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    W = max(1, int(round(cam.width * scale)))
    H = max(1, int(round(cam.height * scale)))
    xy, depth = project_to_screen(V, cam)
    px = xy * scale
    zbuf = np.full(H * W, np.inf)
    front = depth > 1e-9
    tri_ok = front[F].all(axis=1)
    Ft = F[tri_ok]
    if len(Ft):
        p = px[Ft]                       # (K,3,2)
        z = depth[Ft]                    # (K,3)
        ext = np.maximum(np.ptp(p[:, :, 0], axis=1), np.ptp(p[:, :, 1], axis=1))
        n = np.clip(np.ceil(ext * 1.5).astype(np.int64) + 1, 1, 64)
        for level in np.unique(n):
            sel = n == level
            k = int(level)
            i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
            m = (i + j) <= k
            bi = np.stack([i[m], j[m], k - i[m] - j[m]], axis=1).astype(np.float64) / k  # (S,3)
            ps_ = np.einsum("sc,kcd->ksd", bi, p[sel])              # (K',S,2)
            zs = np.einsum("sc,kc->ks", bi, z[sel])                 # (K',S)
            ix = np.floor(ps_[..., 0]).astype(np.int64)
            iy = np.floor(ps_[..., 1]).astype(np.int64)
            ok = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
            np.minimum.at(zbuf, iy[ok] * W + ix[ok], zs[ok])
    zb = zbuf.reshape(H, W)
    # 3x3 max filter of finite depths (so a vertex on a silhouette compares with its own face)
    pad = np.pad(np.where(np.isfinite(zb), zb, -np.inf), 1, constant_values=-np.inf)
    zmax = np.max(np.stack([pad[dy:dy + H, dx:dx + W] for dy in range(3) for dx in range(3)]), axis=0)
    ix = np.floor(px[:, 0]).astype(np.int64)
    iy = np.floor(px[:, 1]).astype(np.int64)
    inwin = front & (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
    vis = np.zeros(len(V), dtype=bool)
    k = np.nonzero(inwin)[0]
    ref = zmax[iy[k], ix[k]]
    vis[k] = depth[k] <= np.where(np.isfinite(ref), ref, np.inf) * (1.0 + tolerance) + 1e-9
    return vis


def lasso_select(V: np.ndarray, F: np.ndarray, polygon: np.ndarray, cam: CameraView, *,
                 visible_only: bool = True) -> np.ndarray:
    """Vertices whose projection falls inside ``polygon`` (window pixels) and, with
    ``visible_only``, that are not occluded. Returns an (N,) bool mask."""
    xy, depth = project_to_screen(V, cam)
    inside = points_in_polygon(xy, polygon) & (depth > 0)
    if visible_only and inside.any():
        inside &= visible_vertices(V, F, cam)
    return inside


@dataclass
class LassoTool:
    """The lasso gesture as a pure state machine.

    Feed it one sample per frame (and :meth:`extend` it with the samples recorded between
    frames); it returns ``(polygon (M,2) float64, mode)`` on the frame the
    button is released, with ``mode`` "add" (Ctrl) or "subtract" (Shift), else None.

    Example:
        >>> t = LassoTool()
        >>> for p in [(0, 0), (10, 0), (10, 10), (0, 10)]:
        ...     _ = t.feed(p, True, ctrl=True, shift=False, over_ui=False)
        >>> poly, mode = t.feed((0, 10), False, ctrl=True, shift=False, over_ui=False)
        >>> poly.shape, mode
        ((4, 2), 'add')
    """

    min_step: float = 2.0
    points: list[tuple[float, float]] = field(default_factory=list)
    mode: str | None = None

    @property
    def active(self) -> bool:
        return self.mode is not None

    def feed(self, pos: tuple[float, float], left_down: bool, *, ctrl: bool, shift: bool,
             over_ui: bool) -> tuple[np.ndarray, str] | None:
        if self.mode is None:
            if left_down and (ctrl or shift) and not over_ui:
                self.mode = "subtract" if shift and not ctrl else "add"
                self.points = [(float(pos[0]), float(pos[1]))]
            return None
        if left_down:
            last = self.points[-1]
            if np.hypot(pos[0] - last[0], pos[1] - last[1]) >= self.min_step:
                self.points.append((float(pos[0]), float(pos[1])))
            return None
        poly, mode = np.asarray(self.points, dtype=np.float64), self.mode
        self.cancel()
        if len(poly) < 3:
            return None
        return poly, mode

    def extend(self, points: list[tuple[float, float]]) -> None:
        """Append cursor samples recorded between frames (while the gesture is active), keeping
        those at least ``min_step`` pixels from the previous point."""
        if self.mode is None:
            return
        for p in points:
            last = self.points[-1]
            if np.hypot(p[0] - last[0], p[1] - last[1]) >= self.min_step:
                self.points.append((float(p[0]), float(p[1])))

    def cancel(self) -> None:
        self.points = []
        self.mode = None
