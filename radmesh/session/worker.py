"""The optimizer worker: one ``Run`` stepped in a background thread, talking to the GUI through a
bounded queue.

Polyscope never releases the GIL, so the GUI must pace itself with ``time.sleep``; this thread
never touches polyscope. Every epoch it puts an :class:`Update` on the queue (blocking when the
queue is full, which gives backpressure); the GUI drains it with :meth:`RunWorker.poll`.

Example:
    >>> w = RunWorker(lambda: make_my_run())          # doctest: +SKIP
    >>> w.start(); w.pause(); w.resume(); w.stop()    # doctest: +SKIP
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from radmesh.run.types import EpochInfo, Snapshot

#: Layers published every epoch (cheap: a norm per vertex).
EVERY_EPOCH = ("displacement", "displacement_original", "optimizer_activity")
#: Layers published every ``costly_layers_every`` epochs: the SVD ones (``radmesh.run.layers.COSTLY``)
#: and face quality (3 ms at 23k faces, more than the three above together).
PERIODIC = ("scale", "rotation_angle", "face_quality")
#: Layers that only change at a remesh (published with every connectivity change).
AT_REMESH = ("selection", "face_origin", "preserved")


#: Kinds after which a worker sends nothing more.
FINAL = ("stopped", "done", "error")
#: Seconds an update waits on a full queue once Stop was asked (or, for a final update, at all)
#: before the queue gives way: a live frame is dropped, a final update drops the oldest queued one.
#: A GUI that still drains (at >= 2 frames a second) loses nothing; one that is gone delays Stop
#: or the end of a run by a few of these.
STOP_PATIENCE = 0.5


def put_with_backpressure(q: Any, u: "Update", stopping: Callable[[], bool],
                          patience: float = STOP_PATIENCE) -> bool:
    """Put ``u`` on the bounded queue ``q``, waiting while it is full (backpressure).

    Every producer of updates goes through this one rule: a live update waits as long as the
    consumer drains, unless Stop was asked (``stopping()``) and the queue stayed full for
    ``patience`` seconds since then, when it is dropped; a final update (:data:`FINAL`, or any
    update but an epoch while stopping) waits ``patience`` seconds, then drops the oldest queued
    update to make room, so that neither Stop nor the end of a run can deadlock on a consumer that
    has gone.

    Parameters
    ----------
    q : a bounded queue with ``put(item, timeout=...)`` raising :class:`queue.Full` and
        ``get_nowait()`` raising :class:`queue.Empty` (``queue.Queue`` or ``multiprocessing.Queue``).
    u : the update. stopping : whether Stop was asked. patience : seconds (see above).

    Returns
    -------
    bool: True if ``u`` was queued, False if it was dropped.

    Example
    -------
    >>> q = queue.Queue(maxsize=1)
    >>> put_with_backpressure(q, Update("epoch", 1), lambda: True, patience=0.0)
    True
    >>> put_with_backpressure(q, Update("epoch", 2), lambda: True, patience=0.0)
    False
    >>> put_with_backpressure(q, Update("done", 2), lambda: True, patience=0.0), q.get_nowait().kind
    (True, 'done')
    """
    since: float | None = None
    while True:
        try:
            q.put(u, timeout=0.05)
            return True
        except queue.Full:
            stop = stopping()
            if not (stop or u.kind in FINAL):
                since = None
                continue                      # backpressure: the consumer sets the pace
            now = time.perf_counter()
            since = now if since is None else since
            if now - since < patience:
                continue
            if u.kind == "epoch":
                return False                  # stopping and nobody drains: drop live frames
            try:                              # make room for the final message: drop the oldest
                q.get_nowait()
            except queue.Empty:
                pass


@dataclass
class Update:
    """One message from the worker.

    ``kind`` is one of ``"started"`` (the run was built; snapshot 0 exists), ``"epoch"``,
    ``"stopped"`` (Stop was honoured and a checkpoint saved), ``"done"`` (all epochs ran and the run
    was finished) or ``"error"`` (``message`` holds the error).

    Shapes: ``vertices (V,3) float64`` (the run's normalized frame), ``faces (F,3) int64`` or None
    when the connectivity did not change since the previous update, ``selection (V,) bool`` or
    None likewise, ``renders (n,H,W,3) uint8`` or None.

    ``layers``: attribute layers of this epoch (``radmesh.run.layers``: ``(V,)`` or ``(F,)``
    float64 arrays over the mesh of this update). At every connectivity change (and in the
    ``"started"`` update) all of them, so after a remesh every published layer matches the new
    mesh; between remeshes the :data:`EVERY_EPOCH` ones every epoch and the :data:`PERIODIC` ones
    every ``RunWorker.costly_layers_every`` epochs (the :data:`AT_REMESH` ones cannot change
    between remeshes). ``original_xyz (V,3)`` (normalized frame) with every connectivity change,
    else None; ``layer_seconds``: what computing these layers cost the worker thread.
    """

    kind: str
    epoch: int = 0
    total_epochs: int = 0
    info: EpochInfo | None = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    selection: np.ndarray | None = None
    renders: np.ndarray | None = None
    snapshot: Snapshot | None = None
    elapsed: float = 0.0
    message: str = ""
    summary: dict | None = None
    layers: dict | None = None
    original_xyz: np.ndarray | None = None
    layer_seconds: float = 0.0


@dataclass
class _ConsumerSide:
    """What either worker (thread or process) takes and what the GUI thread calls on it: the
    options below (documented on :class:`RunWorker`), their validation and the worker's counters,
    pause/resume, elapsed time, polling and joining. Subclasses set ``updates`` (a queue), ``_go``
    (a threading or multiprocessing Event: set = stepping), ``alive``, ``_thread`` and ``_t0``."""

    make_run: Callable[[], Any]
    queue_size: int = 4
    torch_threads: int | None = None
    on_started: Callable[[Any], None] | None = None
    on_snapshot: Callable[[Any, Snapshot], None] | None = None
    on_finished: Callable[[Any, str], None] | None = None
    finish_on_done: bool = True
    publish_layers: bool = True
    costly_layers_every: int = 5
    updates: queue.Queue = field(init=False)
    run: Any = field(init=False, default=None)
    error: str | None = field(init=False, default=None)
    state: str = field(init=False, default="idle")   # idle|starting|running|paused|stopped|done|error

    def __post_init__(self) -> None:
        if self.queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if self.costly_layers_every < 1:
            raise ValueError("costly_layers_every must be >= 1")
        self.layer_seconds = 0.0     # total spent computing published layers
        self.step_seconds = 0.0      # total spent in run.step()
        self.put_seconds = 0.0       # total blocked on a full queue (backpressure from the GUI)
        self.snapshot_seconds = 0.0  # total spent on snapshots (autosave, or the child's run state)
        self.epochs_stepped = 0
        self.waiting = False         # True while the run idles in a pause (no epoch in flight)
        self._paused_time = 0.0
        self._pause_start: float | None = None

    def pause(self) -> None:
        """Stop stepping after the current epoch (the thread or child process stays alive)."""
        if self.alive and self._go.is_set():
            self._go.clear()
            self._pause_start = time.perf_counter()
            if self.state == "running":
                self.state = "paused"

    def resume(self) -> None:
        if not self._go.is_set():
            if self._pause_start is not None:
                self._paused_time += time.perf_counter() - self._pause_start
                self._pause_start = None
            self._go.set()
            if self.state == "paused":
                self.state = "running"

    @property
    def elapsed(self) -> float:
        """Seconds since start, not counting pauses."""
        if self._thread is None:
            return 0.0
        paused = self._paused_time + (time.perf_counter() - self._pause_start
                                      if self._pause_start is not None else 0.0)
        return time.perf_counter() - self._t0 - paused

    def poll(self, max_items: int | None = None) -> list[Update]:
        """Non-blocking: every update waiting in the queue (at most ``max_items``), oldest first."""
        out: list[Update] = []
        while max_items is None or len(out) < max_items:
            try:
                out.append(self.updates.get_nowait())
            except queue.Empty:
                break
        return out

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)


@dataclass
class RunWorker(_ConsumerSide):
    """Steps a run in a daemon thread.

    Args:
        make_run: builds the run (called in the worker thread, so slow preprocessing and model
            loading never freeze the GUI). Must return an object with the ``Run`` interface.
        queue_size: bound of the update queue.
        torch_threads: if set, ``torch.set_num_threads`` is called with it in the worker before
            building the run (1 is best on small machines: it leaves a core for rendering).
        on_started / on_snapshot / on_finished: hooks called **in the worker thread** (used by the
            session for autosave) with ``(run)``, ``(run, snapshot)`` and ``(run, kind)``.
        finish_on_done: call ``run.finish()`` when the last epoch is done.
        publish_layers: publish attribute layers with the updates (``Update.layers``).
        costly_layers_every: publish the :data:`PERIODIC` layers (scale and rotation need an SVD
            per vertex, face quality is the dearest of the rest) every this many epochs (and at
            every remesh); the :data:`EVERY_EPOCH` ones go out every epoch.
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        self.updates = queue.Queue(maxsize=self.queue_size)
        self._go = threading.Event()
        self._go.set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0

    # ---- control (any thread) -------------------------------------------------------------
    def start(self) -> "RunWorker":
        """Start the thread (once)."""
        if self._thread is not None:
            raise RuntimeError("this worker was already started; make a new one")
        self.state = "starting"
        self._t0 = time.perf_counter()
        self._thread = threading.Thread(target=self._main, name="radmesh-run", daemon=True)
        self._thread.start()
        return self

    def stop(self, wait: bool = True, timeout: float | None = 120.0) -> None:
        """Ask the run to stop after the current epoch, save a checkpoint and end the thread.

        With ``wait`` this joins the thread. A full queue cannot deadlock the stop: once stopping,
        the worker drops live frames it cannot enqueue (read what is left with :meth:`poll`)."""
        self._stop.set()
        self._go.set()
        if wait and self._thread is not None:
            end = None if timeout is None else time.perf_counter() + timeout
            while self._thread.is_alive():
                self._thread.join(0.05)
                if end is not None and time.perf_counter() > end:
                    break

    @property
    def paused(self) -> bool:
        return not self._go.is_set()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ---- the thread ---------------------------------------------------------------------------
    def _put(self, u: Update) -> None:
        t = time.perf_counter()
        try:
            put_with_backpressure(self.updates, u, self._stop.is_set)
        finally:
            self.put_seconds += time.perf_counter() - t

    def _layers(self, run: Any, full: bool, periodic: bool = False,
                snapshot: Snapshot | None = None) -> tuple[dict | None, float]:
        if not self.publish_layers or not hasattr(run, "layers"):
            return None, 0.0
        t = time.perf_counter()
        if full and snapshot is not None and set(snapshot.layers) >= set((*EVERY_EPOCH, *PERIODIC, *AT_REMESH)):
            V = np.asarray(run.vertices)
            if snapshot.vertices.shape == V.shape and np.array_equal(snapshot.vertices, V):
                # the run just snapshotted this very state: its layers are already computed
                dt = time.perf_counter() - t
                self.layer_seconds += dt
                return dict(snapshot.layers), dt
        names = (*EVERY_EPOCH, *PERIODIC, *AT_REMESH) if full else EVERY_EPOCH + (PERIODIC if periodic else ())
        out = run.layers(names)
        dt = time.perf_counter() - t
        self.layer_seconds += dt
        return out, dt

    @staticmethod
    def _oxyz(run: Any) -> np.ndarray | None:
        o = getattr(run, "original_xyz", None)
        return None if o is None else np.array(o, dtype=np.float64)

    def _main(self) -> None:
        try:
            if self.torch_threads is not None:
                import torch
                torch.set_num_threads(int(self.torch_threads))
            run = self.make_run()
            self.run = run
            if self.on_started is not None:
                self.on_started(run)
            snaps = list(run.snapshots)
            self.state = "paused" if self.paused else "running"
            layers, lt = self._layers(run, True, snapshot=snaps[-1] if snaps else None)
            self._put(Update("started", run.epoch, run.total_epochs, None,
                             np.array(run.vertices, dtype=np.float64), np.array(run.faces),
                             np.array(run.selection), None, snaps[-1] if snaps else None,
                             self.elapsed, layers=layers, original_xyz=self._oxyz(run), layer_seconds=lt))
            n_snap = len(snaps)
            n_faces = int(np.asarray(run.faces).shape[0])
            while not run.done:
                while not self._go.wait(0.05):
                    self.waiting = True
                    if self._stop.is_set():
                        break
                self.waiting = False
                if self._stop.is_set():
                    break
                ts = time.perf_counter()
                info = run.step()
                self.step_seconds += time.perf_counter() - ts
                self.epochs_stepped += 1
                snaps = run.snapshots
                new_snap = snaps[-1] if len(snaps) > n_snap else None
                n_snap = len(snaps)
                F = np.asarray(run.faces)
                changed = info.remeshed or F.shape[0] != n_faces or new_snap is not None
                n_faces = F.shape[0]
                if new_snap is not None and self.on_snapshot is not None:
                    t_snap = time.perf_counter()
                    self.on_snapshot(run, new_snap)
                    self.snapshot_seconds += time.perf_counter() - t_snap
                renders = run.latest_renders
                layers, lt = self._layers(run, changed, run.epoch % self.costly_layers_every == 0, new_snap)
                self._put(Update("epoch", run.epoch, run.total_epochs, info,
                                 np.array(run.vertices, dtype=np.float64),
                                 np.array(F) if changed else None,
                                 np.array(run.selection) if changed else None,
                                 None if renders is None else np.array(renders), new_snap,
                                 self.elapsed, layers=layers,
                                 original_xyz=self._oxyz(run) if changed else None, layer_seconds=lt))
            if run.done and not self._stop.is_set():
                summary = run.finish() if self.finish_on_done else None
                self.state = "done"
                if self.on_finished is not None:
                    self.on_finished(run, "done")
                self._put(Update("done", run.epoch, run.total_epochs, elapsed=self.elapsed,
                                 summary=summary))
            else:
                run.save()
                self.state = "stopped"
                if self.on_finished is not None:
                    self.on_finished(run, "stopped")
                self._put(Update("stopped", run.epoch, run.total_epochs, elapsed=self.elapsed))
        except Exception as e:  # reported to the GUI, never a silent dead thread
            self.error = f"{type(e).__name__}: {e}"
            self.state = "error"
            if self.on_finished is not None and self.run is not None:
                try:
                    self.on_finished(self.run, "error")
                except Exception:  # the original error is the one to report
                    pass
            self._put(Update("error", message=self.error + "\n" + traceback.format_exc(limit=6)))
