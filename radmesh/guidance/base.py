"""The ``Guidance`` interface shared by every backend, and the small pieces the text guidances share:
device/dtype resolution, the seeded generator, timestep sampling and the SDS gradient injection.

A guidance turns a batch of renders into a scalar whose gradient drives the geometry::

    g = make_guidance("target", target="scan.obj")
    g.attach(normalization)                       # once, with the run's input normalization
    loss = g.loss(images, epoch=1, cameras=cams, lights=lights, alpha=alpha)
    loss.backward()
    g.last_terms                                  # {"l1": ..., "silhouette": ...}
"""

from __future__ import annotations

import contextlib
import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch

from radmesh.device import resolve_device  # noqa: F401  (the guidance backends import it from here)
from radmesh.errors import ConfigError

_DTYPES = {"fp16": torch.float16, "float16": torch.float16, "half": torch.float16,
           "bf16": torch.bfloat16, "bfloat16": torch.bfloat16,
           "fp32": torch.float32, "float32": torch.float32, "float": torch.float32}


class Guidance(ABC):
    """Base class: one supervision signal behind a fixed interface.

    Subclasses implement :meth:`loss`. ``last_terms`` holds the (weighted) per-term values of the last
    ``loss`` call as plain floats, for logging; they sum to the returned loss's value. A subclass may
    assign 0-dim tensors: they are read back only when ``last_terms`` is read, so computing a loss
    on a GPU does not wait for the device in the middle of the loss.
    """

    kind: str = "base"

    #: Whether the same images and views always give the same loss (no noise and no timestep
    #: drawn). A run then reuses the first backward's gradient for the later accumulation steps of
    #: an epoch instead of running the loss again. False unless a subclass is sure.
    deterministic: bool = False

    def __init__(self, *, seed: int = 0, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.seed = int(seed)
        self.generator = torch.Generator(device="cpu")
        self.generator.manual_seed(self.seed)
        self.last_terms = {}

    @property
    def last_terms(self) -> dict[str, float]:
        """The weighted per-term values of the last ``loss`` call, as floats."""
        terms = self._terms
        if any(isinstance(v, torch.Tensor) for v in terms.values()):
            terms = {k: float(v) for k, v in terms.items()}
            self._terms = terms
        return dict(terms)

    def last_terms_unread(self) -> dict[str, torch.Tensor | float]:
        """``last_terms`` as the last ``loss`` call assigned them: 0-dim tensors are not read back
        (a run collects an epoch's values and reads them in one transfer), floats stay floats."""
        return dict(self._terms)

    @last_terms.setter
    def last_terms(self, terms: dict[str, Any]) -> None:
        self._terms = {k: (v.detach() if isinstance(v, torch.Tensor) else float(v)) for k, v in dict(terms).items()}

    @abstractmethod
    def loss(self, images: torch.Tensor, *, epoch: int, cameras: Any, lights: Any = None,
             alpha: torch.Tensor | None = None) -> torch.Tensor:
        """Scalar loss for renders ``images (B,3,H,W)`` in [0,1] at 1-based ``epoch``."""

    def __call__(self, images: torch.Tensor, **kw: Any) -> torch.Tensor:
        return self.loss(images, **kw)

    def attach(self, normalization: Any) -> None:
        """Receive the run's input-mesh ``Normalization`` (no-op unless the guidance holds geometry)."""

    def rng_state(self) -> dict:
        """The guidance's own CPU generator state (it draws every timestep and noise).

        Returns ``{"seed": int, "generator": uint8 Tensor}``; restore with :meth:`set_rng_state`.
        """
        return {"seed": self.seed, "generator": self.generator.get_state().clone()}

    def set_rng_state(self, state: dict) -> None:
        """Restore a state returned by :meth:`rng_state` (accepts numpy arrays or uint8 tensors)."""
        if "generator" not in state:
            raise ConfigError("guidance rng state has no 'generator' entry; pass what rng_state() returned")
        g = state["generator"]
        g = torch.as_tensor(np.asarray(g, dtype=np.uint8)) if not isinstance(g, torch.Tensor) else g
        self.generator.set_state(g.to(torch.uint8).cpu())
        if "seed" in state:
            self.seed = int(np.asarray(state["seed"]))


def resolve_dtype(dtype: str | torch.dtype | None, device: torch.device) -> torch.dtype:
    """``"auto"`` → float16 on CUDA, float32 on CPU. Also "fp16", "bf16", "fp32" or a torch dtype.

    float16 on a CPU is refused (diffusers cannot run fp16 pipelines on CPU; use bf16 or fp32).
    """
    if dtype is None or dtype == "auto":
        return torch.float16 if device.type == "cuda" else torch.float32
    if isinstance(dtype, torch.dtype):
        out = dtype
    elif isinstance(dtype, str) and dtype.lower() in _DTYPES:
        out = _DTYPES[dtype.lower()]
    else:
        raise ConfigError(f"guidance option 'dtype': {dtype!r} is not one of 'auto', 'fp16', 'bf16', 'fp32'")
    if out not in (torch.float16, torch.bfloat16, torch.float32):
        raise ConfigError(f"guidance option 'dtype': {dtype!r} must be fp16, bf16 or fp32")
    if out == torch.float16 and device.type == "cpu":
        raise ConfigError("guidance option 'dtype': fp16 does not run on CPU; use 'bf16' or 'fp32' (or 'auto')")
    return out


def step_range(t_range: tuple[float, float], num_train_timesteps: int) -> tuple[int, int]:
    """Integer timestep bounds ``(int(T·lo), int(T·hi))``; both inclusive. (0.02, 0.98) → (20, 980)."""
    try:
        lo, hi = (float(x) for x in t_range)
    except (TypeError, ValueError):
        raise ConfigError(f"guidance option 't_range' must be two numbers (lo, hi), got {t_range!r}") from None
    if not (0.0 <= lo <= hi <= 1.0):
        raise ConfigError(f"guidance option 't_range' must satisfy 0 <= lo <= hi <= 1, got {t_range!r}")
    a, b = int(num_train_timesteps * lo), int(num_train_timesteps * hi)
    return a, min(b, num_train_timesteps - 1)


def sample_timesteps(gen: torch.Generator, n: int, lo: int, hi: int) -> torch.Tensor:
    """``n`` integer timesteps uniform on ``{lo..hi}`` (inclusive), int64 on the CPU."""
    return torch.randint(lo, hi + 1, (n,), generator=gen, dtype=torch.long)


def sample_noise(gen: torch.Generator, shape: tuple[int, ...], device: torch.device) -> torch.Tensor:
    """Standard normal float32 noise drawn on the CPU generator (device-independent), then moved."""
    return torch.randn(shape, generator=gen, dtype=torch.float32).to(device)


def add_noise(x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor, alphas_cumprod: torch.Tensor) -> torch.Tensor:
    """Forward diffusion ``√ᾱ_t·x0 + √(1−ᾱ_t)·ε`` per batch item (float32)."""
    ab = alphas_cumprod.to(x0.device)[t.to(x0.device)].view(-1, *([1] * (x0.dim() - 1)))
    return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise


def cfg(eps_cond: torch.Tensor, eps_uncond: torch.Tensor, scale: float) -> torch.Tensor:
    """Classifier-free guidance in the paper's form ``ε_c + s·(ε_c − ε_u)`` (= standard form at s+1)."""
    return eps_cond + scale * (eps_cond - eps_uncond)


def no_autocast(device: torch.device) -> contextlib.AbstractContextManager[None]:
    """A context that turns autocast off for ``device`` (a null context on device types that have
    no autocast, such as meta), so the UNets run in the guidance's own dtype."""
    if torch.amp.is_autocast_available(device.type):
        return torch.autocast(device_type=device.type, enabled=False)
    return contextlib.nullcontext()


def sds_loss(x: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """``½·‖x − sg(x − g)‖²_sum / B``: a scalar whose gradient w.r.t. ``x`` is exactly ``g / B``."""
    B = x.shape[0]
    target = (x - grad).detach()
    return 0.5 * ((x - target) ** 2).sum() / B


def finalize_grad(g: torch.Tensor, grad_clip: float | None) -> torch.Tensor:
    """``nan_to_num`` then an optional symmetric clamp to ``[-grad_clip, grad_clip]``."""
    g = torch.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)
    if grad_clip is not None:
        g = g.clamp(-grad_clip, grad_clip)
    return g


def check_images(images: torch.Tensor) -> None:
    """Validate a render batch ``(B,3,H,W)`` floating tensor."""
    from radmesh.errors import RenderError

    if not isinstance(images, torch.Tensor) or images.dim() != 4 or images.shape[1] != 3:
        shape = tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__
        raise RenderError(f"guidance expects images of shape (B,3,H,W), got {shape}")
    if not images.is_floating_point():
        raise RenderError(f"guidance expects floating-point images in [0,1], got dtype {images.dtype}")


def check_grad_clip(grad_clip: Any) -> float | None:
    if grad_clip is None:
        return None
    try:
        v = float(grad_clip)
    except (TypeError, ValueError):
        raise ConfigError(f"guidance option 'grad_clip' must be a positive number or None, got {grad_clip!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise ConfigError(f"guidance option 'grad_clip' must be a positive number or None, got {grad_clip!r}")
    return v
