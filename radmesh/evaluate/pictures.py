"""Report pictures: turntable grid, before/after with the selection highlighted, evolution strip
across snapshots, loss and face-count plot. Every function writes a PNG and returns its array."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from radmesh.atomic import atomic_write
from radmesh.errors import RunError
from radmesh.evaluate.cameras import framing, orbit_cameras
from radmesh.evaluate.raster import GRAY, HIGHLIGHT, shade_views, tile

if TYPE_CHECKING:
    import os


def _save_png(path: str | Path, img: np.ndarray) -> Path:
    from PIL import Image

    p = Path(path)
    atomic_write(p, lambda fh: Image.fromarray(img).save(fh, format="PNG"))
    return p


def _label(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((4, 3), text, fill=(20, 20, 20))
    return np.asarray(im)


def selection_colors(selection: np.ndarray | None, n: int) -> np.ndarray:
    """``(n,3)`` per-vertex colours: highlight for selected vertices, gray elsewhere."""
    col = np.tile(np.asarray(GRAY), (n, 1))
    if selection is not None:
        col[np.asarray(selection, bool)] = HIGHLIGHT
    return col


def turntable_grid(vertices: np.ndarray, faces: np.ndarray, path: str | os.PathLike[str] | None = None, *,
                   n: int = 8, elevation: float = 20.0, resolution: int = 256, cols: int = 4,
                   colors: np.ndarray | tuple[float, float, float] | None = None,
                   wireframe: bool = False) -> np.ndarray:
    """``n`` views at one elevation, azimuths evenly spaced, tiled ``cols`` wide. Returns
    ``(h,w,3) uint8`` and writes ``path`` when given."""
    c, d = framing(vertices)
    cams = orbit_cameras([elevation], np.arange(n) * 360.0 / n, distance=d, center=c)
    grid = tile(shade_views(vertices, faces, cams, resolution=resolution, colors=colors, wireframe=wireframe), cols)
    if path is not None:
        _save_png(path, grid)
    return grid


def before_after(before: tuple[np.ndarray, np.ndarray, np.ndarray | None],
                 after: tuple[np.ndarray, np.ndarray, np.ndarray | None],
                 path: str | os.PathLike[str] | None = None, *,
                 azimuths: tuple[float, ...] = (0.0, 120.0, 240.0), elevation: float = 25.0,
                 resolution: int = 256) -> np.ndarray:
    """Two rows (before, after) of views from the same cameras, selection highlighted in orange.

    ``before``/``after``: ``(vertices, faces, selection_or_None)`` tuples in the same frame. The
    cameras frame the union of both meshes so sizes compare directly.
    """
    (V0, F0, s0), (V1, F1, s1) = before, after
    c, d = framing(np.concatenate([np.asarray(V0, float), np.asarray(V1, float)]))
    cams = orbit_cameras([elevation], list(azimuths), distance=d, center=c)
    top = shade_views(V0, F0, cams, resolution=resolution, colors=selection_colors(s0, len(V0)), wireframe=True)
    bot = shade_views(V1, F1, cams, resolution=resolution, colors=selection_colors(s1, len(V1)), wireframe=True)
    top[0] = _label(top[0], "before")
    bot[0] = _label(bot[0], "after")
    grid = tile(np.concatenate([top, bot]), len(azimuths))
    if path is not None:
        _save_png(path, grid)
    return grid


def evolution_strip(states: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]],
                    path: str | os.PathLike[str] | None = None, *, azimuth: float = 45.0,
                    elevation: float = 20.0, resolution: int = 192, max_frames: int = 12) -> np.ndarray:
    """One fixed view per state, left to right. ``states``: list of ``(label, vertices, faces,
    selection_or_None)``; at most ``max_frames`` evenly chosen (always first and last)."""
    if not states:
        raise RunError("evolution strip needs at least one snapshot")
    idx = np.unique(np.linspace(0, len(states) - 1, min(max_frames, len(states))).round().astype(int))
    pick = [states[i] for i in idx]
    c, d = framing(np.concatenate([np.asarray(s[1], float) for s in pick]))
    cams = orbit_cameras([elevation], [azimuth], distance=d, center=c)
    frames = []
    for label, V, F, sel in pick:
        im = shade_views(V, F, cams, resolution=resolution, colors=selection_colors(sel, len(V)), wireframe=True)[0]
        frames.append(_label(im, label))
    strip = tile(np.stack(frames), len(frames), pad=2)
    if path is not None:
        _save_png(path, strip)
    return strip


#: Height in pixels of the ablation sheet's header (run name, FQ and #F above each column).
ABLATION_HEADER = 28


def ablation_sheet(runs: list[tuple[str, np.ndarray, np.ndarray, float | None, int]],
                   path: str | os.PathLike[str] | None = None, *, n: int = 4, elevation: float = 20.0,
                   resolution: int = 192, pad: int = 4) -> np.ndarray:
    """Side-by-side turntables of runs that differ only by ablation, the layout of the paper's
    ablation figures: one column per run, ``n`` views (azimuths evenly spaced) down each column,
    under a white header with the run's name, FQ and #F.

    Parameters
    ----------
    runs : list of ``(label, vertices (V,3), faces (F,3), fq_mean, faces_count)``; ``fq_mean`` may
        be None (written "n/a").
    path : PNG to write (atomically), or None.
    n, elevation, resolution : views per column, their elevation (degrees) and panel side (px).
    pad : white pixels between panels.

    Returns
    -------
    (HEADER + n·(resolution + pad), k·resolution + (k−1)·pad, 3) uint8 for k runs
    (``ABLATION_HEADER`` = 28 px of header). The cameras frame the union of all meshes, so sizes
    compare directly.

    Example
    -------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(1)
    >>> ablation_sheet([("full", s.vertices, s.faces, 0.9, 80), ("no_scale", s.vertices, s.faces, 0.8, 80)],
    ...                n=2, resolution=32).shape
    (100, 68, 3)
    """
    if not runs:
        raise RunError("an ablation sheet needs at least one run")
    c, d = framing(np.concatenate([np.asarray(r[1], float) for r in runs]))
    cams = orbit_cameras([elevation], np.arange(n) * 360.0 / n, distance=d, center=c)
    cols, heads = [], []
    for label, V, F, fq, nf in runs:
        cols.append(shade_views(V, F, cams, resolution=resolution))
        fq_text = "n/a" if fq is None else f"{float(fq):.3f}"
        head = np.full((ABLATION_HEADER, resolution, 3), 255, np.uint8)
        heads.append(_label(head, f"{label}\nFQ {fq_text}  #F {int(nf)}"))
    panels = np.stack([cols[k][r] for r in range(n) for k in range(len(runs))])
    grid = tile(panels, len(runs), pad=pad)
    header = tile(np.stack(heads), len(runs), pad=pad)
    sheet = np.concatenate([header, np.full((pad, grid.shape[1], 3), 255, np.uint8), grid])
    if path is not None:
        _save_png(path, sheet)
    return sheet


def plot_log(log: dict[str, np.ndarray], path: str | os.PathLike[str]) -> Path:
    """Loss (total and per term) and face count against epoch from ``log.csv`` columns; remesh epochs
    marked. Writes a PNG (matplotlib, Agg backend) and returns its path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    if "epoch" not in log or len(log["epoch"]) == 0:
        raise RunError("log.csv has no 'epoch' column or no rows; nothing to plot")
    ep = log["epoch"]
    fig = Figure(figsize=(9, 3.4), dpi=100)
    ax1, ax2 = fig.subplots(1, 2)
    skip = {"epoch", "faces", "vertices", "seconds", "remeshed", "lr"}
    terms = [k for k in log if k not in skip]
    for k in terms:
        y = log[k]
        if np.isfinite(y).any():
            ax1.plot(ep, y, lw=1.6 if k == "loss" else 0.9, label=k)
    ax1.set_xlabel("epoch")
    ax1.set_ylabel("loss")
    if terms:
        ax1.legend(fontsize=7)
    if "faces" in log:
        ax2.plot(ep, log["faces"], color="k", lw=1.2)
    ax2.set_xlabel("epoch")
    ax2.set_ylabel("faces")
    if "remeshed" in log:
        for e in ep[log["remeshed"] > 0]:
            ax1.axvline(e, color="0.8", lw=0.6, zorder=0)
            ax2.axvline(e, color="0.8", lw=0.6, zorder=0)
    fig.tight_layout()
    p = Path(path)
    atomic_write(p, lambda fh: fig.savefig(fh, format="png"))
    return p
