"""Benchmark of radmesh.render on the CPU: forward + backward of ``render_views`` for 8 views.

Rows: 15k and 60k faces (a bumpy torus with an exact face count) at 256² and 512². Columns:
the numba visibility pass alone, the pure-torch visibility pass alone (the in-run reference,
``radmesh.render._torch_raster.visibility_torch``), and the full differentiable render
(rasterize → fused shading → antialias, forward + backward to the vertices) with the numba
visibility pass and, as the in-run peer, with the pure-torch visibility pass swapped in.
Every configuration runs round-robin ``--rounds`` times; the table shows median (min) in ms,
because the machine is shared and the minimum is the least disturbed sample.

    python bench/render_bench.py [--rounds 7] [--quick]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time

import numpy as np
import torch

from radmesh.render import render_views, sample_cameras, topology_hash, visibility_cpu
from radmesh.render._torch_raster import visibility_torch

# the modules (the package's ``rasterize`` attribute is the function of the same name)
R = importlib.import_module("radmesh.render.rasterize")
S = importlib.import_module("radmesh.render.shading")


def bumpy_torus(faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Torus with exactly ``faces`` triangles (faces = 2·a·b), a bumpy tube, welded."""
    a = int(round(np.sqrt(faces / 2 * 2)))  # around the ring ≈ 2× around the tube
    while (faces // 2) % a:
        a -= 1
    b = faces // 2 // a
    i, j = np.meshgrid(np.arange(a), np.arange(b), indexing="ij")
    u, v = 2 * np.pi * i / a, 2 * np.pi * j / b
    r = 0.32 + 0.03 * np.sin(7 * u) * np.sin(5 * v)
    x = (0.68 + r * np.cos(v)) * np.cos(u)
    z = (0.68 + r * np.cos(v)) * np.sin(u)
    y = r * np.sin(v)
    V = np.stack([x, y, z], -1).reshape(-1, 3)
    idx = lambda ii, jj: (ii % a) * b + (jj % b)  # noqa: E731
    q = [idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)]
    F = np.concatenate([np.stack([q[0], q[1], q[2]], -1).reshape(-1, 3),
                        np.stack([q[0], q[2], q[3]], -1).reshape(-1, 3)])
    return V, F


def _torch_visibility(pos, tri, H, W, **_):
    return visibility_torch(torch.from_numpy(pos), torch.from_numpy(tri), H, W).numpy().astype(
        np.int32)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="15k faces at 256² only")
    args = ap.parse_args()
    torch.manual_seed(0)
    cams = sample_cameras(8, generator=torch.Generator().manual_seed(0))
    configs = [(15_000, 256), (15_000, 512), (60_000, 256), (60_000, 512)]
    if args.quick:
        configs = configs[:1]
    meshes = {f: bumpy_torus(f) for f in {c[0] for c in configs}}
    hashes = {f: topology_hash(meshes[f][1]) for f in meshes}
    numba_vis = R.visibility_cpu

    def full(f, res, vis):
        V, F = meshes[f]
        R.visibility_cpu = S.visibility_cpu = vis  # swap the visibility pass, rest identical
        try:
            Vt = torch.tensor(V, dtype=torch.float32, requires_grad=True)
            img = render_views(Vt, F, cams, resolution=res, topology_hash=hashes[f])
            img.mean().backward()
        finally:
            R.visibility_cpu = S.visibility_cpu = numba_vis

    def vis_only(f, res, vis):
        V, F = meshes[f]
        Vh = np.c_[V, np.ones(len(V))]
        pos = np.ascontiguousarray(np.einsum("bij,vj->bvi", cams.mvp.double().numpy(), Vh),
                                   dtype=np.float32)
        vis(pos, F.astype(np.int32), res, res)

    jobs = {}
    for f, res in configs:
        jobs[(f, res, "vis numba")] = lambda f=f, r=res: vis_only(f, r, numba_vis)
        jobs[(f, res, "vis torch")] = lambda f=f, r=res: vis_only(f, r, _torch_visibility)
        jobs[(f, res, "render numba")] = lambda f=f, r=res: full(f, r, numba_vis)
        jobs[(f, res, "render torch-vis")] = lambda f=f, r=res: full(f, r, _torch_visibility)
    # agreement of the two visibility passes on every configuration
    for f, res in configs:
        V, F = meshes[f]
        Vh = np.c_[V, np.ones(len(V))]
        pos = np.ascontiguousarray(np.einsum("bij,vj->bvi", cams.mvp.double().numpy(), Vh),
                                   dtype=np.float32)
        a = visibility_cpu(pos, F.astype(np.int32), res, res)
        b = _torch_visibility(pos, F.astype(np.int32), res, res)
        print(f"ids {f // 1000}k faces {res}²: numba vs torch differ on {(a != b).mean():.2e} "
              f"of pixels; coverage {(a >= 0).mean():.3f}")
    for job in jobs.values():  # warm-up (numba JIT / cache load)
        job()
    times = {k: [] for k in jobs}
    for _ in range(args.rounds):
        for k, job in jobs.items():
            t = time.perf_counter()
            job()
            times[k].append((time.perf_counter() - t) * 1e3)

    cols = ["vis numba", "vis torch", "render numba", "render torch-vis"]
    print(f"\n8 views, forward+backward of render_views, median (min) ms over {args.rounds} "
          f"rounds, torch threads = {torch.get_num_threads()}")
    print("| faces | res | " + " | ".join(cols) + " | goal |")
    print("|---|---|" + "---|" * (len(cols) + 1))
    for f, res in configs:
        cells = []
        for c in cols:
            t = times[(f, res, c)]
            cells.append(f"{statistics.median(t):.0f} ({min(t):.0f})")
        goal = {256: "≤ 100 (15k)", 512: "≤ 350 (15k)"}[res] if f == 15_000 else "–"
        print(f"| {f // 1000}k | {res}² | " + " | ".join(cells) + f" | {goal} |")


if __name__ == "__main__":
    main()
