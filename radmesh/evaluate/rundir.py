"""Reading what a run leaves on disk (see DESIGN.md "Run directory") into plain arrays."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from radmesh.errors import MeshError, RunError
from radmesh.mesh import Normalization
from radmesh.run.schema import CHECKSUM_SUFFIX, FINAL_MESHES, SNAPSHOT_DIR, read_npz, snapshot_files
from radmesh.run.types import Snapshot, load_snapshot

_SEL_NAMES = ("selection", "vsel", "selected", "deformed_vsel", "radmesh_selection")


def frame_from_json(text: str | None) -> Normalization | None:
    """Parse a snapshot's ``radmesh_normalization`` record (``{"center": [..], "scale": s}``, with
    ``normalized = (user − center)·scale``); None when absent or malformed."""
    if not text:
        return None
    try:
        return Normalization.from_dict(json.loads(text))
    except (TypeError, ValueError):  # MeshError is a ValueError
        return None


@dataclass
class MeshData:
    """A triangle mesh as arrays: ``vertices (V,3) float64``, ``faces (F,3) int64``, optional ``selection (V,) bool``."""

    vertices: np.ndarray
    faces: np.ndarray
    selection: np.ndarray | None = None
    path: Path | None = None


def read_mesh(path: str | Path) -> MeshData:
    """Load OBJ/PLY/OFF/STL as arrays (no vertex merging or reordering); a PLY vertex property named
    ``selection`` (or ``vsel``/``selected``) becomes ``selection``. Raises ``MeshError``."""
    import trimesh

    p = Path(path)
    if not p.exists():
        raise MeshError(f"mesh file not found: {p}")
    try:
        m = trimesh.load(p, process=False, force="mesh")
    except Exception as e:  # trimesh raises many types for bad files
        raise MeshError(f"cannot read mesh {p}: {e}") from None
    V = np.asarray(m.vertices, np.float64)
    F = np.asarray(m.faces, np.int64)
    if len(V) == 0 and p.stat().st_size > 0:
        fmt = p.suffix.lstrip(".").upper() or "mesh"
        what = " (no 'v x y z' vertex lines)" if fmt == "OBJ" else ""
        raise MeshError(f"{p} is not a valid {fmt} file{what}: nothing in it reads as a mesh")
    if len(V) == 0 or len(F) == 0:
        raise MeshError(f"mesh {p} is empty ({len(V)} vertices, {len(F)} faces)")
    sel = None
    raw = (m.metadata or {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    if raw is not None and raw.dtype.names:
        for name in _SEL_NAMES:
            if name in raw.dtype.names:
                sel = np.asarray(raw[name]).reshape(-1).astype(bool)
                break
    return MeshData(V, F, sel if sel is not None and len(sel) == len(V) else None, p)


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """``log.csv`` as columns: name → ``(rows,) float64`` (booleans become 0/1; blanks NaN)."""
    p = Path(path)
    with open(p, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    cols: dict[str, np.ndarray] = {}
    for k in rows[0].keys():
        vals = []
        for r in rows:
            v = (r.get(k) or "").strip()
            if v.lower() in ("true", "false"):
                vals.append(1.0 if v.lower() == "true" else 0.0)
            else:
                try:
                    vals.append(float(v))
                except ValueError:
                    vals.append(np.nan)
        cols[k] = np.asarray(vals, np.float64)
    return cols


@dataclass
class RunRecord:
    """Everything of a run directory the evaluation needs.

    ``snapshots`` are sorted by remesh index; ``original_*`` are the run's input (normalized, before
    inflation) from snapshot 0; ``final`` is ``final.ply`` (or ``final.obj``); ``frame`` maps the
    run's normalized frame to user units (``frame.inverse``) when the snapshots record it;
    ``user_vertices`` are the input's vertices in the user's units exactly as loaded (snapshot 0's
    ``radmesh_user_verts``; None for runs that did not record them); ``damaged`` lists the files
    left out because they are damaged, as (path, reason).
    """

    path: Path
    config: dict
    summary: dict
    log: dict[str, np.ndarray]
    snapshots: list[Snapshot]
    original_vertices: np.ndarray | None
    original_faces: np.ndarray | None
    original_selection: np.ndarray | None
    final: MeshData | None
    frame: Normalization | None
    avglen: float | None = None
    avglen_post_init: float | None = None
    user_vertices: np.ndarray | None = None
    damaged: list[tuple[Path, str]] = field(default_factory=list)

    def guidance_field(self, name: str) -> Any:
        """``summary[name]``, else the config's ``guidance.<name>`` (an unfinished run has no
        summary), else None."""
        v = self.summary.get(name)
        if v is None:
            v = (self.config.get("guidance") or {}).get(name)
        return v

    @property
    def local(self) -> bool:
        """A local run: the input selection leaves some vertices unselected."""
        s = self.original_selection
        return s is not None and not bool(np.asarray(s).all())


def _json(p: Path) -> dict:
    if not p.exists():
        return {}
    try:
        d = json.loads(p.read_text())
    except ValueError as e:
        raise RunError(f"{p} is not valid JSON ({e}); the run directory is damaged") from None
    return d if isinstance(d, dict) else {}


def is_run_dir(path: str | Path) -> bool:
    p = Path(path)
    return p.is_dir() and any((p / n).exists() for n in ("summary.json", "config.json", "snapshots", "final.ply", "final.obj"))


def load_run_dir(path: str | Path) -> RunRecord:
    """Read a run directory. Raises ``RunError`` when it holds neither snapshots nor a final mesh."""
    p = Path(path)
    if not p.is_dir():
        raise RunError(f"{p} is not a run directory")
    snaps = []
    damaged: list[tuple[Path, str]] = [(f, "set aside as damaged by an earlier resume")
                                       for f in sorted(p.glob(f"{SNAPSHOT_DIR}/*.damaged*"))
                                       if not f.name.endswith(CHECKSUM_SUFFIX)]
    for f in snapshot_files(p):
        try:
            snaps.append(load_snapshot(f))
        except RunError as e:  # damaged: reported, and the evaluation goes on without it
            damaged.append((f, getattr(e, "reason", str(e))))
    snaps.sort(key=lambda s: (s.index, s.epoch))
    ov = of = osel = uv = None
    frame = None
    if snaps:
        z = read_npz(snaps[0].path)
        if "original_verts" in z and "original_faces" in z:
            ov = np.asarray(z["original_verts"], np.float64)
            of = np.asarray(z["original_faces"], np.int64)
            osel = np.asarray(z["original_vsel"], bool) if "original_vsel" in z else np.ones(len(ov), bool)
        if "radmesh_normalization" in z:
            frame = frame_from_json(str(z["radmesh_normalization"]))
        if "radmesh_user_verts" in z:
            uv = np.asarray(z["radmesh_user_verts"], np.float64)
        z = read_npz(snaps[-1].path)
        avg = float(z["radmesh_avglen"]) if "radmesh_avglen" in z else None
        avg_post = float(z["radmesh_avglen_post_init"]) if "radmesh_avglen_post_init" in z else None
    else:
        avg = avg_post = None
    final = None
    for name in FINAL_MESHES:
        if (p / name).exists():
            try:
                final = read_mesh(p / name)
                break
            except MeshError as e:  # e.g. a truncated export: the other format or the last snapshot
                damaged.append((p / name, str(e)))
    if not snaps and final is None:
        if damaged:
            raise RunError(f"{p}: every snapshot and final mesh is damaged: "
                           + "; ".join(f"{f.name}: {why}" for f, why in damaged))
        raise RunError(f"{p} has neither snapshots/ nor final.ply/final.obj: is it a RADmesh run directory?")
    log = read_log(p / "log.csv") if (p / "log.csv").exists() else {}
    return RunRecord(p, _json(p / "config.json"), _json(p / "summary.json"), log, snaps, ov, of, osel, final, frame,
                     avg, avg_post, user_vertices=uv, damaged=damaged)


def find_target_length(summary: dict, config: dict, record: "RunRecord | None" = None) -> float | None:
    """The remesher's target edge length (run frame) of the last remesh.

    In order: ``summary['target_length']``; a numeric ``target_length``/``target_edge_length``
    field anywhere in the config; else, for a run directory (``record``), the run's own rule:
    ``radmesh.preprocess.remesh_target_length(config.remesh, last_index, avglen)`` with the
    ``radmesh_avglen*`` values stored in the snapshots. None when none of these is available.
    """
    keys = ("target_length", "target_edge_length", "remesh_target_length")
    for k in keys:
        v = summary.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0:
            return float(v)

    def walk(d):
        if isinstance(d, dict):
            for k, v in d.items():
                if k in keys and isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0:
                    return float(v)
            for v in d.values():
                r = walk(v)
                if r is not None:
                    return r
        return None

    found = walk(config)
    if found is not None or record is None or not record.snapshots or record.avglen is None or not config:
        return found
    return _derived_target_length(config, record)


def _derived_target_length(config: dict, record: "RunRecord") -> float | None:
    try:
        from radmesh.config import RunConfig
        from radmesh.mesh import mean_edge_length
        from radmesh.preprocess import reference_avglen, remesh_target_length

        cfg = RunConfig.from_dict(config).remesh
        snaps = record.snapshots
        latest = float(mean_edge_length(snaps[-2].vertices, snaps[-2].faces)) if len(snaps) > 1 else None
        avg = reference_avglen(cfg, original=record.avglen, post_init_remesh=record.avglen_post_init, latest=latest)
        return float(remesh_target_length(cfg, max(snaps[-1].index, 0), avg))
    except (ImportError, ValueError, KeyError, TypeError, AttributeError):  # ConfigError is a ValueError
        return None
