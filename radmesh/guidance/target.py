"""Target guidance: morph toward a reference mesh by inverse rendering. Needs no model weights.

Each call renders the reference mesh with the *same* cameras and lights as the run's render (via
``radmesh.render.render_views(..., return_alpha=True)``, at the images' resolution) and returns

    L = mean|I − I_ref| + silhouette_weight · mean|α − α_ref|      (the second term only when α is given)

This is what tests and offline demos use, and a real tool: morph a base mesh into a scan while
remeshing (the inverse-rendering task of Continuous Remeshing / Large Steps).

Example
-------
>>> g = make_guidance("target", target="scan.obj")          # doctest: +SKIP
>>> g.attach(normalization)    # the run's input-mesh Normalization: the scan goes into the same frame
>>> loss = g.loss(images, epoch=1, cameras=cams, lights=lights, alpha=alpha)   # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from radmesh.errors import ConfigError, MeshError
from radmesh.guidance.base import Guidance, check_images, resolve_device


def _as_vf(target: Any) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(target, (str, Path)):
        from radmesh.mesh import load_mesh

        m = load_mesh(target)
        return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    if hasattr(target, "vertices") and hasattr(target, "faces"):
        return np.asarray(target.vertices, np.float64), np.asarray(target.faces, np.int64)
    if isinstance(target, (tuple, list)) and len(target) == 2:
        V, F = target
        if isinstance(V, torch.Tensor):
            V = V.detach().cpu().numpy()
        if isinstance(F, torch.Tensor):
            F = F.detach().cpu().numpy()
        V, F = np.asarray(V, np.float64), np.asarray(F)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(V) == 0 or len(F) == 0:
            raise MeshError(f"target (V,F) must be (n,3) vertices and (m,3) faces, got {V.shape} and {F.shape}")
        if not np.issubdtype(F.dtype, np.integer) or F.min() < 0 or F.max() >= len(V):
            raise MeshError(f"target faces must be integer indices in [0, {len(V)}), got range "
                            f"[{F.min()}, {F.max()}] ({F.dtype})")
        if not np.all(np.isfinite(V)):
            raise MeshError("target vertices contain NaN or infinite values")
        return V, F.astype(np.int64)
    raise ConfigError("guidance option 'target' must be a mesh path, a radmesh.mesh.Mesh or a (V, F) tuple, "
                      f"got {type(target).__name__}")


def apply_normalization(normalization: Any, V: np.ndarray) -> np.ndarray:
    """Map user-unit positions into a run's normalized frame with ``normalization.apply``; objects
    that only offer an affine ``inverse`` are inverted numerically."""
    if hasattr(normalization, "apply"):
        return np.asarray(normalization.apply(V), dtype=np.float64)
    if hasattr(normalization, "inverse"):
        basis = np.vstack([np.zeros(3), np.eye(3)])
        img = np.asarray(normalization.inverse(basis), dtype=np.float64)
        b = img[0]
        A = (img[1:] - b).T  # inverse(x) = A x + b
        return np.linalg.solve(A, (np.asarray(V, np.float64) - b).T).T
    raise ConfigError(f"attach() needs a radmesh.mesh.Normalization, got {type(normalization).__name__}")


class TargetGuidance(Guidance):
    """Image + silhouette L1 against the rendered reference mesh.

    Parameters
    ----------
    target : mesh path, ``radmesh.mesh.Mesh`` or ``(V (n,3), F (m,3))``, in the user's units.
    silhouette_weight : weight of the alpha L1 term (used when ``loss`` receives ``alpha``).
    device : torch device of the reference render.
    background : the render background (must match the run's; 1.0 = white).
    """

    kind = "target"
    deterministic = True  # the same images and views always give the same loss (no noise, no t)

    def __init__(self, target: Any, *, silhouette_weight: float = 1.0, device: Any = "cpu", seed: int = 0,
                 background: float = 1.0, backend: str | None = None) -> None:
        if target is None:
            raise ConfigError("guidance kind 'target' needs the option 'target' (a reference mesh path, "
                              "e.g. --target scan.obj)")
        try:
            sw = float(silhouette_weight)
        except (TypeError, ValueError):
            raise ConfigError(f"guidance option 'silhouette_weight' must be a number >= 0, got {silhouette_weight!r}") from None
        if not (sw >= 0 and np.isfinite(sw)):
            raise ConfigError(f"guidance option 'silhouette_weight' must be a number >= 0, got {silhouette_weight!r}")
        super().__init__(seed=seed, device=resolve_device(device))
        self.silhouette_weight = sw
        self.background = float(background)
        self.backend = backend
        self.source_vertices, self.faces = _as_vf(target)
        self.vertices = self.source_vertices.copy()
        self._sync()

    def _sync(self) -> None:
        self._V = torch.as_tensor(self.vertices, dtype=torch.float32, device=self.device)
        self._F = torch.as_tensor(self.faces.astype(np.int32), device=self.device)
        self._topology = None  # the reference's faces never change: its AA topology hash is built once
        self._cache: tuple | None = None  # (key tensors, resolution, result) of the last reference render

    def attach(self, normalization: Any) -> None:
        """Put the reference into the run's normalized frame (idempotent: always from the source)."""
        self.vertices = apply_normalization(normalization, self.source_vertices)
        self._sync()

    @torch.no_grad()
    def reference(self, cameras: Any, lights: Any, resolution: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """The reference render ``(B,3,H,W)`` and its alpha, for ``cameras`` and ``lights``."""
        from radmesh.render import render_views

        if self._topology is None:
            from radmesh.render import topology_hash

            self._topology = topology_hash(self._F)
        # The run takes the loss several times per epoch on one set of views: render the reference once.
        key = (cameras.mvp, getattr(lights, "position", None), getattr(lights, "power", None))
        c = self._cache
        if c is not None and c[1] == tuple(resolution) and all(
                (a is None and b is None) or (a is not None and b is not None and a.shape == b.shape
                                               and torch.equal(a, b)) for a, b in zip(c[0], key)):
            return c[2]
        kw: dict[str, Any] = dict(resolution=resolution, background=self.background, return_alpha=True,
                                  topology_hash=self._topology)
        if self.backend is not None:
            kw["backend"] = self.backend
        out = render_views(self._V, self._F, cameras, lights, **kw)
        self._cache = (tuple(k.clone() if k is not None else None for k in key), tuple(resolution), out)
        return out

    def loss(self, images: torch.Tensor, *, epoch: int = 0, cameras: Any = None, lights: Any = None,
             alpha: torch.Tensor | None = None) -> torch.Tensor:
        """``mean|images − ref| + silhouette_weight·mean|alpha − ref_alpha|``; ``last_terms`` gets
        ``{"l1": ..., "silhouette": weighted silhouette term}``."""
        check_images(images)
        if cameras is None:
            raise ConfigError("target guidance needs the cameras the images were rendered with")
        H, W = int(images.shape[-2]), int(images.shape[-1])
        ref, ref_alpha = self.reference(cameras, lights, (H, W))
        ref = ref.to(images.device, images.dtype)
        if ref.shape != images.shape:
            raise ConfigError(f"reference render has shape {tuple(ref.shape)} but images are {tuple(images.shape)}: "
                              "pass the cameras the images were rendered with")
        l1 = (images - ref).abs().mean()
        total = l1
        terms = {"l1": float(l1.detach())}
        if alpha is not None:
            B = images.shape[0]
            a = alpha.reshape(B, -1).to(images.dtype)
            ra = ref_alpha.reshape(B, -1).to(a.device, a.dtype)
            sil = self.silhouette_weight * (a - ra).abs().mean()
            total = total + sil
            terms["silhouette"] = float(sil.detach())
        self.last_terms = terms
        return total
