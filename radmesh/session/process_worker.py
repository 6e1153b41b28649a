"""The optimizer worker in a child process: one ``Run`` built and stepped in a ``spawn``-ed process,
talking to the GUI through bounded ``multiprocessing`` queues.

Why: polyscope holds the GIL for every frame (15-45 ms a frame under software GL), which
starves a worker *thread*. A child process has its own interpreter and GIL, so the GUI's frames
cost the optimizer only CPU, never the lock.

Same interface as :class:`radmesh.session.RunWorker` (``start``, ``pause``, ``resume``, ``stop``,
``poll``, ``alive``, ``paused``, ``waiting``, ``state``, ``error``, ``elapsed``, ``epochs_stepped``,
``step_seconds``, ``layer_seconds``, ``run``, ``updates``) and the same :class:`Update` messages,
so the viewer and the session drive either. Differences:

* ``make_run`` must be picklable (a module-level function or a dataclass with ``__call__``): it
  is sent to the child, which calls it there. Closures and lambdas raise :class:`RunError` at
  :meth:`ProcessRunWorker.start`.
* ``run`` is a :class:`RunMirror` in the parent: the run's state as of the latest message (the
  vertices and faces of the newest update, every snapshot, the normalization, and at the start,
  at every snapshot and at the end the full state: selection, face origins, all layers). The
  hooks ``on_started`` / ``on_snapshot`` / ``on_finished`` receive this mirror and run **in the
  parent** (a receiver thread), so the session's own bookkeeping (``session.json``,
  ``result.npz``) stays in the parent; the run writes its own folder (snapshots, checkpoint)
  from the child, atomically, as always.
* Pause/Resume/Stop travel over ``multiprocessing`` events; Stop saves the run's checkpoint in the
  child, exactly as the thread worker does. A child that dies without a last word (killed,
  crashed, failed to import) becomes an ``"error"`` update; :meth:`terminate` (also called by
  ``stop`` when its timeout passes) ends a child that does not answer.

Example:
    >>> w = ProcessRunWorker(MyPicklableRunFactory(...), torch_threads=1)   # doctest: +SKIP
    >>> w.start(); w.pause(); w.resume(); w.stop()                           # doctest: +SKIP
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from radmesh.errors import RunError
from radmesh.run.types import Snapshot
from radmesh.session.worker import (AT_REMESH, EVERY_EPOCH, FINAL, PERIODIC, RunWorker, Update, _ConsumerSide,
                                    put_with_backpressure)

_ALL = (*EVERY_EPOCH, *PERIODIC, *AT_REMESH)


@dataclass
class MirrorState:
    """What a :class:`RunMirror` shows of a run at one moment, sent from the child (picklable);
    the resumable state of a run is :class:`radmesh.run.RunState`.

    Shapes: ``vertices (V,3) float64`` (normalized frame), ``faces (F,3) int64``,
    ``selection (V,) bool``, ``face_origin (F,) int64``, ``original_xyz (V,3) float64`` or None,
    ``layer_values``: every attribute layer of this state; ``original_vertices (V0,3)`` and
    ``snapshots`` only in the first state of a run (None later)."""

    epoch: int
    total_epochs: int
    seconds: float
    normalization: Any
    vertices: np.ndarray
    faces: np.ndarray
    selection: np.ndarray
    face_origin: np.ndarray
    original_xyz: np.ndarray | None
    layer_values: dict[str, np.ndarray] | None
    original_vertices: np.ndarray | None = None
    snapshots: list[Snapshot] | None = None


@dataclass
class RunMirror:
    """The parent's view of a run stepped in a child process: the interface the session's hooks
    and the viewer read from a ``Run`` (``epoch``, ``total_epochs``, ``seconds``, ``normalization``,
    ``vertices``, ``faces``, ``selection``, ``face_origin``, ``original_xyz``,
    ``original_vertices``, ``snapshots``, ``layers(names)``, ``done``: the
    :class:`radmesh.run.protocols.RunLike` protocol), kept up to date by the worker's receiver
    thread."""

    epoch: int = 0
    total_epochs: int = 0
    seconds: float = 0.0
    normalization: Any = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    selection: np.ndarray | None = None
    face_origin: np.ndarray | None = None
    original_xyz: np.ndarray | None = None
    original_vertices: np.ndarray | None = None
    snapshots: list[Snapshot] = field(default_factory=list)
    layer_values: dict[str, np.ndarray] = field(default_factory=dict)

    def apply(self, s: MirrorState) -> None:
        """Take a full state from the child."""
        self.epoch, self.total_epochs, self.seconds = s.epoch, s.total_epochs, s.seconds
        self.normalization = s.normalization
        self.vertices, self.faces, self.selection = s.vertices, s.faces, s.selection
        self.face_origin, self.original_xyz = s.face_origin, s.original_xyz
        if s.layer_values is not None:
            self.layer_values = dict(s.layer_values)
        if s.original_vertices is not None:
            self.original_vertices = s.original_vertices
        if s.snapshots is not None:
            self.snapshots = list(s.snapshots)

    def layers(self, names: Any = None) -> dict[str, np.ndarray]:
        """The layers of the latest full state (all of them, or those in ``names``)."""
        if names is None:
            return dict(self.layer_values)
        return {k: self.layer_values[k] for k in names if k in self.layer_values}

    @property
    def done(self) -> bool:
        return self.epoch >= self.total_epochs


def _run_state(run: Any, layers: dict | None, first: bool) -> MirrorState:
    if layers is None or not set(layers) >= set(_ALL):
        layers = run.layers() if hasattr(run, "layers") else None
    fo = getattr(run, "face_origin", None)
    ox = getattr(run, "original_xyz", None)
    ov = getattr(run, "original_vertices", None) if first else None
    return MirrorState(int(run.epoch), int(run.total_epochs), float(getattr(run, "seconds", 0.0)),
                    getattr(run, "normalization", None), np.array(run.vertices, np.float64),
                    np.array(run.faces, np.int64), np.array(run.selection, bool),
                    np.full(len(run.faces), -1, np.int64) if fo is None else np.array(fo, np.int64),
                    None if ox is None else np.array(ox, np.float64), layers,
                    None if ov is None else np.array(ov, np.float64),
                    list(run.snapshots) if first else None)


class _ChildQueue:
    """What the child's :class:`RunWorker` puts into: tags each update with the worker's counters
    and, after a hook fired, the run's full state; forwards to the bounded ``mp.Queue``."""

    def __init__(self, q: Any, worker: "_ChildWorker") -> None:
        self.q, self.w = q, worker
        self._cached: tuple[Update, MirrorState | None] | None = None

    def put(self, u: Update, timeout: float | None = None) -> None:
        w = self.w
        state = None
        if w.hook is not None:
            if self._cached is None or self._cached[0] is not u:     # once per update, not per retry
                t = time.perf_counter()
                try:
                    st = _run_state(w.hook, u.layers, first=u.kind == "started")
                except Exception:   # a broken run (the error path): the update still goes out
                    st = None
                w.state_seconds += time.perf_counter() - t
                self._cached = (u, st)
            state = self._cached[1]
        stats = {"epochs_stepped": w.epochs_stepped, "step_seconds": w.step_seconds,
                 "layer_seconds": w.layer_seconds, "put_seconds": w.put_seconds,
                 "state_seconds": w.state_seconds, "state": w.state}
        self.q.put(("update", u, stats, state), timeout=timeout)   # raises queue.Full like queue.Queue
        w.hook, self._cached = None, None

    def get_nowait(self) -> Any:
        return self.q.get_nowait()


class _ChildWorker(RunWorker):
    """The thread worker's loop, run on the child's main thread with mp events and queue."""

    def __post_init__(self) -> None:
        self.hook: Any = None
        self.state_seconds = 0.0     # total spent gathering full run states for the parent
        self._waiting = False
        self._wait_t: float | None = None
        self._waited = 0.0
        super().__post_init__()

    @property
    def waiting(self) -> bool:  # type: ignore[override]
        return self._waiting

    @waiting.setter
    def waiting(self, value: bool) -> None:
        if value and not self._waiting:
            self._wait_t = time.perf_counter()
            self._mpq.put(("waiting", True))      # after every epoch update: FIFO order
        elif not value and self._waiting:
            if self._wait_t is not None:
                self._waited += time.perf_counter() - self._wait_t
            self._wait_t = None
            self._mpq.put(("waiting", False))
        self._waiting = value

    @property
    def elapsed(self) -> float:  # type: ignore[override]
        """Seconds since the child started stepping, not counting paused waits."""
        w = self._waited + (time.perf_counter() - self._wait_t if self._wait_t is not None else 0.0)
        return time.perf_counter() - self._t0 - w

    def attach(self, q: Any, go: Any, stop: Any) -> None:
        self._mpq = q
        self.updates = _ChildQueue(q, self)       # type: ignore[assignment]
        self._go, self._stop = go, stop
        self._t0 = time.perf_counter()


def _child_main(make_run: Any, q: Any, go: Any, stop: Any, opts: dict) -> None:
    """Entry point of the child process (importing this module imported radmesh first, so
    ``OMP_WAIT_POLICY=PASSIVE`` is set before torch loads)."""
    import radmesh  # noqa: F401 - the OpenMP wait policy, before torch

    w = _ChildWorker(make_run, queue_size=1, torch_threads=opts.get("torch_threads"),
                     finish_on_done=opts.get("finish_on_done", True),
                     publish_layers=opts.get("publish_layers", True),
                     costly_layers_every=opts.get("costly_layers_every", 5))
    w.on_started = lambda run: setattr(w, "hook", run)
    w.on_snapshot = lambda run, snap: setattr(w, "hook", run)
    w.on_finished = lambda run, kind: setattr(w, "hook", run)
    w.attach(q, go, stop)
    w._main()
    q.close()
    q.join_thread()          # everything is in the pipe before the process ends


@dataclass
class ProcessRunWorker(_ConsumerSide):
    """Steps a run in a ``spawn``-ed child process (see the module docstring).

    Args:
        make_run: a **picklable** callable building the run in the child.
        queue_size: bound of the update queues (child → parent pipe and the parent's queue).
        torch_threads: ``torch.set_num_threads`` in the child before building the run.
        on_started / on_snapshot / on_finished: hooks called in the parent's receiver thread with
            ``(mirror)``, ``(mirror, snapshot)`` and ``(mirror, kind)`` (a :class:`RunMirror`).
        finish_on_done, publish_layers, costly_layers_every: as :class:`RunWorker`.
        start_timeout: seconds the child may take to build the run (spawn, imports, model load)
            before it counts as hung and is terminated with an ``"error"`` update (None: no limit).
    """

    start_timeout: float | None = 600.0

    def __post_init__(self) -> None:
        super().__post_init__()      # the counters mirror the child's (put: its pipe; snapshot: run states)
        self.updates = queue.Queue(maxsize=self.queue_size)
        self._ctx = mp.get_context("spawn")
        self._q = self._ctx.Queue(maxsize=self.queue_size)
        self._go = self._ctx.Event()
        self._go.set()
        self._stop = self._ctx.Event()
        self._local_stop = threading.Event()
        self._proc: Any = None
        self._thread: threading.Thread | None = None
        self._t0 = 0.0

    # ---- control (parent) ----------------------------------------------------------------------
    def start(self) -> "ProcessRunWorker":
        """Spawn the child and the receiver thread (once). Raises :class:`RunError` if
        ``make_run`` cannot be sent to a process."""
        if self._proc is not None:
            raise RuntimeError("this worker was already started; make a new one")
        try:
            pickle.dumps(self.make_run)
        except Exception as e:
            raise RunError(f"the process worker needs a picklable run factory (a module-level function "
                           f"or a dataclass with __call__, not a closure or lambda): {type(e).__name__}: {e}; "
                           f"use worker='thread' for closures") from e
        opts = {"torch_threads": self.torch_threads, "finish_on_done": self.finish_on_done,
                "publish_layers": self.publish_layers, "costly_layers_every": self.costly_layers_every}
        self._proc = self._ctx.Process(target=_child_main, args=(self.make_run, self._q, self._go, self._stop, opts),
                                       name="radmesh-run", daemon=True)
        self.state = "starting"
        self._t0 = time.perf_counter()
        try:
            self._proc.start()
        except Exception as e:
            self.state = "error"
            raise RunError(f"could not start the worker process: {type(e).__name__}: {e}") from e
        self._thread = threading.Thread(target=self._receive, name="radmesh-run-receiver", daemon=True)
        self._thread.start()
        return self

    def stop(self, wait: bool = True, timeout: float | None = 120.0) -> None:
        """Ask the run to stop after the current epoch and save a checkpoint (in the child).

        With ``wait``, waits until the child has ended and its last update was received; if that
        takes longer than ``timeout`` the child is terminated (an ``"error"`` update says so)."""
        self._stop.set()
        self._local_stop.set()
        self._go.set()
        if wait and self._thread is not None:
            end = None if timeout is None else time.perf_counter() + timeout
            while self._thread.is_alive():
                self._thread.join(0.05)
                if end is not None and time.perf_counter() > end:
                    self.terminate()
                    break

    def terminate(self, timeout: float = 10.0) -> None:
        """Kill the child now (no checkpoint is saved) and wait for the receiver to report it."""
        if self._proc is not None and self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.kill()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def paused(self) -> bool:
        return not self._go.is_set()

    @property
    def alive(self) -> bool:
        """True until the child has ended and its last update was received."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    # ---- the receiver thread (parent) ------------------------------------------------------------
    def _forward(self, u: Update) -> None:
        put_with_backpressure(self.updates, u, self._local_stop.is_set)

    def _hook(self, fn: Callable[..., None] | None, *args: Any) -> None:
        if fn is None:
            return
        try:
            fn(*args)
        except Exception as e:  # bookkeeping must not kill the receiver; report it
            self.error = self.error or f"{type(e).__name__} in a session hook: {e}"

    def _handle(self, u: Update, stats: dict, state: MirrorState | None) -> None:
        self.epochs_stepped = int(stats["epochs_stepped"])
        self.step_seconds = float(stats["step_seconds"])
        self.layer_seconds = float(stats["layer_seconds"])
        self.put_seconds = float(stats.get("put_seconds", 0.0))
        self.snapshot_seconds = float(stats.get("state_seconds", 0.0))
        if u.kind == "started":
            m = RunMirror()
            if state is not None:
                m.apply(state)
            self.run = m
            self._hook(self.on_started, m)
            if self.state == "starting":
                self.state = "paused" if self.paused else "running"
        m = self.run
        if m is not None and u.kind == "epoch":
            m.epoch, m.total_epochs = u.epoch, u.total_epochs
            if u.vertices is not None:
                m.vertices = u.vertices
            if u.faces is not None:
                m.faces = u.faces
            if u.snapshot is not None:
                m.snapshots.append(u.snapshot)
            if state is not None:
                m.apply(state)
            if u.snapshot is not None:
                self._hook(self.on_snapshot, m, u.snapshot)
        if u.kind in FINAL:
            if m is not None and state is not None:
                m.apply(state)
            if u.kind == "error":
                self.error = u.message.splitlines()[0] if u.message else "the worker process failed"
                self.state = "error"
            else:
                self.state = u.kind
            if m is not None and (u.kind != "error" or state is not None):
                self._hook(self.on_finished, m, u.kind)
        self._forward(u)

    def _receive(self) -> None:
        started = False
        try:
            while True:
                try:
                    msg = self._q.get(timeout=0.1)
                except queue.Empty:
                    if self._proc.is_alive():
                        if (not started and self.start_timeout is not None
                                and time.perf_counter() - self._t0 > self.start_timeout):
                            self._proc.terminate()
                            self._proc.join(5.0)
                            self._died(f"the worker process did not build the run within {self.start_timeout:g} s")
                            return
                        continue
                    try:                     # the child ended: anything it flushed last?
                        msg = self._q.get(timeout=0.5)
                    except queue.Empty:
                        self._died(f"the worker process ended without a final update (exit code "
                                   f"{self._proc.exitcode})")
                        return
                if msg[0] == "waiting":
                    self.waiting = bool(msg[1])
                    continue
                _, u, stats, state = msg
                started = started or u.kind == "started"
                self._handle(u, stats, state)
                if u.kind in FINAL:
                    break
            self._proc.join(10.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5.0)
        except Exception as e:  # a broken pipe or an unpicklable message: report, never hang
            self._died(f"{type(e).__name__} receiving from the worker process: {e}\n{traceback.format_exc(limit=4)}")
            if self._proc.is_alive():
                self._proc.terminate()
        finally:
            self.waiting = False

    def _died(self, message: str) -> None:
        self.error = message.splitlines()[0]
        self.state = "error"
        if self.run is not None:
            self._hook(self.on_finished, self.run, "error")
        self._forward(Update("error", self.run.epoch if self.run is not None else 0,
                             self.run.total_epochs if self.run is not None else 0, message=message))
