"""CPU epoch time of the full loop at ~18k faces with the offline target guidance.

Splits an epoch into deform, render, loss, backward, step, and times the remesh events (remesh +
re-factorization + rebuild). Goal: ≤ 0.35 s per epoch (8 views, 256²) and a remesh event
≤ 0.15 s; the paper reports 0.2 s and 0.9 s at 18k on a GPU.

    python bench/epoch_bench.py [--mesh ../shared/bench/meshes/spot_18k.obj] [--epochs 30] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import radmesh  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch loads libgomp)
import numpy as np  # noqa: E402
import torch  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default=str(ROOT.parent / "shared" / "bench" / "meshes" / "spot_18k.obj"))
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave default)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)

    import trimesh

    from radmesh.config import RunConfig
    from radmesh.guidance import make_guidance
    from radmesh.mesh import load_mesh, normalize, vertex_normals
    from radmesh.run import Run

    mesh = load_mesh(a.mesh)
    Vn, _ = normalize(mesh.vertices)
    top = np.argmax(Vn[:, 1] - 0.5 * np.abs(Vn[:, 0]))
    d = np.linalg.norm(Vn - Vn[top], axis=1)
    sel = d < 0.45
    N = vertex_normals(mesh.vertices, mesh.faces)
    scale = np.ptp(mesh.vertices, axis=0).max() / 2
    T = mesh.vertices + N * (0.3 * scale * np.exp(-(d / 0.18) ** 2))[:, None]
    tmp = Path(tempfile.mkdtemp())
    trimesh.Trimesh(T, mesh.faces, process=False).export(tmp / "target.obj")
    cfg = RunConfig.preset("local").with_overrides([
        f"epochs={a.epochs}", f"remesh.every={a.every}", f"render.resolution={a.resolution}",
        "device=cpu", "guidance.kind=target", f"guidance.target={tmp / 'target.obj'}"])
    g = make_guidance("target", **cfg.guidance_options())
    t0 = time.perf_counter()
    run = Run(mesh, sel, cfg, g)
    t_pre = time.perf_counter() - t0
    infos = [run.step() for _ in range(a.epochs)]
    plain = [i for i in infos[2:] if not i.remeshed]
    rem = [i for i in infos if i.remeshed]
    keys = ["deform", "render", "loss", "backward", "step"]
    print(f"mesh {Path(a.mesh).name}: {len(mesh.faces)} faces in, {len(run.faces)} faces now; "
          f"{len(sel.nonzero()[0])} selected vertices; torch threads {torch.get_num_threads()}")
    print(f"preprocess (normalize, inflate, initial remesh, first factorization): {t_pre:.3f} s")
    print(f"| phase | median s | ({len(plain)} epochs, 8 views, {a.resolution}²) |")
    print("|---|---|---|")
    for k in keys:
        print(f"| {k} | {statistics.median(i.timings[k] for i in plain):.4f} | |")
    print(f"| **epoch total** | {statistics.median(i.seconds for i in plain):.4f} | goal ≤ 0.35 |")
    if rem:
        print(f"| remesh event (remesh + rebuild) | {statistics.median(i.timings['remesh'] for i in rem):.4f} "
              f"| goal ≤ 0.15, {len(rem)} events |")


if __name__ == "__main__":
    main()
