"""The live side of the viewer: draining the worker's queue into the scene (newest state only,
spaced by the measured re-draw cost) and pacing the frame loop. A mixin of
:class:`app.viewer.Viewer` (main thread only; polyscope holds the GIL while it draws)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from app.render_threads import lower_render_thread_priority
from app.window import sleep_or_wait
from radmesh.errors import RadmeshError


class LiveDisplay:
    """Streaming a running edit into the scene, and the frame loop."""

    def drain(self) -> int:
        """Consume the worker's queued updates (main thread). Returns how many were consumed."""
        w = self.worker
        if w is None:
            return 0
        ups = w.poll()
        force = False
        for u in ups:
            if u.kind == "error":
                self.error(f"run failed: {u.message.splitlines()[0]}")
                if self.session is not None and self.worker_node:
                    self.session.mark_error(self.worker_node, u.message)
                continue
            if self.worker_norm is None and w.run is not None:
                self.worker_norm = w.run.normalization
            if u.info is not None:
                self.losses.append(float(u.info.loss))
            self.epoch, self.total_epochs = u.epoch, u.total_epochs
            self._note_update(u)
            if u.renders is not None:
                self.renders, self._renders_dirty = u.renders, True
            if u.kind in ("stopped", "done"):
                if self.shown.live and self.shown.node_id == self.worker_node:
                    self.show_node(self.worker_node, -1)
                continue
            if u.vertices is None or not (self.shown.live and self.shown.node_id == self.worker_node):
                continue
            inv = self.worker_norm.inverse if self.worker_norm is not None else (lambda x: x)
            Vu = inv(u.vertices)
            full = u.faces is not None or u.kind == "started" or (self._pending is None and len(Vu) != len(self.shown.V))
            if full:
                self._pending = {"full": True, "V": Vu, "F": u.faces if u.faces is not None else self.shown.F,
                                 "sel": u.selection, "layers": dict(u.layers or {}),
                                 "oxyz": None if u.original_xyz is None else inv(u.original_xyz)}
                force = force or u.kind == "started"
            elif self._pending is None:
                self._pending = {"full": False, "V": Vu, "layers": dict(u.layers or {})}
            else:
                self._pending["V"] = Vu
                self._pending["layers"].update(u.layers or {})
        if self._pending is not None and (force or w is None or not w.alive
                                          or time.perf_counter() - self._scene_t >= self.refresh_interval):
            self._apply_pending()
        # the timeline grows only at a snapshot or the end (it reads the session folder: not every frame)
        grew = any(u.snapshot is not None or u.kind in ("started", "stopped", "done") for u in ups)
        if grew and self.shown.live and self.session is not None and self.shown.node_id == self.worker_node:
            self.shown.tl_index = max(0, len(self.session.timeline(self.shown.node_id)) - 1)
        return len(ups)

    def _note_update(self, u: Any) -> None:
        """The status line for a streamed update that is an event (not every epoch is one)."""
        who = self.worker_node
        if u.kind == "started":
            sel = u.selection
            what = ("global" if sel is None or np.asarray(sel).all()
                    else f"{int(np.asarray(sel).sum())} selected vertices")
            self.note(f"{who} running: epoch {u.epoch}/{u.total_epochs}, {what}")
        elif u.kind in ("stopped", "done"):
            self.note(f"{who} {u.kind} at epoch {u.epoch}/{u.total_epochs}"
                      + ("" if u.kind == "done" else ": a checkpoint was saved; Continue resumes it"))
        elif u.kind == "epoch" and u.info is not None and u.info.remeshed:
            self.note(f"{who} remeshed at epoch {u.epoch}: {u.info.faces} faces")
        elif u.kind == "epoch" and u.snapshot is not None:
            self.note(f"{who}: snapshot at epoch {u.epoch}/{u.total_epochs}")

    @property
    def refresh_interval(self) -> float:
        """Seconds between scene updates while a run streams: at least ``mesh_refresh_s``, and
        long enough that re-rendering the changed scene (``change_cost`` seconds per change,
        measured; the GIL is held meanwhile) takes at most ``render_budget`` of the wall time."""
        b = self.opt.render_budget
        return max(self.opt.mesh_refresh_s, self.change_cost * (1.0 - b) / b)

    def _apply_pending(self) -> None:
        p, self._pending = self._pending, None
        if p is None:
            return
        if p["full"]:
            self.shown.layers, self.shown.original_xyz = {}, None
            self._live_uvs(p["F"], p["layers"], p["sel"])
            if p["sel"] is not None:
                self.shown.node_selection = np.asarray(p["sel"], bool)
            elif self.shown.node_selection is not None and len(self.shown.node_selection) != len(p["V"]):
                self.shown.node_selection = None
            self.set_mesh(p["V"], p["F"], np.zeros(len(p["V"]), bool))
            self.set_layers(p["layers"], p["oxyz"])
        else:
            self.update_positions(p["V"])
            if p["layers"]:
                self.set_layers(p["layers"])
        self._scene_t = time.perf_counter()
        self._scene_changed = True

    def _live_uvs(self, F: np.ndarray, layers: dict, selection: np.ndarray | None) -> None:
        """Kept input UVs for a live mesh (from the update's face_origin layer and selection)."""
        s = self.session
        self.shown.unwrapped = False
        if s is None or s.corner_uvs is None or "face_origin" not in layers or selection is None:
            self.shown.uv = self.shown.uv_kept = None
            return
        try:
            self.shown.uv, self.shown.uv_kept = s.live_uvs(self.worker_node, np.asarray(F), layers["face_origin"], selection)
            self.shown.texture = s.texture()
        except RadmeshError as e:
            self.error(str(e))
            self.shown.uv = self.shown.uv_kept = None

    def _show_renders(self) -> None:
        import polyscope as ps

        if (not self._renders_dirty or self.renders is None
                or time.perf_counter() - self._renders_t < max(1.0, self.refresh_interval)):
            return
        imgs = np.asarray(self.renders)[-8:]
        n, H, W = imgs.shape[:3]
        step = max(1, int(np.ceil(H / 96)))
        strip = np.concatenate(list(imgs[:, ::step, ::step, :3]), axis=1).astype(np.float32) / 255.0
        ps.add_color_image_quantity("latest renders", strip, enabled=True, show_fullscreen=False,
                                    show_in_imgui_window=True)
        self._renders_dirty, self._renders_t = False, time.perf_counter()
        self._scene_changed = True

    def _note_input(self, psim: Any) -> None:
        """Remember when the user last moved or pressed anything, or typed: frames run at full
        rate then, and as long as a text field has the keyboard focus."""
        io = psim.GetIO()
        moved = psim.IsMousePosValid() and any(abs(float(d)) > 0.0 for d in io.MouseDelta)
        events = self.events is not None and self.events.events != self._events_seen
        if self.events is not None:
            self._events_seen = self.events.events
        # While a text field has the focus, the next frame takes every queued key and character at
        # once: imgui's trickling spreads a typist's events over several frames (one character
        # per frame or two), which a loaded machine drawing a few frames a second turns into lag.
        io.ConfigInputTrickleEventQueue = not io.WantTextInput
        if (moved or events or psim.IsAnyMouseDown() or io.MouseWheel != 0.0 or io.MouseWheelH != 0.0
                or psim.IsAnyItemActive() or io.WantTextInput or io.KeyCtrl or io.KeyShift or io.KeyAlt):
            self._input_t = time.perf_counter()

    @property
    def interacting(self) -> bool:
        """The user gave input within the last ``interact_s`` seconds."""
        return time.perf_counter() - self._input_t < self.opt.interact_s

    @property
    def stepping(self) -> bool:
        """A run is stepping (alive and not paused)."""
        return self.worker is not None and self.worker.alive and not self.worker.paused

    @property
    def idle(self) -> bool:
        """Nothing moves: no run steps, no recent input, no gesture, nothing waiting to be shown."""
        return (not self.stepping and not self.interacting and not self.lasso.active
                and self._pending is None and not self._renders_dirty)

    def _data_waiting(self) -> bool:
        """The worker has queued updates (or ended) since the last frame drained it."""
        w = self.worker
        return w is not None and (not w.updates.empty() or w.alive != self._worker_alive)

    def frame_period(self) -> float:
        """Seconds from one frame's start to the next (see :class:`ViewerOptions`)."""
        o = self.opt
        if not self.stepping:
            return 1.0 / o.fps
        if self.interacting:
            return 1.0 / o.fps_running
        # the cap wins over the floor (a floor above the cap is just the cap)
        return max(1.0 / o.fps_running, min(1.0 / o.min_fps_running, self.still_cost / o.frame_budget))

    def tick(self) -> float:
        """One frame (main thread). Measures it: the median still frame gives ``still_cost``, a
        frame that changed the scene, minus that, updates ``change_cost``. Returns its seconds."""
        import polyscope as ps

        self._set_streaming(self.worker is not None and self.worker.alive)
        t0 = time.perf_counter()
        ps.frame_tick()
        dt = time.perf_counter() - t0
        self.ticks += 1
        if self.ticks == 2:                     # render threads some drivers start at the first draw
            self.reniced += lower_render_thread_priority(self.opt.render_thread_nice)
        self.tick_times.append(dt)
        if not self.in_screenshot:
            if self._last_changed:
                self.change_cost = 0.5 * self.change_cost + 0.5 * max(0.0, dt - self.still_cost)
            else:
                self._still_ticks.append(dt)
                self.still_cost = float(np.median(self._still_ticks))
        return dt

    def _set_streaming(self, on: bool) -> None:
        """Suspend the ground shadow while a run streams (see ``ViewerOptions.ground_shadow``)."""
        import polyscope as ps

        if on == self._streaming:
            return
        self._streaming = on
        ps.set_ground_plane_mode("shadow_only" if self.opt.ground_shadow and not on else "none")

    def loop(self, max_frames: int | None = None, until: Any = None) -> int:
        """Run frames until the window closes, ``max_frames`` were drawn or ``until()`` is true,
        sleeping (in Python: polyscope never releases the GIL) to :meth:`frame_period`.
        Stops a running edit when the window closes. Returns the number of frames."""
        import polyscope as ps

        k = 0
        while (not ps.window_requests_close() and (max_frames is None or k < max_frames)
               and (until is None or not until())):
            t0 = time.perf_counter()
            self.tick()
            k += 1
            self.wake_reason = self._wait_for_next_frame(t0, until)
            self.wakes[self.wake_reason] = self.wakes.get(self.wake_reason, 0) + 1
        if until is None or ps.window_requests_close():
            self._stop_worker()
        return k

    def _wait_for_next_frame(self, t0: float, until: Any = None) -> str:
        """Sleep until the next frame is due; returns why it is: ``"period"`` (the paced rate),
        ``"input"`` (a window event woke it), ``"data"`` (the worker queued updates or ended),
        ``"until"`` (the loop's ``until()`` came true) or ``"tick"`` (idle: the low fixed tick). While the user interacts the period is fixed (full
        rate); otherwise any input ends the wait at once."""
        self._worker_alive = self.worker is not None and self.worker.alive
        if self.interacting:
            time.sleep(max(0.002, self.frame_period() - (time.perf_counter() - t0)))
            return "period"
        idle = self.idle
        end = t0 + (1.0 / self.opt.idle_fps if idle else self.frame_period())
        while True:
            left = end - time.perf_counter()
            if left <= 0:
                return "tick" if idle else "period"
            if sleep_or_wait(self.events, min(left, 0.05)):
                return "input"
            if idle and self._data_waiting():
                return "data"
            if idle and until is not None and until():
                return "until"
