#!/usr/bin/env python
"""Benchmark radmesh.remesh against the peer remeshers, in the same run, on the shared meshes.

Times and scores ``radmesh.remesh.remesh`` (with barycentric transfer of 8 attribute channels included
in its time) next to gpytoolbox ``remesh_botsch``, pymeshlab isotropic remeshing and trueform (when
installed), using ``../shared/bench/remesh_peers.py`` (``--plugin`` mode) so every peer is measured the
same way. The peers' "+interp" column (closest point + barycentric post-pass) is added to their time
for the like-for-like "with interpolation" comparison.

It also measures the numba compile time of the first call in a fresh process with an empty cache, and
the first call of a second fresh process that reuses that cache (``cache=True``).

usage:
  python bench/remesh_bench.py                 # spot_18k/58k_stretch + spheres, h = 1x and 0.5x
  python bench/remesh_bench.py --quick         # spot_18k_stretch only, h = 1x, 3 repeats
Environment: RADMESH_SHARED (default: <repo>/../shared).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("RADMESH_SHARED", REPO.parent / "shared"))
sys.path.insert(0, str(SHARED / "bench"))

N_ATTR = 8


def plugin(V, F, h, iterations):
    """remesh_peers.py plugin: remesh with 8 attribute channels carried (included in the time)."""
    from radmesh.remesh import remesh
    A = np.random.default_rng(0).random((len(V), N_ATTR))
    r = remesh(V, F, h, iterations=iterations, attributes=A)
    return r.vertices, r.faces


_COLD = r"""
import time, sys
t0 = time.perf_counter()
import numpy as np, igl
from radmesh.remesh import remesh
t1 = time.perf_counter()
V, F = igl.read_triangle_mesh(sys.argv[1])
E = igl.edges(F); h = float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
A = np.random.default_rng(0).random((len(V), 8))
t2 = time.perf_counter(); remesh(V, F, h, attributes=A); t3 = time.perf_counter()
remesh(V, F, h, attributes=A); t4 = time.perf_counter()
print(t1 - t0, t3 - t2, t4 - t3)
"""


def compile_times(mesh):
    """(import s, first call s, second call s) in a cold-cache process, then in a warm-cache one."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("empty cache", "cached"):
            res = subprocess.run([sys.executable, "-c", _COLD, str(mesh)], env=env, capture_output=True,
                                 text=True, check=True)
            out[label] = [float(x) for x in res.stdout.split()]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--peers", default="gpytoolbox,pymeshlab,trueform")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    a = ap.parse_args()
    import remesh_peers as RP

    meshes = ["spot_18k_stretch", "spot_58k_stretch", "sphere_18k", "sphere_58k"]
    mults = [1.0, 0.5]
    repeats = a.repeats or 5
    if a.quick:
        meshes, mults, repeats = ["spot_18k_stretch"], [1.0], a.repeats or 3
    paths = [str(SHARED / "bench" / "meshes" / f"{m}.obj") for m in meshes]

    ct = compile_times(paths[0])
    peers = ["plugin"] + [p for p in a.peers.split(",") if p]
    rows, skipped, _ = RP.bench(paths, peers, mults, 2, repeats, 1, 20000,
                                plugin=f"{Path(__file__).resolve()}:plugin", log=lambda *x: None)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(dict(rows=rows, skipped=skipped, compile=ct), f, indent=1, default=str)

    print(f"numba: first call with an empty cache {ct['empty cache'][1]:.2f} s "
          f"(import {ct['empty cache'][0]:.2f} s, second call {ct['empty cache'][2]:.3f} s); "
          f"fresh process with the cache: first call {ct['cached'][1]:.3f} s "
          f"(import {ct['cached'][0]:.2f} s)")
    if skipped:
        print("skipped: " + "; ".join(f"{k} ({v})" for k, v in skipped.items()))
    print()
    print("| mesh | h× | remesher | wall s (median) | cpu s | with interp s | vs gpytoolbox (cpu, w/ interp) "
          "| F out | FQ mean | FQ min | FQ<0.5 | χ ok | vert dist |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for mesh in meshes:
        for mult in mults:
            sub = [r for r in rows if r["mesh"] == f"{mesh}.obj" and r["h_mult"] == mult and "error" not in r]
            ref = next((r for r in sub if r["peer"] == "gpytoolbox"), None)

            def with_interp(r, key):
                t = r[key]["median"] if key in r else r["total_s"]["median"]
                return t if r["peer"] == "plugin" else t + r["interp_s"]["median"]

            for r in sub:
                name = "radmesh" if r["peer"] == "plugin" else r["peer"]
                wi = with_interp(r, "cpu_s")
                ratio = f"{wi / with_interp(ref, 'cpu_s'):.2f}×" if ref else "—"
                print(f"| {mesh} | {mult} | {name} | {r['total_s']['median']:.3f} | {r['cpu_s']['median']:.3f} | "
                      f"{with_interp(r, 'total_s'):.3f} | {ratio} | {r['nF']} | {r['fq_mean']:.4f} | "
                      f"{r['fq_min']:.3f} | {r['frac_fq_lt_0p5']:.4f} | "
                      f"{'yes' if r['watertight'] and r['euler_characteristic'] == 2 else 'NO'} | "
                      f"{r['vert_dist_max']:.1e} |")
    print("\nwall = numpy in -> numpy out; cpu = process CPU time (robust to the other tenants of a shared box); "
          "'with interp' adds the peers' closest-point + 8-channel barycentric post-pass (radmesh does it "
          "inside the call); the ratio uses CPU times.")


if __name__ == "__main__":
    main()
