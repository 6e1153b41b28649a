"""Screen-space projection matching polyscope's view camera.

Polyscope exposes no projection-matrix getter, so the projection is rebuilt from the view matrix,
the vertical field of view, the aspect ratio and the window size: for a camera-space point
(xc, yc, zc), xn = xc/(−zc·tan(fov/2)·aspect), yn = yc/(−zc·tan(fov/2)), and the window pixel is
((xn+1)/2·W, (1−yn)/2·H) (origin top-left; imgui and ``ps.pick`` use window pixels, not buffer pixels).
In orthographic mode polyscope's half-height is 2·tan(fov/2)·length_scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraView:
    """A frozen copy of the viewer camera.

    Attributes:
        view: (4,4) float64 world→camera matrix (OpenGL convention, camera looks down −z).
        fov_deg: vertical field of view in degrees.
        width, height: window size in pixels (imgui / ``ps.pick`` coordinates).
        orthographic: True for polyscope's orthographic mode.
        length_scale: polyscope's length scale (only used in orthographic mode).

    Example:
        >>> cam = CameraView(np.eye(4), 45.0, 640, 480)
        >>> xy, depth = project_to_screen(np.array([[0.0, 0.0, -2.0]]), cam)
        >>> xy.round(1).tolist(), depth.tolist()
        ([[320.0, 240.0]], [2.0])
    """

    view: np.ndarray
    fov_deg: float
    width: int
    height: int
    orthographic: bool = False
    length_scale: float = 1.0

    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def position(self) -> np.ndarray:
        """(3,) world position of the camera centre."""
        R = self.view[:3, :3]
        t = self.view[:3, 3]
        return -R.T @ t

    @classmethod
    def from_polyscope(cls) -> "CameraView":
        """Read the current polyscope camera (main thread only)."""
        import polyscope as ps

        p = ps.get_view_camera_parameters()
        w, h = ps.get_window_size()
        return cls(np.asarray(p.get_view_mat(), dtype=np.float64), float(p.get_fov_vertical_deg()),
                   int(w), int(h), ps.get_view_projection_mode() == "orthographic",
                   float(ps.get_length_scale()))


def project_to_screen(V: np.ndarray, cam: CameraView) -> tuple[np.ndarray, np.ndarray]:
    """Project world points to window pixels.

    Args:
        V: (N,3) world points.
        cam: the camera.

    Returns:
        ``(xy, depth)``: (N,2) float64 pixel coordinates (x right, y down, origin top-left) and
        (N,) float64 distance along the viewing direction (positive in front of the camera).
    """
    V = np.asarray(V, dtype=np.float64)
    Vc = V @ cam.view[:3, :3].T + cam.view[:3, 3]
    depth = -Vc[:, 2]
    tan_half = np.tan(np.radians(cam.fov_deg) / 2.0)
    if cam.orthographic:
        half_h = 2.0 * tan_half * cam.length_scale
        xn = Vc[:, 0] / (half_h * cam.aspect)
        yn = Vc[:, 1] / half_h
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Vc[:, 0] / (depth * tan_half * cam.aspect)
            yn = Vc[:, 1] / (depth * tan_half)
    xy = np.stack([(xn + 1.0) * 0.5 * cam.width, (1.0 - yn) * 0.5 * cam.height], axis=1)
    return xy, depth


def framing_camera(lo: np.ndarray, hi: np.ndarray, fov_deg: float, aspect: float,
                   direction: np.ndarray = np.array([0.0, 0.2, 1.0]), margin: float = 1.1) -> tuple[np.ndarray, np.ndarray]:
    """A camera position that shows a whole box, looking at its centre from ``direction``.

    Args:
        lo, hi: (3,) corners of the axis-aligned box.
        fov_deg: vertical field of view in degrees; ``aspect``: width / height.
        direction: (3,) from the target toward the camera (the default: in front, a bit above,
            so with y up a row of meshes along +x reads left to right).
        margin: > 1 leaves room around the box.

    Returns:
        ``(location (3,), target (3,))`` for ``ps.look_at``.

    Example:
        >>> loc, tgt = framing_camera(-np.ones(3), np.ones(3), 90.0, 1.0, np.array([0, 0, 1.0]), 1.0)
        >>> tgt.tolist(), round(float(loc[2]), 4)
        ([0.0, 0.0, 0.0], 2.0)
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    target = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo), 1e-9)
    tan_v = np.tan(np.radians(fov_deg) / 2.0)
    # far enough that the box's front face fits both the width and the height of the view
    dist = margin * (max(half[0] / (tan_v * aspect), half[1] / tan_v) + half[2])
    d = np.asarray(direction, np.float64)
    return target + d / np.linalg.norm(d) * dist, target
