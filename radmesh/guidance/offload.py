"""Keeping the guidance's diffusion UNets off the GPU between their calls (accelerate hooks).

Two modes, chosen by the guidance option ``cpu_offload``:

``"model"`` (``True``)
    Every UNet gets ``accelerate.cpu_offload_with_hook``; its weights move to the GPU at its
    forward and stay there until another model needs the room. The hooks form a ring, so before
    a UNet's forward the previous one in the ring goes back to the host: with CSD's two stages
    (called I, II, I, II, ...) stage II is offloaded before stage I runs and stage I before stage
    II, and at most one IF UNet is resident. A single hooked model would never leave the GPU, so
    a guidance with one UNet calls :meth:`OffloadedModels.release` after each call instead.
``"sequential"``
    ``accelerate.cpu_offload``: the weights stay in host memory and each submodule is copied to
    the GPU for its own forward only. Least memory, slowest.

diffusers' ``enable_model_cpu_offload`` is not used: it chains only the models of one pipeline
(``text_encoder->unet``), and with the text encoder freed each UNet's hook has no neighbour, so
no UNet ever left the GPU again after its first call.

Example
-------
>>> hooks = offload_models([unet1, unet2], "model", torch.device("cuda"))   # doctest: +SKIP
>>> hooks.mode, len(hooks.hooks)                                            # doctest: +SKIP
('model', 2)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from radmesh.errors import ConfigError, GuidanceUnavailable

OFFLOAD_MODES = ("model", "sequential")


def parse_offload(value: Any) -> str | None:
    """``False``/None → None, ``True`` → ``"model"``, ``"model"``/``"sequential"`` as given.

    Raises ``ConfigError`` for anything else.
    """
    if value is None or value is False:
        return None
    if value is True:
        return "model"
    if isinstance(value, str) and value in OFFLOAD_MODES:
        return value
    raise ConfigError(f"guidance option 'cpu_offload' must be False, True, 'model' or 'sequential', got {value!r}")


def check_offload(mode: str | None, device: torch.device, compile_: bool) -> None:
    """Refuse offloading off CUDA, and ``torch_compile`` together with offloading.

    ``torch.compile`` would trace a module whose weights accelerate's hooks move between devices
    at every call; that combination is not supported here.
    """
    if mode is None:
        return
    if device.type != "cuda":
        raise ConfigError("guidance option 'cpu_offload' needs a CUDA device (device='cuda'); on a CPU "
                          "everything already lives in host memory")
    if compile_:
        raise ConfigError("guidance options 'torch_compile' and 'cpu_offload' cannot be combined: compiling "
                          "a module whose weights accelerate moves between host and GPU at every call is not "
                          "supported. Turn one of them off (offloading saves memory, compiling saves time)")


@dataclass
class OffloadedModels:
    """What :func:`offload_models` did: ``mode`` and, for ``"model"``, the accelerate hooks
    (``UserCpuOffloadHook``, one per model, in the order given)."""

    mode: str
    hooks: list[Any] = field(default_factory=list)

    def release(self) -> None:
        """Move every hooked model back to the host now (``"model"`` mode; no-op otherwise)."""
        for h in self.hooks:
            h.offload()

    def after_calls(self) -> None:
        """Called by a guidance after its model calls of one loss: with a single hooked model
        (a ring of one, which would never leave the GPU) move it back to the host."""
        if len(self.hooks) == 1:
            self.release()


def offload_models(models: list[Any], mode: str, device: torch.device) -> OffloadedModels:
    """Attach accelerate's offload hooks to ``models`` (torch modules) for execution on ``device``.

    ``mode="model"``: ``cpu_offload_with_hook`` on each, chained in a ring (model k's hook offloads
    model k-1 before k's forward, model 0's offloads the last); the models start on the host.
    ``mode="sequential"``: ``accelerate.cpu_offload`` on each (weights streamed per submodule).

    Returns
    -------
    OffloadedModels
    """
    if mode not in OFFLOAD_MODES:
        raise ConfigError(f"offload mode must be one of {OFFLOAD_MODES}, got {mode!r}")
    try:
        from accelerate import cpu_offload, cpu_offload_with_hook
    except ImportError as e:
        from radmesh.guidance.hub import TEXT_EXTRA_HINT

        raise GuidanceUnavailable(f"cpu_offload needs the accelerate package ({e}); {TEXT_EXTRA_HINT}") from None
    if mode == "sequential":
        for m in models:
            cpu_offload(m, execution_device=device)
        return OffloadedModels(mode)
    hooks: list[Any] = []
    for m in models:
        _, h = cpu_offload_with_hook(m, execution_device=device, prev_module_hook=hooks[-1] if hooks else None)
        hooks.append(h)
    if len(hooks) > 1:  # close the ring: before the first model runs, the last one leaves the GPU
        hooks[0].hook.prev_module_hook = hooks[-1]
    return OffloadedModels(mode, hooks)
