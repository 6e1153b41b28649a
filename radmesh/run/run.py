"""``Run``: one edit, i.e. one remesh-aware optimization, advanced one epoch at a time.

The loop of the paper (research note §1.2), in the order one epoch runs it::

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
from typing import Any

import numpy as np
import torch

from radmesh.device import resolve_device
from radmesh.errors import MeshError, RunError
from radmesh.run.adam import Adam
from radmesh.run.state import (blob_tensor, history_from_json, history_json, read_state,
                               snapshot_files, tensor_blob, write_state)
from radmesh.run.types import EpochInfo, Snapshot
from radmesh.schedule import Schedule
from radmesh.selection import selection_mask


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
    """

    def __init__(self, mesh: Any, selection: Any, config: Any, guidance: Any, *,
                 out_dir: str | Path | None = None, normalization: Any = None) -> None:
        from radmesh.mesh import mean_edge_length, normalize
        from radmesh.preprocess import inflate, inflation_amount, selection_volume

        config.validate()
        self._setup(config, guidance, out_dir)
        V, F, self.source_path = _mesh_arrays(mesh)
        sel = selection_mask(selection, len(V), require_nonempty=True)
        if normalization is None:
            Vn, self.normalization = normalize(V)
            Vn = np.asarray(Vn, dtype=np.float64)
        else:
            Vn, self.normalization = V, normalization
        self.original_vertices, self.original_faces, self.original_selection = Vn, F, sel
        self._attach_guidance()  # once per run: the guidance maps its reference into this frame
        self.local = not bool(sel.all())
        self.avglen = float(mean_edge_length(Vn, F))

        t0 = time.perf_counter()
        Vb = Vn
        self.selection_volume = float(selection_volume(Vn, F, sel)) if self.local else None
        if self.local and config.inflate.enabled:
            ic = config.inflate
            amount = ic.amount if ic.amount is not None else inflation_amount(
                self.selection_volume, a=ic.a, b=ic.b, cap=ic.cap)
            Vb = inflate(Vn, F, sel, amount, erode_iters=ic.erode_iters, erode_lambda=ic.erode_lambda,
                         offset_smooth_iters=ic.offset_smooth_iters, offset_lambda=ic.offset_lambda)
            self.inflation = float(amount)
        else:
            self.inflation = 0.0
        self.face_origin = np.arange(len(F), dtype=np.int64)
        self.original_xyz = Vn.copy()
        if config.remesh.enabled:
            Vb, F, sel = self._remesh_mesh(Vb, F, sel, index=0, moments=None)
        self._build_base(Vb, F, sel)
        self.adam = self._new_adam(None, None, 0)
        self.preprocess_seconds = time.perf_counter() - t0
        self._take_snapshot(index=0, epoch=0)
        self._write_config()

    # ------------------------------------------------------------------ set-up helpers
    def _setup(self, config: Any, guidance: Any, out_dir: str | Path | None) -> None:
        self.config = config
        self.device = resolve_device(config.device)
        self.guidance = guidance
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.epoch = 0
        self.total_epochs = int(config.epochs)
        self.remesh_count = 0
        self.history: list[EpochInfo] = []
        self.snapshots: list[Snapshot] = []
        self.nan_grad_total = 0
        self.generator = torch.Generator(device="cpu")
        self.generator.manual_seed(int(config.seed))
        oc = config.optim
        self._lr = Schedule.parse(oc.lr_schedule) if oc.lr_schedule else Schedule.parse(repr(float(oc.lr)))
        self._target_schedule = Schedule.parse(config.remesh.target_schedule)
        self._last_images: torch.Tensor | None = None
        self._current: np.ndarray | None = None
        self._log_header_written = False
        self._log_names: list[str] = []
        self.seconds = 0.0
        self.preprocess_seconds = 0.0
        if self.out_dir is not None:
            (self.out_dir / "snapshots").mkdir(parents=True, exist_ok=True)

    def _attach_guidance(self) -> None:
        attach = getattr(self.guidance, "attach", None)
        if attach is not None:
            attach(self.normalization)

    def _scale_clamp(self) -> Any:
        from radmesh.deform import ScaleClamp

        c = self.config.deform.scale_clamp
        return ScaleClamp.from_config(c)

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
        self._faces_t = torch.as_tensor(self.faces.astype(np.int32), device=self.device)
        from radmesh.render import topology_hash

        self._topology = topology_hash(self.faces)  # silhouette edges, rebuilt with every new base mesh
        self._current = self.base_vertices.copy()

    def _new_adam(self, exp_avg: torch.Tensor | None, exp_avg_sq: torch.Tensor | None, step: int) -> Adam:
        oc = self.config.optim
        return Adam(self.q, lr=self._lr(max(self.epoch + 1, 1)), betas=tuple(oc.betas), eps=oc.eps,
                    exp_avg=exp_avg, exp_avg_sq=exp_avg_sq, step=step)

    def _target_length(self, index: int) -> float:
        from radmesh.preprocess import remesh_target_length

        return float(remesh_target_length(self.config.remesh, index, self._avglen_for_remesh()))

    def _avglen_for_remesh(self) -> float:
        mode = self.config.remesh.use_avglen
        if mode == "original" or not hasattr(self, "base_vertices"):
            return self.avglen
        if mode == "post_init_remesh":
            return self.avglen_post_init
        from radmesh.mesh import mean_edge_length

        return float(mean_edge_length(self.base_vertices, self.faces))

    def _remesh_mesh(self, V: np.ndarray, F: np.ndarray, sel: np.ndarray, *, index: int,
                     moments: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Remesh (V,F) inside ``sel``; update face_origin, original_xyz and return the new mesh.

        ``moments``: Adam (exp_avg, exp_avg_sq), each (V,6), carried as attributes; the carried values
        are left in ``self._carried``.
        """
        from radmesh.remesh import remesh

        rc = self.config.remesh
        iters = rc.init_iterations if index == 0 else rc.iterations
        L = self._target_length(index)
        cols = [self.original_xyz]
        if moments is not None:
            cols = [moments[0], moments[1], self.original_xyz]
        attrs = np.concatenate(cols, axis=1).astype(np.float64)
        res = remesh(V, F, L, iterations=iters, selection=sel if not sel.all() else None,
                     attributes=attrs, smooth=rc.smooth)
        A = res.attributes
        oxyz = A[:, -3:]
        self.original_xyz = self._project_to_original(oxyz, res.selection)
        fo = np.asarray(res.face_origin, dtype=np.int64)
        new_origin = np.where(fo >= 0, self.face_origin[np.clip(fo, 0, None)], -1)
        self.face_origin = new_origin.astype(np.int64)
        self._carried = (A[:, 0:6], np.clip(A[:, 6:12], 0, None)) if moments is not None else None
        self.last_target_length = L
        if index == 0:
            from radmesh.mesh import mean_edge_length

            self.avglen_post_init = float(mean_edge_length(res.vertices, res.faces))
        return (np.asarray(res.vertices, dtype=np.float64), np.asarray(res.faces, dtype=np.int64),
                np.asarray(res.selection, dtype=bool))

    def _project_to_original(self, P: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """Snap interpolated original-surface points of selected vertices back onto the original mesh."""
        import igl

        P = np.array(P, dtype=np.float64)
        idx = np.flatnonzero(sel)
        if len(idx):
            _, _, C = igl.point_mesh_squared_distance(np.ascontiguousarray(P[idx]), self.original_vertices,
                                                      self.original_faces)
            P[idx] = C
        return P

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
            xd = x.detach()
            lo, hi = xd.min(0).values, xd.max(0).values
            extent = float(((hi - lo) / 2).max())
        cams = sample_cameras(rc.views, elevation=tuple(rc.elevation), azimuth=tuple(rc.azimuth),
                              distance=tuple(rc.distance), fov=tuple(rc.fov), generator=self.generator,
                              extent=extent, fov_truncation_bug=rc.fov_truncation_bug, device=self.device)
        lights = default_lights(cams, power=rc.light_power, generator=self.generator)
        return cams, lights

    def step(self) -> EpochInfo:
        """Run one epoch and return what it did."""
        from radmesh.render import render_views

        if self.done:
            raise RunError(f"the run is finished ({self.epoch}/{self.total_epochs} epochs)")
        t_start = time.perf_counter()
        epoch = self.epoch + 1
        oc, rc = self.config.optim, self.config.render
        lr = self._lr(epoch)
        self.adam.lr = lr
        tm: dict[str, float] = {}

        t = time.perf_counter()
        x = self.deformer(self.q.clone())  # the clone keeps the leaf out of the graph's saved tensors
        tm["deform"] = time.perf_counter() - t
        if not torch.isfinite(x).all():
            self._nan_stop(epoch)
        t = time.perf_counter()
        cams, lights = self._cameras(x)
        images, alpha = render_views(x, self._faces_t, cams, lights, resolution=rc.resolution,
                                     return_alpha=True, backend=rc.backend, topology_hash=self._topology)
        tm["render"] = time.perf_counter() - t

        self.adam.zero_grad()
        total = 0.0
        terms: dict[str, float] = {}
        nan_grads = 0
        tm["loss"] = tm["backward"] = tm["step"] = 0.0
        # A deterministic guidance (the offline target) gives the same gradient on every pass over
        # the same renders, so later passes reuse the first one instead of another backward.
        reuse = bool(getattr(self.guidance, "deterministic", False))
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
            nan_grads += self.adam.sanitize_grad()
            self.adam.step()
            if oc.zero_between:
                self.adam.zero_grad()
            tm["step"] += time.perf_counter() - t
            total += float(loss.detach()) / oc.accum_steps
            for name, val in dict(getattr(self.guidance, "last_terms", {}) or {}).items():
                terms[name] = terms.get(name, 0.0) + float(val) / oc.accum_steps
        self.nan_grad_total += nan_grads
        self._last_images = images.detach()

        with torch.no_grad():
            x_new = self.deformer(self.q.detach()).detach()
        if not torch.isfinite(x_new).all() or not torch.isfinite(self.q).all():
            self._nan_stop(epoch)
        # The deformer works in float32; the unselected (pinned) rows are taken from the float64 base
        # so that they stay bit-identical through every bake.
        cur = self.base_vertices.copy()
        cur[self.selection] = x_new.cpu().numpy().astype(np.float64)[self.selection]
        self._current = cur
        self.epoch = epoch

        remeshed, rindex = False, None
        rcfg = self.config.remesh
        if rcfg.enabled and (epoch % rcfg.every == 0 or epoch == self.total_epochs):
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
        self._append_log(info)
        if remeshed:
            self._take_snapshot(index=rindex, epoch=epoch)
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
        V, F, sel = self._remesh_mesh(self._current, self.faces, self.selection, index=index, moments=moments)
        step = self.adam.step_count
        self._build_base(V, F, sel)
        if carry:
            m, v = (torch.as_tensor(a, dtype=self.q.dtype, device=self.device) for a in self._carried)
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
    def _state_arrays(self, *, with_q: bool, layers: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
        d: dict[str, Any] = {
            "deform_by_csd_cfg": self.config.to_json(),
            "dataset_cfg": json.dumps({"mesh": self.source_path, "local": self.local}),
            "deformed_verts": self.base_vertices,
            "deformed_faces": self.faces,
            "original_verts": self.original_vertices,
            "original_faces": self.original_faces,
            "new2old_fi": self.face_origin,
            "original_vsel": self.original_selection,
            "deformed_vsel": self.selection,
            "original_geometry_xyz_for_current_triangles": self.original_xyz,
            "radmesh_remesh_index": np.int64(self.remesh_count),
            "radmesh_epoch": np.int64(self.epoch),
            "radmesh_normalization": json.dumps(self.normalization.to_dict()),
            "radmesh_exp_avg": self.adam.exp_avg,
            "radmesh_exp_avg_sq": self.adam.exp_avg_sq,
            "radmesh_adam_step": np.int64(self.adam.step_count),
            "radmesh_rng": tensor_blob(self.generator.get_state()),
            "radmesh_history": history_json(self.history),
            "radmesh_avglen": np.float64(self.avglen),
            "radmesh_avglen_post_init": np.float64(getattr(self, "avglen_post_init", self.avglen)),
            "radmesh_misc": json.dumps({"inflation": self.inflation, "selection_volume": self.selection_volume,
                                        "nan_grad_total": self.nan_grad_total, "seconds": self.seconds,
                                        "preprocess_seconds": self.preprocess_seconds,
                                        "source_path": self.source_path}),
        }
        for name, arr in (layers or {}).items():
            d[f"layer_{name}"] = arr
        grng = getattr(self.guidance, "rng_state", None)
        if grng is not None:
            d["radmesh_guidance_rng"] = tensor_blob(grng())
        if with_q:
            d["radmesh_q"] = self.q.detach()
            d["radmesh_current"] = self.vertices
        return d

    def _take_snapshot(self, index: int, epoch: int) -> None:
        path = None
        layers = self.layers()
        if self.out_dir is not None:
            path = self.out_dir / "snapshots" / f"rmsh{index}-epoch{epoch}.npz"
            write_state(path, self._state_arrays(with_q=False, layers=layers))
            ck = self.out_dir / "checkpoint.npz"
            if ck.exists():
                ck.unlink()  # the snapshot is newer
        self.snapshots.append(Snapshot(index, epoch, self.base_vertices.copy(), self.faces.copy(),
                                       self.selection.copy(), self.face_origin.copy(),
                                       self.original_xyz.copy(), path, layers))

    def save(self, dir: str | Path | None = None) -> Path:
        """Write a resumable checkpoint of the current state (any epoch) and the log."""
        out = Path(dir) if dir is not None else self.out_dir
        if out is None:
            raise RunError("this run has no output folder; pass save(dir)")
        if self.out_dir is None:
            self.out_dir = out
            (out / "snapshots").mkdir(parents=True, exist_ok=True)
            self._write_config()
        path = out / "checkpoint.npz"
        write_state(path, self._state_arrays(with_q=True))
        self._rewrite_log()
        return path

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
    def resume(cls, dir: str | Path, guidance: Any = None) -> "Run":
        """Continue a run from its checkpoint, or else its last snapshot."""
        from radmesh.config import RunConfig
        from radmesh.mesh import Normalization

        dir = Path(dir)
        if not dir.is_dir():
            raise RunError(f"{dir} is not a run folder")
        snaps = snapshot_files(dir)
        ck = dir / "checkpoint.npz"
        candidates = ([ck] if ck.exists() else []) + snaps[::-1]
        if not candidates:
            raise RunError(f"{dir} holds no snapshot or checkpoint to resume from (expected "
                           f"{dir / 'snapshots'}/rmsh*-epoch*.npz)")
        state, src = None, None
        errors = []
        for p in candidates:  # newest first; skip a damaged file and fall back to the one before
            try:
                state, src = read_state(p), p
                break
            except RunError as e:
                errors.append(str(e))
        if state is None:
            raise RunError("no readable state in " + str(dir) + ": " + "; ".join(errors))
        config = RunConfig.from_dict(json.loads(state["deform_by_csd_cfg"]))
        if guidance is None:
            from radmesh.guidance import make_guidance

            guidance = make_guidance(config.guidance.kind, **config.guidance_options())
        self = cls.__new__(cls)
        self._setup(config, guidance, dir)
        misc = json.loads(state["radmesh_misc"])
        self.normalization = Normalization.from_dict(json.loads(state["radmesh_normalization"]))
        self._attach_guidance()
        self.source_path = misc.get("source_path")
        self.original_vertices = np.asarray(state["original_verts"], dtype=np.float64)
        self.original_faces = np.asarray(state["original_faces"], dtype=np.int64)
        self.original_selection = np.asarray(state["original_vsel"], dtype=bool)
        self.local = not bool(self.original_selection.all())
        self.avglen = float(state["radmesh_avglen"])
        self.avglen_post_init = float(state["radmesh_avglen_post_init"])
        self.inflation = float(misc["inflation"])
        self.selection_volume = misc["selection_volume"]
        self.nan_grad_total = int(misc["nan_grad_total"])
        self.seconds = float(misc["seconds"])
        self.preprocess_seconds = float(misc["preprocess_seconds"])
        self.face_origin = np.asarray(state["new2old_fi"], dtype=np.int64)
        self.original_xyz = np.asarray(state["original_geometry_xyz_for_current_triangles"], dtype=np.float64)
        self.epoch = int(state["radmesh_epoch"])
        self.remesh_count = int(state["radmesh_remesh_index"])
        self.history = history_from_json(state["radmesh_history"])[: self.epoch]
        self._build_base(state["deformed_verts"], state["deformed_faces"], state["deformed_vsel"])
        if "radmesh_q" in state:
            with torch.no_grad():
                self.q.copy_(torch.as_tensor(state["radmesh_q"], dtype=self.q.dtype))
            self._current = np.asarray(state["radmesh_current"], dtype=np.float64)
        m = torch.as_tensor(state["radmesh_exp_avg"], dtype=self.q.dtype, device=self.device)
        v = torch.as_tensor(state["radmesh_exp_avg_sq"], dtype=self.q.dtype, device=self.device)
        self.adam = self._new_adam(m, v, int(state["radmesh_adam_step"]))
        self.generator.set_state(blob_tensor(state["radmesh_rng"]))
        if "radmesh_guidance_rng" in state and hasattr(guidance, "set_rng_state"):
            guidance.set_rng_state(blob_tensor(state["radmesh_guidance_rng"]))
        from radmesh.run.types import load_snapshot

        for p in snaps:
            s = load_snapshot(p)
            if s.epoch <= self.epoch:
                self.snapshots.append(s)
        self._rewrite_log()
        self.resumed_from = src
        return self

    # ------------------------------------------------------------------ outputs
    def export_mesh(self, path: str | Path, *, vertices: np.ndarray | None = None) -> None:
        """Write the current (or given) mesh in the user's original units, with the selection."""
        from radmesh.mesh import save_mesh

        V = self.normalization.inverse(self.vertices if vertices is None else vertices)
        save_mesh(path, np.asarray(V), self.faces, vertex_attributes={"selection": self.selection.astype(np.float64)})

    def finish(self) -> dict:
        """Write final.obj/.ply, summary.json, renders/turntable.png and evolution.gif; return the summary."""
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
            "target_length": getattr(self, "last_target_length", None),
            "avglen": self.avglen,
        }
        if self.out_dir is None:
            return summary
        out = self.out_dir
        self.export_mesh(out / "final.obj")
        self.export_mesh(out / "final.ply")
        self._rewrite_log()
        self._write_pictures()
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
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
