"""The driver of ``radmesh batch``: validate the jobs, start or join a Ray cluster, run each job as
a Ray task, show one progress line, bring the run folders home, and keep the sweep's manifest.

The sweep folder ``OUT`` holds one run folder per job, ``OUT/<id>/`` (the layout of
``radmesh run``), the manifest ``OUT/batch.json`` (each job's settings, status, error and
metrics), the event log ``OUT/batch.log`` and the results (``results.md``, ``results.csv``,
``gallery.html``; see ``radmesh.batch.results``).

Faults. A task whose worker process (or node) dies is retried by Ray up to ``max_retries`` times;
the retry finds the run's snapshots and resumes from the last one. A run that fails on its own
(a bad mesh, a NaN stop) is recorded as failed with its message and is not retried; the others go
on. Running the same sweep again skips the finished runs and resumes the others. The driver holds
the lock of ``OUT`` and every run holds the lock of its own folder, so nothing ever runs twice
into one folder.

Example
-------
>>> from radmesh.batch import BatchOptions, load_jobs, run_batch
>>> report = run_batch(load_jobs("jobs.toml"), BatchOptions(out="sweeps/t1"))   # doctest: +SKIP
>>> report.counts                                                              # doctest: +SKIP
{'done': 4, 'failed': 0, 'skipped': 0}
"""

from __future__ import annotations

import json
import logging
import math
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from radmesh.batch.jobs import Job, JobsError, validate_jobs
from radmesh.batch.progress import ProgressBoard, progress_text
from radmesh.batch.worker import REPORT_EVERY, run_finished
from radmesh.errors import ConfigError, RadmeshError

#: The manifest's file name and format tag.
MANIFEST = "batch.json"
FORMAT = "radmesh-batch/1"


class BatchUnavailable(RadmeshError, RuntimeError):
    """Ray (the ``[batch]`` extra) is not installed, or the cluster cannot run the sweep."""


def require_ray() -> Any:
    """Import Ray, or raise ``BatchUnavailable`` saying which extra to install."""
    try:
        import ray
    except ImportError:
        raise BatchUnavailable("radmesh batch runs on Ray, which is not installed: "
                               "pip install 'radmesh[batch]' (or pip install ray)") from None
    return ray


@dataclass
class BatchOptions:
    """How a sweep runs.

    Parameters
    ----------
    out : the sweep folder.
    address : a Ray cluster to join (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``); None
        starts a local Ray on this machine (or uses the one this process already started).
    gpus_per_run : GPUs per run; None: 1 when the cluster has GPUs, else 0.
    cpus_per_run : CPUs per run; on CPU workers torch runs with this many threads.
    max_retries : retries of a run whose worker or node died (each resumes from its snapshot).
    shared_fs : the workers write into ``out`` directly. False: each run writes to ``scratch`` on
        its worker and the finished folder comes back through Ray's object store.
    scratch : the workers' local folder without a shared filesystem (default: the temp folder).
    num_cpus : CPUs of a local Ray started here (default: all of them).
    vqa : also try the VQA score in the results.
    eval_device : torch device of the CLIP / VQA scorers.
    quiet : no progress line.
    poll : seconds between progress updates (default: the period at which the runs report,
        ``radmesh.batch.worker.REPORT_EVERY``; a faster poll only costs the board and the driver CPU).
    """

    out: str | Path
    address: str | None = None
    gpus_per_run: float | None = None
    cpus_per_run: float = 1
    max_retries: int = 2
    shared_fs: bool = True
    scratch: str | Path | None = None
    num_cpus: int | None = None
    vqa: bool = False
    eval_device: str = "cpu"
    quiet: bool = False
    poll: float = REPORT_EVERY

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        if not (self.cpus_per_run > 0 and math.isfinite(self.cpus_per_run)):
            raise ConfigError(f"--cpus-per-run must be a positive number, got {self.cpus_per_run}")
        if self.gpus_per_run is not None and not (self.gpus_per_run >= 0 and math.isfinite(self.gpus_per_run)):
            raise ConfigError(f"--gpus-per-run must be a number >= 0, got {self.gpus_per_run}")
        if int(self.max_retries) != self.max_retries or self.max_retries < 0:
            raise ConfigError(f"--max-retries must be an integer >= 0, got {self.max_retries}")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise ConfigError(f"--num-cpus must be >= 1, got {self.num_cpus}")
        if not self.poll > 0:
            raise ConfigError(f"poll must be > 0, got {self.poll}")
        if self.scratch is None:
            self.scratch = Path(tempfile.gettempdir()) / "radmesh-batch"
        self.scratch = Path(self.scratch)


@dataclass
class BatchReport:
    """What :func:`run_batch` did: ``runs`` (id → manifest record), ``started`` (ids given to
    workers), ``skipped`` (ids already finished), ``counts`` and the results' file paths."""

    runs: dict[str, dict]
    started: list[str]
    skipped: list[str]
    counts: dict[str, int]
    files: dict[str, str] = field(default_factory=dict)
    overhead: dict[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------- manifest
def read_manifest(out: str | Path) -> dict:
    """``OUT/batch.json`` as a dict (``{"format", "runs": {id: record}}``); an empty one when absent.
    Raises ``RunError`` when it is unreadable."""
    from radmesh.errors import RunError

    p = Path(out) / MANIFEST
    if not p.exists():
        return {"format": FORMAT, "runs": {}}
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise RunError(f"{p} is unreadable ({e}); it is the sweep's manifest") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT or not isinstance(d.get("runs"), dict):
        raise RunError(f"{p} is not a radmesh batch manifest (format {FORMAT})")
    return d


def write_manifest(out: str | Path, manifest: dict) -> None:
    """Atomically write ``OUT/batch.json``."""
    from radmesh.atomic import atomic_write_text

    manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    atomic_write_text(Path(out) / MANIFEST, json.dumps(manifest, indent=1))


def _log(out: Path, job_id: str, text: str) -> None:
    stamp = time.strftime("%Y-%m-%d %H:%M:%S")
    with open(out / "batch.log", "a") as f:
        for line in text.rstrip().splitlines():
            f.write(f"{stamp} {job_id}: {line}\n")


# ---------------------------------------------------------------------------------------- the sweep
def _ray_init(ray: Any, opts: BatchOptions) -> bool:
    """Start or join Ray; True when this call started it (and should shut it down)."""
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                              configure_logging=True)
    try:
        if opts.address and opts.address.startswith("ray://"):  # Ray Client takes fewer options
            ray.init(address=opts.address, log_to_driver=False)
        elif opts.address:
            ray.init(address=opts.address, **kw)
        else:
            ray.init(address="local", num_cpus=opts.num_cpus, **kw)  # a new local Ray, never a stale cluster
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = f"the Ray cluster at {opts.address}" if opts.address else "a local Ray"
        raise BatchUnavailable(f"could not start or join {where}: {e}") from None
    return True


def _ray_stop(ray: Any) -> None:
    """Leave the Ray that :func:`_ray_init` started or joined: a joined cluster is only
    disconnected from; a local Ray started here is stopped, every process of it.

    ``ray.shutdown`` stops the node's processes one after the other, each with a second's grace after
    SIGTERM before SIGKILL. The autoscaler monitor, which a one-node Ray started here has no use for,
    never exits within that second, so every sweep waited a full second for it. It holds no state,
    so it is killed first; the raylet (which stops its workers), the GCS and the rest then get
    ``ray.shutdown``'s graceful stop as before.
    """
    import subprocess

    try:
        from ray._private import ray_constants
        from ray._private import worker as ray_worker

        node = ray_worker._global_node
        infos = list(node.all_processes.get(ray_constants.PROCESS_TYPE_MONITOR, [])) if node is not None else []
    except (ImportError, AttributeError):  # another Ray version: its own shutdown, at its own pace
        infos = []
    for info in infos:
        proc = getattr(info, "process", None)
        if proc is not None and proc.poll() is None:
            proc.kill()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
    ray.shutdown()


def _probe(specs: list[tuple[str, str, str]]) -> list[str]:
    """On a worker: why each job's guidance or device cannot run there (empty when all can)."""
    import torch

    from radmesh.config import RunConfig
    from radmesh.guidance import available_guidance
    from radmesh.schedule import Schedule

    out = []
    cache: dict[tuple, dict] = {}
    for label, kind, cfg_json in specs:
        cfg = RunConfig.from_json(cfg_json)
        g = cfg.guidance
        stage2 = None if Schedule.parse(g.stage2_schedule).is_zero() else g.stage2_model
        key = (g.stage1_model, stage2, g.sd_model)
        if kind in ("csd", "sds") and key not in cache:
            cache[key] = available_guidance(stage1_model=g.stage1_model, stage2_model=stage2, sd_model=g.sd_model)
        why = cache[key].get(kind, "ok") if kind in ("csd", "sds") else "ok"
        if why != "ok":
            out.append(f"{label}: guidance {kind!r} cannot run on the workers: {why}")
        if cfg.device.startswith("cuda") and not torch.cuda.is_available():
            out.append(f"{label}: device {cfg.device!r} was requested but the workers have no CUDA device "
                       "(set --gpus-per-run 1, or device=auto)")
    return out


def _check_on_workers(ray: Any, jobs: list[Job], checked: Any, opts: BatchOptions, gpus: float) -> None:
    from radmesh.cli import _build_config

    specs = []
    for j in jobs:
        if j.id in checked.doomed:
            continue
        cfg = _build_config(j.run_args(), False)
        if checked.kinds[j.id] in ("csd", "sds") or cfg.device.startswith("cuda"):
            specs.append((j.label, checked.kinds[j.id], cfg.to_json()))
    if not specs:  # target guidance on the workers' default device: nothing a worker could refuse
        return
    probe = ray.remote(_probe).options(num_cpus=opts.cpus_per_run, num_gpus=gpus, max_retries=1)
    try:
        errors = ray.get(probe.remote(specs), timeout=600)
    except ray.exceptions.GetTimeoutError:
        raise BatchUnavailable("no worker could take a run's resources within 10 minutes "
                               f"({opts.cpus_per_run} CPUs, {gpus} GPUs per run)") from None
    if errors:
        raise JobsError("; ".join(errors))


def _encode(groups: list[tuple[str, str, str, list[str]]]) -> list[list[Any]]:
    """On a worker: the prompt embeddings of each group (kind, model, run config JSON, texts), each
    group's text encoder loaded once (see ``radmesh.guidance.encode_prompts``), with the device
    and dtype the group's runs resolve on that worker."""
    from radmesh.config import RunConfig
    from radmesh.guidance import encode_prompts

    out = []
    for kind, model, cfg_json, texts in groups:
        o = RunConfig.from_json(cfg_json).guidance_options()
        out.append(encode_prompts(kind, model, texts, device=o["device"], dtype=o["dtype"]))
    return out


def _text_jobs(jobs: list[Job], checked: Any) -> dict[str, tuple[tuple[str, str, str, str], str, list[str]]]:
    """Job id → (group, run config JSON, texts) of each text-guided job: ``group`` is (kind,
    model key, dtype, device), the settings one text-encoder load serves; ``texts`` its prompt and
    negative prompt."""
    from radmesh.cli import _build_config

    out = {}
    for j in jobs:
        if checked.kinds.get(j.id) not in ("csd", "sds") or j.id in checked.doomed:
            continue
        cfg = _build_config(j.run_args(), j.selection is not None)
        g = cfg.guidance
        out[j.id] = ((g.kind, g.text_model, g.dtype, cfg.device), cfg.to_json(), list(dict.fromkeys(g.texts)))
    return out


def _encode_prompts(ray: Any, jobs: list[Job], checked: Any, opts: BatchOptions, gpus: float,
                    overhead: dict[str, float]) -> dict[str, list]:
    """Encode every prompt of the sweep's text-guided jobs in one Ray task (one text-encoder load
    per model, not one per prompt and worker); job id → [(model key, text, object ref)] for the
    workers' embedding caches (see ``radmesh.batch.worker``)."""
    text = _text_jobs(jobs, checked)
    if not text:
        return {}
    t = time.perf_counter()
    groups: dict[tuple[str, str, str, str], tuple[str, list[str]]] = {}
    for group, cfg_json, texts in text.values():
        _, have = groups.setdefault(group, (cfg_json, []))
        have.extend(x for x in texts if x not in have)
    plan = [(g[0], g[1], cfg_json, texts) for g, (cfg_json, texts) in groups.items()]
    task = ray.remote(_encode).options(num_cpus=opts.cpus_per_run, num_gpus=gpus, max_retries=int(opts.max_retries))
    try:
        encoded = ray.get(task.remote(plan))
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, RadmeshError):
            raise BatchUnavailable(f"the sweep's prompts could not be encoded: {cause}") from None
        raise
    refs = {(g, x): ray.put(e) for g, (_, texts), embeds in zip(groups, groups.values(), encoded)
            for x, e in zip(texts, embeds)}
    overhead["encode"] = time.perf_counter() - t
    return {jid: [(g[1], x, refs[(g, x)]) for x in texts] for jid, (g, _, texts) in text.items()}


def _resources(ray: Any, opts: BatchOptions) -> float:
    total = ray.cluster_resources()
    gpus = opts.gpus_per_run if opts.gpus_per_run is not None else (1.0 if total.get("GPU", 0) > 0 else 0.0)
    if gpus > total.get("GPU", 0):
        raise BatchUnavailable(f"--gpus-per-run {gpus:g} but the cluster has {total.get('GPU', 0):g} GPUs")
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    most = max((n.get("CPU", 0) for n in nodes), default=total.get("CPU", 0))
    if opts.cpus_per_run > most:
        raise BatchUnavailable(f"--cpus-per-run {opts.cpus_per_run:g} but the largest node has {most:g} CPUs")
    return float(gpus)


def run_slots(nodes: list[dict], cpus_per_run: float, gpus_per_run: float) -> int:
    """How many runs fit on a cluster at once.

    Parameters
    ----------
    nodes : ``ray.nodes()``: dicts with ``Alive`` and ``Resources`` (``CPU``, ``GPU``).
    cpus_per_run, gpus_per_run : what one run takes (> 0 CPUs, >= 0 GPUs).

    Returns
    -------
    int : the sum over the alive nodes of the runs each one holds whole (a run never spans nodes).

    Example
    -------
    >>> run_slots([{"Alive": True, "Resources": {"CPU": 5.0, "GPU": 2.0}},
    ...            {"Alive": False, "Resources": {"CPU": 8.0}}], 2, 1)
    2
    """
    slots = 0
    for n in nodes:
        if not n.get("Alive"):
            continue
        res = n.get("Resources", {})
        k = math.floor(res.get("CPU", 0.0) / cpus_per_run + 1e-9)
        if gpus_per_run > 0:
            k = min(k, math.floor(res.get("GPU", 0.0) / gpus_per_run + 1e-9))
        slots += max(k, 0)
    return slots


def _inputs(ray: Any, job: Job, refs: dict[str, Any]) -> dict[str, tuple[str, Any]]:
    """The job's input files, each put in the object store once (by path)."""
    out = {}
    for key, path in job.files().items():
        if path not in refs:
            refs[path] = ray.put(Path(path).read_bytes())
        out[key] = (Path(path).name, refs[path])
    return out


def run_batch(jobs: list[Job], options: BatchOptions, *,
              monitor: Callable[[dict[str, dict]], None] | None = None) -> BatchReport:
    """Run a sweep to its end and write its manifest and results.

    Parameters
    ----------
    jobs : from :func:`radmesh.batch.load_jobs`.
    options : a :class:`BatchOptions`.
    monitor : called on the driver at every progress update with the workers' latest reports
        (job id → ``state``, ``epoch``, ``total``, ``rate``, ``pid``, ``host``).

    Returns
    -------
    BatchReport

    Raises
    ------
    JobsError : a job is invalid (nothing was started).
    BatchUnavailable : Ray is missing or the cluster cannot take a run.
    RunLocked : another ``radmesh batch`` is running this sweep.
    """
    from radmesh.run.lock import RunLock

    ray = require_ray()
    opts = options
    out = Path(opts.out)
    checked = validate_jobs(jobs)
    t_start = time.perf_counter()
    overhead: dict[str, float] = {}
    with RunLock(out, command="radmesh batch " + str(out)):
        manifest = read_manifest(out)
        runs = manifest["runs"]
        skipped = [j.id for j in jobs if run_finished(out / j.id) is not None]
        todo = [j for j in jobs if j.id not in skipped and j.id not in checked.doomed]
        own = False
        embeddings: dict[str, list] = {}
        try:
            if todo:
                t = time.perf_counter()
                own = _ray_init(ray, opts)
                overhead["ray_start"] = time.perf_counter() - t
                gpus = _resources(ray, opts)
                t = time.perf_counter()
                _check_on_workers(ray, todo, checked, opts, gpus)
                overhead["check"] = time.perf_counter() - t
                embeddings = _encode_prompts(ray, todo, checked, opts, gpus, overhead)
            ids = {j.id for j in jobs}
            for jid, rec in runs.items():  # runs of an earlier jobs file that this one does not list
                if jid not in ids and rec.get("status") in ("queued", "running"):
                    rec["status"] = "unfinished"
            for j in jobs:
                rec = runs.setdefault(j.id, {"status": "queued", "attempts": 0})
                rec["job"] = j.to_dict()
            for jid, msg in checked.doomed.items():
                runs[jid].update(status="failed", error=msg)
                _log(out, jid, f"failed: {msg}")
            for jid in skipped:
                runs[jid]["status"] = "done"
            for j in todo:
                runs[j.id].update(status="queued", error=None)
            write_manifest(out, manifest)
            if todo:
                _sweep(ray, todo, opts, gpus, manifest, monitor, overhead, checked.epochs, embeddings)
        finally:
            if own:
                t = time.perf_counter()
                _ray_stop(ray)
                overhead["ray_stop"] = time.perf_counter() - t
        from radmesh.batch.results import write_results

        files = write_results(out, manifest, vqa=opts.vqa, device=opts.eval_device)
        write_manifest(out, manifest)
    counts = {"done": sum(runs[j.id]["status"] == "done" for j in jobs),
              "failed": sum(runs[j.id]["status"] == "failed" for j in jobs), "skipped": len(skipped)}
    overhead["wall"] = time.perf_counter() - t_start
    if not opts.quiet:
        print(f"radmesh batch: {counts['done']} done ({len(skipped)} already finished), {counts['failed']} failed; "
              f"results in {files['md']}", file=sys.stderr)
    return BatchReport({j.id: runs[j.id] for j in jobs}, [j.id for j in todo], skipped, counts, files, overhead)


def _sweep(ray: Any, todo: list[Job], opts: BatchOptions, gpus: float, manifest: dict,
           monitor: Callable | None, overhead: dict[str, float], epochs: dict[str, int],
           embeddings: dict[str, list]) -> None:
    from tqdm import tqdm

    from radmesh.batch.worker import execute, folder_digests, has_snapshot, pack_folder, unpack_folder

    out = Path(opts.out)
    runs = manifest["runs"]
    # The runs find the progress board by its name, so that it can be created after the first runs
    # are submitted: Ray gives its idle worker processes to requests in the order they come, and a
    # board asked for first takes one of the workers Ray starts with the sweep, leaving a run to
    # wait for a process started on demand.
    board_name = f"radmesh-board-{uuid.uuid4().hex}"
    task = ray.remote(execute).options(num_cpus=opts.cpus_per_run, num_gpus=gpus, max_retries=int(opts.max_retries),
                                       retry_exceptions=False)
    threads = max(1, int(opts.cpus_per_run))
    refs: dict[str, Any] = {}
    pending: dict[Any, Job] = {}
    totals: dict[str, int] = {j.id: epochs.get(j.id, 0) for j in todo}
    queue = list(todo)

    def submit() -> None:
        # Only as many runs as the cluster has slots for: a task blocked in ray.get (its inputs, the
        # board) hands its CPU back to Ray, which would start a queued task beside it.
        t = time.perf_counter()
        free = max(1, run_slots(ray.nodes(), opts.cpus_per_run, gpus)) - len(pending)
        while queue and free > 0:
            j = queue.pop(0)
            home = None
            if not opts.shared_fs and has_snapshot(out / j.id):  # an unfinished run of an earlier sweep
                home = ray.put(pack_folder(out / j.id))
            spec = {"job": j.to_dict(), "out": str(out.resolve()), "shared_fs": opts.shared_fs,
                    "scratch": str(Path(opts.scratch) / _sweep_key(out)), "threads": threads,
                    "inputs": None if opts.shared_fs else _inputs(ray, j, refs), "home": home,
                    "embeddings": embeddings.get(j.id), "vqa": opts.vqa, "eval_device": opts.eval_device,
                    "board": board_name}
            pending[task.remote(spec)] = j
            runs[j.id]["attempts"] = int(runs[j.id].get("attempts", 0)) + 1
            free -= 1
        overhead["submit"] = overhead.get("submit", 0.0) + time.perf_counter() - t

    submit()
    board = ray.remote(num_cpus=0)(ProgressBoard).options(name=board_name).remote()
    bar = tqdm(total=len(todo), disable=opts.quiet, unit="run", dynamic_ncols=True, file=sys.stderr,
               postfix=progress_text({"queued": len(todo)}, 0.0, sum(totals.values())))
    done_n = failed_n = 0
    copy_s = 0.0
    pids: dict[str, set] = {}
    nodes: set[str] = set()
    delivered: set[str] = set()
    dirty = False
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=opts.poll)
            if ready:  # and any other that is ready too
                ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
            states, events, synced = ray.get(board.take.remote())
            for jid, text in events:
                _log(out, jid, text)
            t = time.perf_counter()
            for jid, files in synced.items():
                if jid not in delivered:  # a late copy of a folder that has come home whole is stale
                    _write_synced(out / jid, files)
            copy_s += time.perf_counter() - t
            for jid, st in states.items():
                if st.get("pid") is not None:
                    pids.setdefault(jid, set()).add(st["pid"])
                if st.get("node"):
                    nodes.add(st["node"])
                if st.get("total"):
                    totals[jid] = int(st["total"])
            for ref in ready:
                j = pending.pop(ref)
                rec = runs[j.id]
                try:
                    res = ray.get(ref)
                except ray.exceptions.RayTaskError as e:  # the task body raised (not a death)
                    res = {"status": "failed", "error": f"{type(e.cause).__name__}: {e.cause}"
                           if isinstance(e.cause, BaseException) else str(e).splitlines()[-1]}
                except ray.exceptions.RayError as e:
                    n = len(pids.get(j.id, ())) or 1
                    res = {"status": "failed", "error": f"its worker died {n} time(s) and --max-retries "
                                                        f"{opts.max_retries} are used up: {str(e).splitlines()[0]}"}
                archive = res.pop("archive", None)
                digests = res.get("digests")
                if res.get("node"):
                    nodes.add(res["node"])
                if archive is not None:
                    t = time.perf_counter()
                    delivered.add(j.id)
                    board.forget.remote(j.id)
                    try:
                        unpack_folder(archive, out / j.id)
                        if digests is not None and folder_digests(out / j.id) != digests:
                            raise OSError(0, "its files differ from the worker's after the copy")
                    except OSError as e:
                        delivered.discard(j.id)
                        res.update(status="failed", error=f"the finished run could not be written to {out / j.id}: "
                                                          f"{e.strerror or e} (it is still in the worker's scratch "
                                                          "folder; run the sweep again to fetch it)")
                    copy_s += time.perf_counter() - t
                rec.update({k: v for k, v in res.items() if k != "id"})
                rec["workers"] = sorted(pids.get(j.id, ()))
                if rec["status"] == "done":
                    done_n += 1
                    _log(out, j.id, f"done: {rec.get('epoch')} epochs"
                         + (f" (resumed at epoch {rec['resumed_from']})" if rec.get("resumed_from") is not None else ""))
                else:
                    failed_n += 1
                    _log(out, j.id, f"failed: {rec.get('error')}")
            if queue:  # a run has ended, or a node has joined
                submit()
            running = [j for j in pending.values() if states.get(j.id, {}).get("state") == "running"]
            for j in running:
                if runs[j.id]["status"] != "running":
                    runs[j.id]["status"] = "running"
                    dirty = True
            rate = sum(float(states[j.id].get("rate", 0.0)) for j in running)
            remaining = sum(totals.get(j.id, 0) - int(states.get(j.id, {}).get("epoch", 0))
                            for j in [*pending.values(), *queue])
            counts = {"done": done_n, "failed": failed_n, "running": len(running),
                      "queued": len(pending) + len(queue) - len(running)}
            bar.set_postfix_str(progress_text(counts, rate, max(remaining, 0)), refresh=False)
            bar.n = done_n + failed_n  # the bar and its counts change together, in one frame
            bar.refresh()
            if dirty or ready:
                write_manifest(out, manifest)
                dirty = False
            if monitor is not None:
                monitor(states)
    finally:
        bar.close()
        for ref in list(pending):
            ray.cancel(ref, force=True)
        ray.kill(board)
        overhead["copy_back"] = copy_s
    if not opts.shared_fs:
        t = time.perf_counter()
        done = [jid for jid, rec in runs.items() if rec.get("status") == "done" and run_finished(out / jid)]
        _clean_scratch(ray, nodes, str(Path(opts.scratch) / _sweep_key(out)), done)
        overhead["clean"] = time.perf_counter() - t


def _write_synced(folder: Path, files: dict[str, bytes | None]) -> None:
    """Apply a worker's synced changes (relative path → bytes, None: removed) to ``folder``."""
    from radmesh.atomic import atomic_write_bytes

    from radmesh.batch.worker import is_folder_file_name

    for rel, data in files.items():
        if not is_folder_file_name(rel):  # a worker sends none; never write outside the folder
            continue
        if data is None:
            (folder / rel).unlink(missing_ok=True)
        else:
            atomic_write_bytes(folder / rel, data)


def _remove_scratch(scratch: str, job_ids: list[str]) -> int:
    """On a worker's node: remove the sweep's copies of the given (finished, delivered) run
    folders and its input files, and the sweep's scratch folder once it is empty; the number of
    run folders removed."""
    import shutil

    root = Path(scratch)
    n = 0
    for jid in job_ids:
        if (root / jid).is_dir():
            shutil.rmtree(root / jid, ignore_errors=True)
            n += 1
    shutil.rmtree(root / "inputs", ignore_errors=True)
    try:
        root.rmdir()
    except OSError:  # not empty (an unfinished run stays for the next sweep) or already gone
        pass
    return n


def _clean_scratch(ray: Any, nodes: set[str], scratch: str, done: list[str]) -> None:
    """Without a shared filesystem, once the finished run folders are home: clear them from the
    scratch folder of every node that ran a job of the sweep."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    alive = {n["NodeID"] for n in ray.nodes() if n.get("Alive")}
    task = ray.remote(_remove_scratch)
    refs = [task.options(num_cpus=0, max_retries=0, scheduling_strategy=NodeAffinitySchedulingStrategy(
        node_id=node, soft=False)).remote(scratch, done) for node in sorted(nodes & alive)]
    try:
        ray.get(refs, timeout=60)
    except (ray.exceptions.RayError, ray.exceptions.GetTimeoutError):
        pass  # a node that went away keeps its copies; nothing at home depends on them


def _sweep_key(out: Path) -> str:
    """A worker-side folder name for the sweep ``out`` (its scratch without a shared filesystem)."""
    import hashlib

    return Path(out).resolve().name + "-" + hashlib.sha256(str(Path(out).resolve()).encode()).hexdigest()[:8]


def sweep_scratch(opts: BatchOptions) -> Path:
    """Where the workers of a ``shared_fs=False`` sweep keep its run folders."""
    return Path(opts.scratch) / _sweep_key(Path(opts.out))


__all__ = ["BatchOptions", "BatchReport", "BatchUnavailable", "read_manifest",
           "require_ray", "run_batch", "sweep_scratch", "write_manifest"]
