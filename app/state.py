"""The viewer's UI state in two declared records, so that a reader can tell what each part touches.

- :class:`Controls`: what the user sets in the panels (widget values). The panels read and write
  it; the viewer's actions read it (a Grow reads the prompt, the epochs, the advanced overrides).
- :class:`Shown`: what the scene shows: which timeline entry of which edit, its mesh, the next
  edit's selection and the shown edit's own, its layers and texture. The viewer's display
  methods (:meth:`app.viewer.Viewer.show_node`, ``set_mesh``, the live stream in :mod:`app.live`,
  the colouring in :mod:`app.layers_view`) write it; the panels only read it and change it through
  those methods.

Each panel method of :class:`app.panels.Panels` receives ``(psim, ui, shown)``. The rest of the
viewer's state (the worker and its progress, frame pacing, errors and the status line) belongs to
:class:`app.viewer.Viewer` and :class:`app.live.LiveDisplay`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _adv() -> dict:
    return {"lr": 0.0, "lam": 0.0, "remesh_every": 0, "lr_schedule": "", "stage2_schedule": "", "extra": ""}


@dataclass
class Controls:
    """Widget values of the panels.

    Selection panel: ``visible_only`` (the lasso takes only unoccluded vertices), ``pick_mode``
    (a click picks a seed vertex), ``grow_mode`` (0 rings, 1 geodesic radius), ``grow_rings``,
    ``grow_radius`` (a fraction of the mesh's size), ``npy_text`` (the selection file).
    Prompt panel: ``prompt``, ``negative``, ``preset_idx`` into ``presets``, ``guidance_idx`` into
    the viewer's ``guidance_kinds``, ``target_text`` (target mesh), ``epochs`` (>= 1), ``adv``
    (advanced overrides; 0 or empty: the preset's). File panel: ``mesh_path_text``,
    ``session_text``, ``export_text``, ``wireframe``. Layers panel: ``layer_idx`` into the viewer's
    ``layer_choices``, ``fq_threshold`` and ``fq_threshold_on`` (the FQ heat map),
    ``show_correspondence``, ``export_tex_text``. Edit tree: ``compare_marks`` (ticked edits).
    """

    visible_only: bool = True
    pick_mode: bool = False
    grow_mode: int = 0
    grow_rings: int = 2
    grow_radius: float = 0.1
    npy_text: str = "selection.npy"
    prompt: str = ""
    negative: str = ""
    preset_idx: int = 0
    presets: list[str] = field(default_factory=lambda: ["local", "global"])
    guidance_idx: int = 0
    target_text: str = ""
    epochs: int = 30
    adv: dict = field(default_factory=_adv)
    mesh_path_text: str = ""
    session_text: str = ""
    export_text: str = "edited.obj"
    wireframe: bool = False
    layer_idx: int = 0
    fq_threshold: float = 0.3
    fq_threshold_on: bool = False
    show_correspondence: bool = False
    export_tex_text: str = "edited_textured.obj"
    compare_marks: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if self.grow_mode not in (0, 1):
            raise ValueError(f"grow_mode must be 0 (rings) or 1 (geodesic), got {self.grow_mode}")
        if self.grow_rings < 1 or self.grow_radius <= 0:
            raise ValueError("grow_rings must be >= 1 and grow_radius positive")
        if not 0.0 <= self.fq_threshold <= 1.0:
            raise ValueError(f"fq_threshold must be in [0, 1], got {self.fq_threshold}")


@dataclass
class Shown:
    """What the scene shows.

    ``node_id`` and ``tl_index``: the edit and its timeline entry; ``live``: follow the running
    edit's newest state. ``V (N,3) float64`` (user units) and ``F (K,3) int64``: the shown mesh.
    ``selection (N,) bool``: the user's selection for the next edit; ``node_selection (N,) bool``
    or None: the shown edit's own selection, as remeshed (None for the original); ``seed``: the
    picked seed vertex. ``layers``: attribute layers of the shown mesh (``(N,)`` or ``(K,)``
    float64); ``original_xyz (N,3)`` or None: each vertex's point on the original surface (user
    units). ``uv (K,3,2)``, ``texture (H,W,C) uint8``, ``uv_kept (K,) bool`` or None: the input's
    texture as kept by the edits; ``unwrapped``: the new geometry got its own UVs.
    """

    node_id: str = "original"
    tl_index: int = 0
    live: bool = True
    V: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    F: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    selection: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    node_selection: np.ndarray | None = None
    seed: int | None = None
    layers: dict[str, np.ndarray] = field(default_factory=dict)
    original_xyz: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    uv_kept: np.ndarray | None = None
    unwrapped: bool = False
