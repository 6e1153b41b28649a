"""Deformer benchmark: (a) per-base-mesh set-up and (b) one forward + one backward, on the shared
Spot meshes (whole mesh and 70 % pinned), against libigl's arap_precomputation and one arap_solve
iteration measured in the same run. Prints a table of medians (seconds / milliseconds).

    python bench/deform_bench.py [--repeats 5] [--threads 1 2] [--meshes spot_18k.obj spot_58k.obj]
                                 [--solvers qdldl cholespy]

Both CPU factorization routes are measured in the same run: qdldl's LDLᵀ (about 2× faster to
factor) and cholespy (faster solves on large systems); the last column says which one
``solver="auto"`` picks for that system (qdldl up to ``QDLDL_AUTO_MAX_N`` free vertices).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import radmesh  # noqa: F401  (first: it sets OMP_WAIT_POLICY=PASSIVE before torch loads libgomp)
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def shared_dir() -> Path:
    env = os.environ.get("RADMESH_SHARED")
    return Path(env) if env else REPO.parent / "shared"


def pinned70(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Selection of the 30 % of vertices nearest (graph-BFS order) to a seed vertex; the rest pinned."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order
    n = len(V)
    r = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    c = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    A = sp.coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n)).tocsr()
    seed = int(np.argmax(V[:, 1]))
    order = breadth_first_order(A, seed, directed=False, return_predecessors=False)
    sel = np.zeros(n, dtype=bool)
    sel[order[: int(round(0.3 * n))]] = True
    return sel


def med(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def bench_case(V, F, sel, repeats: int, rotation: str, solver: str = "auto"):
    from radmesh.deform import Deformer
    setup = med(lambda: Deformer(V, F, sel, rotation=rotation, solver=solver), repeats)
    d = Deformer(V, F, sel, rotation=rotation, solver=solver)
    g = torch.Generator().manual_seed(0)
    q = d.initial_quantity()
    q = (q + 0.05 * torch.randn(q.shape, generator=g)).requires_grad_(True)
    w = torch.randn(len(V), 3, generator=g)

    def fb():
        q.grad = None
        X = d(q)
        (X * w).sum().backward()

    def fwd():
        with torch.no_grad():
            d(q)

    from radmesh.deform.solver import QDLDL_AUTO_MAX_N
    auto = "qdldl" if d.free.sum() <= QDLDL_AUTO_MAX_N else "cholespy"
    return setup, med(fb, repeats * 3), med(fwd, repeats * 3), f"{d.solver_backend} (auto: {auto})"


def bench_igl(V, F, sel, repeats: int):
    import igl
    b = np.flatnonzero(~sel) if sel is not None else np.array([0], dtype=np.int64)
    b = b.astype(np.int32)
    bc = V[b]

    def pre():
        data = igl.ARAPData()
        data.energy = igl.ARAP_ENERGY_TYPE_SPOKES_AND_RIMS
        data.max_iter = 1
        igl.arap_precomputation(V, F, 3, b, data)
        return data

    setup = med(pre, repeats)
    data = pre()
    U = V.copy()
    solve = med(lambda: igl.arap_solve(bc, data, U.copy()), repeats * 3)
    return setup, solve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--meshes", nargs="+", default=["spot_18k.obj", "spot_58k.obj"])
    ap.add_argument("--solvers", nargs="+", default=["qdldl", "cholespy"])
    ap.add_argument("--rotation", default="official", choices=["official", "textbook"])
    args = ap.parse_args()
    from radmesh.mesh import load_mesh

    rows = []
    for name in args.meshes:
        m = load_mesh(shared_dir() / "bench" / "meshes" / name)
        V, F = m.vertices, m.faces
        for case, sel in (("full", None), ("pin70", pinned70(V, F))):
            igl_setup, igl_solve = bench_igl(V, F, sel, args.repeats)
            for solver in args.solvers:
                for nt in args.threads:
                    torch.set_num_threads(nt)
                    s, fb, fw, backend = bench_case(V, F, sel, args.repeats, args.rotation, solver)
                    rows.append((name, len(F), case, nt, s, fb, fw, igl_setup, igl_solve, backend))
                    print(f"  {name} {case} {backend} threads={nt}: setup {s:.4f} s, "
                          f"fwd+bwd {fb * 1e3:.2f} ms", file=sys.stderr, flush=True)
    print(f"\nDeformer ({args.rotation}) vs libigl ARAP (spokes and rims), medians of "
          f"{args.repeats} (set-up) / {3 * args.repeats} (per-iteration) runs after 1 warm-up; "
          f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.1f}\n")
    hdr = ("| mesh | F | case | torch threads | (a) set-up s | (b) fwd+bwd ms | fwd only ms | "
           "igl arap_precomputation s | igl arap_solve (1 iter) ms | solver (auto picks) |")
    print(hdr)
    print("|---" * 10 + "|")
    for name, nf, case, nt, s, fb, fw, isu, iso, be in rows:
        print(f"| {name} | {nf} | {case} | {nt} | {s:.4f} | {fb * 1e3:.2f} | {fw * 1e3:.2f} | "
              f"{isu:.4f} | {iso * 1e3:.2f} | {be} |")


if __name__ == "__main__":
    main()
