"""Shared test fixtures: paths to the shared benchmark meshes and small synthetic meshes.

``RADMESH_SHARED`` overrides the location of the shared folder (default: ``<repo>/../shared``).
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

from tests.machine import shared_dir, unavailable


def bench_mesh(name: str) -> Path:
    """Path of ``<shared>/bench/meshes/<name>``; :func:`unavailable` if this machine lacks it."""
    p = shared_dir() / "bench" / "meshes" / name
    if not p.exists():
        unavailable(f"benchmark mesh {p} is not present on this machine (set RADMESH_SHARED)")
    return p


@pytest.fixture
def shared_path() -> Path:
    return shared_dir()


@pytest.fixture
def spot_18k_path() -> Path:
    return bench_mesh("spot_18k.obj")


@pytest.fixture
def spot_58k_path() -> Path:
    return bench_mesh("spot_58k.obj")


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
