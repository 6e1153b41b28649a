"""``radmesh batch`` against running the same jobs one after the other, on this machine.

8 small target-guided runs (an icosphere growing a bump on its cap, 4 seeds × 2 variants). The
peer is the sequential loop a user would write: the runs one after the other in one process (torch
already imported), each followed by the same evaluation the batch does, measured twice: with one
thread, the CPU each batch run owns (the like-for-like peer the goal is taken against), and with
``radmesh run``'s default threads (one torch thread, the renderer's numba loops on every core).
For scale, also the loop a user types without ``radmesh batch``: one ``radmesh run`` process per
job, each paying its own start-up (Python, torch, the kernels), with no evaluation. Then the sweep
on a local Ray with 2 workers of 1 CPU (and 1 thread) each, with a shared folder and with
``--no-shared-fs``; its wall time includes starting and stopping Ray.

Overhead per run = (2 × sweep wall − Σ the 1-thread sequential runs' times) / runs: the core-seconds the
sweep spends on top of the same work done sequentially, Ray's start-up and shut-down included,
with its parts reported on their own, all in core-seconds per run: start-up and shut-down (both
cores idle); worker start (from Ray being up to each worker process's first run: the process
starts and imports torch and RADmesh); warm-up (a worker process's first run loads the mesh reader
and the kernels: its extra time over its later runs); tail (each slot idle from its last run's end
to the sweep's end); runs slower (the later runs' time in the sweep over the same runs alone:
the machine's drift, and the two runs sharing the memory system); the copy-back (without a shared
filesystem: syncing snapshots, packing, unpacking, cleaning up) and scheduling (the rest: the gaps
between one run's end and the next one's start on a worker). A column adds up Ray's own part of
it: start-up, shut-down, scheduling and the copy-back (leaving out what any pool of fresh worker
processes pays: their start, warm-up, tail and drift). Ray's start-up and shut-down, the worker
starts and the warm-ups are the same whatever the runs' length, so the wall-time ratio depends on
it: ``--epochs`` sets it. Goal: batch wall ≤ 0.6 × sequential on 2 cores, and ≤ 2 s of overhead
per run.

A third sweep runs on a Ray that ``ray start --head`` started beforehand (untimed), as on a cluster
that is already up: its start-up and shut-down are the driver's connect and disconnect.

And without Ray, the best any pool of 2 fresh processes can do on this machine: two Python processes
started at once, each running every other job as the 1-thread sequential loop does. Its ratio to
the sequential loop is the machine's own speed-up on 2 cores (two runs at once share the memory
system, and each process starts Python and torch and loads the kernels), the bound under the
goal's 0.6 that no scheduler can beat.

With ``--repeat R`` every mode is measured R times, the modes taking turns, and each mode's fastest
repeat is reported (the machine's speed drifts over minutes; taking turns exposes every mode to it).

    python bench/batch_bench.py [--runs 8] [--epochs 200] [--resolution 128] [--views 8] [--repeat 1] [--modes ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import radmesh  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch loads libgomp)
import numpy as np  # noqa: E402


def _inputs(d: Path, runs: int, epochs: int, resolution: int, views: int) -> Path:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    dist = np.linalg.norm(V - [0.0, 1.0, 0.0], axis=1)
    trimesh.Trimesh(V, F, process=False).export(d / "sphere.obj")
    trimesh.Trimesh(V * (1 + 0.4 * np.exp(-(dist / 0.45) ** 2))[:, None], F, process=False).export(d / "target.obj")
    np.save(d / "cap.npy", V[:, 1] > 0.5)
    seeds = list(range(max(1, runs // 2)))
    sets = [f"render.resolution={resolution}", f"render.views={views}", "device=cpu", "remesh.every=10"]
    (d / "jobs.toml").write_text("\n".join([
        "[grid]", 'meshes = [{ mesh = "sphere.obj", selection = "cap.npy" }]', 'guidance = "target"',
        'target = "target.obj"', f"epochs = {epochs}", f"seeds = {seeds}", f"set = {json.dumps(sets)}",
        "[grid.variants]", "base = []", 'stiff = ["deform.lam=30"]']) + "\n")
    return d / "jobs.toml"


def _sequential(jobs, out: Path, one_thread: bool) -> tuple[float, list[float]]:
    import numba
    import torch

    from radmesh.batch.worker import evaluate_metrics, set_threads
    from radmesh.cli import run_inputs
    from radmesh.guidance import make_guidance
    from radmesh.run import Run

    torch.set_num_threads(1)
    numba.set_num_threads(1 if one_thread else numba.config.NUMBA_NUM_THREADS)
    if one_thread:
        set_threads(1)
    t0 = time.perf_counter()
    each = []
    for j in jobs:
        t = time.perf_counter()
        mesh, sel, cfg = run_inputs(j.run_args())
        run = Run(mesh, sel, cfg, make_guidance(cfg.guidance.kind, **cfg.guidance_options()), out_dir=out / j.id)
        run.run()
        evaluate_metrics(out / j.id)
        each.append(time.perf_counter() - t)
    return time.perf_counter() - t0, each


def _pair(jobs_file: Path, out: Path) -> tuple[float, list[float]]:
    """The machine's own parallel speed-up, without Ray: two fresh Python processes started at once,
    each running every other job one after the other with one thread (as ``_sequential``), each
    paying its own start-up (Python, torch, the kernels)."""
    import subprocess

    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, __file__, "--half", str(k), str(jobs_file), str(out)],
                              stdout=subprocess.PIPE, text=True) for k in (0, 1)]
    each = []
    for p in procs:
        got, _ = p.communicate()
        assert p.returncode == 0, p.returncode
        each += json.loads(got.splitlines()[-1])
    return time.perf_counter() - t0, each


def _cli_loop(jobs, out: Path) -> tuple[float, list[float]]:
    """The jobs as the shell loop a user without ``radmesh batch`` would type: one ``radmesh run``
    process after the other (its default threads, no evaluation), each paying its own start-up."""
    import subprocess

    t0 = time.perf_counter()
    each = []
    for j in jobs:
        a = j.run_args()
        cmd = [sys.executable, "-m", "radmesh.cli", "run", a.mesh, "--guidance", a.guidance, "--epochs", str(a.epochs),
               "--seed", str(a.seed), "--quiet", "--out", str(out / j.id)]
        for flag, v in (("--select", a.select), ("--target", a.target), ("--preset", a.preset),
                        ("--config", a.config), ("--device", a.device), ("--ablation", a.ablation)):
            if v is not None:
                cmd += [flag, str(v)]
        for o in a.overrides:
            cmd += ["--set", o]
        t = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        each.append(time.perf_counter() - t)
    return time.perf_counter() - t0, each


def _sweep(jobs, out: Path, shared: bool, scratch: Path, running: bool = False):
    """One sweep as ``radmesh batch`` runs it: ``run_batch`` starts a local Ray and stops it at the end
    (both timed, as part of the wall), or with ``running`` joins a Ray that ``ray start --head``
    started beforehand (untimed, as a cluster that is already up): then start-up and shut-down are
    the driver's connect and disconnect."""
    import subprocess

    from radmesh.batch import BatchOptions, run_batch

    cli = str(Path(sys.executable).with_name("ray"))
    if running:
        subprocess.run([cli, "start", "--head", "--num-cpus=2", "--include-dashboard=false",
                        "--disable-usage-stats"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.perf_counter()
        called = time.time()
        rep = run_batch(jobs, BatchOptions(out=out, cpus_per_run=1, shared_fs=shared, scratch=scratch, quiet=True,
                                           address="auto" if running else None, num_cpus=None if running else 2))
        wall = time.perf_counter() - t0
        returned = time.time()
    finally:
        if running:
            subprocess.run([cli, "stop"], check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert rep.counts["done"] == len(jobs), rep.counts
    start, stop = rep.overhead["ray_start"], rep.overhead["ray_stop"]
    # the driver's clock: Ray up (the sweep's work can start), and the sweep's work over (Ray stopped
    # after it, then the results written)
    return wall, start, stop, rep, (called + start, returned - stop)


def _by_worker(rep) -> dict[int, list[dict]]:
    """The sweep's run records by worker process, each list in start order."""
    by_pid: dict[int, list[dict]] = {}
    for r in sorted(rep.runs.values(), key=lambda r: r["started"]):
        by_pid.setdefault(r["pid"], []).append(r)
    return by_pid


def _warm_up(rep) -> float:
    """Σ over worker processes of (its first run's time − the mean of its later runs)."""
    return sum(t[0]["timings"]["total"] - float(np.mean([r["timings"]["total"] for r in t[1:]]))
               for t in _by_worker(rep).values() if len(t) > 1)


def _worker_start(rep, called: float) -> float:
    """Σ over worker processes of the seconds from Ray being up (Unix time ``called``) until its
    first run began (the worker process starting and importing torch and RADmesh, while its CPU is
    idle for the sweep)."""
    return sum(t[0]["started"] - called for t in _by_worker(rep).values())


def _tail(rep, returned: float) -> float:
    """Σ over worker processes of the seconds from its last run's end until the sweep's end (Unix time
    ``returned``, the driver's return less Ray's shut-down): the slots left idle while the last runs
    finish, and the results written."""
    return sum(returned - t[-1]["ended"] for t in _by_worker(rep).values())


#: The bench's modes: the sequential loops, the no-Ray pair, and the three sweeps.
MODES = ("seq", "seq_default", "cli", "pair", "shared", "home", "running")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=1, help="measure every mode this many times, interleaved; "
                                                         "report each mode's fastest")
    ap.add_argument("--modes", default=",".join(MODES),
                    help=f"the modes to measure, comma-separated (default: all of {','.join(MODES)}; seq, the goal's "
                         "peer, is always measured)")
    ap.add_argument("--half", nargs=3, metavar=("K", "JOBS", "OUT"), help=argparse.SUPPRESS)  # one of _pair's processes
    a = ap.parse_args()
    modes = {"seq", *a.modes.split(",")}
    if not modes <= set(MODES):
        ap.error(f"unknown modes: {', '.join(sorted(modes - set(MODES)))} (the modes: {', '.join(MODES)})")

    from radmesh.batch import load_jobs

    if a.half:
        k, jobs_file, out = int(a.half[0]), Path(a.half[1]), Path(a.half[2])
        print(json.dumps(_sequential(load_jobs(jobs_file)[k::2], out, True)[1]))
        return

    tmp = Path(tempfile.mkdtemp(prefix="batch-bench-"))
    jobs_file = _inputs(tmp, a.runs, a.epochs, a.resolution, a.views)
    jobs = load_jobs(jobs_file)
    n = len(jobs)
    # Compile the numba kernels into their on-disk cache in another process (untimed), as any earlier
    # use of RADmesh on this machine would have: every timed process then loads them from there.
    import subprocess

    subprocess.run([sys.executable, "-m", "radmesh.cli", "run", jobs[0].mesh, "--select", jobs[0].selection,
                    "--guidance", "target", "--target", jobs[0].target, "--epochs", "2", "--quiet",
                    "--set", "render.resolution=16", "--set", "render.views=1", "--set", "device=cpu",
                    "--out", str(tmp / "warm-up")], check=True, stdout=subprocess.DEVNULL)
    # the modes in turn, --repeat times, keeping each mode's fastest repeat: this machine's speed drifts
    # by tens of percent over minutes, and interleaving exposes every mode to the same drift
    best: dict[str, tuple] = {}
    for r in range(a.repeat):
        for name, fn in (("seq", lambda: _sequential(jobs, tmp / f"sequential-{r}", True)),
                         ("seq_default", lambda: _sequential(jobs, tmp / f"sequential-default-{r}", False)),
                         ("cli", lambda: _cli_loop(jobs, tmp / f"cli-{r}")),
                         ("pair", lambda: _pair(jobs_file, tmp / f"pair-{r}")),
                         ("shared", lambda: _sweep(jobs, tmp / f"shared-{r}", True, tmp / "scratch")),
                         ("home", lambda: _sweep(jobs, tmp / f"home-{r}", False, tmp / "scratch")),
                         ("running", lambda: _sweep(jobs, tmp / f"running-{r}", True, tmp / "scratch", running=True))):
            if name not in modes:
                continue
            got = fn()
            if name not in best or got[0] < best[name][0]:
                best[name] = got
    seq, each = best["seq"]
    seq_default = best["seq_default"][0] if "seq_default" in best else None
    cli = best["cli"][0] if "cli" in best else None
    rows = []
    for mode, label in (("seq", "sequential (1 process, 1 thread)"),
                        ("seq_default", "sequential (1 process, `radmesh run`'s default threads)"),
                        ("cli", "sequential `radmesh run` processes (a shell loop; default threads, no eval)"),
                        ("pair", "2 plain processes at once, each running every other job as the 1-thread sequential "
                                 "does (no Ray: the machine's own speed-up on 2 cores)")):
        if mode in best:
            rows.append((label, best[mode][0], float(np.mean(best[mode][1]))) + (None,) * 10)
    for mode, label in (("shared", ""), ("home", ", --no-shared-fs"),
                        ("running", ", on a Ray already running (`ray start --head`; start-up = connect)")):
        if mode not in best:
            continue
        shared = mode != "home"
        wall, start, stop, rep, (called, returned) = best[mode]
        tasks = [r["timings"]["total"] for r in rep.runs.values()]
        over = (2 * wall - sum(each)) / n
        warm = _warm_up(rep) / n
        copy = (rep.overhead.get("copy_back", 0.0) + rep.overhead.get("clean", 0.0)
                + sum(r["timings"].get("pack", 0.0) + r["timings"].get("restore", 0.0) for r in rep.runs.values())) / n
        wstart = _worker_start(rep, called) / n
        tail = _tail(rep, returned) / n
        slower = (sum(tasks) - warm * n - sum(each)) / n
        rest = over - 2 * (start + stop) / n - wstart - warm - tail - slower - (0.0 if shared else copy)
        # Ray's own part: starting and stopping it, scheduling and the copy-back (no worker process
        # start, warm-up, tail or drift, which any pool of fresh processes pays)
        ray_part = 2 * (start + stop) / n + rest + (0.0 if shared else copy)
        rows.append((f"radmesh batch, 2 workers × 1 CPU{label}", wall, float(np.mean(tasks)), start, stop,
                     wstart, warm, tail, slower, rest, None if shared else copy, ray_part, over))
    print(f"{n} target runs: icosphere 1280 faces, {a.epochs} epochs, {a.views} views at {a.resolution}², "
          f"best of {a.repeat} interleaved repeat(s) per mode; "
          f"sequential per run {np.mean(each):.2f} s with 1 thread (first {each[0]:.2f} s)"
          + (f", {np.mean(best['seq_default'][1]):.2f} s with the default threads" if "seq_default" in best else ""))
    print()
    print("| mode | wall (s) | × sequential (1 thread) | × sequential (default threads) | × `radmesh run` loop | "
          "run + eval, mean (s) | Ray start-up (s) | Ray shut-down (s) | worker start / run (s) | "
          "warm-up / run (s) | tail / run (s) | runs slower / run (s) | scheduling / run (s) | copy-back / run (s) | "
          "start-up + shut-down + scheduling + copy-back / run (s) | overhead / run (s) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, wall, task, start, stop, wstart, warm, tail, slower, rest, copy, ray_part, over in rows:
        f = lambda v: "—" if v is None else f"{v:.2f}"  # noqa: E731
        ratio = lambda peer: "—" if peer is None else f"{wall / peer:.2f}"  # noqa: E731
        print(f"| {name} | {wall:.1f} | {wall / seq:.2f} | {ratio(seq_default)} | {ratio(cli)} | {task:.2f} | "
              f"{f(start)} | {f(stop)} | {f(wstart)} | {f(warm)} | {f(tail)} | {f(slower)} | {f(rest)} | "
              f"{f(copy)} | {f(ray_part)} | {f(over)} |")
    import os

    print(f"\nload average at the end: {' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    print()
    print("goal: batch wall ≤ 0.60 × sequential (1 thread); overhead per run ≤ 2 s")


if __name__ == "__main__":
    main()
