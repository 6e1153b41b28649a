"""Normalization to the [-1,1]^3 box (AABB-centred, max extent 2) and its inverse."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from radmesh.errors import MeshError
from radmesh.mesh._arrays import as_vertices, is_tensor

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


@dataclass(frozen=True)
class Normalization:
    """The similarity ``x ↦ (x − center)·scale`` that maps a mesh into [-1,1]^3.

    Attributes
    ----------
    center : (3,) float64, the AABB centre in the user's units.
    scale : float, 2 / (largest AABB extent).
    """

    center: np.ndarray
    scale: float

    def apply(self, V: ArrayLike) -> np.ndarray | torch.Tensor:
        """Map user-unit positions (n,3) (numpy or tensor) to normalized ones."""
        if is_tensor(V):
            c = torch.as_tensor(self.center, dtype=V.dtype, device=V.device)
            return (V - c) * self.scale
        return (np.asarray(V, dtype=np.float64) - self.center) * self.scale

    def inverse(self, V: ArrayLike) -> np.ndarray | torch.Tensor:
        """Map normalized positions (n,3) (numpy or tensor) back to the user's units."""
        if is_tensor(V):
            c = torch.as_tensor(self.center, dtype=V.dtype, device=V.device)
            return V / self.scale + c
        return np.asarray(V, dtype=np.float64) / self.scale + self.center

    def to_dict(self) -> dict:
        """JSON-ready dict ``{"center": [x, y, z], "scale": s}``."""
        return {"center": [float(c) for c in self.center], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalization":
        """Inverse of :meth:`to_dict`; raises MeshError on a malformed dict."""
        try:
            center = np.asarray(d["center"], dtype=np.float64).reshape(3)
            scale = float(d["scale"])
        except (KeyError, TypeError, ValueError) as exc:
            raise MeshError(f"invalid normalization record {d!r}: needs 'center' (3 numbers) and "
                            f"'scale' (a number)") from exc
        if not np.isfinite(scale) or scale <= 0 or not np.all(np.isfinite(center)):
            raise MeshError(f"invalid normalization record {d!r}: scale must be positive and finite")
        return cls(center=center, scale=scale)


def normalize(V: ArrayLike) -> tuple[np.ndarray, Normalization]:
    """Centre the axis-aligned bounding box at the origin and scale its largest extent to 2.

    Parameters
    ----------
    V : (n,3) float array or tensor

    Returns
    -------
    (V_normalized (n,3) float64, Normalization)

    Raises
    ------
    MeshError if V is empty or all vertices coincide.

    Example
    -------
    >>> Vn, nz = normalize(np.array([[0., 0, 0], [4, 2, 0]]))
    >>> Vn.tolist(), nz.scale
    ([[-1.0, -0.5, 0.0], [1.0, 0.5, 0.0]], 0.5)
    >>> bool(np.allclose(nz.inverse(Vn), [[0, 0, 0], [4, 2, 0]]))
    True
    """
    V = as_vertices(V)
    if len(V) == 0:
        raise MeshError("cannot normalize an empty vertex array")
    lo, hi = V.min(0), V.max(0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise MeshError("cannot normalize: all vertices are at the same point (zero extent)")
    nz = Normalization(center=(lo + hi) / 2.0, scale=2.0 / extent)
    return nz.apply(V), nz
