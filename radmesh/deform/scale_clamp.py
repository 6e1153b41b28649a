"""Clamps for the per-vertex, per-world-axis scale parameters q[:, 3:6]."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import torch
import torch.nn.functional as Fn

from radmesh.errors import ConfigError

_MODES = ("softcap", "leaky", "none")


@dataclass(frozen=True)
class ScaleClamp:
    """A differentiable clamp applied elementwise to the scale parameters (docs/method.md, "The local step").

    Modes
    -----
    ``"softcap"`` (local preset: k=12, max=10, min=0.005)
        Identity below x₀ = max/(1+e), then a C¹ sigmoid cap ``max·sigmoid((k/max)(x − o))`` that
        saturates toward ``max``; finally a hard floor ``clamp(min=min)``. With
        e = ½(k − √(k−4)·√k − 2), u = −(max/k)·ln e, o = x₀ − u. Needs k ≥ 4.
    ``"leaky"`` (global preset: min=0.98, max=10, slope=0.001)
        ``min + LReLU(max − LReLU(max − x, slope) − min, slope)``: identity in [min, max], slope
        ``slope`` outside.
    ``"none"``
        Identity.

    With ``enabled=False`` (the ``deform.scale = false`` ablation) the scale parameters are unused:
    the clamp returns ones that do not depend on its input, so M_i = R_i (a pure rotation, as in
    Geometry in Style) and q[:, 3:6] gets a zero gradient. ``mode`` and its numbers are kept but
    play no part.

    Parameters
    ----------
    mode : "softcap" | "leaky" | "none"
    min : float
        The hard floor (softcap) or the lower knee (leaky).
    max : float
        The cap (softcap) or the upper knee (leaky).
    k : float
        Softcap sharpness (slope of the sigmoid at the joint is 1 by construction).
    slope : float
        Leaky slope outside [min, max].
    enabled : bool
        False: every scale is 1 and carries no gradient (see above).

    Example
    -------
    >>> c = ScaleClamp.preset("global")
    >>> c(torch.tensor([0.5, 1.0, 20.0])).tolist()   # doctest: +ELLIPSIS
    [0.97952..., 1.0, 10.01]
    """

    mode: str = "softcap"
    min: float = 0.005
    max: float = 10.0
    k: float = 12.0
    slope: float = 0.001
    enabled: bool = True

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ConfigError(f"scale_clamp.mode must be one of {_MODES}, got {self.mode!r}")
        for name in ("min", "max", "k", "slope"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"scale_clamp.{name} must be a finite number, got {v!r}")
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"scale_clamp.enabled must be true or false, got {self.enabled!r}")
        if self.mode == "none":
            return
        if self.min < 0:
            raise ConfigError(f"scale_clamp.min must be >= 0, got {self.min!r}")
        if not self.min < self.max:
            raise ConfigError(f"scale_clamp.min must be < scale_clamp.max, got min={self.min!r}, "
                              f"max={self.max!r}")
        if self.mode == "softcap" and self.k < 4:
            raise ConfigError(f"scale_clamp.k must be >= 4 for mode 'softcap' (the C¹ joint needs "
                              f"it), got {self.k!r}")
        if self.mode == "leaky" and not 0 <= self.slope <= 1:
            raise ConfigError(f"scale_clamp.slope must be in [0, 1], got {self.slope!r}")

    @classmethod
    def preset(cls, name: str) -> "ScaleClamp":
        """``"local"``: softcap k=12, max=10, floor 0.005; ``"global"``: leaky min 0.98, max 10,
        slope 0.001 (the paper's configs)."""
        if name == "local":
            return cls("softcap", min=0.005, max=10.0, k=12.0)
        if name == "global":
            return cls("leaky", min=0.98, max=10.0, slope=0.001)
        raise ConfigError(f"unknown scale_clamp preset {name!r}; use 'local' or 'global'")

    @classmethod
    def from_config(cls, cfg: Any, *, enabled: bool | None = None) -> "ScaleClamp":
        """Build from a dict or any object with ``mode, min, max, k, slope`` (and optionally
        ``enabled``) attributes (such as ``radmesh.config.ScaleClampConfig``); missing fields take
        the defaults. ``enabled`` (e.g. ``radmesh.config.DeformConfig.scale``) overrides the
        source's own value when given.

        Example
        -------
        >>> ScaleClamp.from_config({"mode": "leaky", "min": 0.98}, enabled=False).enabled
        False
        """
        if isinstance(cfg, ScaleClamp):
            out = cfg
        elif isinstance(cfg, dict):
            unknown = set(cfg) - {"mode", "min", "max", "k", "slope", "enabled"}
            if unknown:
                raise ConfigError(f"unknown scale_clamp field(s): {sorted(unknown)}")
            out = cls(**cfg)
        else:
            d = asdict(cls())
            out = cls(**{k: getattr(cfg, k, v) for k, v in d.items()})
        if enabled is not None and bool(enabled) != out.enabled:
            out = replace(out, enabled=bool(enabled))
        return out

    def softcap_constants(self) -> tuple[float, float]:
        """(x₀, o): the softcap's joint and sigmoid offset (k=12, max=10: 9.0825, 7.1721)."""
        k, m = float(self.k), float(self.max)
        e = 0.5 * (k - math.sqrt(k - 4.0) * math.sqrt(k) - 2.0)
        u = -(m / k) * math.log(e)
        x0 = m / (1.0 + e)
        return x0, x0 - u

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the clamp elementwise (differentiable); ones without a gradient when disabled."""
        if not self.enabled:
            return torch.ones_like(x).detach()
        if self.mode == "none":
            return x
        if self.mode == "softcap":
            x0, o = self.softcap_constants()
            m = float(self.max)
            capped = m * torch.sigmoid((float(self.k) / m) * (x - o))
            y = torch.where(x < x0, x, capped)
            return torch.clamp(y, min=float(self.min))
        lo, hi, a = float(self.min), float(self.max), float(self.slope)
        return lo + Fn.leaky_relu(hi - Fn.leaky_relu(hi - x, a) - lo, a)
