"""``radmesh batch JOBS.toml --out DIR [options]`` and ``radmesh batch DIR --status``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from radmesh.errors import RadmeshError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="radmesh batch", description=(
        "Run a sweep of many `radmesh run` jobs (a jobs.toml of [[job]] entries and a [grid]) on Ray: a local "
        "Ray on this machine, or a running cluster with --address. Every job gets OUT/<id>/; running the same "
        "command again skips finished runs and resumes the others. Results: OUT/results.md, results.csv, "
        "gallery.html."))
    p.add_argument("path", metavar="JOBS_OR_OUT", help="the jobs file (TOML), or a sweep folder with --status")
    p.add_argument("--out", metavar="DIR", help="the sweep folder (required unless --status)")
    p.add_argument("--status", action="store_true", help="print what is done / running / failed in the sweep "
                                                         "folder and rewrite its results; starts nothing")
    p.add_argument("--check", action="store_true", help="validate the jobs and list their ids; start nothing")
    p.add_argument("--address", default=None, help="join a running Ray cluster (e.g. auto, or HEAD:6379); "
                                                  "default: start a local Ray on this machine")
    p.add_argument("--gpus-per-run", type=float, default=None,
                   help="GPUs per run (default 1 when the cluster has GPUs, else 0)")
    p.add_argument("--cpus-per-run", type=float, default=1,
                   help="CPUs per run; torch uses this many threads on CPU workers (default 1)")
    p.add_argument("--max-retries", type=int, default=2,
                   help="retries of a run whose worker or node died; each resumes from its last snapshot (default 2)")
    p.add_argument("--no-shared-fs", action="store_true",
                   help="the workers do not see OUT: each run writes to the worker's --scratch folder and the "
                        "finished run folder comes back through Ray's object store")
    p.add_argument("--scratch", default=None, help="the workers' local folder with --no-shared-fs (default: temp)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    p.add_argument("--vqa", action="store_true", help="also try the VQA score in the results (CLIP-FlanT5-XXL)")
    p.add_argument("--eval-device", default="cpu", help="torch device of the CLIP / VQA scorers (default cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def status_main(out: Path, *, vqa: bool = False, device: str = "cpu") -> int:
    """``radmesh batch OUT --status``: print the sweep's state and rewrite its results (no Ray needed)."""
    from radmesh.batch.driver import read_manifest, write_manifest
    from radmesh.batch.results import write_results
    from radmesh.batch.worker import has_snapshot
    from radmesh.errors import RunError, RunLocked
    from radmesh.run.lock import RunLock

    if not (out / "batch.json").is_file():
        raise RunError(f"{out} is not a sweep folder (no batch.json): pass the --out of a `radmesh batch` run")
    manifest = read_manifest(out)
    lock = RunLock(out, command="radmesh batch --status")
    try:
        lock.acquire()
        live = False
    except RunLocked:
        live = True
    try:
        if not live:
            for jid, rec in manifest["runs"].items():
                if rec.get("status") in ("running", "queued"):
                    rec["status"] = "unfinished" if has_snapshot(out / jid) else "not started"
        files = write_results(out, manifest, vqa=vqa, device=device)
        if not live:
            write_manifest(out, manifest)
    finally:
        lock.release()
    counts: dict[str, int] = {}
    for jid, rec in manifest["runs"].items():
        st = rec.get("status", "?")
        counts[st] = counts.get(st, 0) + 1
        line = f"{st:12s} {jid}"
        if rec.get("epoch") is not None and rec.get("total"):
            line += f"  {rec['epoch']}/{rec['total']} epochs"
        if rec.get("error"):
            line += f"  {rec['error']}"
        print(line)
    state = "running now" if live else "not running"
    print(f"{out}: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) + f" ({state}); "
          f"results: {files['md']}, {files['csv']}, {files['gallery']}")
    return 0


def batch_main(argv: list[str]) -> int:
    """Entry point of ``radmesh batch``; returns the exit status (0: every run done, 1: some
    failed, 2: bad input, 130: interrupted).

    Ctrl-C (SIGINT) stops the sweep, resumably, even when the command was started with SIGINT
    ignored (as a script's ``cmd &`` starts it), the way ``radmesh run`` handles it."""
    import signal
    import threading

    a = _parser().parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.default_int_handler) if main_thread else None
    try:
        return _batch(a)
    finally:
        if main_thread and previous is not None:  # None: a handler set outside Python, left as it was
            signal.signal(signal.SIGINT, previous)


def _batch(a: argparse.Namespace) -> int:
    try:
        if a.status:
            return status_main(Path(a.path), vqa=a.vqa, device=a.eval_device)
        from radmesh.batch.driver import BatchOptions, require_ray, run_batch
        from radmesh.batch.jobs import load_jobs, validate_jobs

        if not a.out and not a.check:
            print("error: pass --out DIR (the sweep folder), or --status to look at one", file=sys.stderr)
            return 2
        if not a.check:
            require_ray()
        jobs = load_jobs(a.path)
        if a.check:
            checked = validate_jobs(jobs)
            for j in jobs:
                note = f"  (will fail: {checked.doomed[j.id]})" if j.id in checked.doomed else ""
                print(f"{j.id}  {j.label}{note}")
            print(f"{len(jobs)} jobs are valid")
            return 0
        opts = BatchOptions(out=a.out, address=a.address, gpus_per_run=a.gpus_per_run, cpus_per_run=a.cpus_per_run,
                            max_retries=a.max_retries, shared_fs=not a.no_shared_fs, scratch=a.scratch,
                            num_cpus=a.num_cpus, vqa=a.vqa, eval_device=a.eval_device, quiet=a.quiet)
        report = run_batch(jobs, opts)
    except RadmeshError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: run the same command again to resume the unfinished runs", file=sys.stderr)
        return 130
    return 1 if report.counts["failed"] else 0
