"""``Run``: one edit, i.e. one remesh-aware optimization, advanced one epoch at a time.

The loop of the paper (docs/architecture.md, "One epoch"), in the order one epoch runs it::

    x      = deformer(q)                         # local Procrustes + global Poisson/ARAP solve
    images = render(x, 8 random views)           # differentiable rasterizer
    2 × { L = guidance.loss(images); L.backward(); Adam step }   # g1, then g1+g2 (no zero between)
    every N epochs and at the last one: remesh x inside the selection, carry the Adam moments and
    the original-surface xyz through it as barycentric attributes, reset q, rebuild the deformer.

The CLI and the viewer drive the same object: ``while not run.done: run.step()``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch

from radmesh.device import resolve_device
from radmesh.errors import MeshError, RunError
from radmesh.run.adam import Adam
from radmesh.run.lock import RunLock
from radmesh.run.schema import (CHECKPOINT, SNAPSHOT_DIR, parse_snapshot_name, remove, set_aside,
                                snapshot_files, snapshot_name)
from radmesh.run.state import RunState, read_state, state_arrays, write_state
from radmesh.run.types import EpochInfo, Snapshot
from radmesh.schedule import Schedule
from radmesh.selection import selection_mask

if TYPE_CHECKING:
    from radmesh.config import RunConfig
    from radmesh.guidance.base import Guidance
    from radmesh.mesh import Mesh
    from radmesh.mesh.normalize import Normalization


def _mesh_arrays(mesh: Any) -> tuple[np.ndarray, np.ndarray, str | None]:
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        V, F, src = mesh.vertices, mesh.faces, getattr(mesh, "source_path", None)
    else:
        V, F = mesh
        src = None
    V = np.ascontiguousarray(np.asarray(V, dtype=np.float64))
    F = np.ascontiguousarray(np.asarray(F, dtype=np.int64))
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"expected vertices (V,3) and faces (F,3), got {V.shape} and {F.shape}")
    if len(V) == 0 or len(F) == 0:
        raise MeshError("the mesh is empty (no vertices or no faces)")
    if not np.isfinite(V).all():
        bad = np.flatnonzero(~np.isfinite(V).all(1))[:10]
        raise MeshError(f"vertices {bad.tolist()} have NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"face indices must lie in [0, {len(V) - 1}], found {F.min()}..{F.max()}")
    return V, F, (str(src) if src is not None else None)


def _hold(out_dir: str | Path | None, lock: RunLock | None) -> RunLock | None:
    """Take the lock of ``out_dir`` unless ``lock`` (already held for it) is given; returns the lock
    taken here (which the run then owns), or None."""
    if out_dir is None:
        return None
    if lock is not None:
        if not lock.held or Path(lock.directory).resolve() != Path(out_dir).resolve():
            raise RunError(f"the lock passed for {out_dir} is not held for that folder")
        return None
    return RunLock(out_dir).acquire()


class _Remeshed(NamedTuple):
    vertices: np.ndarray
    faces: np.ndarray
    selection: np.ndarray
    face_origin: np.ndarray
    original_xyz: np.ndarray
    moments: tuple[np.ndarray, np.ndarray] | None
    target_length: float


def _remesh(config: Any, V: np.ndarray, F: np.ndarray, sel: np.ndarray, *, index: int, avglen: float,
            face_origin: np.ndarray, original_xyz: np.ndarray, original: tuple[np.ndarray, np.ndarray],
            moments: tuple[np.ndarray, np.ndarray] | None) -> _Remeshed:
    """Remesh (V,F) inside ``sel`` as remesh ``index`` (0: the initial one), carrying the original
    surface points ``original_xyz (V,3)`` and the Adam ``moments`` (each (V,6), or None) as
    barycentric attributes. ``face_origin (F,)`` maps faces to the original faces ``original``."""
    from radmesh.preprocess import remesh_target_length
    from radmesh.remesh import remesh

    rc = config.remesh
    iters = rc.init_iterations if index == 0 else rc.iterations
    # schedule "once": the single (initial) remesh goes straight to the periodic run's last target
    L = float(remesh_target_length(rc, rc.final_index(config.epochs) if rc.schedule == "once" else index,
                                   avglen))
    if rc.min_edge_px is not None:  # no finer than a few pixels of the training renders
        L = max(L, rc.min_edge_px * config.render.pixel_size())
    sizing: Any = L
    if rc.sizing == "curvature":
        from radmesh.remesh.sizing import curvature_sizing

        sizing = curvature_sizing(V, F, L, selection=sel, min_ratio=rc.sizing_min_ratio,
                                  max_ratio=rc.sizing_max_ratio)
    cols = [original_xyz] if moments is None else [moments[0], moments[1], original_xyz]
    attrs = np.concatenate(cols, axis=1).astype(np.float64)
    res = remesh(V, F, sizing, iterations=iters, selection=sel if not sel.all() else None,
                 attributes=attrs, smooth=rc.smooth)
    A = res.attributes
    oxyz = _project_to_original(A[:, -3:], res.selection, *original)
    fo = np.asarray(res.face_origin, dtype=np.int64)
    new_origin = np.where(fo >= 0, face_origin[np.clip(fo, 0, None)], -1).astype(np.int64)
    carried = (A[:, 0:6], np.clip(A[:, 6:12], 0, None)) if moments is not None else None
    return _Remeshed(np.asarray(res.vertices, dtype=np.float64), np.asarray(res.faces, dtype=np.int64),
                     np.asarray(res.selection, dtype=bool), new_origin, oxyz, carried, L)


def _project_to_original(P: np.ndarray, sel: np.ndarray, V0: np.ndarray, F0: np.ndarray) -> np.ndarray:
    """Snap interpolated original-surface points of selected vertices back onto the original mesh."""
    import igl

    P = np.array(P, dtype=np.float64)
    idx = np.flatnonzero(sel)
    if len(idx):
        _, _, C = igl.point_mesh_squared_distance(np.ascontiguousarray(P[idx]), V0, F0)
        P[idx] = C
    return P


def initial_state(mesh: Mesh | tuple[np.ndarray, np.ndarray], selection: np.ndarray | None,
                  config: RunConfig, *, normalization: Normalization | None = None,
                  user_vertices: np.ndarray | None = None) -> RunState:
    """The state of a run before its first epoch: the input normalized, inflated (local preset) and
    remeshed once (``remesh.enabled``), with Adam at zero and the RNG unseeded (``config.seed``).

    Parameters and frames as in :class:`Run`. Raises ``MeshError`` / ``SelectionError`` on bad input.
    """
    from radmesh.mesh import mean_edge_length, normalize
    from radmesh.preprocess import inflate, inflation_amount, selection_volume

    V, F, source_path = _mesh_arrays(mesh)
    sel = selection_mask(selection, len(V), require_nonempty=True)
    if normalization is None:
        Vn, normalization = normalize(V)
        Vn = np.asarray(Vn, dtype=np.float64)
        user_vertices = V.copy()  # exports write these numbers where the run keeps a vertex
    else:
        Vn = V
        if user_vertices is not None:
            user_vertices = np.array(user_vertices, dtype=np.float64)
            if user_vertices.shape != V.shape:
                raise MeshError(f"user_vertices must have the input's shape {V.shape}, got {user_vertices.shape}")
    local = not bool(sel.all())
    avglen = float(mean_edge_length(Vn, F))
    t0 = time.perf_counter()
    Vb = Vn
    volume = float(selection_volume(Vn, F, sel)) if local else None
    inflation = 0.0
    if local and config.inflate.enabled:
        ic = config.inflate
        amount = ic.amount if ic.amount is not None else inflation_amount(volume, a=ic.a, b=ic.b, cap=ic.cap)
        Vb = inflate(Vn, F, sel, amount, erode_iters=ic.erode_iters, erode_lambda=ic.erode_lambda,
                     offset_smooth_iters=ic.offset_smooth_iters, offset_lambda=ic.offset_lambda)
        inflation = float(amount)
    face_origin = np.arange(len(F), dtype=np.int64)
    original_xyz = Vn.copy()
    avglen_post_init, target_length = avglen, None
    Fb, selb = F, sel
    if config.remesh.enabled:
        ref = float(mean_edge_length(Vb, F)) if config.remesh.use_avglen == "inflated" else avglen
        r = _remesh(config, Vb, F, sel, index=0, avglen=ref, face_origin=face_origin,
                    original_xyz=original_xyz, original=(Vn, F), moments=None)
        Vb, Fb, selb, face_origin, original_xyz = r.vertices, r.faces, r.selection, r.face_origin, r.original_xyz
        avglen_post_init, target_length = float(mean_edge_length(Vb, Fb)), r.target_length
    return RunState(config=config, normalization=normalization, source_path=source_path,
                    original_vertices=Vn, original_faces=F, original_selection=sel, avglen=avglen,
                    avglen_post_init=avglen_post_init, inflation=inflation, selection_volume=volume,
                    vertices=np.ascontiguousarray(Vb, dtype=np.float64), faces=Fb, selection=selb,
                    face_origin=face_origin, original_xyz=original_xyz,
                    preprocess_seconds=time.perf_counter() - t0, last_target_length=target_length,
                    user_vertices=user_vertices)


def _newest_state(run_dir: Path) -> tuple[RunState, Path, list[tuple[Path, str]]]:
    """The latest intact state of a run folder (checkpoint or snapshot), its file, and the damaged
    files passed over on the way as (path, reason)."""
    skipped: list[tuple[Path, str]] = []
    ck_state = None
    ck = run_dir / CHECKPOINT
    if ck.exists():
        try:
            ck_state = read_state(ck)
        except RunError as e:
            skipped.append((ck, getattr(e, "reason", str(e))))
    for p in reversed(snapshot_files(run_dir)):
        epoch = parse_snapshot_name(p.name)[1]
        if ck_state is not None and ck_state.epoch >= epoch:
            break
        try:
            return read_state(p), p, skipped
        except RunError as e:
            skipped.append((p, getattr(e, "reason", str(e))))
    if ck_state is not None:
        return ck_state, ck, skipped
    if skipped:
        raise RunError(f"no intact state to resume {run_dir} from: "
                       + "; ".join(f"{p.name}: {why}" for p, why in skipped))
    raise RunError(f"{run_dir} holds no snapshot or checkpoint to resume from (expected "
                   f"{run_dir / SNAPSHOT_DIR}/rmsh*-epoch*.npz)")


class Run:
    """One remesh-aware optimization. See the module docstring for the loop.

    Parameters
    ----------
    mesh : radmesh.mesh.Mesh or (V (V,3), F (F,3)) arrays, in the user's units.
    selection : (V,) bool or None. None (or all True) means a global deformation.
    config : radmesh.config.RunConfig.
    guidance : a radmesh.guidance Guidance (``loss(images, epoch=, cameras=, lights=, alpha=)``).
    out_dir : where to write snapshots, log and outputs (None: nothing is written).
    normalization : None to normalize the input here; a ``Normalization`` when the input is already
        in that normalized frame (branches from a snapshot), so exports still map to user units.
    user_vertices : (V,3) float64 or None; with ``normalization``, the input's vertices in the user's
        units as the user has them (a branch's base as exported), so exports write these numbers
        for the vertices the run keeps. Without ``normalization`` the loaded mesh is the user's.
    lock : the held ``RunLock`` of ``out_dir`` (the caller keeps and releases it), or None: the run
        takes the lock itself (``RunLocked`` if another writer has it) and releases it in
        :meth:`finish` / :meth:`close`.

    Every run, fresh or resumed, is entered from a ``RunState`` (``initial_state`` for a fresh one,
    a snapshot or checkpoint for :meth:`resume`, :meth:`from_state` for any other).

    Example
    -------
    >>> run = Run((V, F), sel, RunConfig.preset("local"), guidance, out_dir="runs/x")  # doctest: +SKIP
    >>> while not run.done:                                                            # doctest: +SKIP
    ...     run.step()
    >>> run.finish()                                                                   # doctest: +SKIP
    """

    def __init__(self, mesh: Mesh | tuple[np.ndarray, np.ndarray], selection: np.ndarray | None,
                 config: RunConfig, guidance: Guidance, *,
                 out_dir: str | Path | None = None, normalization: Normalization | None = None,
                 user_vertices: np.ndarray | None = None, lock: RunLock | None = None) -> None:
        config.validate()
        resolve_device(config.device)  # a bad device fails before the preprocessing
        own = _hold(out_dir, lock)
        try:
            state = initial_state(mesh, selection, config, normalization=normalization,
                                  user_vertices=user_vertices)
            self._enter(state, guidance, out_dir, own or lock)
            self._take_snapshot(index=0, epoch=0)
            self._write_config()
        except BaseException:
            if own is not None:
                own.release()
            raise
        self._own_lock = own

    @classmethod
    def from_state(cls, state: RunState, guidance: Guidance, *, out_dir: str | Path | None = None,
                   lock: RunLock | None = None) -> "Run":
        """A run that continues from ``state`` (between two epochs), writing to ``out_dir``.

        ``lock``: the held ``RunLock`` of ``out_dir``, or None to take one here (released by
        :meth:`finish` or :meth:`close`)."""
        own = _hold(out_dir, lock)
        self = cls.__new__(cls)
        try:
            self._enter(state, guidance, out_dir, own or lock)
        except BaseException:
            if own is not None:
                own.release()
            raise
        self._own_lock = own
        return self

    # ------------------------------------------------------------------ set-up helpers
    def _enter(self, state: RunState, guidance: Guidance, out_dir: str | Path | None, lock: RunLock | None,
               *, attach: bool = True) -> None:
        """Make this object the run of ``state``: the one place where a run's fields are set."""
        config = state.config
        self.config = config
        self.device = resolve_device(config.device)
        self.guidance = guidance
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self._lock = lock
        self.total_epochs = int(config.epochs)
        oc = config.optim
        self._lr = Schedule.parse(oc.lr_schedule) if oc.lr_schedule else Schedule.parse(repr(float(oc.lr)))
        self._target_schedule = Schedule.parse(config.remesh.target_schedule)
        self.normalization = state.normalization
        if attach:
            self._attach_guidance()  # once per run: the guidance maps its reference into this frame
        self.source_path = state.source_path
        self.original_vertices = state.original_vertices
        self.original_faces = state.original_faces
        self.original_selection = state.original_selection
        self.user_vertices = state.user_vertices
        self.local = not bool(state.original_selection.all())
        self.avglen = float(state.avglen)
        self.avglen_post_init = float(state.avglen_post_init)
        self.inflation = float(state.inflation)
        self.selection_volume = state.selection_volume
        self.face_origin = state.face_origin
        self.original_xyz = state.original_xyz
        self.epoch = int(state.epoch)
        self.remesh_count = int(state.remesh_count)
        self.history: list[EpochInfo] = list(state.history)
        self.snapshots: list[Snapshot] = list(state.snapshots)
        self.nan_grad_total = int(state.nan_grad_total)
        self.seconds = float(state.seconds)
        self.preprocess_seconds = float(state.preprocess_seconds)
        self.last_target_length = state.last_target_length
        self._avglen_inflated: float | None = None  # computed on first use (remesh.use_avglen = "inflated")
        self.generator = torch.Generator(device="cpu")
        if state.rng is None:
            self.generator.manual_seed(int(config.seed))
        else:
            self.generator.set_state(state.rng)
        if state.guidance_rng is not None:
            guidance.set_rng_state(state.guidance_rng)
        self._build_base(state.vertices, state.faces, state.selection)
        if state.q is not None:
            with torch.no_grad():
                self.q.copy_(torch.as_tensor(state.q, dtype=self.q.dtype))
            self._current = np.asarray(state.current, dtype=np.float64)
        as_t = (lambda a: None if a is None else torch.as_tensor(a, dtype=self.q.dtype, device=self.device))
        self.adam = self._new_adam(as_t(state.exp_avg), as_t(state.exp_avg_sq), int(state.adam_step))
        self._last_images: torch.Tensor | None = None
        self._log_header_written = False
        self._log_names: list[str] = []
        self.resumed_from: Path | None = None
        self.skipped: list[tuple[Path, str]] = []
        if self.out_dir is not None:
            try:
                (self.out_dir / SNAPSHOT_DIR).mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise RunError(f"cannot write the run folder {self.out_dir}: {e.strerror or e}") from None

    def state(self) -> RunState:
        """This run between two epochs (call it between :meth:`step` calls). The arrays are shared
        with the run, which replaces rather than changes them; tensors and RNG states are copies."""
        return RunState(
            config=self.config, normalization=self.normalization, source_path=self.source_path,
            original_vertices=self.original_vertices, original_faces=self.original_faces,
            original_selection=self.original_selection, avglen=self.avglen,
            avglen_post_init=self.avglen_post_init, inflation=self.inflation,
            selection_volume=self.selection_volume, vertices=self.base_vertices, faces=self.faces,
            selection=self.selection, face_origin=self.face_origin, original_xyz=self.original_xyz,
            epoch=self.epoch, remesh_count=self.remesh_count, history=list(self.history),
            exp_avg=self.adam.exp_avg.detach().clone(), exp_avg_sq=self.adam.exp_avg_sq.detach().clone(),
            adam_step=self.adam.step_count, rng=self.generator.get_state(),
            guidance_rng=self.guidance.rng_state(),
            q=self.q.detach().clone(), current=self.vertices,
            nan_grad_total=self.nan_grad_total, seconds=self.seconds,
            preprocess_seconds=self.preprocess_seconds, last_target_length=self.last_target_length,
            snapshots=list(self.snapshots), user_vertices=self.user_vertices)

    def _attach_guidance(self) -> None:
        self.guidance.attach(self.normalization)

    def _scale_clamp(self) -> Any:
        from radmesh.deform import ScaleClamp

        c = self.config.deform.scale_clamp
        return ScaleClamp.from_config(c, enabled=self.config.deform.scale)

    def _build_base(self, V: np.ndarray, F: np.ndarray, sel: np.ndarray) -> None:
        """Make (V, F, sel) the base mesh: new deformer, new q at rest."""
        from radmesh.deform import Deformer

        self.base_vertices = np.ascontiguousarray(V, dtype=np.float64)
        self.faces = np.ascontiguousarray(F, dtype=np.int64)
        self.selection = np.asarray(sel, dtype=bool).copy()
        dc = self.config.deform
        self.deformer = Deformer(self.base_vertices, self.faces, self.selection, lam=dc.lam,
                                 scale_clamp=self._scale_clamp(), rotation=dc.rotation,
                                 device=str(self.device))
        self.q = self.deformer.initial_quantity().detach().clone().requires_grad_(True)
        # q's version counter when an epoch's end last saw q and deformer(q) finite (None: never)
        self._q_checked: int | None = None
        self._next_extent: float | None = None  # the extent of deformer(q) at that check
        self._faces_t = torch.as_tensor(self.faces.astype(np.int32), device=self.device)
        from radmesh.render import topology_hash

        self._topology = topology_hash(self.faces)  # silhouette edges, rebuilt with every new base mesh
        self._current = self.base_vertices.copy()

    def _new_adam(self, exp_avg: torch.Tensor | None, exp_avg_sq: torch.Tensor | None, step: int) -> Adam:
        oc = self.config.optim
        return Adam(self.q, lr=self._lr(max(self.epoch + 1, 1)), betas=tuple(oc.betas), eps=oc.eps,
                    exp_avg=exp_avg, exp_avg_sq=exp_avg_sq, step=step)

    def _avglen_for_remesh(self) -> float:
        from radmesh.mesh import mean_edge_length
        from radmesh.preprocess import reference_avglen

        if self.config.remesh.use_avglen == "inflated":
            return self._inflated_avglen()
        latest = (float(mean_edge_length(self.base_vertices, self.faces))
                  if self.config.remesh.use_avglen == "latest" else None)
        return reference_avglen(self.config.remesh, original=self.avglen,
                                post_init_remesh=self.avglen_post_init, latest=latest)

    def _inflated_avglen(self) -> float:
        """Mean edge length of the input after inflation (``remesh.use_avglen = "inflated"``),
        recomputed once from the input and the stored inflation amount (inflation is
        deterministic), so no extra state is saved."""
        cached = self._avglen_inflated
        if cached is None:
            from radmesh.mesh import mean_edge_length
            from radmesh.preprocess import inflate

            V0 = self.original_vertices
            if self.inflation > 0:
                ic = self.config.inflate
                V0 = inflate(V0, self.original_faces, self.original_selection, self.inflation,
                             erode_iters=ic.erode_iters, erode_lambda=ic.erode_lambda,
                             offset_smooth_iters=ic.offset_smooth_iters, offset_lambda=ic.offset_lambda)
            cached = self._avglen_inflated = float(mean_edge_length(V0, self.original_faces))
        return cached

    # ------------------------------------------------------------------ the loop
    @property
    def done(self) -> bool:
        return self.epoch >= self.total_epochs

    @property
    def vertices(self) -> np.ndarray:
        """The current deformed vertices ``(V,3)`` float64 in the normalized frame."""
        return self._current if self._current is not None else self.base_vertices

    @property
    def latest_renders(self) -> np.ndarray | None:
        """The latest epoch's renders as ``(n,H,W,3)`` uint8, or None before the first epoch."""
        if self._last_images is None:
            return None
        img = self._last_images.clamp(0, 1).mul(255).round().to(torch.uint8)
        return img.permute(0, 2, 3, 1).cpu().numpy()

    def _cameras(self, x: torch.Tensor) -> tuple[Any, Any]:
        from radmesh.render import default_lights, sample_cameras

        rc = self.config.render
        extent = 1.0
        if rc.adapt_distance and self.epoch >= 1:
            if self._q_checked == self.q._version and self._next_extent is not None:
                extent = self._next_extent  # x is deformer(q) of the last epoch's end, read back then
            else:
                xd = x.detach()
                lo, hi = xd.min(0).values, xd.max(0).values
                extent = float(((hi - lo) / 2).max())
        # built on the host (where the generator draws) and uploaded: nothing is read back
        cams = sample_cameras(rc.views, elevation=tuple(rc.elevation), azimuth=tuple(rc.azimuth),
                              distance=tuple(rc.distance), fov=tuple(rc.fov), generator=self.generator,
                              extent=extent, fov_truncation_bug=rc.fov_truncation_bug, device="cpu")
        lights = default_lights(cams, power=rc.light_power, generator=self.generator)
        return cams.to(self.device), lights.to(self.device)

    def step(self) -> EpochInfo:
        """Run one epoch and return what it did.

        An epoch happens whole or not at all: if anything interrupts it (Ctrl-C, a full disk, NaN
        geometry), the run goes back to the state before the epoch and the exception propagates,
        so :meth:`save` then writes a state between two epochs."""
        if self.done:
            raise RunError(f"the run is finished ({self.epoch}/{self.total_epochs} epochs)")
        before, images = self.state(), self._last_images
        try:
            return self._epoch()
        except BaseException:
            self._enter(before, self.guidance, self.out_dir, self._lock, attach=False)
            self._last_images = images
            raise

    def _epoch(self) -> EpochInfo:
        from radmesh.render import render_views

        t_start = time.perf_counter()
        epoch = self.epoch + 1
        oc, rc = self.config.optim, self.config.render
        lr = self._lr(epoch)
        self.adam.lr = lr
        tm: dict[str, float] = {}

        t = time.perf_counter()
        x = self.deformer(self.q.clone())  # the clone keeps the leaf out of the graph's saved tensors
        tm["deform"] = time.perf_counter() - t
        # the end of every epoch checks q and deformer(q), which is this x; only a q not checked
        # since its last change (a new base, a resumed or rolled-back run, an edit from outside)
        # costs a read here
        if self._q_checked != self.q._version and not bool(torch.isfinite(x).all()):
            self._nan_stop(epoch)
        t = time.perf_counter()
        cams, lights = self._cameras(x)
        images, alpha = render_views(x, self._faces_t, cams, lights, resolution=rc.resolution,
                                     return_alpha=True, backend=rc.backend, topology_hash=self._topology)
        tm["render"] = time.perf_counter() - t

        self.adam.zero_grad()
        # per accumulation step, left on the device until the epoch's one read below
        step_losses: list[torch.Tensor] = []
        step_terms: list[dict[str, torch.Tensor | float]] = []
        step_nan: list[torch.Tensor] = []
        tm["loss"] = tm["backward"] = tm["step"] = 0.0
        # A deterministic guidance (the offline target) gives the same gradient on every pass over
        # the same renders, so later passes reuse the first one instead of another backward.
        reuse = bool(self.guidance.deterministic)
        g_first: torch.Tensor | None = None
        for k in range(oc.accum_steps):
            if reuse and g_first is not None:
                t = time.perf_counter()
                self.q.grad = g_first * (1 if oc.zero_between else k + 1)
                tm["backward"] += time.perf_counter() - t
            else:
                t = time.perf_counter()
                loss = self.guidance.loss(images, epoch=epoch, cameras=cams, lights=lights, alpha=alpha)
                tm["loss"] += time.perf_counter() - t
                t = time.perf_counter()
                loss.backward(retain_graph=(k < oc.accum_steps - 1) and not reuse)
                tm["backward"] += time.perf_counter() - t
                if reuse and self.q.grad is not None:
                    g_first = self.q.grad.detach().clone()
            t = time.perf_counter()
            step_nan.append(self.adam.sanitize_grad())
            self.adam.step()
            if oc.zero_between:
                self.adam.zero_grad()
            tm["step"] += time.perf_counter() - t
            step_losses.append(loss.detach())
            step_terms.append(self.guidance.last_terms_unread())
        self._last_images = images.detach()

        with torch.no_grad():
            x_new = self.deformer(self.q.detach()).detach()
        # The epoch's one host read: the new vertices, their and q's finiteness, the non-finite
        # gradient counts and the losses, in one transfer (float64 holds each of them exactly).
        values = [torch.isfinite(x_new).all() & torch.isfinite(self.q.detach()).all(), *step_nan,
                  *step_losses, *(v for d in step_terms for v in d.values() if isinstance(v, torch.Tensor))]
        dev = x_new.device
        flat = torch.cat([x_new.reshape(-1).to(torch.float64),
                          torch.stack([v.reshape(()).to(device=dev, dtype=torch.float64) for v in values])]).cpu()
        read = iter(flat[x_new.numel():].tolist())
        finite = next(read) == 1.0
        nan_grads = int(sum(next(read) for _ in step_nan))
        total = 0.0
        for _ in step_losses:
            total += next(read) / oc.accum_steps
        terms: dict[str, float] = {}
        for d in step_terms:
            for name, val in d.items():
                val = next(read) if isinstance(val, torch.Tensor) else float(val)
                terms[name] = terms.get(name, 0.0) + val / oc.accum_steps
        self.nan_grad_total += nan_grads
        if not finite:
            self._nan_stop(epoch)
        self._q_checked = self.q._version
        xs = flat[:x_new.numel()].numpy().reshape(x_new.shape)
        lo, hi = xs.min(0).astype(np.float32), xs.max(0).astype(np.float32)  # the float32 ops of _cameras
        self._next_extent = float(((hi - lo) / np.float32(2)).max())
        # The deformer works in float32; the unselected (pinned) rows are taken from the float64 base
        # so that they stay bit-identical through every bake.
        cur = self.base_vertices.copy()
        cur[self.selection] = xs[self.selection]
        self._current = cur
        self.epoch = epoch

        remeshed, rindex = False, None
        rcfg = self.config.remesh
        if rcfg.enabled and rcfg.schedule == "periodic" and (epoch % rcfg.every == 0
                                                               or epoch == self.total_epochs):
            t = time.perf_counter()
            rindex = self._remesh_now()
            remeshed = True
            tm["remesh"] = time.perf_counter() - t
        seconds = time.perf_counter() - t_start
        self.seconds += seconds
        info = EpochInfo(epoch=epoch, loss=total, losses=terms, faces=int(len(self.faces)),
                         vertices=int(len(self.base_vertices)), seconds=seconds, remeshed=remeshed,
                         remesh_index=rindex, nan_grads=nan_grads, lr=lr, timings=tm)
        self.history.append(info)
        if remeshed:
            self._take_snapshot(index=rindex, epoch=epoch)
        self._append_log(info)
        return info

    def _nan_stop(self, epoch: int) -> None:
        last = self.snapshots[-1].path if self.snapshots else None
        raise RunError(f"epoch {epoch}: the geometry became NaN/infinite, so the run stopped. The last good "
                       f"snapshot is {last}; resume from it with a lower learning rate "
                       "(e.g. --set optim.lr=0.001).")

    def _remesh_now(self) -> int:
        """Bake the current deformation into a new base mesh (remesh inside the selection)."""
        index = self.remesh_count + 1
        carry = self.config.remesh.interpolate_optimizer_state
        moments = (self.adam.exp_avg.detach().cpu().numpy().astype(np.float64),
                   self.adam.exp_avg_sq.detach().cpu().numpy().astype(np.float64)) if carry else None
        r = _remesh(self.config, self._current, self.faces, self.selection, index=index,
                    avglen=self._avglen_for_remesh(), face_origin=self.face_origin,
                    original_xyz=self.original_xyz, original=(self.original_vertices, self.original_faces),
                    moments=moments)
        step = self.adam.step_count
        self.face_origin, self.original_xyz, self.last_target_length = r.face_origin, r.original_xyz, r.target_length
        self._build_base(r.vertices, r.faces, r.selection)
        if carry:
            m, v = (torch.as_tensor(a, dtype=self.q.dtype, device=self.device) for a in r.moments)
            self.adam = self._new_adam(m, v, step)
        else:
            self.adam = self._new_adam(None, None, 0)
        self.remesh_count = index
        return index

    def layers(self, names: Any = None) -> dict[str, np.ndarray]:
        """Per-vertex / per-face attribute layers of the current state (see ``radmesh.run.layers``)."""
        from radmesh.run.layers import compute_layers

        return compute_layers(self, names)

    def run(self, callback: Any = None) -> dict:
        """Step until done (``callback(info)`` after each epoch), then :meth:`finish`."""
        while not self.done:
            info = self.step()
            if callback is not None:
                callback(info)
        return self.finish()

    # ------------------------------------------------------------------ persistence
    def _take_snapshot(self, index: int, epoch: int) -> None:
        path = None
        layers = self.layers()
        if self.out_dir is not None:
            from dataclasses import replace

            path = self.out_dir / SNAPSHOT_DIR / snapshot_name(index, epoch)
            write_state(path, state_arrays(replace(self.state(), q=None, current=None), layers=layers))
            remove(self.out_dir / CHECKPOINT)  # the snapshot is newer
        self.snapshots.append(Snapshot(index, epoch, self.base_vertices.copy(), self.faces.copy(),
                                       self.selection.copy(), self.face_origin.copy(),
                                       self.original_xyz.copy(), path, layers))

    def save(self, dir: str | Path | None = None) -> Path:
        """Write a resumable checkpoint of the current state and the log (between two epochs, which
        is whenever :meth:`step` is not running). ``dir``: another folder to write it to (locked
        while it is written); a run without an output folder adopts ``dir`` as its own."""
        out = Path(dir) if dir is not None else self.out_dir
        if out is None:
            raise RunError("this run has no output folder; pass save(dir)")
        if self.out_dir is None:
            self._own_lock = self._lock = RunLock(out).acquire()
            self.out_dir = out
            (out / SNAPSHOT_DIR).mkdir(parents=True, exist_ok=True)
            self._write_config()
        elif out.resolve() != self.out_dir.resolve():
            with RunLock(out):
                write_state(out / CHECKPOINT, state_arrays(self.state()))
            return out / CHECKPOINT
        path = out / CHECKPOINT
        write_state(path, state_arrays(self.state()))
        self._rewrite_log()
        return path

    def close(self) -> None:
        """Release the run folder's lock (taken by this run); :meth:`finish` does it too. The run
        may not write afterwards."""
        lock, self._own_lock = self._own_lock, None
        if lock is not None:
            lock.release()

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _write_config(self) -> None:
        if self.out_dir is None:
            return
        from radmesh.atomic import atomic_write_text

        atomic_write_text(self.out_dir / "config.json", self.config.to_json())

    def _log_columns(self) -> list[str]:
        names: list[str] = []
        for h in self.history:
            for k in h.losses:
                if k not in names:
                    names.append(k)
        return names

    def _log_row(self, h: EpochInfo, names: list[str]) -> str:
        vals = [str(h.epoch), f"{h.loss:.8g}"] + [f"{h.losses.get(n, float('nan')):.8g}" for n in names]
        vals += [str(h.faces), str(h.vertices), f"{h.seconds:.4f}", str(int(h.remeshed)), f"{h.lr:.6g}",
                 str(h.nan_grads)]
        return ",".join(vals)

    def _append_log(self, info: EpochInfo) -> None:
        if self.out_dir is None:
            return
        names = self._log_columns()
        if not self._log_header_written or names != self._log_names:
            self._rewrite_log()
            return
        try:
            with open(self.out_dir / "log.csv", "a") as f:
                f.write(self._log_row(info, names) + "\n")
        except OSError as e:
            raise RunError(f"could not append to {self.out_dir / 'log.csv'}: {e}") from None

    def _rewrite_log(self) -> None:
        if self.out_dir is None:
            return
        from radmesh.atomic import atomic_write_text

        names = self._log_columns()
        header = ",".join(["epoch", "loss", *names, "faces", "vertices", "seconds", "remeshed", "lr", "nan_grads"])
        rows = [self._log_row(h, names) for h in self.history]
        atomic_write_text(self.out_dir / "log.csv", "\n".join([header, *rows]) + "\n")
        self._log_header_written = True
        self._log_names = names

    @classmethod
    def resume(cls, dir: str | Path, guidance: Guidance | None = None, *, lock: RunLock | None = None) -> "Run":
        """Continue a run from its newest intact state: the checkpoint or the last snapshot,
        whichever is later.

        Damaged files (failed checksum, unreadable) are skipped and renamed ``NAME.damaged`` (never
        overwritten); ``run.skipped`` lists them with the reason, ``run.resumed_from`` names the
        file used. ``lock``: the held ``RunLock`` of ``dir``, or None to take one (``RunLocked``
        when another process is writing the run)."""
        from radmesh.run.types import load_snapshot

        dir = Path(dir)
        if not dir.is_dir():
            raise RunError(f"{dir} is not a run folder")
        own = _hold(dir, lock)
        try:
            state, src, skipped = _newest_state(dir)
            snaps = []
            for p in snapshot_files(dir):
                if p in (q for q, _ in skipped):
                    continue
                try:
                    sn = load_snapshot(p)
                except RunError as e:
                    skipped.append((p, getattr(e, "reason", str(e))))
                    continue
                if sn.epoch <= state.epoch:
                    snaps.append(sn)
            state.snapshots = snaps
            skipped = [(p, why, set_aside(p)) for p, why in skipped]
            if guidance is None:
                from radmesh.guidance import make_guidance

                guidance = make_guidance(state.config.guidance.kind, **state.config.guidance_options())
            self = cls.from_state(state, guidance, out_dir=dir, lock=own or lock)
        except BaseException:
            if own is not None:
                own.release()
            raise
        self._own_lock = own
        self._rewrite_log()
        self.resumed_from = src
        self.skipped = [(kept, why) for _, why, kept in skipped]
        return self

    # ------------------------------------------------------------------ outputs
    def export_mesh(self, path: str | Path, *, vertices: np.ndarray | None = None) -> None:
        """Write the current (or given) mesh in the user's original units, with the selection.

        A vertex the run kept (an unselected one, bit-identical to its input row in the normalized
        frame) is written with the user's own coordinates, not a unit conversion of them, so it
        matches the input file exactly."""
        from radmesh.mesh import save_mesh

        Vn = np.asarray(self.vertices if vertices is None else vertices, dtype=np.float64)
        V = np.asarray(self.normalization.inverse(Vn))
        if self.user_vertices is not None:
            V = restore_kept(V, Vn, self.selection, self.original_vertices, self.original_selection,
                             self.user_vertices)
        save_mesh(path, V, self.faces, vertex_attributes={"selection": self.selection.astype(np.float64)})

    def finish(self) -> dict:
        """Write final.obj/.ply, summary.json, renders/turntable.png and evolution.gif, release the
        run folder's lock, and return the summary."""
        from radmesh.atomic import atomic_write_text
        from radmesh.mesh import face_quality

        fq = face_quality(self.vertices, self.faces)
        summary = {
            "epochs": self.epoch, "total_epochs": self.total_epochs, "faces": int(len(self.faces)),
            "vertices": int(len(self.vertices)), "fq_mean": float(np.mean(fq)), "fq_min": float(np.min(fq)),
            "fq_below_0.5": float(np.mean(fq < 0.5)), "remeshes": self.remesh_count,
            "seconds": self.seconds, "seconds_per_epoch": self.seconds / max(self.epoch, 1),
            "preprocess_seconds": self.preprocess_seconds, "guidance": self.config.guidance.kind,
            "prompt": self.config.guidance.prompt, "negative_prompt": self.config.guidance.negative_prompt,
            "target": (str(self.config.guidance.target) if self.config.guidance.target is not None else None),
            "input": self.source_path, "local": self.local, "inflation": self.inflation,
            "selection_volume": self.selection_volume, "nan_grads": self.nan_grad_total,
            "preset": self.config.preset, "seed": self.config.seed,
            "final_loss": (self.history[-1].loss if self.history else None),
            "target_length": self.last_target_length,
            "avglen": self.avglen,
        }
        if self.out_dir is None:
            return summary
        out = self.out_dir
        try:
            self.export_mesh(out / "final.obj")
            self.export_mesh(out / "final.ply")
            self._rewrite_log()
            self._write_pictures()
            atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
        finally:
            self.close()
        return summary

    def _write_pictures(self) -> None:
        from radmesh.atomic import atomic_write_bytes
        from radmesh.render import turntable

        out = self.out_dir
        (out / "renders").mkdir(exist_ok=True)
        colors = np.where(self.selection[:, None], [0.95, 0.55, 0.2], [0.7, 0.7, 0.7])
        img = turntable(self.vertices, self.faces, n=8, resolution=256, colors=colors)
        atomic_write_bytes(out / "renders" / "turntable.png", _png_bytes(img))
        frames = [turntable(s.vertices, s.faces, n=1, resolution=256) for s in self.snapshots]
        frames.append(turntable(self.vertices, self.faces, n=1, resolution=256))
        atomic_write_bytes(out / "evolution.gif", _gif_bytes(frames))


def restore_kept(V: np.ndarray, Vn: np.ndarray, sel: np.ndarray, V0n: np.ndarray, sel0: np.ndarray,
                 V0: np.ndarray) -> np.ndarray:
    """Give the vertices a run kept the user's own coordinates back.

    The remesher keeps the unselected vertices, in their order and bit for bit in the normalized
    frame; a unit conversion of them (``Normalization.inverse``) can be 1 ulp off the user's file.
    Each unselected row of ``Vn`` that equals the matching unselected row of ``V0n`` is replaced,
    in ``V``, by that row of ``V0``.

    Parameters
    ----------
    V : (n,3) float64
        ``Vn`` converted to the user's units.
    Vn : (n,3) float64
        The mesh in the run's normalized frame.
    sel : (n,) bool
        Its selection.
    V0n : (n0,3) float64
        The run's input in the normalized frame.
    sel0 : (n0,) bool
        The input's selection.
    V0 : (n0,3) float64
        The input in the user's units, exactly as loaded.

    Returns
    -------
    (n,3) float64
        A copy of ``V`` with the kept rows from ``V0`` (``V`` itself when the unselected counts
        differ, so no row pairs up).

    Example
    -------
    >>> from radmesh.mesh import normalize
    >>> V0 = np.array([[1234.1, 0.3, 0.0], [1234.7, 0.1, 0.0]])
    >>> V0n, nz = normalize(V0)
    >>> sel = np.array([False, True])
    >>> Vn = V0n.copy(); Vn[1] += 0.5
    >>> bool(np.array_equal(restore_kept(nz.inverse(Vn), Vn, sel, V0n, sel, V0)[0], V0[0]))
    True
    """
    keep, keep0 = np.flatnonzero(~sel), np.flatnonzero(~sel0)
    if len(keep) != len(keep0):
        return V
    same = np.all(Vn[keep] == V0n[keep0], axis=1)
    V = V.copy()
    V[keep[same]] = V0[keep0[same]]
    return V


def _png_bytes(img: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(img, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _gif_bytes(frames: list[np.ndarray]) -> bytes:
    import io

    from PIL import Image

    ims = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    buf = io.BytesIO()
    ims[0].save(buf, format="GIF", save_all=True, append_images=ims[1:], duration=400, loop=0)
    return buf.getvalue()
