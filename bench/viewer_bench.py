"""Viewer benchmark: GUI frame time and optimizer throughput while a target-guidance run grows
live on Spot (~23k faces), against the same run stepped headless, in one process.

    python bench/viewer_bench.py [--epochs 8] [--backend xvfb|egl] [--fps 20]

With ``--backend xvfb`` (default) it starts its own Xvfb and uses GLFW (real swaps, llvmpipe);
``egl`` renders off-screen (frame times there are not representative). Prints a table.
Goal (issue 7): median frame <= 50 ms and GUI-run epochs/s >= 80% of headless.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

OVERRIDES = ["render.resolution=64", "render.views=4", "device=cpu", "remesh.every=4", "seed=0"]


def _xvfb() -> tuple[subprocess.Popen, int]:
    r, w = os.pipe()
    p = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", "1600x1000x24", "-nolisten", "tcp"],
                         pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    buf = b""
    while not buf.endswith(b"\n"):
        c = os.read(r, 16)
        if not c:
            raise RuntimeError("Xvfb failed to start")
        buf += c
    os.environ["DISPLAY"] = ":" + buf.decode().strip()
    return p, r


def headless(epochs: int, threads: int) -> float:
    import torch

    from radmesh.config import RunConfig
    from radmesh.guidance import make_guidance
    from radmesh.mesh import load_mesh
    from radmesh.run import Run

    torch.set_num_threads(threads)
    cfg = RunConfig.preset("local").with_overrides(
        OVERRIDES + [f"epochs={epochs}", "guidance.kind=target", f"guidance.target={REPO / 'assets/spot_hump_target.obj'}"])
    run = Run(load_mesh(REPO / "assets/spot.obj"), np.load(REPO / "assets/spot_back_selection.npy"), cfg,
              make_guidance("target", **cfg.guidance_options()))
    t0 = time.perf_counter()
    while not run.done:
        run.step()
    return epochs / (time.perf_counter() - t0)


def gui(epochs: int, backend: str, fps: float, threads: int) -> tuple[float, float, float, int]:
    import polyscope as ps

    from app.main import init_polyscope
    from app.viewer import Viewer, ViewerOptions

    init_polyscope("glfw" if backend == "xvfb" else "egl")
    ps.set_window_size(1280, 800)
    v = Viewer(REPO / "assets/spot.obj", Path(tempfile.mkdtemp()) / "s",
               ViewerOptions(fps=fps, fps_running=fps, torch_threads=threads))
    v.attach()
    v.set_selection(np.load(REPO / "assets/spot_back_selection.npy"))
    v.guidance_idx = v.guidance_kinds.index("target")
    v.target_text = str(REPO / "assets/spot_hump_target.obj")
    v.epochs = epochs
    v.adv["extra"] = "; ".join(OVERRIDES)
    assert v.start_grow(), v.errors
    times, t_first, t_last, ep_first = [], None, None, 0
    while v.worker.alive or not v.worker.updates.empty():
        t0 = time.perf_counter()
        ps.frame_tick()
        dt = time.perf_counter() - t0
        if v.epoch >= 1:
            times.append(dt)
            if t_first is None:
                t_first, ep_first = time.perf_counter(), v.epoch
            t_last = time.perf_counter()
        time.sleep(max(0.002, 1.0 / fps - dt))
    eps = (v.epoch - ep_first) / max(t_last - t_first, 1e-9)
    n_faces = len(v.F)
    v.close()
    ps.shutdown()
    return float(np.median(times) * 1e3), float(np.percentile(times, 95) * 1e3), eps, n_faces


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--backend", choices=["xvfb", "egl"], default="xvfb")
    ap.add_argument("--fps", type=float, default=20.0)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    xv = _xvfb() if a.backend == "xvfb" else None
    try:
        h = headless(a.epochs, a.threads)
        med, p95, g, nf = gui(a.epochs, a.backend, a.fps, a.threads)
    finally:
        if xv is not None:
            xv[0].kill()
    print(f"\nviewer bench: Spot ({nf} faces at the end), target guidance, {a.epochs} epochs, "
          f"backend {a.backend}, GUI cap {a.fps:g} fps, torch threads {a.threads}")
    print(f"{'':28s}{'headless':>12s}{'viewer':>12s}")
    print(f"{'epochs / s':28s}{h:12.3f}{g:12.3f}")
    print(f"{'GUI frame median (ms)':28s}{'-':>12s}{med:12.1f}")
    print(f"{'GUI frame p95 (ms)':28s}{'-':>12s}{p95:12.1f}")
    print(f"{'throughput vs headless':28s}{'':>12s}{100 * g / h:11.0f}%")
    print(f"goal: median <= 50 ms [{'ok' if med <= 50 else 'MISSED'}], throughput >= 80% "
          f"[{'ok' if g >= 0.8 * h else 'MISSED'}]")


if __name__ == "__main__":
    main()
