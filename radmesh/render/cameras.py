"""Cameras: the paper's random orbit views, and fixed orbit views for turntables.

World is y-up. A camera at elevation e, azimuth a and distance d sits at
``(d·cos e·cos a, d·sin e, d·cos e·sin a)`` and looks at the origin with up +y, through an OpenGL
perspective projection. Together with ``render_views`` flipping nvdiffrast's bottom-up rows this
gives upright, unmirrored images (world +y up in the picture; from azimuth 90°, i.e. a camera on
+z, world +x is on the right).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from radmesh.errors import RenderError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

NEAR = 0.1
FAR = 100.0


@dataclass
class Cameras:
    """A batch of n pinhole cameras.

    Attributes:
        mvp: (n,4,4) float32, ``proj @ view``; clip = mvp @ [x, y, z, 1].
        campos: (n,3) float32 camera centres in world space.
        view: (n,4,4) float32 world-to-camera (look-at) matrices.
        proj: (n,4,4) float32 projection matrices.
        elevation, azimuth, distance, fov: (n,) float32, degrees / scene units (fov is the
            vertical field of view the matrix was built from).
    """

    mvp: torch.Tensor
    campos: torch.Tensor
    view: torch.Tensor
    proj: torch.Tensor
    elevation: torch.Tensor
    azimuth: torch.Tensor
    distance: torch.Tensor
    fov: torch.Tensor

    def __len__(self) -> int:
        return int(self.mvp.shape[0])

    @property
    def device(self) -> torch.device:
        return self.mvp.device

    def to(self, device: torch.device | str) -> "Cameras":
        """A copy with every tensor on ``device``."""
        return Cameras(**{k: getattr(self, k).to(device) for k in self.__dataclass_fields__})

    def __getitem__(self, index) -> "Cameras":
        """A sub-batch (int, slice or index tensor); an int keeps a batch of one."""
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return Cameras(**{k: getattr(self, k)[index] for k in self.__dataclass_fields__})


def look_at(eye: np.ndarray, target: np.ndarray | None = None,
            up: np.ndarray | None = None) -> np.ndarray:
    """(n,4,4) float64 world-to-camera matrices (camera looks down -z, +y up, OpenGL)."""
    eye = np.atleast_2d(np.asarray(eye, dtype=np.float64))
    n = eye.shape[0]
    target = np.zeros((n, 3)) if target is None else np.broadcast_to(target, (n, 3))
    up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    fwd = target - eye
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    ups = np.broadcast_to(up, (n, 3)).copy()
    # near the poles the world up is parallel to the view direction: use +/-z instead
    para = np.abs((fwd * ups).sum(1)) > 0.999
    ups[para] = np.array([0.0, 0.0, -1.0]) * np.sign(fwd[para, 1:2])
    right = np.cross(fwd, ups)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    true_up = np.cross(right, fwd)
    m = np.zeros((n, 4, 4))
    m[:, 0, :3] = right
    m[:, 1, :3] = true_up
    m[:, 2, :3] = -fwd
    m[:, 0, 3] = -(right * eye).sum(1)
    m[:, 1, 3] = -(true_up * eye).sum(1)
    m[:, 2, 3] = (fwd * eye).sum(1)
    m[:, 3, 3] = 1.0
    return m


def perspective(fov_deg: np.ndarray, *, near: float = NEAR, far: float = FAR,
                fov_truncation_bug: bool = False) -> np.ndarray:
    """(n,4,4) float64 OpenGL projection with vertical field of view ``fov_deg`` (aspect 1).

    ``fov_truncation_bug=True`` reproduces the official code, which fills an *integer* matrix:
    the focal term ``1/tan(fov/2)`` is truncated (to 1 for any fov in (53.13°, 90°], i.e. an
    effective 90° FoV) and the depth terms become -1, -1 (near plane 0.5, far plane at infinity).
    """
    fov = np.atleast_1d(np.asarray(fov_deg, dtype=np.float64))
    focal = 1.0 / np.tan(np.radians(fov) / 2.0)
    p = np.zeros((fov.shape[0], 4, 4))
    if fov_truncation_bug:
        p[:, 0, 0] = np.trunc(focal)
        p[:, 1, 1] = np.trunc(focal)
        p[:, 2, 2] = -1.0
        p[:, 2, 3] = -1.0
    else:
        p[:, 0, 0] = focal
        p[:, 1, 1] = focal
        p[:, 2, 2] = -(far + near) / (far - near)
        p[:, 2, 3] = -2.0 * far * near / (far - near)
    p[:, 3, 2] = -1.0
    return p


def orbit_cameras(elevation: ArrayLike, azimuth: ArrayLike, distance: ArrayLike, fov: ArrayLike, *,
                  target: ArrayLike | None = None, fov_truncation_bug: bool = False,
                  device: torch.device | str = "cpu") -> Cameras:
    """Cameras at given angles (degrees) and distances looking at ``target`` (default origin).

    All of elevation/azimuth/distance/fov broadcast to one length n.

    Example: ``orbit_cameras([20]*4, [0, 90, 180, 270], 2.5, 60)``.
    """
    e, a, d, f = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=np.float64))
                                       for x in (elevation, azimuth, distance, fov)))
    if np.any(d <= 0) or np.any((f <= 0) | (f >= 180)):
        raise RenderError("camera distance must be > 0 and fov in (0, 180) degrees")
    tgt = np.zeros(3) if target is None else np.asarray(target, dtype=np.float64).reshape(3)
    er, ar = np.radians(e), np.radians(a)
    eye = np.stack([d * np.cos(er) * np.cos(ar), d * np.sin(er), d * np.cos(er) * np.sin(ar)], 1)
    eye = eye + tgt
    view = look_at(eye, tgt)
    proj = perspective(f, fov_truncation_bug=fov_truncation_bug)
    mvp = proj @ view

    def t(x):
        return torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32, device=device)

    return Cameras(mvp=t(mvp), campos=t(eye), view=t(view), proj=t(proj), elevation=t(e),
                   azimuth=t(a), distance=t(d), fov=t(f))


def _generator(generator) -> torch.Generator:
    if generator is None:
        return torch.Generator().manual_seed(0)
    if isinstance(generator, (int, np.integer)):
        return torch.Generator().manual_seed(int(generator))
    if isinstance(generator, torch.Generator):
        return generator
    raise RenderError(f"generator must be a torch.Generator, an int seed or None, got "
                      f"{type(generator)}")


def _range(name: str, r) -> tuple[float, float]:
    if isinstance(r, (int, float)):
        r = (r, r)
    try:
        lo, hi = (float(x) for x in r)
    except (TypeError, ValueError) as exc:
        raise RenderError(f"{name} must be a (min, max) pair, got {r!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise RenderError(f"{name} must be a finite (min, max) pair with min <= max, got {r!r}")
    return lo, hi


def sample_cameras(n: int, *, elevation: tuple[float, float] = (0.0, 60.0),
                   azimuth: tuple[float, float] = (0.0, 360.0), distance: tuple[float, float] = (2.2, 2.8),
                   fov: tuple[float, float] = (55.0, 80.0), generator: torch.Generator | int | None = None,
                   extent: float = 1.0, fov_truncation_bug: bool = False,
                   device: torch.device | str = "cpu") -> Cameras:
    """The paper's random views: each of the n cameras draws elevation, azimuth, distance and
    fov independently and uniformly from its (min, max) range.

    Args:
        n: number of views.
        elevation: degrees; (0, 60) for local runs, (0, 45) for global runs.
        azimuth: degrees, default the full circle.
        distance: multiples of ``extent`` (the current half-extent of the deformed mesh).
        fov: vertical field of view in degrees; (55, 80) local, (80, 80) global.
        generator: a CPU ``torch.Generator`` (or an int seed). None means seed 0, so the default
            is reproducible; pass the run's generator to get fresh views every epoch.
        extent: scale of ``distance`` (scene units).
        fov_truncation_bug: reproduce the official code's int-truncated projection (effective
            FoV 90° whatever ``fov`` says). Off by default; only for faithful reproduction.
        device: where the returned tensors live.

    Example::

        g = torch.Generator().manual_seed(1)
        cams = sample_cameras(8, generator=g)   # cams.mvp (8,4,4), cams.campos (8,3)
    """
    if not isinstance(n, (int, np.integer)) or n <= 0:
        raise RenderError(f"n must be a positive int, got {n!r}")
    if not (isinstance(extent, (int, float)) and math.isfinite(extent) and extent > 0):
        raise RenderError(f"extent must be a positive finite number, got {extent!r}")
    g = _generator(generator)
    vals = []
    for name, r in (("elevation", elevation), ("azimuth", azimuth), ("distance", distance),
                    ("fov", fov)):
        lo, hi = _range(name, r)
        vals.append(lo + (hi - lo) * torch.rand(n, generator=g, dtype=torch.float64).numpy())
    e, a, d, f = vals
    if e.min() < -90 or e.max() > 90:
        raise RenderError(f"elevation must lie in [-90, 90] degrees, got {elevation!r}")
    return orbit_cameras(e, a, d * extent, f, fov_truncation_bug=fov_truncation_bug,
                         device=device)
