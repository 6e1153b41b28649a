"""Viewer benchmark: GUI frame time and optimizer throughput while a target-guidance run grows
live on Spot (~23k faces), against the same run stepped headless, in one process.

    python bench/viewer_bench.py [--epochs 80] [--repeats 2] [--backend xvfb|egl] [--window 960x600]
                                 [--fps-running 30] [--frame-budget 0.07] [--render-budget 0.04]
                                 [--mesh-refresh-ms 0] [--layer face_quality] [--costly-every 5]
                                 [--workers thread,process] [--settings light|user] [--idle SECONDS]

``--settings user`` runs the preset's renders (512² x 8 views, what a user gets) instead of the
light 64² x 4. ``--idle S`` pauses each viewer run right after it starts and measures the
viewer's CPU for S seconds while paused (CPU seconds per second, the process's threads, the
worker's child process included), against a peer measured in the same run: the same scene drawn
by a plain 30 fps loop (how the viewer drew while idle before it waited on events). Goal:
idle CPU under llvmpipe <= 2% of a core.

With ``--backend xvfb`` (default) it starts its own Xvfb and uses GLFW (real swaps, llvmpipe);
``egl`` renders off-screen (frame times there are not representative). Prints a table.
Goals: median frame <= 50 ms and GUI-run epochs/s >= 80% of headless, for each viewer
worker kind (``ViewerOptions.worker``: the run in a thread, or in a spawned child process).
Publishing the attribute layers costs < 5% of an epoch (measured headless on the
same run: cheap layers every epoch, the COSTLY ones every ``--costly-every`` epochs; and in the
viewer run: the worker thread's layer time and the GUI thread's layer refresh time).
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

import radmesh  # noqa: E402,F401 - before torch: sets OMP_WAIT_POLICY=PASSIVE (numba/torch OpenMP)

#: ``--settings light``: small renders (the bench's historical setting).
LIGHT = ["render.resolution=64", "render.views=4", "device=cpu", "remesh.every=4", "seed=0"]
#: ``--settings user``: the preset's renders, as a user gets them (512² x 8 views).
USER = ["device=cpu", "seed=0"]
OVERRIDES = LIGHT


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


def headless(epochs: int, threads: int, costly_every: int) -> tuple[float, float, float, int]:
    """Epochs/s of the run alone, then the layer-publishing cost per epoch (seconds, the worker's
    schedule) and the mean epoch time, measured on the same run after it. Returns
    ``(epochs_per_s, layer_s_per_epoch, epoch_s, faces)``."""
    import torch

    from radmesh.config import RunConfig
    from radmesh.guidance import make_guidance
    from radmesh.mesh import load_mesh
    from radmesh.run import Run
    from radmesh.session.worker import EVERY_EPOCH, PERIODIC

    torch.set_num_threads(threads)
    cfg = RunConfig.preset("local").with_overrides(
        OVERRIDES + [f"epochs={epochs}", "guidance.kind=target", f"guidance.target={REPO / 'assets/spot_hump_target.obj'}"])
    run = Run(load_mesh(REPO / "assets/spot.obj"), np.load(REPO / "assets/spot_back_selection.npy"), cfg,
              make_guidance("target", **cfg.guidance_options()), out_dir=Path(tempfile.mkdtemp()) / "run")
    t0 = time.perf_counter()
    while not run.done:
        run.step()
    eps = epochs / (time.perf_counter() - t0)
    run.layers()                                  # warm up (numba / first SVD)
    reps = 5 * costly_every
    t = time.perf_counter()
    for k in range(1, reps + 1):              # the worker's schedule between remeshes
        run.layers(EVERY_EPOCH + PERIODIC if k % costly_every == 0 else EVERY_EPOCH)
    layer_s = (time.perf_counter() - t) / reps
    # at a remesh the worker republishes the snapshot's layers (the run computed them for the
    # snapshot already): only the equality check of the vertices costs anything there
    t = time.perf_counter()
    for _ in range(5):
        np.array_equal(run.snapshots[-1].vertices, run.vertices)
    layer_s += (time.perf_counter() - t) / 5 / run.config.remesh.every
    return eps, layer_s, 1.0 / eps, len(run.faces)


def worker_only(epochs: int, threads: int, costly_every: int) -> float:
    """Epochs/s of the viewer's path without any GUI: Session (autosave) + RunWorker thread,
    its queue drained at 20 Hz by a sleeping main thread."""
    from radmesh.mesh import load_mesh
    from radmesh.session import Session

    s = Session(load_mesh(REPO / "assets/spot.obj"), Path(tempfile.mkdtemp()) / "s")
    node = s.new_edit("original", 0, selection=np.load(REPO / "assets/spot_back_selection.npy"), preset="local",
                      guidance="target", target=str(REPO / "assets/spot_hump_target.obj"), epochs=epochs,
                      overrides=OVERRIDES)
    w = s.start(node.id, torch_threads=threads, costly_layers_every=costly_every)
    t_first = t_last = None
    ep_first = ep = 0
    while w.alive or not w.updates.empty():
        for u in w.poll():
            if u.kind == "epoch":
                ep = u.epoch
                if t_first is None:
                    t_first, ep_first = time.perf_counter(), ep
                t_last = time.perf_counter()
        time.sleep(0.05)
    return (ep - ep_first) / max(t_last - t_first, 1e-9)


def _cpu_seconds(worker: object) -> float:
    """CPU seconds of this process (all its threads: GUI, llvmpipe, a thread worker) plus the
    worker's child process, if it has one."""
    t = time.process_time()
    pid = getattr(worker, "pid", None)
    if pid:
        try:
            f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            t += (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            pass
    return t


def idle_cpu(v: object, seconds: float) -> dict:
    """The viewer paused for ``seconds``: its own loop, then the peer (a plain 30 fps frame loop,
    the viewer's callback included). CPU seconds per second and frames per second of each."""
    import polyscope as ps

    out = {}
    for name in ("viewer", "peer"):
        t0, c0, f0 = time.perf_counter(), _cpu_seconds(v.worker), v.frames
        if name == "viewer":
            v.loop(until=lambda: time.perf_counter() - t0 > seconds)
        else:
            while time.perf_counter() - t0 < seconds:
                ts = time.perf_counter()
                ps.frame_tick()
                time.sleep(max(0.002, 1 / 30 - (time.perf_counter() - ts)))
        dt = time.perf_counter() - t0
        out[f"idle_{name}_cpu"] = (_cpu_seconds(v.worker) - c0) / dt
        out[f"idle_{name}_fps"] = (v.frames - f0) / dt
    return out


def gui(epochs: int, backend: str, threads: int, window: tuple[int, int], layer: str, costly_every: int,
        worker: str = "thread", idle: float = 0.0, **opts: float) -> dict:
    """The same run grown from the viewer's controls, paced by the viewer's own loop
    (:meth:`Viewer.loop`, ``ViewerOptions`` defaults unless ``opts`` override them). A worker
    kind ending in ``+interact`` moves the mouse over the view every frame (a user hovering or
    about to drag: the viewer draws at its full ``fps_running`` rate then)."""
    import polyscope as ps
    import polyscope.imgui as psim

    worker, _, mode = worker.partition("+")

    from app.main import init_polyscope
    from app.viewer import Viewer, ViewerOptions

    init_polyscope("glfw" if backend == "xvfb" else "egl")
    ps.set_window_size(*window)
    v = Viewer(REPO / "assets/spot.obj", Path(tempfile.mkdtemp()) / "s",
               ViewerOptions(torch_threads=threads, costly_layers_every=costly_every, worker=worker, **opts))
    v.attach()
    v.set_selection(np.load(REPO / "assets/spot_back_selection.npy"))
    v.ui.guidance_idx = v.guidance_kinds.index("target")
    v.ui.target_text = str(REPO / "assets/spot_hump_target.obj")
    v.ui.epochs = epochs
    v.ui.adv["extra"] = "; ".join(OVERRIDES)
    assert v.start_grow(), v.errors
    if layer != "none":
        v.show_layer(layer)
    idle_out = {"idle_viewer_cpu": float("nan"), "idle_viewer_fps": float("nan"),
                "idle_peer_cpu": float("nan"), "idle_peer_fps": float("nan")}
    if idle > 0:
        v.pause_run()                     # paused as soon as the run is built (before epoch 1)
        v.loop(until=lambda: v.worker.waiting or not v.worker.alive)
        for _ in range(3):                # the "started" state shown
            v.tick()
        idle_out = idle_cpu(v, idle)
        v.resume_run()
    clock = {"t_first": None, "t_last": None, "ep_first": 0, "ep_seen": 0, "frame0": 0}

    def finished() -> bool:
        if mode == "interact":
            k = v.ticks
            psim.GetIO().AddMousePosEvent(window[0] * 0.7 + 20 * np.sin(k), window[1] * 0.5)
        if v.epoch >= 1:
            if clock["t_first"] is None:
                clock.update(t_first=time.perf_counter(), ep_first=v.epoch, frame0=v.ticks)
            if v.epoch != clock["ep_seen"]:   # the last epoch's arrival ends the clock (not run.finish())
                clock.update(t_last=time.perf_counter(), ep_seen=v.epoch)
        return not (v.worker.alive or not v.worker.updates.empty())

    v.loop(until=finished)
    assert clock["t_last"] is not None, f"the run streamed no epoch: {v.errors} {v.worker.error}"
    n_run = v.ticks - clock["frame0"]
    times = list(v.tick_times)[-n_run:] if n_run > 0 else [float("nan")]
    eps = (clock["ep_seen"] - clock["ep_first"]) / max(clock["t_last"] - clock["t_first"], 1e-9)
    w = v.worker
    out = {"median": float(np.median(times) * 1e3), "p95": float(np.percentile(times, 95) * 1e3), "eps": eps,
           "fps": len(times) / max(clock["t_last"] - clock["t_first"], 1e-9),
           "faces": len(v.shown.F), "worker_layer_ms": 1e3 * w.layer_seconds / max(w.epochs_stepped, 1),
           "worker_step_ms": 1e3 * w.step_seconds / max(w.epochs_stepped, 1),
           "worker_put_ms": 1e3 * getattr(w, "put_seconds", float("nan")) / max(w.epochs_stepped, 1),
           "worker_snap_ms": 1e3 * getattr(w, "snapshot_seconds", float("nan")) / max(w.epochs_stepped, 1),
           "gui_layer_ms": 1e3 * v.layer_refresh_seconds / max(v.n_layer_refreshes, 1),
           "gui_layer_refreshes": v.n_layer_refreshes, "updates": v.n_updates + v.n_registrations,
           "still_ms": 1e3 * v.still_cost, "reniced": len(v.reniced), "change_ms": 1e3 * v.change_cost, "frames": len(times),
           **idle_out}
    v.close()
    ps.shutdown()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--epochs", type=int, default=80)
    ap.add_argument("--repeats", type=int, default=2,
                    help="alternate headless and viewer runs this many times; the table gives medians")
    ap.add_argument("--backend", choices=["xvfb", "egl"], default="xvfb")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--window", default="960x600", help="GUI window WxH (the viewer's default)")
    ap.add_argument("--fps-running", type=float, default=None, help="ViewerOptions.fps_running (default: the viewer's)")
    ap.add_argument("--frame-budget", type=float, default=None, help="ViewerOptions.frame_budget")
    ap.add_argument("--mesh-refresh-ms", type=float, default=None, help="ViewerOptions.mesh_refresh_s, in ms")
    ap.add_argument("--render-budget", type=float, default=None, help="ViewerOptions.render_budget")
    ap.add_argument("--layer", default="face_quality", help="layer shown while growing ('none': selection colours)")
    ap.add_argument("--costly-every", type=int, default=5, help="publish the COSTLY layers every k epochs")
    ap.add_argument("--workers", default="thread,process,thread+interact",
                    help="viewer worker kinds to measure (comma list; +interact: the mouse moves over the view)")
    ap.add_argument("--settings", choices=["light", "user"], default="light",
                    help="light: 64² x 4 views; user: the preset's 512² x 8 views")
    ap.add_argument("--idle", type=float, default=0.0, metavar="SECONDS",
                    help="measure the paused viewer's CPU for this long in each viewer run (0: skip)")
    a = ap.parse_args()
    global OVERRIDES
    OVERRIDES = USER if a.settings == "user" else LIGHT
    win = tuple(int(x) for x in a.window.lower().split("x"))
    opts = {k: v for k, v in {"fps_running": a.fps_running, "frame_budget": a.frame_budget,
                               "render_budget": a.render_budget,
                               "mesh_refresh_s": None if a.mesh_refresh_ms is None else a.mesh_refresh_ms / 1e3}.items()
            if v is not None}
    kinds = a.workers.split(",")
    hs, wos, rss = [], [], {k: [] for k in kinds}
    for _ in range(a.repeats):       # interleaved: a shared machine's drift hits every column alike
        h, layer_s, epoch_s, nf_h = headless(a.epochs, a.threads, a.costly_every)
        hs.append(h)
        for k in kinds:
            # a fresh X server per window (one Xvfb refused connections after a few init/shutdowns)
            xv = _xvfb() if a.backend == "xvfb" else None
            try:
                rss[k].append(gui(a.epochs, a.backend, a.threads, win, a.layer, a.costly_every, worker=k,
                                  idle=a.idle, **opts))
            finally:
                if xv is not None:
                    xv[0].terminate()
                    xv[0].wait(10)
                    os.close(xv[1])
        wos.append(worker_only(a.epochs, a.threads, a.costly_every))
    med = lambda xs: float(np.median(xs))  # noqa: E731
    h, wo = med(hs), med(wos)
    rs = {k: {key: med([r[key] for r in runs]) for key in runs[0]} for k, runs in rss.items()}
    from app.viewer import ViewerOptions

    o = ViewerOptions(**opts)
    r = next(iter(rs.values()))
    print(f"\nviewer bench: Spot ({r['faces']:.0f} faces at the end), target guidance, {a.epochs} epochs, "
          f"median of {a.repeats} interleaved repeats, backend {a.backend}, window {win[0]}x{win[1]}, fps_running "
          f"{o.fps_running:g}, frame_budget {o.frame_budget:g}, render_budget {o.render_budget:g}, mesh_refresh "
          f"{1e3 * o.mesh_refresh_s:g} ms, layer shown {a.layer}, torch threads {a.threads}, settings {a.settings} "
          f"({' '.join(OVERRIDES)})")
    cols = [f"viewer/{k}" for k in rs]
    cw = max(16, *(len(c) + 2 for c in cols))
    print(f"{'':34s}{'headless':>16s}" + "".join(f"{c:>{cw}s}" for c in cols) + f"{'no GUI':>16s}")
    row = lambda name, h, vals, no="": print(f"{name:34s}{h:>16s}" + "".join(f"{v:>{cw}s}" for v in vals) + f"{no:>16s}")  # noqa: E731
    row("epochs / s", f"{h:.3f}", [f"{x['eps']:.3f}" for x in rs.values()], f"{wo:.3f}")
    row("  each repeat", " ".join(f"{x:.1f}" for x in hs), [" ".join(f"{x['eps']:.1f}" for x in rss[k]) for k in rs],
        " ".join(f"{x:.1f}" for x in wos))
    row("throughput vs headless", "", [f"{100 * x['eps'] / h:.0f}%" for x in rs.values()], f"{100 * wo / h:.0f}%")
    row("GUI frames / s", "-", [f"{x['fps']:.1f}" for x in rs.values()])
    row("GUI frame median (ms)", "-", [f"{x['median']:.1f}" for x in rs.values()])
    row("GUI frame p95 (ms)", "-", [f"{x['p95']:.1f}" for x in rs.values()])
    row("still / change cost (ms)", "-", [f"{x['still_ms']:.0f} / {x['change_ms']:.0f}" for x in rs.values()])
    row("software-GL threads reniced", "-", [f"{x['reniced']:.0f}" for x in rs.values()])
    row("mesh updates shown", "-", [f"{x['updates']:.0f}" for x in rs.values()])
    row("epoch time (ms)", f"{1e3 * epoch_s:.1f}", [f"{x['worker_step_ms']:.1f}" for x in rs.values()])
    row("queue wait / epoch (ms)", "-", [f"{x['worker_put_ms']:.1f}" for x in rs.values()])
    row("autosave / epoch (ms)", "-", [f"{x['worker_snap_ms']:.1f}" for x in rs.values()])
    row("layer publishing / epoch (ms)", f"{1e3 * layer_s:.2f}", [f"{x['worker_layer_ms']:.2f}" for x in rs.values()])
    row("  as % of an epoch", f"{100 * layer_s / epoch_s:.1f}%",
        [f"{100 * x['worker_layer_ms'] / max(x['worker_step_ms'], 1e-9):.1f}%" for x in rs.values()])
    row("GUI layer refresh (ms, main thr.)", "-", [f"{x['gui_layer_ms']:.2f}" for x in rs.values()])
    if a.idle > 0:
        row("idle: CPU while paused (% core)", "-", [f"{100 * x['idle_viewer_cpu']:.1f}%" for x in rs.values()])
        row("  frames / s while paused", "-", [f"{x['idle_viewer_fps']:.1f}" for x in rs.values()])
        row("  peer: 30 fps loop (% core)", "-", [f"{100 * x['idle_peer_cpu']:.1f}%" for x in rs.values()])
        row("  peer frames / s", "-", [f"{x['idle_peer_fps']:.1f}" for x in rs.values()])
    print("(no GUI: session + thread worker only; viewer/process: the run in a spawned child process; "
          "+interact: the mouse moves over the view every frame, so frames run at the full rate; the clock runs "
          "from the first to the last epoch's arrival, run.finish() excluded as headless)")
    for k, x in rs.items():
        if "+" in k:
            continue                # interacting is not the goal's setting (a run left to grow)
        print(f"goal [{k}]: median <= 50 ms [{'ok' if x['median'] <= 50 else 'MISSED'}], throughput >= 80% "
              f"[{'ok' if x['eps'] >= 0.8 * h else 'MISSED'}]")
    print(f"goal: layers < 5% of an epoch [{'ok' if layer_s < 0.05 * epoch_s else 'MISSED'}]")
    if a.idle > 0:
        for k, x in rs.items():
            if "+" not in k:
                print(f"goal [{k}]: idle CPU while paused <= 2% of a core "
                      f"[{'ok' if x['idle_viewer_cpu'] <= 0.02 else 'MISSED'}] (peer {100 * x['idle_peer_cpu']:.1f}%)")


if __name__ == "__main__":
    main()
