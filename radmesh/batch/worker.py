"""What one Ray worker process does for one job: build the run exactly as ``radmesh run`` would
(or resume it from its last snapshot), drive it to the end, evaluate it, and report.

Ray keeps a worker process alive between tasks of the same shape, so the guidance (the model
weights of a text guidance, the reference mesh of a target) is cached per process in
:data:`CACHE`: it loads once for the consecutive runs a process does with the same guidance
settings (a grid's seeds and variants of one prompt), and one other setting replaces it.
"""

from __future__ import annotations

import io
import json
import os
import socket
import sys
import tarfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from radmesh.errors import RadmeshError

#: Fields of ``radmesh eval``'s result that the batch table and manifest keep.
METRIC_KEYS = ("clip_score", "vqa_score", "fq_mean", "fq_min", "fq_below_half", "faces", "vertices",
               "drift_max", "chamfer", "hausdorff", "epochs", "seconds", "skipped")


def run_finished(run_dir: str | Path) -> dict | None:
    """The ``summary.json`` of a finished run folder (all epochs done), else None."""
    from radmesh.run import schema

    p = Path(run_dir) / schema.SUMMARY
    try:
        s = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(s, dict) or s.get("epochs") is None or s.get("total_epochs") is None:
        return None
    return s if int(s["epochs"]) >= int(s["total_epochs"]) else None


def has_snapshot(run_dir: str | Path) -> bool:
    """True when ``run_dir`` holds a snapshot (or a checkpoint) a run can resume from."""
    from radmesh.run import schema

    d = Path(run_dir)
    return (d / schema.CHECKPOINT).exists() or bool(schema.snapshot_files(d))


@dataclass
class GuidanceCache:
    """The guidance this process built last, with its settings (everything but the seed).

    :meth:`get` returns it again for a run with the same settings, its generator reset to the
    run's seed exactly as a freshly built one starts, so a cached guidance gives a run the same
    result as ``radmesh run``. A text guidance whose models match but whose prompt differs keeps
    its models and takes the new prompt's embeddings from the on-disk embedding cache when they
    are there (as ``make_guidance`` would; ``radmesh batch`` puts every prompt of the sweep there
    before the runs start). Other settings replace it: only one guidance (one set of model
    weights) is resident at a time, so a GPU never holds two. ``loads`` counts the guidances
    actually built (model loads), ``encoder_loads`` those of them that found their prompt
    embeddings missing and so loaded a text encoder as well.
    """

    current_key: str | None = None
    current: Any = None
    models_key: str | None = None
    loads: int = 0
    encoder_loads: int = 0

    @staticmethod
    def key(config: Any, *, prompt: bool = True) -> str:
        """The settings that make a guidance: the options its kind uses, but the seed (and, with
        ``prompt=False``, the prompts: the settings of the models alone)."""
        from radmesh.guidance import _USES

        kind = config.guidance.kind
        drop = {"seed"} if prompt else {"seed", "prompt", "negative_prompt"}
        opts = {k: v for k, v in config.guidance_options().items() if k in _USES.get(kind, ()) and k not in drop}
        target = opts.get("target")
        if isinstance(target, str) and os.path.exists(target):
            st = os.stat(target)
            opts["target"] = [target, st.st_mtime_ns, st.st_size]
        return json.dumps([kind, opts], sort_keys=True, default=repr)

    def get(self, config: Any) -> Any:
        """The guidance for run config ``config`` (built with ``make_guidance`` on a miss)."""
        import torch

        from radmesh.guidance import make_guidance

        k = self.key(config)
        g = self.current
        if g is not None and k != self.current_key and self.models_key == self.key(config, prompt=False):
            if self._swap_prompt(g, config):
                self.current_key = k
        if k == self.current_key and g is not None:
            seed = int(config.seed)
            g.set_rng_state({"seed": seed, "generator": torch.Generator(device="cpu").manual_seed(seed).get_state()})
            g.last_terms = {}
            return g
        self.clear()
        missing = config.guidance.text_model is not None and self._cached_embeddings(config) is None
        g = make_guidance(config.guidance.kind, **config.guidance_options())
        self.loads += 1
        self.encoder_loads += int(missing)
        self.current_key, self.current, self.models_key = k, g, self.key(config, prompt=False)
        return g

    @staticmethod
    def _cached_embeddings(config: Any) -> tuple[Any, Any] | None:
        """The (prompt, negative prompt) embeddings of a text guidance's config from the on-disk
        embedding cache, where ``make_guidance`` looks first; None when either is missing."""
        from radmesh.guidance import hub

        gc = config.guidance
        if gc.text_model is None:
            return None
        cache = hub.EmbeddingCache(None)
        cond, uncond = (cache.get(gc.text_model, t) for t in gc.texts)
        return None if cond is None or uncond is None else (cond, uncond)

    @classmethod
    def _swap_prompt(cls, g: Any, config: Any) -> bool:
        """Give the text guidance ``g`` (built for another prompt, the same models) the prompt
        embeddings of ``config`` when they are in the on-disk embedding cache, which is where
        ``make_guidance`` would take them from; False (nothing changed) when they are not."""
        if not (hasattr(g, "cond") and hasattr(g, "uncond")):
            return False
        found = cls._cached_embeddings(config)
        if found is None:
            return False
        cond, uncond = found
        if cond.dim() == 2:
            cond, uncond = cond[None], uncond[None]
        g.cond = cond.to(g.cond.device, g.cond.dtype)
        g.uncond = uncond.to(g.uncond.device, g.uncond.dtype)
        return True

    def clear(self) -> None:
        """Drop the cached guidance and give its memory back (host and GPU)."""
        import gc

        import torch

        self.current_key = self.current = self.models_key = None
        gc.collect()
        if torch.cuda.is_available():
            torch.cuda.empty_cache()


#: This worker process's guidance cache (see the module docstring).
CACHE = GuidanceCache()


def set_threads(n: int) -> None:
    """Give torch (and the numba kernels) ``n`` threads, the CPUs this run owns; 0 leaves them."""
    if n <= 0:
        return
    import torch

    torch.set_num_threads(int(n))
    try:
        import numba

        numba.set_num_threads(max(1, min(int(n), int(numba.config.NUMBA_NUM_THREADS))))
    except (ImportError, ValueError):
        pass


def folder_files(folder: str | Path) -> list[Path]:
    """The files of a run folder that travel with it: all but its ``.lock`` (which only means
    something on the machine that holds it) and half-written ``*.tmp`` files, sorted."""
    folder = Path(folder)
    return [p for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != ".lock" and not p.name.endswith(".tmp")]


def is_folder_file_name(rel: str) -> bool:
    """Whether ``rel`` can name one of a run folder's travelling files (:func:`folder_files`): a
    relative path inside the folder, not its ``.lock``."""
    parts = Path(rel).parts
    return bool(parts) and not Path(rel).is_absolute() and ".." not in parts and parts[-1] != ".lock"


def pack_folder(folder: str | Path) -> bytes:
    """A run folder (:func:`folder_files`) as an uncompressed tar archive."""
    folder = Path(folder)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for p in folder_files(folder):
            tar.add(p, arcname=str(p.relative_to(folder)), recursive=False)
    return buf.getvalue()


def folder_digests(folder: str | Path) -> dict[str, str]:
    """SHA-256 (hex) of each of a run folder's :func:`folder_files`, by relative path."""
    import hashlib

    folder = Path(folder)
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in folder_files(folder)}


class FolderMirror:
    """What changed in a run folder since the last look: :meth:`changes` returns the files added
    or rewritten (relative path → bytes) and the paths removed, judged by size and mtime."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.seen: dict[str, tuple[int, int]] = {}

    def _now(self) -> dict[str, tuple[int, int]]:
        out = {}
        for p in folder_files(self.folder):
            try:
                st = p.stat()
            except FileNotFoundError:  # removed while listed
                continue
            out[str(p.relative_to(self.folder))] = (st.st_size, st.st_mtime_ns)
        return out

    def mark(self) -> None:
        """Take the folder as it is now as already sent."""
        self.seen = self._now()

    def changes(self) -> tuple[dict[str, bytes], list[str]]:
        now = self._now()
        changed: dict[str, bytes] = {}
        for rel, sig in now.items():
            if self.seen.get(rel) != sig:
                try:
                    changed[rel] = (self.folder / rel).read_bytes()
                except FileNotFoundError:
                    now.pop(rel)
        removed = [rel for rel in self.seen if rel not in now]
        self.seen = now
        return changed, removed


def write_folder(folder: str | Path, files: dict[str, bytes]) -> None:
    """Make ``folder``'s travelling files (:func:`folder_files`) exactly ``files`` (relative
    path → bytes), each written atomically; its ``.lock`` is left alone."""
    from radmesh.atomic import atomic_write_bytes

    folder = Path(folder)
    for rel in files:
        if not is_folder_file_name(rel):
            raise ValueError(f"not a run-folder file name: {rel!r}")
    for p in folder_files(folder):
        if str(p.relative_to(folder)) not in files:
            p.unlink()
    for rel, data in files.items():
        p = folder / rel
        if not (p.is_file() and p.read_bytes() == data):
            atomic_write_bytes(p, data)


def read_archive(data: bytes) -> dict[str, bytes]:
    """The files of a :func:`pack_folder` archive, by relative path."""
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}


def unpack_folder(data: bytes, folder: str | Path) -> None:
    """Write a :func:`pack_folder` archive to ``folder``, replacing what is there only once the
    whole archive is extracted."""
    import shutil

    folder = Path(folder)
    tmp = folder.with_name(f".{folder.name}.incoming")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
        tar.extractall(tmp, filter="data")
    old = folder.with_name(f".{folder.name}.old")
    if folder.exists():
        if old.exists():
            shutil.rmtree(old)
        os.replace(folder, old)
    os.replace(tmp, folder)
    if old.exists():
        shutil.rmtree(old)


def _local_inputs(spec: dict, scratch: Path) -> dict[str, str]:
    """Write the job's input files (sent through the object store) under ``scratch/inputs``."""
    import hashlib

    import ray

    from radmesh.atomic import atomic_write_bytes

    paths = {}
    for key, (name, ref) in (spec.get("inputs") or {}).items():
        data = ray.get(ref) if not isinstance(ref, bytes) else ref
        p = scratch / "inputs" / hashlib.sha256(data).hexdigest()[:16] / name
        if not p.exists():
            atomic_write_bytes(p, data)
        paths[key] = str(p)
    return paths


#: Seconds between two epoch reports of one run to the progress board (the first and the last
#: epoch are always sent). An actor call per epoch costs the board's process several percent of a
#: core at tens of epochs per second, taken from the runs beside it.
REPORT_EVERY = 0.5


#: Seconds a run waits for the sweep's progress board to be registered under its name.
BOARD_WAIT = 60.0


def find_board(name: str, wait: float = BOARD_WAIT) -> Any:
    """The handle of the sweep's progress board, the named actor the driver creates right after
    submitting its first runs (a handle works before the actor has started: calls wait for it).
    None, with a warning on stderr, if no actor of that name appears within ``wait`` seconds: the
    run goes on without reporting its progress."""
    import ray

    deadline = time.monotonic() + wait
    while True:
        try:
            return ray.get_actor(name)
        except ValueError:
            if time.monotonic() >= deadline:
                print(f"radmesh batch: no progress board {name!r} after {wait:.0f} s; this run reports no progress",
                      file=sys.stderr)
                return None
            time.sleep(0.05)


class _Reporter:
    """Sends a job's state and epochs/s to the driver's progress board (when there is one), at most
    every :data:`REPORT_EVERY` seconds, and, without a shared filesystem, the run folder's changes
    at each new snapshot."""

    def __init__(self, board: Any, job_id: str, every: float = REPORT_EVERY) -> None:
        self._board, self.id, self.every = board, job_id, every
        self.t, self.rate = time.perf_counter(), 0.0
        self.sent = -float("inf")
        self.mirror: FolderMirror | None = None
        self.snapshots: frozenset[str] = frozenset()

    @property
    def board(self) -> Any:
        """The board's actor handle, looked up by name at first use; None without a board."""
        if isinstance(self._board, str):
            self._board = find_board(self._board)
        return self._board

    def state(self, **fields: Any) -> None:
        if self.board is not None:
            self.board.update.remote(self.id, fields)

    def event(self, text: str) -> None:
        if self.board is not None:
            self.board.event.remote(self.id, text)

    def watch(self, run_dir: Path) -> None:
        """Send the folder's changes whenever its set of snapshots changes (from now on)."""
        self.mirror = FolderMirror(run_dir)
        self.mirror.mark()
        self.snapshots = self._snapshots()

    def _snapshots(self) -> frozenset[str]:
        from radmesh.run import schema

        return frozenset(p.name for p in schema.snapshot_files(self.mirror.folder)) if self.mirror else frozenset()

    def epoch(self, epoch: int, total: int) -> None:
        now = time.perf_counter()
        dt, self.t = now - self.t, now
        inst = 1.0 / dt if dt > 0 else 0.0
        self.rate = inst if self.rate == 0 else 0.7 * self.rate + 0.3 * inst
        if now - self.sent >= self.every or epoch >= total:
            self.sent = now
            self.state(epoch=epoch, total=total, rate=self.rate)
        if self.mirror is not None and self.board is not None:
            snaps = self._snapshots()
            if snaps != self.snapshots:
                self.snapshots = snaps
                changed, removed = self.mirror.changes()
                self.board.sync.remote(self.id, changed, removed)


def _restore(run_dir: Path, spec: dict, rep: _Reporter) -> None:
    """Without a shared filesystem: bring the newest copy of the run folder to this worker before
    the run starts. The newest copy is the one an earlier attempt of this sweep synced to the
    progress board, else the driver's (``OUT/<id>/`` of an earlier sweep, sent as ``home``), else
    whatever this worker's scratch folder has."""
    import ray

    files: dict[str, bytes] = {}
    if rep.board is not None:
        files = ray.get(rep.board.folder.remote(rep.id))
    if not files and spec.get("home") is not None:
        home = spec["home"]
        files = read_archive(ray.get(home) if not isinstance(home, bytes) else home)
    if files:
        write_folder(run_dir, files)


def _seed_embeddings(spec: dict) -> None:
    """Put the prompt embeddings the driver had encoded for the sweep (``spec["embeddings"]``:
    (model key, text, tensor or object ref) triples) into this worker's embedding cache, where
    building the guidance finds them instead of loading a text encoder."""
    import ray

    from radmesh.guidance import hub

    entries = spec.get("embeddings") or []
    if not entries:
        return
    cache = hub.EmbeddingCache(None)
    for model, text, ref in entries:
        if cache.get(model, text) is None:
            cache.put(model, text, ray.get(ref) if isinstance(ref, ray.ObjectRef) else ref)


def execute(spec: dict) -> dict:
    """Run one job to the end (a Ray task body; see ``radmesh.batch.driver``).

    ``spec``: ``job`` (a ``Job.to_dict()``), ``out`` (the sweep folder), ``shared_fs``, ``scratch``
    (the local folder without a shared filesystem), ``threads``, ``inputs`` (file key → (name,
    object ref) without a shared filesystem), ``home`` (without a shared filesystem: the driver's
    copy of an unfinished run folder, a :func:`pack_folder` archive or its object ref, or None),
    ``embeddings`` (prompt embeddings encoded for the sweep, see :func:`_seed_embeddings`),
    ``vqa``, ``eval_device`` and ``board`` (the name of the progress actor, see :func:`find_board`;
    or its handle, or None).

    Returns a dict: ``id``, ``status`` ("done" or "failed"), ``error``, ``epoch``, ``total``,
    ``resumed_from`` (the epoch a resumed run continued from, else None), ``pid``, ``host``,
    ``node`` (the Ray node id), ``guidance_loads`` and ``encoder_loads`` (this process's counts
    so far: guidances built, and those of them that had to load a text encoder), ``metrics`` (the
    ``radmesh eval`` numbers), ``timings``, ``started`` / ``ended`` (Unix times) and, without a
    shared filesystem, ``archive`` (the run folder, see :func:`pack_folder`) with ``digests``
    (:func:`folder_digests`).
    """
    from radmesh.batch.jobs import Job
    from radmesh.run.lock import RunLock

    t0 = time.perf_counter()
    job = Job.from_dict(spec["job"])
    rep = _Reporter(spec.get("board"), job.id)
    res: dict[str, Any] = {"id": job.id, "status": "failed", "error": None, "epoch": 0, "total": None,
                           "resumed_from": None, "pid": os.getpid(), "host": socket.gethostname(),
                           "node": _node_id(), "metrics": None, "archive": None, "timings": {},
                           "started": time.time()}
    rep.state(state="running", pid=os.getpid(), host=res["host"], node=res["node"], epoch=0)
    set_threads(int(spec.get("threads", 1)))
    shared = spec.get("shared_fs", True)
    try:
        if shared:
            run_dir = Path(spec["out"]) / job.id
            local: dict[str, str] = {}
        else:
            scratch = Path(spec["scratch"])
            run_dir = scratch / job.id
            local = _local_inputs(spec, scratch)
        with RunLock(run_dir, command=f"radmesh batch: job {job.id}") as lock:
            if not shared:
                t = time.perf_counter()
                _restore(run_dir, spec, rep)
                rep.watch(run_dir)
                res["timings"]["restore"] = time.perf_counter() - t
            summary = run_finished(run_dir)
            if summary is None:
                summary = _drive(job, run_dir, local, spec, rep, res, lock)
            res.update(epoch=int(summary["epochs"]), total=int(summary["total_epochs"]))
            res["timings"]["run"] = time.perf_counter() - t0
            t = time.perf_counter()
            res["metrics"] = evaluate_metrics(run_dir, vqa=bool(spec.get("vqa")),
                                              device=spec.get("eval_device", "cpu"))
            res["timings"]["eval"] = time.perf_counter() - t
            if not shared:
                t = time.perf_counter()
                res["archive"] = pack_folder(run_dir)
                res["digests"] = folder_digests(run_dir)
                res["timings"]["pack"] = time.perf_counter() - t
        res["status"] = "done"
    except RadmeshError as e:
        res["error"] = str(e)
    except Exception as e:  # noqa: BLE001 - a bug in one run must not stop the sweep
        res["error"] = f"{type(e).__name__}: {e}"
        rep.event("failed with an unexpected error:\n" + traceback.format_exc())
    res["guidance_loads"] = CACHE.loads
    res["encoder_loads"] = CACHE.encoder_loads
    res["timings"]["total"] = time.perf_counter() - t0
    res["ended"] = time.time()
    return res


def _node_id() -> str | None:
    try:
        import ray

        return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside a Ray worker (a direct call) there is no node
        return None


def _drive(job: Any, run_dir: Path, local: dict[str, str], spec: dict, rep: _Reporter, res: dict,
           lock: Any) -> dict:
    from radmesh.cli import run_inputs
    from radmesh.run import Run

    mesh, sel, cfg = run_inputs(job.run_args(mesh=local.get("mesh"), select=local.get("selection"),
                                             target=local.get("target"), config=local.get("config")))
    _seed_embeddings(spec)
    guidance = CACHE.get(cfg)
    if has_snapshot(run_dir):
        run = Run.resume(run_dir, guidance=guidance, lock=lock)
        res["resumed_from"] = run.epoch
        rep.event(f"resumed at epoch {run.epoch}/{run.total_epochs} from {run.resumed_from.name}")
    else:
        run = Run(mesh, sel, cfg, guidance, out_dir=run_dir, lock=lock)
    res["total"] = run.total_epochs
    rep.epoch(run.epoch, run.total_epochs)
    return run.run(lambda info: rep.epoch(info.epoch, run.total_epochs))


def evaluate_metrics(run_dir: str | Path, *, vqa: bool = False, device: str = "cpu") -> dict:
    """The ``radmesh eval`` numbers of a run folder that the batch table shows (:data:`METRIC_KEYS`),
    computed with ``radmesh.evaluate.evaluate`` (no pictures)."""
    from radmesh.evaluate import evaluate

    r = evaluate(str(run_dir), pictures=False, vqa=vqa, device=device)
    return {k: r.get(k) for k in METRIC_KEYS}
