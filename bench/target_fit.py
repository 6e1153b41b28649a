#!/usr/bin/env python
"""Multi-view target fit: RADmesh's ``fit`` preset against Large Steps (Nicolet et al. 2021).

The task: a sphere of radius 0.5 (icosphere, 1280 faces) is morphed into a target normalised into
the unit sphere, by inverse rendering. Both methods see the *same* cameras, renders and loss:

* a seeded pool of 64 views on the sphere of directions (distance 3, fov 40°, one point light per
  view), plus 16 held-out views used only for the held-out image error;
* each iteration renders 8 views of the pool, from a seeded schedule shared by both methods, at
  256² with RADmesh's renderer (``radmesh.render.render_views``: Lambert shading and an
  antialiased silhouette);
* loss = mean|I − I_ref| + w·mean|α − α_ref| against the target's renders (precomputed once);
* one iteration = one forward and one backward render.

RADmesh runs ``radmesh.run.Run`` with ``RunConfig.preset("fit")`` (epochs = the budget), the only
change being that the run's cameras come from the pool. Large Steps is built from its paper and
package API: x = (I + λL)⁻¹u with L the combinatorial Laplacian (``largesteps.parameterize``
``to_differential`` / ``from_differential``), a learnable global translation,
``largesteps.optimize.AdamUniform``, and the paper's coarse-to-fine remeshing
(``gpytoolbox.remesh_botsch``, target edge length halved at fixed fractions of the budget, with a
floor in pixels) that rebuilds the parametrisation and restarts the optimizer with a decayed lr.
``largesteps.geometry.compute_matrix`` allocates on CUDA, so the matrix is assembled here.

Scores: Chamfer (mean point-to-surface distance each way, averaged over the two ways; 100k
area-weighted samples per surface, exact closest points) and Hausdorff (the max over those samples,
both ways), face quality FQ = 4√3A/Σℓ² (mean, min), face count, wall time of the optimization (the
loop with its remeshes; reference renders and scoring excluded). Methods are interleaved per seed so
a busy CPU hurts both alike.

usage:
  python bench/target_fit.py                                   # spot + horn, 150 and 500, 3 seeds
  python bench/target_fit.py --targets horn --budgets 150 --seeds 0     # one quick run
  python bench/target_fit.py --picture docs/target_fit.png     # also save a picture of seed 0
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import radmesh  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch loads libgomp)
import numpy as np  # noqa: E402
import torch  # noqa: E402

from radmesh.guidance.base import Guidance  # noqa: E402

RES, VIEWS, POOL, HELDOUT, DIST, FOV = 256, 8, 64, 16, 3.0, 40.0


# ----------------------------------------------------------------------------- shapes
def unit_sphere_normalized(V: np.ndarray) -> np.ndarray:
    """Centre the bounding box at the origin and scale so the farthest vertex is at radius 1."""
    V = V - 0.5 * (V.min(0) + V.max(0))
    return V / np.linalg.norm(V, axis=1).max()


def source_sphere() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    return np.asarray(s.vertices, np.float64), np.asarray(s.faces, np.int64)


def horn_shape() -> tuple[np.ndarray, np.ndarray]:
    """A slightly flattened ball with one long thin horn: r = 1 + 1.1·exp(−(θ/0.15)²) about the
    horn axis θ = 0, on a fine icosphere (a radial graph, so closed and genus 0), then squashed 20%
    along y and normalised into the unit sphere. The horn is about as long as the body's radius
    and a tenth as wide."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=6, radius=1.0)
    U = np.asarray(s.vertices, np.float64)
    axis = np.array([0.8, 0.5, 0.33])
    axis /= np.linalg.norm(axis)
    theta = np.arccos(np.clip(U @ axis, -1.0, 1.0))
    r = 1.0 + 1.1 * np.exp(-(theta / 0.15) ** 2)
    V = U * r[:, None] * np.array([1.0, 0.8, 1.0])
    return unit_sphere_normalized(V), np.asarray(s.faces, np.int64)


def spot_shape() -> tuple[np.ndarray, np.ndarray]:
    from radmesh.mesh import load_mesh

    m = load_mesh(REPO / "assets" / "spot.obj")
    return unit_sphere_normalized(np.asarray(m.vertices, np.float64)), np.asarray(m.faces, np.int64)


TARGETS = {"spot": spot_shape, "horn": horn_shape}


# ----------------------------------------------------------------------------- views and loss
def view_pool(n: int, seed: int):
    """n cameras looking at the origin from directions uniform on the sphere, one light each."""
    from radmesh.render import default_lights, orbit_cameras

    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    elev = np.degrees(np.arcsin(np.clip(d[:, 1], -0.98, 0.98)))   # keep off the poles (up vector)
    azim = np.degrees(np.arctan2(d[:, 2], d[:, 0]))
    cams = orbit_cameras(elev, azim, DIST, FOV)
    lights = default_lights(cams, generator=seed + 1)
    return cams, lights


def sub_lights(lights, idx):
    from radmesh.render import Lights

    return Lights(lights.position[idx], lights.power[idx])


class PoolLoss:
    """L1 image + silhouette loss against precomputed reference renders of the view pool."""

    def __init__(self, TV, TF, cams, lights, silhouette_weight: float) -> None:
        from radmesh.render import render_views

        self.cams, self.lights, self.w = cams, lights, float(silhouette_weight)
        with torch.no_grad():
            self.ref, self.ref_alpha = render_views(TV, TF, cams, lights, resolution=RES,
                                                    return_alpha=True)

    def render(self, V, F, idx, topo=None):
        from radmesh.render import render_views

        return render_views(V, F, self.cams[idx], sub_lights(self.lights, idx), resolution=RES,
                            return_alpha=True, topology_hash=topo)

    def __call__(self, images, alpha, idx):
        l1 = (images - self.ref[idx]).abs().mean()
        sil = self.w * (alpha - self.ref_alpha[idx]).abs().mean()
        return l1 + sil, float(l1.detach()), float(sil.detach())


class PoolGuidance(Guidance):
    """The pool loss behind the run's guidance interface (``loss(images, epoch=, alpha=)``)."""

    kind = "target"
    deterministic = True

    def __init__(self, loss: PoolLoss, schedule: np.ndarray) -> None:
        super().__init__()
        self.pool_loss, self.schedule, self.last_terms = loss, schedule, {}

    def loss(self, images, *, epoch=0, cameras=None, lights=None, alpha=None):
        total, l1, sil = self.pool_loss(images, alpha, torch.as_tensor(self.schedule[epoch - 1]))
        self.last_terms = {"l1": l1, "silhouette": sil}
        return total


# ----------------------------------------------------------------------------- the methods
def budget_overrides(cfg, iters: int) -> list[str]:
    """Stretch the config's epoch-based settings (remesh interval, lr ramp) from ``cfg.epochs`` to a
    budget of ``iters`` epochs, so a budget remeshes at the same fractions of the run."""
    from radmesh.schedule import Schedule

    f = iters / cfg.epochs
    out = [f"remesh.every={max(1, round(cfg.remesh.every * f))}"]
    if cfg.optim.lr_schedule:
        phases = Schedule.parse(cfg.optim.lr_schedule).phases
        out.append("optim.lr_schedule=" + "; ".join(
            f"{p.start!r}" if p.length is None else f"{p.start!r}>{p.end!r}:{max(1, round(p.length * f))}"
            for p in phases))
    return out


def run_radmesh(V0, F0, loss: PoolLoss, schedule: np.ndarray, iters: int, seed: int, overrides=()):
    """RADmesh's ``fit`` preset, cameras from the pool. Returns (V, F, seconds)."""
    from radmesh.config import RunConfig
    from radmesh.mesh import Normalization
    from radmesh.run import Run

    class PoolRun(Run):
        def _cameras(self, x):
            idx = torch.as_tensor(schedule[self.epoch])
            return loss.cams[idx], sub_lights(loss.lights, idx)

    cfg = RunConfig.preset("fit").with_overrides(list(overrides))
    cfg = cfg.with_overrides(
        [f"epochs={iters}", f"seed={seed}", f"render.resolution={RES}", f"render.views={VIEWS}",
         f"render.distance=[{DIST},{DIST}]", f"render.fov=[{FOV},{FOV}]", "device=cpu",
         *budget_overrides(cfg, iters)])
    t0 = time.perf_counter()
    run = PoolRun((V0, F0), None, cfg, PoolGuidance(loss, schedule),
                  normalization=Normalization(center=np.zeros(3), scale=1.0))
    while not run.done:
        run.step()
    return run.vertices.copy(), run.faces.copy(), time.perf_counter() - t0


def _uniform_system(V: np.ndarray, F: np.ndarray, lam: float) -> torch.Tensor:
    """M = I + λ·L, L the combinatorial Laplacian, as a coalesced CPU sparse tensor (float32)."""
    n = len(V)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(np.concatenate([e, e[:, ::-1]]), axis=1), axis=0)
    i = np.concatenate([e[:, 0], e[:, 1]])
    j = np.concatenate([e[:, 1], e[:, 0]])
    deg = np.bincount(i, minlength=n).astype(np.float64)
    rows = np.concatenate([i, np.arange(n)])
    cols = np.concatenate([j, np.arange(n)])
    vals = np.concatenate([np.full(len(i), -lam), 1.0 + lam * deg])
    M = torch.sparse_coo_tensor(torch.as_tensor(np.stack([rows, cols])),
                                torch.as_tensor(vals, dtype=torch.float32), (n, n),
                                check_invariants=False)
    return M.coalesce()


def run_large_steps(V0, F0, loss: PoolLoss, schedule: np.ndarray, iters: int, *, lam: float = 19.0,
                    lr: float = 0.1, betas=(0.9, 0.999), remesh_at=(0.15, 0.35, 0.55),
                    decay: float = 0.8, floor_px: float = 2.56, translation_lr: float = 0.01):
    """Large Steps with coarse-to-fine remeshing. Returns (V, F, seconds)."""
    import gpytoolbox
    from largesteps.optimize import AdamUniform
    from largesteps.parameterize import from_differential, to_differential

    from radmesh.mesh import mean_edge_length
    from radmesh.render import topology_hash

    t0 = time.perf_counter()
    px = 2.0 * DIST * np.tan(np.radians(FOV) / 2.0) / RES          # scene units per pixel at the origin
    h = float(mean_edge_length(V0, F0))
    remesh_iters = {int(round(f * iters)) for f in remesh_at}
    V, F = np.asarray(V0, np.float64), np.asarray(F0, np.int64)

    def setup(V, F, lr):
        M = _uniform_system(V, F, lam)
        u = to_differential(M, torch.as_tensor(V, dtype=torch.float32)).clone().requires_grad_(True)
        t = torch.zeros(3, requires_grad=True)
        opt = AdamUniform([{"params": [u]}, {"params": [t], "lr": translation_lr}], lr=lr, betas=betas)
        return M, u, t, opt, torch.as_tensor(F.astype(np.int32)), topology_hash(F.astype(np.int32))

    M, u, t, opt, Ft, topo = setup(V, F, lr)
    for it in range(iters):
        if it in remesh_iters:
            with torch.no_grad():
                V = (from_differential(M, u) + t).double().numpy()
            h = max(h / 2.0, floor_px * px)
            V, F = gpytoolbox.remesh_botsch(V, F.astype(np.int32), i=5, h=h, project=True)
            V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
            lr *= decay
            M, u, t, opt, Ft, topo = setup(V, F, lr)
        idx = torch.as_tensor(schedule[it])
        X = from_differential(M, u) + t
        images, alpha = loss.render(X, Ft, idx, topo)
        total, _, _ = loss(images, alpha, idx)
        opt.zero_grad()
        total.backward()
        opt.step()
    with torch.no_grad():
        V = (from_differential(M, u) + t).double().numpy()
    return V, F, time.perf_counter() - t0


# ----------------------------------------------------------------------------- scores
def sample_surface(V, F, n, seed):
    import trimesh

    return trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), n,
                                         seed=np.random.default_rng(seed))[0]


def surface_distances(V, F, TV, TF, n=100_000, seed=0):
    """(chamfer, hausdorff): the mean of the two one-way mean point-to-surface distances, and the
    largest one-way sample distance."""
    import igl

    pa = sample_surface(V, F, n, seed)
    pb = sample_surface(TV, TF, n, seed + 1)
    da = np.sqrt(igl.point_mesh_squared_distance(pa, TV, TF.astype(np.int64))[0])
    db = np.sqrt(igl.point_mesh_squared_distance(pb, np.asarray(V, np.float64), F.astype(np.int64))[0])
    return 0.5 * (da.mean() + db.mean()), max(da.max(), db.max())


def score(V, F, TV, TF, seconds, held_out: PoolLoss | None = None):
    from radmesh.mesh import face_quality

    ch, hd = surface_distances(V, F, TV, TF)
    fq = np.asarray(face_quality(V, F))
    out = dict(chamfer=ch, hausdorff=hd, fq_mean=float(fq.mean()), fq_min=float(fq.min()),
               faces=int(len(F)), seconds=seconds)
    if held_out is not None:
        with torch.no_grad():
            idx = torch.arange(HELDOUT)
            img, a = held_out.render(torch.as_tensor(V, dtype=torch.float32), F, idx)
            out["heldout"] = held_out(img, a, idx)[0].item()
    return out


# ----------------------------------------------------------------------------- table
COLS = [("chamfer", "Chamfer×1e3", 1e3, "{:.3f}"), ("hausdorff", "Hausdorff×1e2", 1e2, "{:.2f}"),
        ("fq_mean", "FQ mean", 1, "{:.3f}"), ("fq_min", "FQ min", 1, "{:.3f}"),
        ("faces", "faces", 1, "{:.0f}"), ("seconds", "wall s", 1, "{:.1f}"),
        ("heldout", "held-out L", 1e2, "{:.3f}")]


def print_table(rows, log=print):
    head = ["target", "iters", "method", "seeds"] + [c[1] for c in COLS]
    lines = [head]
    keys = []
    for r in rows:
        k = (r["target"], r["iters"], r["method"])
        if k not in keys:
            keys.append(k)
    for k in keys:
        rs = [r for r in rows if (r["target"], r["iters"], r["method"]) == k]
        cells = [k[0], str(k[1]), k[2], str(len(rs))]
        for key, _, mul, fmt in COLS:
            cells.append(fmt.format(statistics.fmean(r[key] for r in rs) * mul))
        lines.append(cells)
    w = [max(len(l[i]) for l in lines) for i in range(len(head))]
    for i, l in enumerate(lines):
        log("  ".join(c.rjust(w[j]) for j, c in enumerate(l)))
        if i == 0:
            log("  ".join("-" * x for x in w))
    # the goal, per target and budget, seed-averaged
    log("")
    log("ratios RADmesh / Large Steps (goal: Chamfer <= 1, faces <= 0.8, wall <= 1.5; FQ mean >= .98, min >= .7)")
    for tgt, iters in dict.fromkeys((k[0], k[1]) for k in keys):
        def mean(method, key):
            v = [r[key] for r in rows if (r["target"], r["iters"], r["method"]) == (tgt, iters, method)]
            return statistics.fmean(v) if v else float("nan")
        log(f"  {tgt:>5} {iters:>4}: Chamfer {mean('radmesh', 'chamfer') / mean('largesteps', 'chamfer'):.2f}  "
            f"Hausdorff {mean('radmesh', 'hausdorff') / mean('largesteps', 'hausdorff'):.2f}  "
            f"faces {mean('radmesh', 'faces') / mean('largesteps', 'faces'):.2f}  "
            f"wall {mean('radmesh', 'seconds') / mean('largesteps', 'seconds'):.2f}")


def save_picture(path: Path, meshes) -> None:
    """One row per (label, V, F): four turntable views each, stacked."""
    from PIL import Image, ImageDraw

    from radmesh.render import turntable

    rows = []
    for label, V, F in meshes:
        img = np.asarray(turntable(V, F, n=4, resolution=192), dtype=np.uint8)
        im = Image.fromarray(img)
        ImageDraw.Draw(im).text((6, 4), label, fill=(0, 0, 0))
        rows.append(np.asarray(im))
    from radmesh.atomic import atomic_write_bytes
    import io

    buf = io.BytesIO()
    Image.fromarray(np.concatenate(rows, 0)).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", default="spot,horn")
    ap.add_argument("--budgets", default="150,500")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--methods", default="radmesh,largesteps")
    ap.add_argument("--silhouette-weight", type=float, default=None,
                    help="the loss's silhouette weight, for both methods (default: the fit preset's)")
    ap.add_argument("--set", action="append", default=[], help="override of the fit preset (repeatable)")
    ap.add_argument("--picture", type=Path, default=None, help="PNG of seed 0's results at the largest budget")
    ap.add_argument("--save", type=Path, default=None, help="folder for every result mesh (OBJ)")
    ap.add_argument("--rows", type=Path, default=None, help="also write the per-run rows as JSON")
    ap.add_argument("--merge", type=Path, nargs="+", default=None,
                    help="only print the table of earlier --rows files (e.g. one process per seed)")
    ap.add_argument("--picture-from", type=Path, default=None,
                    help="with --picture: draw it from a --save folder of an earlier run instead of running")
    args = ap.parse_args(argv)
    if args.merge:
        import json

        print_table([r for p in args.merge for r in json.loads(p.read_text())])
    if args.picture_from is not None and args.picture is not None:
        from radmesh.mesh import load_mesh

        pics = []
        for tname in args.targets.split(","):
            for m in args.methods.split(","):
                hits = sorted(args.picture_from.glob(f"{tname}_{m}_*_s0.obj"),
                              key=lambda p: int(p.stem.split("_")[2]))
                if hits:
                    mesh = load_mesh(hits[-1])
                    pics.append((f"{tname} {m} {hits[-1].stem.split('_')[2]} it", mesh.vertices, mesh.faces))
            pics.append((f"{tname} target", *TARGETS[tname]()))
        save_picture(args.picture, pics)
        print(f"picture: {args.picture}")
    if args.merge or args.picture_from is not None:
        return
    from radmesh.config import RunConfig

    torch.set_num_threads(1)
    w = args.silhouette_weight
    if w is None:
        w = RunConfig.preset("fit").with_overrides(args.set).guidance.silhouette_weight
    V0, F0 = source_sphere()
    rows, pics = [], []
    print(f"source: sphere r=0.5, {len(F0)} faces; {RES}² px, {VIEWS} of {POOL} views per iteration, "
          f"silhouette weight {w}; overrides {args.set}", flush=True)
    for tname in args.targets.split(","):
        TV, TF = TARGETS[tname]()
        for seed in map(int, args.seeds.split(",")):
            cams, lights = view_pool(POOL + HELDOUT, 1000 * seed + 7)
            train = PoolLoss(TV, TF, cams[torch.arange(HELDOUT, POOL + HELDOUT)],
                             sub_lights(lights, torch.arange(HELDOUT, POOL + HELDOUT)), w)
            held = PoolLoss(TV, TF, cams[torch.arange(HELDOUT)], sub_lights(lights, torch.arange(HELDOUT)), w)
            rng = np.random.default_rng(seed)
            for iters in map(int, args.budgets.split(",")):
                schedule = np.stack([rng.choice(POOL, VIEWS, replace=False) for _ in range(iters)])
                methods = args.methods.split(",")
                if seed % 2:
                    methods = methods[::-1]           # interleave: who runs first alternates
                for m in methods:
                    if m == "radmesh":
                        V, F, s = run_radmesh(V0, F0, train, schedule, iters, seed, args.set)
                    else:
                        V, F, s = run_large_steps(V0, F0, train, schedule, iters)
                    r = dict(target=tname, iters=iters, method=m, seed=seed,
                             **score(V, F, TV, TF, s, held))
                    rows.append(r)
                    if args.rows is not None:            # after every run: a killed bench keeps its rows
                        import json

                        from radmesh.atomic import atomic_write_text

                        atomic_write_text(args.rows, json.dumps(rows, indent=1))
                    if args.save is not None:
                        from radmesh.mesh import save_mesh

                        args.save.mkdir(parents=True, exist_ok=True)
                        save_mesh(args.save / f"{tname}_{m}_{iters}_s{seed}.obj", V, F)
                    print(f"  {tname} seed {seed} {iters:>4} {m:>10}: chamfer {r['chamfer'] * 1e3:.3f}e-3 "
                          f"hausdorff {r['hausdorff']:.4f} fq {r['fq_mean']:.3f}/{r['fq_min']:.3f} "
                          f"faces {r['faces']} {s:.1f}s", flush=True)
                    if seed == 0 and iters == max(map(int, args.budgets.split(","))):
                        pics.append((f"{tname} {m} {iters} it", V, F))
            if seed == 0:
                pics.append((f"{tname} target", TV, TF))
    print()
    print_table(rows)
    if args.picture is not None and pics:
        save_picture(args.picture, pics)
        print(f"picture: {args.picture}")


if __name__ == "__main__":
    main()
