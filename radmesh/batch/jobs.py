"""The jobs file of ``radmesh batch``: explicit ``[[job]]`` entries and a ``[grid]``, expanded into
:class:`Job` objects with stable ids, and validated before anything starts.

Format (TOML; relative paths are relative to the jobs file)::

    [defaults]                       # optional: applies to every job below
    guidance = "target"
    epochs = 300
    set = ["render.resolution=128"]

    [[job]]                          # explicit jobs, any number
    name = "cow-wings"               # optional display name
    mesh = "spot.obj"
    selection = "back.npy"
    prompt = "a cow with two pegasus wings"
    guidance = "csd"
    seed = 0
    set = ["deform.lam=6"]

    [grid]                           # meshes × prompts × seeds × variants
    meshes = [{ mesh = "sphere.obj", selection = "cap.txt", target = "bumpy.obj" }, "torus.obj"]
    prompts = ["a bumpy sphere"]     # optional
    seeds = [0, 1]                   # optional
    guidance = "target"              # any job key except mesh/selection/prompt/seed/name
    [grid.variants]                  # optional: name → list of --set overrides
    base = []
    stiff = ["deform.lam=40"]
    no_scale = { ablation = "no_scale" }        # a variant may also name one of the paper's ablations
    both = { ablation = "remesh_once", set = ["deform.lam=40"] }

Job keys are the flags of ``radmesh run``: ``mesh``, ``selection``, ``prompt``, ``negative``,
``preset``, ``guidance``, ``target``, ``epochs``, ``seed``, ``device``, ``config`` (a TOML/JSON run
config), ``ablation`` (one of the paper's ablations, ``radmesh run --ablation``) and ``set`` (a list
of ``FIELD=VALUE`` overrides). A job's run is exactly what ``radmesh run`` does with the same
settings.

Example
-------
>>> jobs = load_jobs("jobs.toml")            # doctest: +SKIP
>>> [j.id for j in jobs]                     # doctest: +SKIP
['sphere-base-3f1c0a9be2', 'sphere-stiff-8d02c4e1aa']
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from radmesh.errors import ConfigError, MeshError, RadmeshError

#: Keys of a ``[[job]]`` entry (and of ``[defaults]``).
JOB_KEYS = ("name", "mesh", "selection", "prompt", "negative", "preset", "guidance", "target", "epochs",
            "seed", "device", "config", "ablation", "set")
#: Keys of a ``[grid.variants]`` entry written as a table.
VARIANT_KEYS = ("ablation", "set")
#: Keys of one ``[grid].meshes`` entry given as a table.
MESH_KEYS = ("mesh", "selection", "target", "name")
#: Keys of ``[grid]`` besides the job keys it shares with every grid job.
GRID_KEYS = ("meshes", "prompts", "seeds", "variants")
_GRID_SHARED = tuple(k for k in JOB_KEYS if k not in ("name", "mesh", "selection", "prompt", "seed"))
_PATH_KEYS = ("mesh", "selection", "target", "config")
_STR_KEYS = ("name", "prompt", "negative", "preset", "guidance", "device", "ablation")
_INT_KEYS = ("epochs", "seed")


class JobsError(RadmeshError, ValueError):
    """The jobs file is unreadable or describes invalid jobs; the message names each job."""


@dataclass(frozen=True)
class Job:
    """One run of a sweep: the settings of one ``radmesh run`` command.

    Paths are absolute. ``where`` says where the job comes from in the jobs file (for messages);
    ``variant`` is the grid variant's name (None for explicit jobs). ``id`` is stable: it is made
    from the job's settings and the content of its files (not their paths, not ``name``), so the
    same job always maps to the same run folder ``OUT/<id>/``.
    """

    mesh: str
    selection: str | None = None
    prompt: str | None = None
    negative: str | None = None
    preset: str | None = None
    guidance: str | None = None
    target: str | None = None
    epochs: int | None = None
    seed: int | None = None
    device: str | None = None
    config: str | None = None
    ablation: str | None = None
    set: tuple[str, ...] = ()
    name: str | None = None
    variant: str | None = None
    where: str = "job"
    id: str = field(default="", compare=False)

    @property
    def label(self) -> str:
        """``where`` and the name or mesh, for error messages: ``job 2 (cow-wings)``."""
        return f"{self.where} ({self.name or Path(self.mesh).name})"

    def run_args(self, *, mesh: str | None = None, select: str | None = None, target: str | None = None,
                 config: str | None = None) -> argparse.Namespace:
        """The parsed arguments ``radmesh run`` would see for this job (see ``radmesh.cli.run_inputs``);
        the keyword arguments replace file paths (a worker's local copies)."""
        return argparse.Namespace(
            mesh=mesh or self.mesh, select=select or self.selection, preset=self.preset,
            config=config or self.config, prompt=self.prompt, negative=self.negative, guidance=self.guidance,
            target=target or self.target, epochs=self.epochs, seed=self.seed, device=self.device,
            ablation=self.ablation, overrides=list(self.set))

    def files(self) -> dict[str, str]:
        """The job's input files: key (mesh, selection, target, config) → absolute path."""
        return {k: getattr(self, k) for k in _PATH_KEYS if getattr(self, k)}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record (the batch manifest stores it)."""
        d = {k: getattr(self, k) for k in (*JOB_KEYS, "variant", "where", "id")}
        d["set"] = list(self.set)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Job":
        """Inverse of :meth:`to_dict`."""
        kw = {k: d.get(k) for k in (*JOB_KEYS, "variant", "where", "id") if d.get(k) is not None}
        kw["set"] = tuple(kw.get("set", ()))
        return cls(**kw)


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def job_id(job: Job) -> str:
    """The stable id of ``job``: a readable stem (name, or mesh stem and variant) and 10 hex digits
    of the SHA-256 of its settings and input-file contents. Files must exist."""
    content: dict[str, Any] = {k: getattr(job, k) for k in ("prompt", "negative", "preset", "guidance",
                                                            "epochs", "seed", "device")}
    content["set"] = list(job.set)
    if job.ablation is not None:  # absent otherwise, so ids from before the key existed stay the same
        content["ablation"] = job.ablation
    for k, p in job.files().items():
        content[k] = file_digest(p)
    digest = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:10]
    stem = job.name or "-".join(x for x in (Path(job.mesh).stem, job.variant) if x)
    stem = re.sub(r"[^A-Za-z0-9._-]+", "-", stem).strip("-.")[:48] or "job"
    return f"{stem}-{digest}"


def _typed(d: dict[str, Any], where: str, allowed: tuple[str, ...], errors: list[tuple[float, str]],
           pos: float) -> tuple[dict[str, Any], bool]:
    """``d``'s valid keys, typed, and whether all of them were; each problem goes to ``errors`` as
    ``(pos, message)``."""
    n = len(errors)
    out: dict[str, Any] = {}
    for k, v in d.items():
        if k not in allowed:
            errors.append((pos, f"{where}: unknown key {k!r} (valid keys: {', '.join(allowed)})"))
            continue
        if k in _STR_KEYS or k in _PATH_KEYS:
            if not isinstance(v, str) or not v:
                errors.append((pos, f"{where}: {k!r} must be a non-empty string, got {v!r}"))
                continue
            if k == "ablation":
                from radmesh.config import ABLATIONS

                if v not in ABLATIONS:
                    errors.append((pos, f"{where}: unknown ablation {v!r} "
                                        f"(the paper's: {', '.join(sorted(ABLATIONS))})"))
                    continue
        elif k in _INT_KEYS:
            if isinstance(v, bool) or not isinstance(v, int):
                errors.append((pos, f"{where}: {k!r} must be an integer, got {v!r}"))
                continue
        elif k == "set":
            if isinstance(v, str):
                v = [v]
            if not isinstance(v, list) or not all(isinstance(s, str) and "=" in s for s in v):
                errors.append((pos, f"{where}: 'set' must be a list of \"FIELD=VALUE\" strings, got {v!r}"))
                continue
            v = tuple(v)
        out[k] = v
    return out, len(errors) == n


def _merge(*layers: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for layer in layers:
        for k, v in layer.items():
            out[k] = tuple(out.get("set", ())) + tuple(v) if k == "set" else v
    return out


def _resolve(d: dict[str, Any], base: Path) -> dict[str, Any]:
    return {k: (str((base / v).resolve()) if k in _PATH_KEYS else v) for k, v in d.items()}


@dataclass
class _Entry:
    """One job of the file as parsed: ``pos`` orders messages as the jobs come in the file; ``clean``
    says every key of the layers it was made from is valid (its invalid keys are dropped from ``d``)."""

    pos: float
    where: str
    variant: str | None
    d: dict[str, Any]
    clean: bool


def _parse(data: dict[str, Any]) -> tuple[list[_Entry], list[tuple[float, str]]]:
    """The file's jobs and every problem of its keys and types, each ``(pos, message)``: position 0
    for the file's top level and ``[defaults]``, ``i`` for the i-th ``[[job]]``, and after them
    the ``[grid]`` (its own keys first, then its jobs in order)."""
    errors: list[tuple[float, str]] = []
    for k in data:
        if k not in ("defaults", "job", "grid"):
            errors.append((0, f"unknown top-level key {k!r} (expected [defaults], [[job]] and [grid])"))
    defaults, clean_defaults = _typed(data.get("defaults") or {}, "[defaults]", JOB_KEYS, errors, 0)
    out: list[_Entry] = []
    entries = data.get("job") or []
    if not isinstance(entries, list):
        errors.append((0, "'job' must be an array of tables: write each as [[job]]"))
        entries = []
    for i, e in enumerate(entries, 1):
        where = f"job {i}"
        if not isinstance(e, dict):
            errors.append((i, f"{where}: must be a table"))
            continue
        own, clean = _typed(e, where, JOB_KEYS, errors, i)
        d = _merge(defaults, own)
        if "mesh" not in d:
            if "mesh" not in e:
                errors.append((i, f"{where}: needs a 'mesh'"))
            continue
        out.append(_Entry(i, where, None, d, clean and clean_defaults))
    grid = data.get("grid")
    if grid is not None:
        out.extend(_expand_grid(grid, defaults, clean_defaults, len(entries) + 1, errors))
    return out, errors


def _expand_grid(grid: Any, defaults: dict[str, Any], clean_defaults: bool, pos: float,
                 errors: list[tuple[float, str]]) -> list[_Entry]:
    """The grid's jobs, at positions ``pos + 1, pos + 2, ...``; its own problems go to ``errors`` at
    ``pos``."""
    if not isinstance(grid, dict):
        errors.append((pos, "[grid] must be a table"))
        return []
    n_before = len(errors)
    shared, _ = _typed({k: v for k, v in grid.items() if k not in GRID_KEYS}, "[grid]", _GRID_SHARED, errors, pos)
    meshes = grid.get("meshes")
    if not isinstance(meshes, list) or not meshes:
        errors.append((pos, "[grid]: 'meshes' must be a non-empty list of mesh paths or "
                            "{mesh, selection, target} tables"))
        return []
    prompts = grid.get("prompts", [None])
    if not isinstance(prompts, list) or not prompts or not all(p is None or isinstance(p, str) for p in prompts):
        errors.append((pos, "[grid]: 'prompts' must be a non-empty list of strings"))
        prompts = [None]
    seeds = grid.get("seeds", [None])
    if not isinstance(seeds, list) or not seeds or not all(
            s is None or (isinstance(s, int) and not isinstance(s, bool)) for s in seeds):
        errors.append((pos, "[grid]: 'seeds' must be a non-empty list of integers"))
        seeds = [None]
    variants = grid.get("variants", {None: []})
    if not isinstance(variants, dict) or not variants:
        errors.append((pos, "[grid]: 'variants' must be a table of name = [\"FIELD=VALUE\", ...]"))
        variants = {None: []}
    clean = clean_defaults and len(errors) == n_before  # nothing wrong that every grid job shares

    mesh_entries = []
    for i, m in enumerate(meshes, 1):
        where = f"[grid] mesh {i}"
        if isinstance(m, str):
            m = {"mesh": m}
        if not isinstance(m, dict) or "mesh" not in m:
            errors.append((pos, f"{where}: must be a path or a table with a 'mesh'"))
            continue
        typed_m, clean_m = _typed(m, where, MESH_KEYS, errors, pos)
        if "mesh" in typed_m:
            mesh_entries.append((typed_m, clean_m))
    vsets = {name: _typed(ov if isinstance(ov, dict) else {"set": ov}, f"[grid.variants] {name}", VARIANT_KEYS,
                           errors, pos)
             for name, ov in variants.items()}
    out = []
    n = 0
    for m, clean_m in mesh_entries:
        for prompt in prompts:
            for seed in seeds:
                for vname, (vset, clean_v) in vsets.items():
                    n += 1
                    extra = {k: v for k, v in (("prompt", prompt), ("seed", seed)) if v is not None}
                    d = _merge(defaults, shared, m, extra, vset)
                    out.append(_Entry(pos + n, f"[grid] job {n}", vname, d, clean and clean_m and clean_v))
    return out


def load_jobs(path: str | Path) -> list[Job]:
    """Read, expand and check a jobs file: its keys and types, its files present, no two jobs the
    same run; then give every job its id. When anything is wrong, the jobs that are otherwise fine
    also get the deeper checks of :func:`validate_jobs`, so that one pass names every problem of the
    file, in the order of its jobs.

    Raises
    ------
    JobsError : naming each offending job.
    """
    p = Path(path)
    if not p.is_file():
        raise JobsError(f"jobs file not found: {p}")
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise JobsError(f"{p} is not valid TOML: {e}") from None
    entries, errors = _parse(data)
    if not entries and not errors:
        raise JobsError(f"{p} defines no jobs: add [[job]] entries or a [grid]")
    base = p.parent.resolve()
    ok: list[tuple[float, Job]] = []
    seen: dict[str, str] = {}
    for e in entries:
        j = Job(**_resolve(e.d, base), variant=e.variant, where=e.where)
        missing = [f"{j.label}: {k} file not found: {f}" for k, f in j.files().items() if not Path(f).is_file()]
        errors.extend((e.pos, m) for m in missing)
        if not e.clean or missing:
            continue
        j = replace(j, id=job_id(j))
        digest = j.id.rsplit("-", 1)[-1]
        if digest in seen:
            errors.append((e.pos, f"{j.label} is the same run as {seen[digest]} (same settings and files)"))
            continue
        seen[digest] = j.label
        ok.append((e.pos, j))
    if errors:
        pos = {j.id: at for at, j in ok}
        _, deeper = _check([j for _, j in ok])
        errors.extend((pos[jid], m) for jid, m in deeper)
        raise JobsError(f"{p}: " + "; ".join(m for _, m in sorted(errors, key=lambda e: e[0])))
    return [j for _, j in ok]


@dataclass
class Checked:
    """The outcome of :func:`validate_jobs`: each job's guidance kind and epochs, and the jobs that
    will fail on their own (a mesh that does not load) with their message."""

    kinds: dict[str, str]
    doomed: dict[str, str]
    epochs: dict[str, int] = field(default_factory=dict)


def validate_jobs(jobs: list[Job]) -> Checked:
    """Check what can be checked on this machine before anything starts: each job's config (the
    run presets, ``set`` overrides, a prompt or target for its guidance), its target mesh, and its
    selection against its mesh. A mesh that exists but does not load is not an error of the jobs
    file: that job is listed in ``Checked.doomed`` and fails on its own.

    Raises
    ------
    JobsError : naming each offending job.
    """
    checked, errors = _check(jobs)
    if errors:
        raise JobsError("; ".join(m for _, m in errors))
    return checked


def _check(jobs: list[Job]) -> tuple[Checked, list[tuple[str, str]]]:
    """:func:`validate_jobs`'s checks: the outcome, and each problem as (job id, message)."""
    from radmesh.cli import _build_config
    from radmesh.mesh import load_mesh
    from radmesh.selection import load_selection

    errors: list[tuple[str, str]] = []
    kinds: dict[str, str] = {}
    epochs: dict[str, int] = {}
    doomed: dict[str, str] = {}
    meshes: dict[str, Any] = {}

    def mesh(path: str) -> Any:
        if path not in meshes:
            try:
                meshes[path] = load_mesh(path)
            except MeshError as e:
                meshes[path] = e
        return meshes[path]

    for j in jobs:
        try:
            local = False
            if j.selection is not None:
                m = mesh(j.mesh)
                if isinstance(m, MeshError):
                    doomed[j.id] = str(m)
                else:
                    local = not bool(load_selection(j.selection, m).all())
            cfg = _build_config(j.run_args(), local)
            kinds[j.id], epochs[j.id] = cfg.guidance.kind, int(cfg.epochs)
            if cfg.guidance.kind == "target" and isinstance(mesh(j.target), MeshError):
                raise ConfigError(f"target mesh: {mesh(j.target)}")
        except RadmeshError as e:
            errors.append((j.id, f"{j.label}: {e}"))
    return Checked(kinds, doomed, epochs), errors
