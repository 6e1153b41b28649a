"""Deterministic orbit cameras for evaluation views (CLIP views, turntables, report pictures).

Convention (same as the run's renderer): world y-up; a camera at elevation ``e`` and azimuth ``a``
(degrees) sits at ``d·(cos e·cos a, sin e, cos e·sin a)`` and looks at the centre. Clip space is
OpenGL style (x right, y up, z into [-w, w]), ``mvp = P·V`` maps homogeneous world points to clip
space, exactly what an nvdiffrast-style ``rasterize`` consumes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from radmesh.errors import ConfigError
from radmesh.render.cameras import look_at

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

#: The paper's CLIP evaluation views: 4 elevations x 8 azimuths = 32 views.
CLIP_ELEVATIONS = (15.0, 30.0, 45.0, 60.0)
CLIP_AZIMUTHS = tuple(float(a) for a in range(0, 360, 45))
#: The paper's VQA evaluation views: 2 elevations x the same 8 azimuths = 16 views.
VQA_ELEVATIONS = (30.0, 60.0)
VQA_AZIMUTHS = CLIP_AZIMUTHS


@dataclass
class ViewCameras:
    """A batch of ``n`` pinhole cameras.

    Fields: ``mvp (n,4,4) float64`` (projection @ view), ``view (n,4,4)``, ``proj (n,4,4)``,
    ``campos (n,3)`` camera positions in world units, ``elevation (n,)``/``azimuth (n,)`` degrees.
    """

    mvp: np.ndarray
    view: np.ndarray
    proj: np.ndarray
    campos: np.ndarray
    elevation: np.ndarray
    azimuth: np.ndarray

    def __len__(self) -> int:
        return int(self.mvp.shape[0])


def perspective(fov_deg: float, near: float, far: float, aspect: float = 1.0) -> np.ndarray:
    """OpenGL perspective projection with vertical field of view ``fov_deg``. ``(4,4) float64``."""
    t = 1.0 / np.tan(np.radians(fov_deg) / 2.0)
    P = np.zeros((4, 4))
    P[0, 0] = t / aspect
    P[1, 1] = t
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def orbit_cameras(elevations: ArrayLike, azimuths: ArrayLike, *, distance: float = 3.0, fov: float = 45.0,
                  center: ArrayLike = (0.0, 0.0, 0.0), grid: bool = True) -> ViewCameras:
    """Cameras on a sphere around ``center``.

    Parameters: ``elevations``/``azimuths`` in degrees; with ``grid=True`` every elevation is paired
    with every azimuth (elevation-major order), else they are zipped. ``distance`` in world units.

    Example: ``orbit_cameras(CLIP_ELEVATIONS, CLIP_AZIMUTHS)`` gives the paper's 32 CLIP views.
    """
    el = np.atleast_1d(np.asarray(elevations, np.float64))
    az = np.atleast_1d(np.asarray(azimuths, np.float64))
    if grid:
        el, az = np.repeat(el, len(az)), np.tile(az, len(el))
    elif el.shape != az.shape:
        raise ConfigError(f"orbit_cameras: {len(el)} elevations but {len(az)} azimuths (grid=False)")
    if not (distance > 0 and 0 < fov < 180):
        raise ConfigError(f"orbit_cameras: need distance > 0 and 0 < fov < 180, got {distance}, {fov}")
    c = np.asarray(center, np.float64)
    e, a = np.radians(el), np.radians(az)
    pos = c + distance * np.stack([np.cos(e) * np.cos(a), np.sin(e), np.cos(e) * np.sin(a)], -1)
    P = perspective(fov, near=distance * 0.05, far=distance * 4.0)
    views = look_at(pos, c)
    return ViewCameras(mvp=P[None] @ views, view=views, proj=np.broadcast_to(P, views.shape).copy(),
                       campos=pos, elevation=el, azimuth=az)


def framing(vertices: np.ndarray, fov: float = 45.0, margin: float = 1.08) -> tuple[np.ndarray, float]:
    """Centre (AABB centre) and camera distance that fit the mesh's bounding sphere in the view."""
    V = np.asarray(vertices, np.float64)
    c = 0.5 * (V.min(0) + V.max(0))
    r = float(np.linalg.norm(V - c, axis=1).max()) if len(V) else 1.0
    r = max(r, 1e-9)
    return c, margin * r / np.sin(np.radians(fov) / 2.0)
