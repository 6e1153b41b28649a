#!/usr/bin/env python
"""Benchmark radmesh.remesh side by side with gpytoolbox ``remesh_botsch`` on the shared meshes.

Every case runs both remeshers in the same process, interleaved (radmesh, gpytoolbox, radmesh, ...), with
2 iterations at h = mult x the mean input edge length, on the whole mesh and on a partial selection (the
upper 60 % of the mesh in y). radmesh carries 8 attribute channels inside its call (included in its
time); gpytoolbox gets the unselected vertices as fixed ``feature`` vertices (which keeps every face among
them) and carries no attributes, so the "+interp" ratio adds the closest-point + barycentric post-pass that
transferring those attributes would cost it (``benchlib.interpolate_attributes``).

Columns: CPU seconds (process time, unlike wall time blind to the other tenants of a shared box: the
fastest of the repeats, the one they slowed least, as timeit takes it); the ratio of radmesh's CPU time
to gpytoolbox's, without and with that post-pass, and the ratio of the medians (on a box whose speed
swings by tens of percent the median ratio of one case moves by about 0.02 from run to run); FQ =
4 sqrt(3) A / (l1^2 + l2^2 + l3^2): its mean over the faces inside the selection (faces with a selected
vertex, the region both remeshers may change), and its minimum over the faces each remesher created or
changed (radmesh: a new face or a face with a moved corner; gpytoolbox: any face with a non-feature
vertex), with the number of those below 0.5. The goal per row: ratio <= 0.2, FQ mean >= gpytoolbox's,
min FQ >= 0.5.

It also measures the numba compile time of the first call in a fresh process with an empty cache, and the
first call of a second fresh process that reuses that cache (``cache=True``).

usage:
  python bench/remesh_bench.py                 # the 3 meshes x h in {0.5, 0.6, 1} x {whole, upper 60 %}
  python bench/remesh_bench.py --quick         # spot_18k_stretch only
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
MESHES = ["spot_18k_stretch", "spot_58k_stretch", "sphere_58k"]
MULTS = [0.5, 0.6, 1.0]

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


def face_quality(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    s = ((b - a) ** 2).sum(1) + ((c - b) ** 2).sum(1) + ((a - c) ** 2).sum(1)
    return 2 * np.sqrt(3) * area2 / s


def run_case(V, F, h, sel, attrs, repeats):
    """Interleaved timing and scores of both remeshers on one case; returns a dict row."""
    import benchlib as B
    import gpytoolbox as gpy

    from radmesh.remesh import remesh
    full = bool(sel.all())
    feat = np.nonzero(~sel)[0].astype(np.int64)

    def ours():
        return remesh(V, F, h, iterations=2, selection=None if full else sel, attributes=attrs)

    def theirs():
        return gpy.remesh_botsch(V, F, i=2, h=h, project=True, feature=feat)

    r, (U, G) = ours(), theirs()  # warm-up
    t = {"radmesh": [], "gpytoolbox": []}
    for _ in range(repeats):
        for name, fn in (("radmesh", ours), ("gpytoolbox", theirs)):
            c0 = time.process_time()
            out = fn()
            t[name].append(time.process_time() - c0)
            if name == "radmesh":
                r = out
            else:
                U, G = out
    ti = []
    for _ in range(3):
        c0 = time.process_time()
        B.interpolate_attributes(V, F, attrs, np.asarray(U, np.float64))
        ti.append(time.process_time() - c0)
    G = np.asarray(G, np.int64)
    U = np.asarray(U, np.float64)
    q = face_quality(r.vertices, r.faces)
    inside = r.selection[r.faces].any(1)
    changed = (r.face_origin < 0) | (r.vertex_origin[r.faces] < 0).any(1)
    qg = face_quality(U, G)
    free_g = (G >= len(feat)).any(1)  # gpytoolbox lists the feature vertices first
    best = {k: float(np.min(v)) for k, v in t.items()}
    med = {k: float(np.median(v)) for k, v in t.items()}
    interp = float(np.min(ti))
    return dict(cpu_s=best["radmesh"], gpy_cpu_s=best["gpytoolbox"], gpy_interp_s=interp,
                ratio=best["radmesh"] / best["gpytoolbox"], ratio_median=med["radmesh"] / med["gpytoolbox"],
                ratio_interp=best["radmesh"] / (best["gpytoolbox"] + interp),
                nF=len(r.faces), gpy_nF=len(G),
                fq_mean_in=float(q[inside].mean()), gpy_fq_mean_in=float(qg[free_g].mean()),
                fq_min_changed=float(q[changed].min()), n_below_changed=int((q[changed] < 0.5).sum()),
                gpy_fq_min_changed=float(qg[free_g].min()), gpy_n_below=int((qg[free_g] < 0.5).sum()))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="spot_18k_stretch only")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-compile", action="store_true", help="skip the numba compile-time measurement")
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    a = ap.parse_args()
    import benchlib as B

    meshes = MESHES[:1] if a.quick else MESHES
    paths = {m: SHARED / "bench" / "meshes" / f"{m}.obj" for m in meshes}
    ct = None if a.no_compile else compile_times(paths[meshes[0]])
    rows = []
    rng = np.random.default_rng(0)
    for m in meshes:
        V, F = B.load_mesh(str(paths[m]))
        h0 = B.mean_edge_length(V, F)
        attrs = rng.random((len(V), N_ATTR))
        for part in (False, True):
            sel = V[:, 1] >= np.quantile(V[:, 1], 0.4) if part else np.ones(len(V), bool)
            for mult in MULTS:
                row = dict(mesh=m, selection="upper 60%" if part else "all", h_mult=mult)
                row.update(run_case(V, F, mult * h0, sel, attrs, a.repeats))
                rows.append(row)
                print(f"  {m} {row['selection']} h={mult}: ratio {row['ratio']:.3f}", file=sys.stderr)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(dict(rows=rows, compile=ct), f, indent=1)

    if ct:
        print(f"numba: first call with an empty cache {ct['empty cache'][1]:.2f} s "
              f"(import {ct['empty cache'][0]:.2f} s, second call {ct['empty cache'][2]:.3f} s); "
              f"fresh process with the cache: first call {ct['cached'][1]:.3f} s "
              f"(import {ct['cached'][0]:.2f} s)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"{a.repeats} interleaved repeats per case after a warm-up\n")
    print("| mesh | selection | h× | radmesh cpu s | gpytoolbox cpu s | ratio | ratio of medians | ratio vs gpy+interp "
          "| F out (gpy) | FQ mean in sel (gpy) | FQ min changed (gpy) | changed <0.5 (gpy) | goal |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ok = [r["ratio"] <= 0.2, r["fq_mean_in"] >= r["gpy_fq_mean_in"], r["fq_min_changed"] >= 0.5]
        goal = "yes" if all(ok) else "NO: " + ", ".join(
            n for n, o in zip(("time", "FQ mean", "FQ min"), ok) if not o)
        print(f"| {r['mesh']} | {r['selection']} | {r['h_mult']} | {r['cpu_s']:.3f} | {r['gpy_cpu_s']:.3f} | "
              f"{r['ratio']:.3f}× | {r['ratio_median']:.3f}× | {r['ratio_interp']:.3f}× | {r['nF']} ({r['gpy_nF']}) | "
              f"{r['fq_mean_in']:.4f} ({r['gpy_fq_mean_in']:.4f}) | {r['fq_min_changed']:.3f} "
              f"({r['gpy_fq_min_changed']:.3f}) | {r['n_below_changed']} ({r['gpy_n_below']}) | {goal} |")
    print("\nratio = radmesh CPU time (with 8 attribute channels carried) / gpytoolbox CPU time, each the fastest "
          "of its repeats; 'vs gpy+interp' "
          "adds to gpytoolbox the closest-point + barycentric post-pass that carrying those channels would cost "
          "it. 'in sel' = faces with a selected vertex; 'changed' = faces the remesher created or changed "
          "(gpytoolbox: faces with a non-feature vertex).")


if __name__ == "__main__":
    main()
