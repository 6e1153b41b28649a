"""Parity of radmesh's CPU renderer with real nvdiffrast (run on a CUDA machine).

Needs CUDA and ``pip install git+https://github.com/NVlabs/nvdiffrast.git --no-build-isolation``.
Compares, on a bumpy torus and an icosphere, 8 random views at 256²:

* rasterize: triangle-id agreement, coverage agreement, max |Δu|, |Δv|, |Δz/w| where ids agree;
* interpolate: max |Δ| of interpolated vertex normals where ids agree;
* antialias: max/mean |Δ| of the antialiased image, pixels changed by AA on each side;
* position gradients: cosine of d loss/d pos between the backends, for an interpolate loss
  (u, v path) and for a flat-colour antialias loss (silhouette path);
* render_views: image max |Δ| and the cosine of d loss/d vertices;

then times forward+backward of ``render_views`` (8 views, 15k faces) at 256² and 512² on both.
The nvdiffrast side goes through radmesh's own wrappers with ``backend="nvdiffrast"``, which hand
the inputs to ``nvdiffrast.torch`` unchanged apart from the dtype/contiguity preparation.

    python bench/render_parity_cuda.py [--json FILE]
    python bench/render_parity_cuda.py --dry-run      # CPU against itself, small: checks the script runs
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from radmesh.render import (antialias, interpolate, rasterize, render_views, sample_cameras,  # noqa: E402
                            topology_hash)
from radmesh.render.backend import nvdiffrast_status  # noqa: E402


def bumpy_torus(a: int = 100, b: int = 75) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.meshgrid(np.arange(a), np.arange(b), indexing="ij")
    u, v = 2 * np.pi * i / a, 2 * np.pi * j / b
    r = 0.32 + 0.03 * np.sin(7 * u) * np.sin(5 * v)
    V = np.stack([(0.68 + r * np.cos(v)) * np.cos(u), r * np.sin(v),
                  (0.68 + r * np.cos(v)) * np.sin(u)], -1).reshape(-1, 3)
    idx = lambda ii, jj: (ii % a) * b + (jj % b)  # noqa: E731
    q = [idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)]
    F = np.concatenate([np.stack([q[0], q[1], q[2]], -1).reshape(-1, 3),
                        np.stack([q[0], q[2], q[3]], -1).reshape(-1, 3)])
    return V, F  # 2·a·b = 15k faces


def icosphere(n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=n)
    return np.asarray(m.vertices), np.asarray(m.faces)


def cos(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.double().flatten().cpu(), b.double().flatten().cpu()
    return float((a @ b) / (a.norm() * b.norm()).clamp_min(1e-30))


def compare(name: str, V: np.ndarray, F: np.ndarray, res: int = 256, ref: str = "nvdiffrast",
            dev: torch.device = torch.device("cuda")) -> list[tuple[str, str]]:
    """Rows (check, value) comparing the CPU backend with ``ref`` (run on ``dev``)."""
    cams = sample_cameras(8, generator=torch.Generator().manual_seed(0))
    tri = torch.as_tensor(F, dtype=torch.int32)
    Vt = torch.as_tensor(V, dtype=torch.float32)
    Vh = torch.cat([Vt, torch.ones(len(Vt), 1)], 1)
    pos = torch.einsum("bij,vj->bvi", cams.mvp, Vh).contiguous()
    rows: list[tuple[str, str]] = []

    # rasterize
    rc, _ = rasterize(pos, tri, (res, res), backend="cpu")
    rn, _ = rasterize(pos.to(dev), tri.to(dev), (res, res), backend=ref)
    rn = rn.cpu()
    same = rc[..., 3] == rn[..., 3]
    both = same & (rc[..., 3] > 0)
    rows.append(("triangle ids agree", f"{float(same.double().mean()):.5f}"))
    rows.append(("coverage agrees", f"{float(((rc[..., 3] > 0) == (rn[..., 3] > 0)).double().mean()):.6f}"))
    for k, lab in ((0, "u"), (1, "v"), (2, "z/w")):
        rows.append((f"max |Δ{lab}| (same id)", f"{float((rc[..., k] - rn[..., k])[both].abs().max()):.2e}"))

    # interpolate (normals-like attribute: unit positions)
    attr = Vt / Vt.norm(dim=1, keepdim=True)
    oc, _ = interpolate(attr, rc, tri, backend="cpu")
    on, _ = interpolate(attr.to(dev), rn.to(dev), tri.to(dev), backend=ref)
    rows.append(("interpolate max |Δ| (same id)", f"{float((oc - on.cpu())[both].abs().max()):.2e}"))

    # antialias, on each backend's own rasterization with a shaded-looking colour
    h = topology_hash(F)
    col_c = torch.where(rc[..., 3:4] > 0, 0.5 + 0.5 * oc, torch.ones(3))
    col_n = torch.where(rn[..., 3:4] > 0, 0.5 + 0.5 * on.cpu(), torch.ones(3))
    ac = antialias(col_c, rc, pos, tri, topology_hash=h, backend="cpu")
    an = antialias(col_n.to(dev), rn.to(dev), pos.to(dev), tri.to(dev), topology_hash=h, backend=ref).cpu()
    d = (ac - an).abs()
    rows.append(("antialias max / mean |Δ|", f"{float(d.max()):.2e} / {float(d.mean()):.2e}"))
    rows.append(("pixels changed by AA (cpu / nvdiffrast)",
                 f"{int((ac != col_c).any(-1).sum())} / {int((an != col_n).any(-1).sum())}"))

    # position gradients: u,v path and silhouette path
    w = torch.rand(8, res, res, 3, generator=torch.Generator().manual_seed(1))
    grads = {}
    for backend in ("cpu", ref):
        d_ = dev if backend == ref else torch.device("cpu")
        p = pos.clone().to(d_).requires_grad_(True)
        r, _ = rasterize(p, tri.to(d_), (res, res), backend=backend)
        o, _ = interpolate(attr.to(d_), r, tri.to(d_), backend=backend)
        (o * w.to(d_)).sum().backward()
        g_uv = p.grad.cpu()
        p = pos.clone().to(d_).requires_grad_(True)
        r, _ = rasterize(p, tri.to(d_), (res, res), backend=backend)
        flat = torch.where(r[..., 3:4] > 0, torch.tensor([0.2, 0.5, 0.9], device=d_),
                           torch.ones(3, device=d_))
        (antialias(flat, r, p, tri.to(d_), topology_hash=h, backend=backend) * w.to(d_)).sum().backward()
        grads[backend] = (g_uv, p.grad.cpu())
    grads["ref"] = grads[ref]
    rows.append(("d loss/d pos cosine, interpolate path", f"{cos(grads['cpu'][0], grads['ref'][0]):.5f}"))
    rows.append(("d loss/d pos cosine, antialias path", f"{cos(grads['cpu'][1], grads['ref'][1]):.5f}"))

    # the full render
    outs = {}
    for backend in ("cpu", ref):
        d_ = dev if backend == ref else torch.device("cpu")
        Vg = Vt.clone().to(d_).requires_grad_(True)
        img = render_views(Vg, F, cams.to(d_), resolution=res, backend=backend)
        (img * w.permute(0, 3, 1, 2).to(d_)).sum().backward()
        outs[backend] = (img.detach().cpu(), Vg.grad.cpu())
    outs["ref"] = outs[ref]
    rows.append(("render_views max / mean |Δ|",
                 f"{float((outs['cpu'][0] - outs['ref'][0]).abs().max()):.2e} / "
                 f"{float((outs['cpu'][0] - outs['ref'][0]).abs().mean()):.2e}"))
    rows.append(("render_views d loss/d V cosine", f"{cos(outs['cpu'][1], outs['ref'][1]):.5f}"))
    print(f"\n### {name}: {len(V)} vertices, {len(F)} faces, 8 views at {res}², cpu against {ref} on {dev}")
    print("| check | value |\n|---|---|")
    for k, v in rows:
        print(f"| {k} | {v} |")
    return rows


def timing(rounds: int = 10, ref: str = "nvdiffrast", dev: torch.device = torch.device("cuda"),
           mesh=None, resolutions=(256, 512)) -> dict[str, float]:
    """Median ms of forward+backward of render_views per backend and resolution."""
    V, F = mesh if mesh is not None else bumpy_torus()
    cams = sample_cameras(8, generator=torch.Generator().manual_seed(0))
    h = topology_hash(F)

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    out: dict[str, float] = {}
    print(f"\n### forward+backward of render_views, 8 views, {len(F)} faces; median (min) ms")
    print(f"| res | cpu | {ref} |\n|---|---|---|")
    for res in resolutions:
        cells = []
        for backend in ("cpu", ref):
            d_ = dev if backend == ref else torch.device("cpu")
            c_ = cams.to(d_)
            ts = []
            for i in range(rounds + 2):
                Vg = torch.tensor(V, dtype=torch.float32, device=d_, requires_grad=True)
                sync()
                t = time.perf_counter()
                render_views(Vg, F, c_, resolution=res, backend=backend,
                             topology_hash=h).mean().backward()
                sync()
                if i >= 2:
                    ts.append((time.perf_counter() - t) * 1e3)
            cells.append(f"{statistics.median(ts):.1f} ({min(ts):.1f})")
            out[f"render_views {res}² {backend if backend == 'cpu' else 'ref'} ms"] = statistics.median(ts)
        print(f"| {res}² | " + " | ".join(cells) + " |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dry-run", action="store_true",
                    help="compare the CPU backend with itself on a small mesh at 32² (no GPU needed)")
    ap.add_argument("--json", default=None, help="also write the checks to this JSON file")
    a = ap.parse_args(argv)
    result: dict[str, object] = {}
    if a.dry_run:
        ref, dev = "cpu", torch.device("cpu")
        result["device"] = "cpu (dry run: cpu against cpu)"
        meshes = [("bumpy torus (small)", *bumpy_torus(12, 9))]
        res, resolutions, rounds = 32, (32,), 1
    else:
        ok, why = nvdiffrast_status()
        if not ok:
            print(f"cannot run the parity check: {why}")
            if a.json:
                Path(a.json).write_text(json.dumps({"skipped": why}, indent=2))
            return 2
        ref, dev = "nvdiffrast", torch.device("cuda")
        result["device"] = torch.cuda.get_device_name(0)
        print(f"device: {torch.cuda.get_device_name(0)}, torch {torch.__version__}")
        meshes = [("bumpy torus", *bumpy_torus()), ("icosphere(4)", *icosphere(4))]
        res, resolutions, rounds = 256, (256, 512), 10
    for name, V, F in meshes:
        result[name] = dict(compare(name, V, F, res=res, ref=ref, dev=dev))
    result["timing"] = timing(rounds, ref=ref, dev=dev, mesh=meshes[0][1:], resolutions=resolutions)
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
