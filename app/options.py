"""Settings of the viewer."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class ViewerOptions:
    """Viewer settings.

    Frame pacing (polyscope holds the GIL, and software GL a core, for every frame it draws):
    ``fps`` caps the frame rate while no run steps. Idle (no run steps, no input within
    ``interact_s``, nothing new to show) the viewer draws only on input, a window event or new data
    from the worker, and otherwise ``idle_fps`` frames a second: on the GLFW backend it sleeps in
    GLFW's event wait, so input wakes it at once. While a run steps, ``fps_running`` caps the
    rate when the user interacts (mouse, wheel, keys, an active widget or a focused text field
    within the last ``interact_s`` seconds); otherwise frames are spaced so drawing them takes at most ``frame_budget`` of the
    wall time (the draw cost of a still frame is measured by :meth:`Viewer.tick`), but never fewer
    than ``min_fps_running`` a second (nor more than ``fps_running``). On a GPU that is ``fps_running``; under llvmpipe 3-5 fps.

    Live mesh: while a run streams, the shown mesh and layers are updated every epoch unless
    re-drawing the changed scene (measured: ``Viewer.change_cost``) would take more than
    ``render_budget`` of the wall time; then as often as that allows, and never more often than
    every ``mesh_refresh_s`` seconds (0: no floor). The newest state is always the one shown, and
    the end of a run is shown at once. ``ground_shadow``: polyscope's ground shadow while idle; it
    is suspended while a run streams (its shadow map is recomputed at every geometry change, which
    doubles the cost of an update under software GL). ``render_thread_nice``: under software GL
    (Mesa llvmpipe) the rasterizer threads get this nice value, so drawing yields the CPU to the
    optimizer (0: leave them; a GPU has no such threads). ``switch_interval``: the interpreter's
    thread switch interval while the viewer is attached (``sys.setswitchinterval``; Python's
    default is 5 ms). Each time the GUI's frame callback and the worker thread hand the GIL back
    and forth, the waiting side waits up to this long; 1 ms keeps frames short (restored by
    :meth:`Viewer.close`).

    ``torch_threads``: threads for the worker; ``costly_layers_every``: the worker publishes the
    periodic layers (scale, rotation angle, face quality) every this many epochs (cheap ones every
    epoch). ``queue_size``: bound of the worker's update queue (the GUI drains it every frame and
    shows only the newest state; at 3 fps and 15 epochs/s a small queue would make the run wait).
    ``worker``: ``"thread"`` steps the run in a thread of the viewer's process;
    ``"process"`` in a spawned child process (immune to the GIL, competes only for CPU).
    ``stop_timeout``: seconds closing the viewer waits for a running edit to stop and save before
    a process worker is terminated."""

    fps: float = 30.0
    idle_fps: float = 0.25
    fps_running: float = 30.0
    frame_budget: float = 0.07
    min_fps_running: float = 3.0
    interact_s: float = 1.0
    torch_threads: int | None = 1
    costly_layers_every: int = 5
    mesh_refresh_s: float = 0.0
    render_budget: float = 0.04
    ground_shadow: bool = True
    render_thread_nice: int = 10
    switch_interval: float = 0.001
    queue_size: int = 16
    worker: str = "thread"
    stop_timeout: float = 60.0
    default_mesh: Path = field(default_factory=lambda: Path(__file__).resolve().parent.parent / "assets" / "spot.obj")

    def __post_init__(self) -> None:
        if self.fps <= 0 or self.fps_running <= 0 or self.min_fps_running <= 0 or self.idle_fps <= 0:
            raise ValueError("fps, fps_running, min_fps_running and idle_fps must be positive")
        if not 0 < self.frame_budget <= 1:
            raise ValueError("frame_budget must be in (0, 1]")
        if self.interact_s < 0:
            raise ValueError("interact_s must be >= 0")
        if self.costly_layers_every < 1:
            raise ValueError("costly_layers_every must be >= 1")
        if self.mesh_refresh_s < 0:
            raise ValueError("mesh_refresh_s must be >= 0")
        if not 0 < self.render_budget <= 1:
            raise ValueError("render_budget must be in (0, 1]")
        if self.worker not in ("thread", "process"):
            raise ValueError(f"worker must be 'thread' or 'process', got {self.worker!r}")
        if self.stop_timeout <= 0:
            raise ValueError("stop_timeout must be positive")
        if self.queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if not 0 < self.switch_interval <= 0.1:
            raise ValueError("switch_interval must be in (0, 0.1] seconds")
        if not 0 <= self.render_thread_nice <= 19:
            raise ValueError("render_thread_nice must be in 0..19")
