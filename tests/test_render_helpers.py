"""Shared fixtures/helpers of the renderer tests (meshes loaded with trimesh directly)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh


#: Spot (CC0), shipped with the repository.
SPOT = Path(__file__).resolve().parents[1] / "assets" / "spot.obj"


def normalized(V: np.ndarray) -> np.ndarray:
    V = np.asarray(V, dtype=np.float64)
    c = (V.max(0) + V.min(0)) / 2
    return (V - c) / (V.max(0) - V.min(0)).max() * 2


def spot() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.load(SPOT, force="mesh", process=False)
    m.merge_vertices()
    return normalized(m.vertices), np.asarray(m.faces, dtype=np.int64)


def sphere(subdivisions: int = 3, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def clip(V: np.ndarray, mvp: torch.Tensor) -> torch.Tensor:
    Vt = torch.as_tensor(V, dtype=torch.float32)
    Vh = torch.cat([Vt, torch.ones(len(Vt), 1)], 1)
    return torch.einsum("bij,vj->bvi", mvp, Vh).contiguous()
