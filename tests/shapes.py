"""Small test shapes shared by the run, CLI, session and viewer tests."""

from __future__ import annotations

import numpy as np


def bump_cap(V: np.ndarray, height: float = 0.4, width: float = 0.45) -> np.ndarray:
    """A unit sphere's vertices ``V (V,3)`` scaled radially by 1 + height·exp(−(‖V − (0,1,0)‖/width)²):
    the sphere with a bump on its top cap that the target-guided tests grow toward."""
    dist = np.linalg.norm(V - np.array([0.0, 1.0, 0.0]), axis=1)
    return V * (1.0 + height * np.exp(-(dist / width) ** 2))[:, None]
