"""Test fixtures: the repository's Spot mesh (``assets/spot.obj``), a stretched Spot
(``tests/data/``), and small synthetic meshes. Every mesh a test needs is in the repository or built
here, so the suite runs from a bare clone.
"""

from __future__ import annotations

import os

# Before anything imports torch: radmesh sets OMP_WAIT_POLICY=PASSIVE (see radmesh/__init__.py), and
# the tests never reach the network.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
import radmesh  # noqa: E402,F401
from pathlib import Path

import numpy as np
import pytest
import trimesh

#: Keenan Crane's Spot (public domain), 11533 vertices / 23062 faces, shipped with the repository.
SPOT = Path(__file__).parents[1] / "assets" / "spot.obj"


@pytest.fixture
def spot_path() -> Path:
    """Path of the repository's ``assets/spot.obj``."""
    return SPOT


#: Spot remeshed isotropically to 18038 faces (9021 vertices), then stretched smoothly along y
#: (``y *= 1 + 0.3 (1 + tanh 3z)``) and normalized to [-1,1]^3: ``vertices (9021,3) float64``,
#: ``faces (18038,3) uint16``. See tests/data/README.md.
SPOT_STRETCH = Path(__file__).parent / "data" / "spot_18k_stretch.npz"


def spot_stretch() -> tuple[np.ndarray, np.ndarray]:
    """The stretched Spot of :data:`SPOT_STRETCH`: an irregular closed mesh whose edge lengths vary
    smoothly, as ``(V (9021,3) float64, F (18038,3) int64)``."""
    with np.load(SPOT_STRETCH) as z:
        return np.array(z["vertices"], dtype=np.float64), np.array(z["faces"], dtype=np.int64)


def icosphere(subdivisions: int = 2, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A unit icosphere as (float64 (V,3), int64 (F,3))."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


@pytest.fixture
def ico2() -> tuple[np.ndarray, np.ndarray]:
    """Icosphere level 2: 162 vertices, 320 faces."""
    return icosphere(2)


@pytest.fixture
def ico3() -> tuple[np.ndarray, np.ndarray]:
    """Icosphere level 3: 642 vertices, 1280 faces."""
    return icosphere(3)


@pytest.fixture
def ico1() -> tuple[np.ndarray, np.ndarray]:
    """Icosphere level 1: 42 vertices, 80 faces (for gradcheck)."""
    return icosphere(1)


@pytest.fixture
def grid() -> tuple[np.ndarray, np.ndarray]:
    """A flat 5x5-vertex grid in the xz-plane (open, one boundary loop), normals +y."""
    n = 5
    xs, zs = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    V = np.stack([xs.ravel(), np.zeros(n * n), zs.ravel()], axis=1)
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            F += [[a, d, c], [a, c, b]]
    return V, np.asarray(F, dtype=np.int64)
