"""Typed, validated run configuration (stdlib only).

A :class:`RunConfig` holds every hyperparameter of one RADmesh optimization, grouped in frozen
section dataclasses (``optim``, ``deform``, ``render``, ``remesh``, ``inflate``, ``guidance``).
Every value is checked on construction: a wrong type, an out-of-range number, a bad ramp string or
an unknown field raises :class:`~radmesh.errors.ConfigError` naming the dotted field
(``deform.lam``) and what is allowed. Configs never change in place; overrides return a new one.

Sources, in order of precedence (later wins):

1. the preset (``RunConfig.preset("local")`` / ``"global"``, the paper's values, or ``"fit"``; see
   docs/method.md, "Presets"), chosen by the ``preset`` key of a file or dict;
2. a TOML or JSON file (``RunConfig.from_file``), partial, with nested tables / objects;
3. dotted overrides (``cfg.with_overrides(["deform.lam=6"])``), values parsed as JSON literals and
   falling back to a plain string.

Example
-------
>>> cfg = RunConfig.preset("local").with_overrides(["deform.lam=6", "render.elevation=[0,30]"])
>>> cfg.deform.lam, cfg.render.elevation, cfg.remesh.target_schedule
(6.0, (0.0, 30.0), '1.7>1.3:10; 1.3>1:5')
>>> RunConfig.from_json(cfg.to_json()) == cfg
True
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import os
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Iterable, Mapping

from radmesh.errors import ConfigError
from radmesh.schedule import Schedule

__all__ = ["RunConfig", "OptimConfig", "DeformConfig", "ScaleClampConfig", "RenderConfig",
           "RemeshConfig", "InflateConfig", "GuidanceConfig", "PRESETS", "ABLATIONS"]

PRESETS = ("local", "global", "fit")
_PRESET_CHOICES = ("local", "global", "fit", "custom")


# --------------------------------------------------------------------------------------------
# Generic coercion and checks
# --------------------------------------------------------------------------------------------

def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if _is_pair(tp):
        return "a pair [min, max] of numbers"
    if dataclasses.is_dataclass(tp):
        return "a table / object of fields"
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if args:
        return _type_name(args[0]) + " or null"
    return str(tp)


def _is_pair(tp: Any) -> bool:
    return typing.get_origin(tp) is tuple and typing.get_args(tp) == (float, float)


def _optional_inner(tp: Any) -> Any | None:
    """For ``X | None`` return X, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def _bad_type(path: str, tp: Any, value: Any) -> ConfigError:
    return ConfigError(f"{path} must be {_type_name(tp)}, got {value!r} ({type(value).__name__})")


def _coerce(value: Any, tp: Any, path: str) -> Any:
    """Coerce one raw value (from TOML/JSON/Python) to the field type ``tp``; raise ConfigError."""
    inner = _optional_inner(tp)
    if inner is not None:
        return None if value is None else _coerce(value, inner, path)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if getattr(getattr(value, "dtype", None), "kind", None) == "b" and getattr(value, "ndim", 1) == 0:
            return bool(value)  # numpy bool scalar
        raise _bad_type(path, tp, value)
    if tp is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        raise _bad_type(path, tp, value)
    if tp is float:
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            v = float(value)
            if not math.isfinite(v):
                raise ConfigError(f"{path} must be a finite number, got {value!r}")
            return v
        raise _bad_type(path, tp, value)
    if tp is str:
        if isinstance(value, str):
            return value
        raise _bad_type(path, tp, value)
    if _is_pair(tp):
        if isinstance(value, (list, tuple)) and len(value) == 2:
            return (_coerce(value[0], float, f"{path}[0]"), _coerce(value[1], float, f"{path}[1]"))
        raise _bad_type(path, tp, value)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            return _build(tp, value, path)
        raise _bad_type(path, tp, value)
    raise TypeError(f"internal: unsupported config field type {tp!r} at {path}")  # pragma: no cover


def _hints(cls: type) -> dict[str, Any]:
    cached = cls.__dict__.get("_hints_cache")
    if cached is None:
        cached = typing.get_type_hints(cls)
        cached = {f.name: cached[f.name] for f in dataclasses.fields(cls)}
        setattr(cls, "_hints_cache", cached)
    return cached


def _unknown_field(path: str, name: str, valid: Iterable[str]) -> ConfigError:
    valid = list(valid)
    full = f"{path}.{name}" if path else name
    close = difflib.get_close_matches(name, valid, n=1, cutoff=0.5)
    hint = ""
    if close:
        hint = f"; did you mean '{path + '.' if path else ''}{close[0]}'?"
    else:
        # the user may have put a leaf in the wrong section (e.g. 'lam' instead of 'deform.lam')
        leaves = _all_leaf_paths(RunConfig)
        by_last = [p for p in leaves if p.rsplit(".", 1)[-1] == name]
        if by_last:
            hint = f"; did you mean '{by_last[0]}'?"
    where = f"section '{path}'" if path else "the top level"
    return ConfigError(f"unknown config field '{full}'{hint} (valid fields in {where}: "
                       f"{', '.join(valid)})")


def _all_leaf_paths(cls: type, prefix: str = "") -> list[str]:
    out: list[str] = []
    for name, tp in _hints(cls).items():
        p = f"{prefix}{name}"
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            out.extend(_all_leaf_paths(tp, p + "."))
        else:
            out.append(p)
    return out


def _build(cls: type, data: Mapping[str, Any], path: str) -> Any:
    """Build ``cls`` from a (partial) mapping; missing fields take the class defaults."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'config'} must be a table / object, got {data!r}")
    hints = _hints(cls)
    kwargs = {}
    for key, raw in data.items():
        if not isinstance(key, str) or key not in hints:
            raise _unknown_field(path, str(key), hints)
        if key in getattr(cls, "_SCHEDULES", ()):
            raw = _coerce_schedule_text(raw)
        kwargs[key] = _coerce(raw, hints[key], f"{path}.{key}" if path else key)
    return cls(**kwargs)


class _Section:
    """Mixin for the frozen section dataclasses: coercion + validation in ``__post_init__``."""

    _PATH: ClassVar[str] = ""
    _SCHEDULES: ClassVar[tuple[str, ...]] = ()  # ramp-string fields (bare numbers become text)

    def __post_init__(self) -> None:
        for name, tp in _hints(type(self)).items():
            value = getattr(self, name)
            if name in self._SCHEDULES:
                value = _coerce_schedule_text(value)
            object.__setattr__(self, name, _coerce(value, tp, self._p(name)))
        self._check()

    def _p(self, name: str) -> str:
        return f"{self._PATH}.{name}" if self._PATH else name

    def _check(self) -> None:  # overridden by sections with rules
        pass

    # -- small check helpers (all raise ConfigError naming the field) --
    def _enum(self, name: str, allowed: tuple[str, ...]) -> None:
        v = getattr(self, name)
        if v not in allowed:
            close = difflib.get_close_matches(str(v), allowed, n=1, cutoff=0.4)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{self._p(name)} must be one of {', '.join(map(repr, allowed))}; "
                              f"got {v!r}{hint}")

    def _gt(self, name: str, lo: float) -> None:
        v = getattr(self, name)
        if v is not None and not v > lo:
            raise ConfigError(f"{self._p(name)} must be > {lo}, got {v!r}")

    def _ge(self, name: str, lo: float) -> None:
        v = getattr(self, name)
        if v is not None and not v >= lo:
            raise ConfigError(f"{self._p(name)} must be >= {lo}, got {v!r}")

    def _in(self, name: str, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False) -> None:
        v = getattr(self, name)
        ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        if not ok:
            lb = "(" if lo_open else "["
            rb = ")" if hi_open else "]"
            raise ConfigError(f"{self._p(name)} must lie in {lb}{lo}, {hi}{rb}, got {v!r}")

    def _pair(self, name: str, lo: float | None = None, hi: float | None = None, *,
              lo_open: bool = False, hi_open: bool = False) -> None:
        a, b = getattr(self, name)
        if a > b:
            raise ConfigError(f"{self._p(name)} is a range [min, max] and needs min <= max, got [{a}, {b}]")
        for v in (a, b):
            bad = ((lo is not None and (v <= lo if lo_open else v < lo))
                   or (hi is not None and (v >= hi if hi_open else v > hi)))
            if bad:
                lb = "(" if lo_open else "["
                rb = ")" if hi_open else "]"
                raise ConfigError(f"{self._p(name)} values must lie in {lb}{lo}, {hi}{rb}, got [{a}, {b}]")

    def _schedule(self, name: str, *, positive: bool = False, nonnegative: bool = False) -> Schedule | None:
        text = getattr(self, name)
        if text is None:
            return None
        try:
            sched = Schedule.parse(text)
        except ConfigError as e:
            raise ConfigError(f"{self._p(name)}: {e} (ramp strings look like "
                              f"'0.0>0.25:1000; 0.25>0.4:700', see radmesh.schedule)") from None
        values = [v for ph in sched.phases for v in (ph.start, ph.end)]
        if positive and not all(v > 0 for v in values):
            raise ConfigError(f"{self._p(name)} must stay > 0 in every phase, got {text!r}")
        if nonnegative and not all(v >= 0 for v in values):
            raise ConfigError(f"{self._p(name)} must stay >= 0 in every phase, got {text!r}")
        return sched

    def to_dict(self) -> dict[str, Any]:
        """A plain, JSON-compatible dict (tuples become lists, sections become dicts)."""
        out: dict[str, Any] = {}
        for name in _hints(type(self)):
            v = getattr(self, name)
            if isinstance(v, _Section):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = list(v)
            out[name] = v
        return out


def _coerce_schedule_text(value: Any) -> Any:
    """Schedules may be given as bare numbers in files (``stage2_schedule = 0``): make them text."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(float(value))
    return value


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class OptimConfig(_Section):
    """Adam settings.

    Parameters
    ----------
    lr : learning rate (> 0). 0.00175 local / 0.0015 global.
    lr_schedule : optional ramp string of the *absolute* learning rate by 1-based epoch; overrides
        ``lr`` when set (e.g. ``"0.002>0.001:2600"``).
    betas : Adam (beta1, beta2), each in [0, 1). (0.95, 0.999) in both presets.
    eps : Adam epsilon (> 0).
    accum_steps : guidance evaluations (each followed by backward + step) per epoch on the same
        renders; 2 in the paper.
    zero_between : zero the gradient between those steps. False (the official behaviour) makes the
        second step use g1+g2.
    """

    _PATH: ClassVar[str] = "optim"
    lr: float = 0.00175
    lr_schedule: str | None = None
    betas: tuple[float, float] = (0.95, 0.999)
    eps: float = 1e-8
    accum_steps: int = 2
    zero_between: bool = False

    _SCHEDULES: ClassVar[tuple[str, ...]] = ("lr_schedule",)

    def _check(self) -> None:
        self._gt("lr", 0.0)
        self._schedule("lr_schedule", positive=True)
        b1, b2 = self.betas
        for i, b in enumerate((b1, b2)):
            if not 0.0 <= b < 1.0:
                raise ConfigError(f"optim.betas[{i}] must lie in [0, 1), got {b!r}")
        self._gt("eps", 0.0)
        self._ge("accum_steps", 1)

    def lr_at(self, epoch: int) -> float:
        """The learning rate at a 1-based epoch: ``lr_schedule(epoch)`` if set, else ``lr``."""
        if self.lr_schedule is None:
            return self.lr
        return Schedule.parse(self.lr_schedule)(epoch)


@dataclass(frozen=True)
class ScaleClampConfig(_Section):
    """Clamp applied to the per-vertex scale parameters q[:,3:6] (docs/method.md, "The local step").

    ``mode``: ``"softcap"`` (identity up to ~0.91·max then a smooth C¹ sigmoid cap toward ``max``
    with sharpness ``k`` (>= 4), plus a hard floor ``min``; local preset: min 0.005, max 10, k 12),
    ``"leaky"`` (identity in [min, max], slope ``slope`` outside; global preset: min 0.98, max 10,
    slope 0.001) or ``"none"``.
    """

    _PATH: ClassVar[str] = "deform.scale_clamp"
    mode: str = "softcap"
    min: float = 0.005
    max: float = 10.0
    k: float = 12.0
    slope: float = 0.001

    def _check(self) -> None:
        self._enum("mode", ("softcap", "leaky", "none"))
        self._ge("min", 0.0)
        if not self.min < self.max:
            raise ConfigError(f"deform.scale_clamp.min must be < deform.scale_clamp.max, "
                              f"got min={self.min!r}, max={self.max!r}")
        if self.mode == "softcap" and self.k < 4.0:
            raise ConfigError(f"deform.scale_clamp.k must be >= 4 for mode 'softcap' (the C¹ joint "
                              f"needs it), got {self.k!r}")
        self._gt("k", 0.0)
        self._in("slope", 0.0, 1.0)


@dataclass(frozen=True)
class DeformConfig(_Section):
    """Deformation engine settings.

    Parameters
    ----------
    lam : the Procrustes normal-term weight λ (8 in the paper).
    rotation : ``"official"`` (the default) or ``"textbook"``. ``"official"`` follows the official
        code's sign convention, not the paper's Eq. 2: the covariance uses the negative
        solver-Laplacian weights −(cot α + cot β) and R = U·diag(−1,−1,1)·Vᵀ, with no reflection
        fix. It rotates about 2× further than the target normal for small tilts and saturates near
        40°; the published results were made with it, so it is the default for reproducing them.
        ``"textbook"`` is Eq. 2 as written (positive weights, R = V·diag(1,1,det)·Uᵀ, a proper
        rotation), which turns a neighbourhood only about 0.4× of the tilt.
    scale : use the scale part of q (the paper's method). False is the "no scale parameter"
        ablation: the local step is a pure rotation (M_i = R_i, as in Geometry in Style), the scale
        columns q[:, 3:6] have no effect and get a zero gradient. q keeps its (V,6) layout
        ``[q_dir | q_scale]`` in checkpoints and layers, with q_scale staying at 1.
    scale_clamp : see :class:`ScaleClampConfig` (unused when ``scale`` is False).
    """

    _PATH: ClassVar[str] = "deform"
    lam: float = 8.0
    rotation: str = "official"
    scale: bool = True
    scale_clamp: ScaleClampConfig = field(default_factory=ScaleClampConfig)

    def _check(self) -> None:
        self._gt("lam", 0.0)
        self._enum("rotation", ("official", "textbook"))


@dataclass(frozen=True)
class RenderConfig(_Section):
    """Training-view rendering. Ranges are (min, max): ``elevation``/``azimuth``/``fov`` in degrees,
    ``distance`` in units of the deformed mesh's half extent when ``adapt_distance`` (else scene
    units). ``fov_truncation_bug=True`` reproduces the official integer-truncated projection (an
    effective 90° FoV whatever ``fov`` says). ``backend``: ``"auto"``, ``"cpu"`` or ``"nvdiffrast"``."""

    _PATH: ClassVar[str] = "render"
    views: int = 8
    resolution: int = 512
    elevation: tuple[float, float] = (0.0, 60.0)
    azimuth: tuple[float, float] = (0.0, 360.0)
    distance: tuple[float, float] = (2.2, 2.8)
    fov: tuple[float, float] = (55.0, 80.0)
    fov_truncation_bug: bool = False
    light_power: float = 5.0
    adapt_distance: bool = True
    backend: str = "auto"

    def _check(self) -> None:
        self._ge("views", 1)
        self._in("resolution", 8, 8192)
        self._pair("elevation", -90.0, 90.0)
        self._pair("azimuth", -720.0, 720.0)
        self._pair("distance", 0.0, None, lo_open=True)
        self._pair("fov", 0.0, 180.0, lo_open=True, hi_open=True)
        self._ge("light_power", 0.0)
        self._enum("backend", ("auto", "cpu", "nvdiffrast"))

    def pixel_size(self) -> float:
        """Scene units per pixel at the look-at point (the origin) in the closest, narrowest view
        of the ranges: 2·d_min·tan(fov_min/2)/resolution. With ``adapt_distance`` the distance is
        taken at a half extent of 1 (the normalized input); with ``fov_truncation_bug`` the
        effective fov is 90°.

        Example
        -------
        >>> round(RenderConfig(distance=(3.0, 3.0), fov=(40.0, 40.0), resolution=256).pixel_size(), 5)
        0.00853
        """
        fov = 90.0 if self.fov_truncation_bug else self.fov[0]
        return 2.0 * self.distance[0] * math.tan(math.radians(fov) / 2.0) / self.resolution


@dataclass(frozen=True)
class RemeshConfig(_Section):
    """Periodic remeshing (docs/method.md, "Remeshing").

    Parameters
    ----------
    enabled : remesh at all (the initial remesh and every ``every`` epochs, and at the last epoch).
    every : epochs between remeshes; remesh index k happens at epoch k·every.
    iterations / init_iterations : remesher iterations for in-loop remeshes / the initial one.
    target_schedule : ramp string of the target-length *multiplier* by remesh index (1-based).
    init_multiplier : multiplier for the initial remesh; None → ``target_schedule`` evaluated at 0
        (extrapolated one step back: 1.7444 local, 1.4235 global).
    use_avglen : which mean edge length the multiplier scales: ``"original"`` (the loaded,
        normalized mesh, before inflation), ``"inflated"`` (after inflation, i.e. after all
        preprocessing, as the paper's text says), ``"post_init_remesh"`` or ``"latest"``. The
        default is ``"original"`` because the official code measures it before inflation, and that
        is what reproduces the published results (face counts and edge lengths); a global run has
        no inflation, so there the two agree.
    smooth : tangential smoothing step in the remesher.
    interpolate_optimizer_state : carry Adam's moments through a remesh (False = ablation).
    schedule : ``"periodic"`` (the paper: the initial remesh, then one every ``every`` epochs and a
        forced one at the last epoch, coarse to fine) or ``"once"`` (the "no coarse-to-fine"
        ablation: only the initial remesh, at the final target length, i.e. the multiplier of the
        last remesh a periodic run of the same length would do (:meth:`final_index`), and none
        after; the forced last-epoch remesh is off too).
    sizing : ``"uniform"`` (one target length per remesh, the paper) or ``"curvature"`` (the
        "adaptive remeshing" ablation: per-vertex targets from the largest absolute principal
        curvature κ, L_i = √(6ε/κ_i − 3ε²) as in Dunyach et al. 2013, with ε chosen so that a
        vertex of the selection's area-weighted mean curvature gets the uniform target L, which
        keeps the face count near the uniform remesh's; see ``radmesh.remesh.sizing``). The
        targets are computed once per remesh, on the mesh about to be remeshed, and carried by the
        remesher (the official C++ remesher recomputes them inside each iteration).
    sizing_min_ratio / sizing_max_ratio : with ``sizing = "curvature"``, the per-vertex targets are
        clipped to [min_ratio·L, max_ratio·L] (defaults 0.5 and 2; 0 < min <= 1 <= max).
    min_edge_px : optional floor of every target length, in pixels of the training renders
        (:meth:`RenderConfig.pixel_size`): edges finer than a few pixels are not seen by the loss.
        None (both paper presets) means no floor; the ``fit`` preset uses 2.9.
    """

    _PATH: ClassVar[str] = "remesh"
    enabled: bool = True
    every: int = 100
    iterations: int = 2
    init_iterations: int = 5
    target_schedule: str = "1.7>1.3:10; 1.3>1:5"
    init_multiplier: float | None = None
    use_avglen: str = "original"
    smooth: bool = True
    interpolate_optimizer_state: bool = True
    schedule: str = "periodic"
    sizing: str = "uniform"
    sizing_min_ratio: float = 0.5
    sizing_max_ratio: float = 2.0
    min_edge_px: float | None = None

    _SCHEDULES: ClassVar[tuple[str, ...]] = ("target_schedule",)

    def _check(self) -> None:
        self._ge("every", 1)
        self._ge("iterations", 1)
        self._ge("init_iterations", 0)
        sched = self._schedule("target_schedule", positive=True)
        self._gt("init_multiplier", 0.0)
        if self.init_multiplier is None and not sched(0) > 0:
            raise ConfigError(
                f"remesh.target_schedule {self.target_schedule!r} extrapolates to {sched(0):.4g} at "
                f"remesh index 0 (the initial remesh); set remesh.init_multiplier to a positive value")
        self._enum("use_avglen", ("original", "inflated", "post_init_remesh", "latest"))
        self._enum("schedule", ("periodic", "once"))
        self._enum("sizing", ("uniform", "curvature"))
        self._in("sizing_min_ratio", 0.0, 1.0, lo_open=True)
        self._ge("sizing_max_ratio", 1.0)
        self._gt("min_edge_px", 0.0)

    def final_index(self, epochs: int) -> int:
        """The index of the last remesh of a periodic run of ``epochs`` epochs (one every ``every``
        epochs plus the forced one at the last epoch); ``schedule = "once"`` remeshes at its
        multiplier.

        Example
        -------
        >>> RemeshConfig().final_index(2600), RemeshConfig().final_index(250)
        (26, 3)
        """
        return epochs // self.every + (1 if epochs % self.every else 0)

    def multiplier(self, remesh_index: int) -> float:
        """Target-length multiplier for a remesh index: ``init_multiplier`` (or schedule(0)) for the
        initial remesh (index <= 0), ``target_schedule(index)`` otherwise."""
        if remesh_index <= 0:
            if self.init_multiplier is not None:
                return self.init_multiplier
            return Schedule.parse(self.target_schedule)(0)
        return Schedule.parse(self.target_schedule)(remesh_index)


@dataclass(frozen=True)
class InflateConfig(_Section):
    """Initial inflation of the selection along its normals (local preset only; docs/method.md,
    "Preprocessing").

    The push is ``amount`` if set, else min(cap, a^(−b·∛V_sel)) with V_sel the hole-closed
    selection volume. The selection is first eroded by ``erode_iters`` uniform-Laplacian rounds of
    weight ``erode_lambda`` (threshold 0.99), and the offsets are smoothed ``offset_smooth_iters``
    times with weight ``offset_lambda``.
    """

    _PATH: ClassVar[str] = "inflate"
    enabled: bool = True
    a: float = 4.3
    b: float = 5.2
    cap: float = 0.4
    amount: float | None = None
    erode_iters: int = 2
    erode_lambda: float = 0.5
    offset_smooth_iters: int = 1
    offset_lambda: float = 0.5

    def _check(self) -> None:
        self._gt("a", 0.0)
        self._ge("b", 0.0)
        self._ge("cap", 0.0)
        self._ge("amount", 0.0)
        self._ge("erode_iters", 0)
        self._in("erode_lambda", 0.0, 1.0, lo_open=True)
        self._ge("offset_smooth_iters", 0)
        self._in("offset_lambda", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class GuidanceConfig(_Section):
    """Guidance settings; every field except ``kind`` goes to ``make_guidance(kind, **opts)``.

    ``kind``: ``"csd"`` (DeepFloyd IF I+II), ``"sds"`` (Stable Diffusion) or ``"target"`` (a reference
    mesh at ``target``). ``stage2_schedule`` is the stage-II weight ramp by epoch; ``t_range`` the
    diffusion-time fraction range (0 <= min < max <= 1); ``dtype`` ``"auto"|"float16"|"bfloat16"|
    "float32"``; ``resize_to`` the guidance image side; ``silhouette_weight`` the target-guidance
    silhouette term.
    """

    _PATH: ClassVar[str] = "guidance"
    kind: str = "csd"
    prompt: str = ""
    negative_prompt: str = ""
    guidance_scale: float = 100.0
    stage1_weight: float = 1.0
    stage2_schedule: str = "0.0>0.25:1000; 0.25>0.4:700"
    t_range: tuple[float, float] = (0.02, 0.98)
    stage1_model: str = "DeepFloyd/IF-I-XL-v1.0"
    stage2_model: str = "DeepFloyd/IF-II-L-v1.0"
    sd_model: str = "stabilityai/stable-diffusion-2-1-base"
    cpu_offload: bool = False
    torch_compile: bool = False
    grad_clip: float | None = None
    dtype: str = "auto"
    resize_to: int = 224
    target: str | None = None
    silhouette_weight: float = 1.0

    _SCHEDULES: ClassVar[tuple[str, ...]] = ("stage2_schedule",)

    @property
    def text_model(self) -> str | None:
        """The model whose text encoder embeds the prompts, which also keys their embeddings in the
        prompt-embedding cache: ``stage1_model`` for csd, ``sd_model`` for sds, None for target."""
        return {"csd": self.stage1_model, "sds": self.sd_model}.get(self.kind)

    @property
    def texts(self) -> tuple[str, str]:
        """The texts a text guidance embeds: (prompt, negative prompt)."""
        return self.prompt or "", self.negative_prompt or ""

    def _check(self) -> None:
        self._enum("kind", ("csd", "sds", "target"))
        self._ge("guidance_scale", 0.0)
        self._ge("stage1_weight", 0.0)
        self._schedule("stage2_schedule", nonnegative=True)
        lo, hi = self.t_range
        if not (0.0 <= lo < hi <= 1.0):
            raise ConfigError(f"guidance.t_range must satisfy 0 <= min < max <= 1, got [{lo}, {hi}]")
        for name in ("stage1_model", "stage2_model", "sd_model"):
            if not getattr(self, name).strip():
                raise ConfigError(f"guidance.{name} must be a non-empty model id or path")
        self._gt("grad_clip", 0.0)
        self._enum("dtype", ("auto", "float16", "bfloat16", "float32"))
        self._in("resize_to", 8, 4096)
        if self.target is not None and not self.target.strip():
            raise ConfigError("guidance.target must be a mesh path or null, got an empty string")
        self._ge("silhouette_weight", 0.0)

    def stage2_weight(self, epoch: int) -> float:
        """The stage-II weight at a 1-based epoch."""
        return Schedule.parse(self.stage2_schedule)(epoch)


# --------------------------------------------------------------------------------------------
# RunConfig
# --------------------------------------------------------------------------------------------

_PRESET_VALUES: dict[str, dict[str, Any]] = {
    "local": {
        "preset": "local",
        "epochs": 2600,
    },
    "global": {
        "preset": "global",
        "epochs": 2200,
        "optim": {"lr": 0.0015},
        "deform": {"scale_clamp": {"mode": "leaky", "min": 0.98, "max": 10.0, "slope": 0.001}},
        "render": {"elevation": [0.0, 45.0], "fov": [80.0, 80.0]},
        "remesh": {"init_iterations": 2, "target_schedule": "1.4>1.0:18"},
        "inflate": {"enabled": False},
        "guidance": {"stage2_schedule": "0.0>0.2:1000; 0.2>0.3:700"},
    },
    # Reconstruction (fit a template to a scan with target guidance): not from the paper; tuned on
    # bench/target_fit.py (sphere → Spot / a thin horn, 256² renders, 8 views per epoch).
    "fit": {
        "preset": "fit",
        "epochs": 500,
        "optim": {"lr": 0.1, "lr_schedule": "0.1>0.005:500", "accum_steps": 1},
        "render": {"views": 8, "resolution": 256, "elevation": [-80.0, 80.0], "distance": [3.0, 3.0],
                   "fov": [40.0, 40.0]},
        "remesh": {"every": 50, "init_iterations": 0, "init_multiplier": 1.0,
                   "target_schedule": "0.8>0.45:4", "min_edge_px": 2.9},
        "inflate": {"enabled": False},
        "guidance": {"kind": "target"},
    },
}

_DEVICE_RE = re.compile(r"^(auto|cpu|cuda|cuda:\d+)$")

#: The paper's ablations (main paper §5 and supplement): name → the dotted fields it sets.
#: ``no_floor`` drops the scale clamp's floor (``min`` = 0) and keeps its cap.
ABLATIONS: dict[str, dict[str, Any]] = {
    "no_scale": {"deform.scale": False},
    "no_interp": {"remesh.interpolate_optimizer_state": False},
    "remesh_once": {"remesh.schedule": "once"},
    "adaptive": {"remesh.sizing": "curvature"},
    "no_inflation": {"inflate.enabled": False},
    "no_floor": {"deform.scale_clamp.min": 0.0},
}


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


class _PresetAccessor:
    """``RunConfig.preset("local")`` builds a preset; ``cfg.preset`` reads the instance's field.

    A non-data descriptor: the instance attribute (set by the dataclass ``__init__``) wins on
    instances, and class access returns the factory.
    """

    def __get__(self, obj: Any, owner: type) -> Any:
        if obj is None:
            return owner._make_preset
        return obj.__dict__["preset"]  # pragma: no cover - instance dict wins before this


@dataclass(frozen=True)
class RunConfig(_Section):
    """The whole configuration of one run.

    Parameters
    ----------
    preset : ``"local"``, ``"global"`` or ``"custom"`` (informational: which values it started from).
    epochs : number of epochs (>= 1); 2600 local / 2200 global.
    seed : seed of the run's generators (>= 0).
    device : ``"auto"`` (cuda when available), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    optim, deform, render, remesh, inflate, guidance : the sections.
    ablation : None, or the name of the paper's ablation this config is (see :data:`ABLATIONS`;
        set it with :meth:`with_ablation`, CLI ``--ablation NAME``). A config that names an
        ablation must hold that ablation's values.

    Example
    -------
    >>> cfg = RunConfig.preset("global")
    >>> cfg.optim.lr, cfg.remesh.multiplier(0) > 1.42, cfg.inflate.enabled
    (0.0015, True, False)
    """

    preset: str = "local"
    epochs: int = 2600
    seed: int = 0
    device: str = "auto"
    optim: OptimConfig = field(default_factory=OptimConfig)
    deform: DeformConfig = field(default_factory=DeformConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    remesh: RemeshConfig = field(default_factory=RemeshConfig)
    inflate: InflateConfig = field(default_factory=InflateConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    ablation: str | None = None

    def _check(self) -> None:
        self._enum("preset", _PRESET_CHOICES)
        self._ge("epochs", 1)
        self._in("seed", 0, 2**63 - 1)
        if not _DEVICE_RE.match(self.device):
            raise ConfigError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {self.device!r}")
        if self.ablation is not None:
            self._enum("ablation", tuple(ABLATIONS))
            for key, want in ABLATIONS[self.ablation].items():
                node: Any = self
                for part in key.split("."):
                    node = getattr(node, part)
                if node != want:
                    raise ConfigError(
                        f"ablation {self.ablation!r} means {key} = {json.dumps(want)}, but the config has "
                        f"{json.dumps(node)}; apply it with cfg.with_ablation({self.ablation!r}) "
                        f"(CLI: --ablation {self.ablation})")

    def with_ablation(self, name: str | None) -> "RunConfig":
        """A new config with the paper's ablation ``name`` applied (its values from
        :data:`ABLATIONS`, set over everything else) and recorded in ``ablation``; None returns the
        config unchanged.

        Example
        -------
        >>> c = RunConfig.preset("local").with_ablation("remesh_once")
        >>> c.ablation, c.remesh.schedule
        ('remesh_once', 'once')
        """
        if name is None:
            return self
        if name not in ABLATIONS:
            close = difflib.get_close_matches(str(name), list(ABLATIONS), n=1, cutoff=0.4)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"ablation must be one of {', '.join(map(repr, ABLATIONS))}; "
                              f"got {name!r}{hint}")
        return self.with_overrides({**ABLATIONS[name], "ablation": name})

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def _make_preset(cls, name: str) -> "RunConfig":
        """The paper's hyperparameters: ``"local"`` (a selected region, with initial inflation) or
        ``"global"`` (the whole mesh), and ``"fit"`` (template fitting, not from the paper). See
        docs/method.md, "Presets"."""
        if name not in _PRESET_VALUES:
            raise ConfigError(f"preset must be one of {', '.join(map(repr, PRESETS))}, got {name!r}")
        return _build(cls, _PRESET_VALUES[name], "")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, preset: str | None = None) -> "RunConfig":
        """Build from a (partial) nested dict.

        The starting values are the preset named by the dict's own ``preset`` key, else the
        ``preset`` argument, else the class defaults (which equal the local preset's values);
        ``"custom"`` also starts from the class defaults. Unknown keys raise ConfigError naming them.

        Example
        -------
        >>> RunConfig.from_dict({"epochs": 10}, preset="global").optim.lr
        0.0015
        """
        if not isinstance(data, Mapping):
            raise ConfigError(f"config must be a table / object, got {type(data).__name__}")
        if preset is not None and preset not in _PRESET_CHOICES:
            raise ConfigError(f"preset must be one of {', '.join(map(repr, _PRESET_CHOICES))}, got {preset!r}")
        name = data.get("preset", preset)
        if name is not None and not isinstance(name, str):
            raise _bad_type("preset", str, name)
        if name is not None and name not in _PRESET_CHOICES:
            raise ConfigError(f"preset must be one of {', '.join(map(repr, _PRESET_CHOICES))}, got {name!r}")
        base: dict[str, Any] = dict(_PRESET_VALUES.get(name, {})) if name is not None else {}
        if name is not None:
            base["preset"] = name
        return _build(cls, _deep_merge(base, data), "")

    @classmethod
    def from_json(cls, text: str, *, preset: str | None = None) -> "RunConfig":
        """Build from a JSON string (see :meth:`from_dict`)."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"config JSON is malformed: {e}") from None
        return cls.from_dict(data, preset=preset)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], *, preset: str | None = None) -> "RunConfig":
        """Load a ``.toml`` or ``.json`` file (chosen by suffix; other suffixes are tried as JSON
        then TOML). The file may say ``preset = "local"`` and override any fields; a file without a
        ``preset`` key starts from the ``preset`` argument (None: the local values, see
        :meth:`from_dict`)."""
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise ConfigError(f"cannot read config file {str(p)!r}: {e.strerror or e}") from None
        suffix = p.suffix.lower()
        text = raw.decode("utf-8", errors="replace")
        if suffix == ".toml":
            data = _load_toml(text, p)
        elif suffix == ".json":
            data = _load_json(text, p)
        else:
            try:
                data = _load_json(text, p)
            except ConfigError:
                data = _load_toml(text, p)
        try:
            return cls.from_dict(data, preset=preset)
        except ConfigError as e:
            raise ConfigError(f"{p}: {e}") from None

    # -- overrides ----------------------------------------------------------------------------
    def with_overrides(self, overrides: Iterable[str] | Mapping[str, Any]) -> "RunConfig":
        """A new config with dotted overrides applied, e.g.
        ``["deform.lam=6", "render.elevation=[0,30]", "guidance.prompt=a cow with wings"]``.

        String values are parsed as JSON literals (``6``, ``[0,30]``, ``true``, ``null``,
        ``{"mode": "leaky"}``), falling back to the plain string; a string-typed field keeps the
        raw text whenever the literal is not a string (``guidance.prompt=123`` → ``"123"``). A
        mapping ``{"deform.lam": 6}`` takes Python values as they are. Setting a section to an
        object merges it into that section. ``preset`` is only a label here: overriding it does
        not load that preset's values (use ``RunConfig.preset(name).with_overrides(...)``).
        """
        data = self.to_dict()
        items: list[tuple[str, Any, bool]] = []
        if isinstance(overrides, Mapping):
            items = [(str(k), v, False) for k, v in overrides.items()]
        else:
            if isinstance(overrides, str):
                overrides = [overrides]
            for ov in overrides:
                if not isinstance(ov, str) or "=" not in ov:
                    raise ConfigError(f"override {ov!r} must look like 'section.field=value', "
                                      f"e.g. 'deform.lam=6'")
                key, _, raw = ov.partition("=")
                items.append((key.strip(), raw.strip(), True))
        for key, value, from_text in items:
            parts = key.split(".")
            if not key or any(not p for p in parts):
                raise ConfigError(f"override key {key!r} must be a dotted field name like 'deform.lam'")
            cls: type = RunConfig
            node = data
            for depth, part in enumerate(parts):
                hints = _hints(cls)
                prefix = ".".join(parts[:depth])
                if part not in hints:
                    raise _unknown_field(prefix, part, hints)
                tp = hints[part]
                last = depth == len(parts) - 1
                is_section = isinstance(tp, type) and dataclasses.is_dataclass(tp)
                if last:
                    v = _parse_override_value(value, tp) if from_text else value
                    if is_section and isinstance(v, Mapping):
                        node[part] = _deep_merge(node[part], v)
                    else:
                        node[part] = v
                elif not is_section:
                    raise ConfigError(f"override {key!r}: '{'.'.join(parts[:depth + 1])}' is a value, "
                                      f"not a section")
                else:
                    node = node[part]
                    cls = tp
        return _build(RunConfig, data, "")

    # -- output -------------------------------------------------------------------------------
    def to_json(self, indent: int | None = 2) -> str:
        """JSON text; ``RunConfig.from_json(cfg.to_json()) == cfg`` exactly."""
        return json.dumps(self.to_dict(), indent=indent)

    def to_toml(self) -> str:
        """TOML text (null fields are omitted, so they take the preset's value, which is null for
        every optional field of both presets); ``from_file`` of it gives an equal config."""
        return _dump_toml(self.to_dict())

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the config atomically as JSON (``.json``) or TOML (``.toml``); returns the path.

        The file gets mode 0o666 less the umask; a failed write raises ``RunError`` and keeps the
        previous file."""
        from radmesh.atomic import atomic_write_text

        p = Path(path)
        text = self.to_toml() if p.suffix.lower() == ".toml" else self.to_json() + "\n"
        atomic_write_text(p, text)
        return p

    def validate(self, *, for_run: bool = False) -> "RunConfig":
        """Re-check every field (construction already does); with ``for_run=True`` also check that
        the config is complete enough to start a run: a ``target`` for target guidance and a
        non-empty prompt for text guidance. Returns self; raises ConfigError."""
        _build(RunConfig, self.to_dict(), "")
        if for_run:
            g = self.guidance
            if g.kind == "target" and g.target is None:
                raise ConfigError("guidance.target must name a reference mesh when guidance.kind is "
                                  "'target' (CLI: --target MESH)")
            if g.kind in ("csd", "sds") and not g.prompt.strip():
                raise ConfigError(f"guidance.prompt must be non-empty for guidance.kind {g.kind!r} "
                                  f"(CLI: --prompt TEXT)")
        return self

    def resolved_device(self) -> str:
        """``device`` with ``"auto"`` resolved: ``"cuda"`` when torch sees a GPU, else ``"cpu"``."""
        if self.device != "auto":
            return self.device
        from radmesh.device import resolve_device

        return resolve_device("auto").type

    def guidance_options(self) -> dict[str, Any]:
        """Keyword arguments for ``radmesh.guidance.make_guidance(cfg.guidance.kind, **opts)``:
        every GuidanceConfig field except ``kind`` (tuples stay tuples), plus ``device`` (resolved,
        never ``"auto"``) and ``seed``."""
        opts = {name: getattr(self.guidance, name) for name in _hints(GuidanceConfig) if name != "kind"}
        opts["device"] = self.resolved_device()
        opts["seed"] = self.seed
        return opts

    def lr_at(self, epoch: int) -> float:
        """Shortcut for ``cfg.optim.lr_at(epoch)``."""
        return self.optim.lr_at(epoch)

    @staticmethod
    def field_names() -> list[str]:
        """Every dotted leaf field name (``"epochs"``, ``"deform.scale_clamp.k"``, ...), for help texts."""
        return _all_leaf_paths(RunConfig)

    def changed_fields(self) -> dict[str, Any]:
        """The dotted fields whose value differs from this config's preset (the class defaults for
        ``"custom"``), with their values as in :meth:`to_dict`.

        Example
        -------
        >>> RunConfig.preset("global").with_overrides(["deform.lam=6"]).changed_fields()
        {'deform.lam': 6.0}
        """
        base = RunConfig.from_dict({"preset": self.preset}).to_dict()
        out: dict[str, Any] = {}

        def walk(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str) -> None:
            for k, v in a.items():
                if isinstance(v, dict):
                    walk(v, b[k], f"{prefix}{k}.")
                elif v != b[k]:
                    out[f"{prefix}{k}"] = v

        walk(self.to_dict(), base, "")
        return out


RunConfig.preset = _PresetAccessor()  # type: ignore[assignment]


# --------------------------------------------------------------------------------------------
# File helpers
# --------------------------------------------------------------------------------------------

def _load_toml(text: str, p: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {e}") from None


def _load_json(text: str, p: Path) -> dict[str, Any]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"config file {str(p)!r} is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(p)!r} must hold a JSON object at its top level")
    return data


def _parse_override_value(raw: str, tp: Any) -> Any:
    """JSON literal, else the raw string; string-typed fields keep the raw text for non-strings."""
    try:
        v = json.loads(raw)
    except (json.JSONDecodeError, ValueError):
        return raw
    inner = _optional_inner(tp)
    base = inner if inner is not None else tp
    if base is str and not isinstance(v, str) and not (v is None and inner is not None):
        return raw
    return v


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"internal: cannot write {v!r} to TOML")  # pragma: no cover


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
                 "\r": "\\r"}


def _toml_string(v: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters (incl. DEL) escaped."""
    out = []
    for ch in v:
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _dump_toml(d: Mapping[str, Any], prefix: str = "") -> str:
    lines: list[str] = []
    tables: list[tuple[str, Mapping[str, Any]]] = []
    for k, v in d.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        elif v is not None:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{prefix}{k}"
        out += f"\n\n[{name}]\n" + _dump_toml(v, name + ".").lstrip("\n")
    return out.strip("\n") + "\n" if not prefix else out
