"""Keeping the guidance's diffusion UNets off the GPU between their calls.

Two modes, chosen by the guidance option ``cpu_offload``:

``"model"`` (``True``)
    Every UNet gets a :class:`HostCopyOffload` hook. Its frozen weights (parameters and buffers)
    are copied to host memory once, pinned when the device is CUDA, and the module holds those
    host tensors while it is offloaded. Before its forward the hook copies them to the GPU (one
    host→device copy per tensor, non-blocking from pinned memory); offloading only binds the host
    copies back into the module, so no weight is ever copied from the GPU to the host and the
    GPU copies are freed once nothing refers to them. The hooks form a ring, so before a UNet's
    forward the previous one in the ring goes back to the host: with CSD's two stages (called I,
    II, I, II, ...) stage II is offloaded before stage I runs and stage I before stage II, and at
    most one IF UNet is resident. A single hooked model would never leave the GPU, so a guidance
    with one UNet calls :meth:`OffloadedModels.release` after each call instead.
``"sequential"``
    ``accelerate.cpu_offload``: the weights stay in host memory and each submodule is copied to
    the GPU for its own forward only. Least memory, slowest.

diffusers' ``enable_model_cpu_offload`` is not used: it chains only the models of one pipeline
(``text_encoder->unet``), and with the text encoder freed each UNet's hook has no neighbour, so
no UNet ever left the GPU again after its first call. accelerate's ``cpu_offload_with_hook`` is
not used either: it offloads with ``module.to("cpu")``, a full device→host copy of weights that
never change (gigabytes, twice per CSD epoch).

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

    ``torch.compile`` would trace a module whose weights the offload hooks swap between devices
    at every call; that combination is not supported here.
    """
    if mode is None:
        return
    if device.type != "cuda":
        raise ConfigError("guidance option 'cpu_offload' needs a CUDA device (device='cuda'); on a CPU "
                          "everything already lives in host memory")
    if compile_:
        raise ConfigError("guidance options 'torch_compile' and 'cpu_offload' cannot be combined: compiling "
                          "a module whose weights are swapped between host and GPU at every call is not "
                          "supported. Turn one of them off (offloading saves memory, compiling saves time)")


class HostCopyOffload:
    """The ``"model"`` offload hook of one module with frozen weights.

    Every parameter and buffer of ``model`` is copied once to host memory (pinned when
    ``device`` is CUDA; a tensor shared by several submodules is copied once) and bound into the
    module in place of the original, so the model starts offloaded. A forward pre-hook first
    offloads ``prev`` (the previous hook of the ring, if any) and then onloads this model.

    :meth:`onload` copies each host tensor to ``device`` (one host→device copy, non-blocking
    from pinned memory) and binds the copies into the module as new tensors. :meth:`offload`
    binds the host tensors back and copies nothing: the device copies are dropped, and freed as
    soon as nothing else (an autograd graph still to be backpropagated, say) refers to them. A
    device tensor changed in place while resident, as far as its version counter shows it (an
    in-place tensor op, ``load_state_dict``), is the one exception: it is copied back into its
    host copy first. Writes that bypass the counter (through ``.data``, or the running statistics
    of a BatchNorm in training mode) are lost at the offload: the weights are meant to be frozen.

    Parameters
    ----------
    model : torch.nn.Module whose weights are to live on the host between its calls; frozen (no
        parameter requires grad: a gradient accumulated on a device copy would be dropped with
        it, so such a model is refused with a ``ConfigError``).
    device : torch.device where its forward runs.

    Attributes
    ----------
    model : the module.
    device : torch.device of its forward.
    prev : HostCopyOffload or None, offloaded before ``model``'s forward.
    pinned : bool, whether the host copies are in pinned memory.

    Example
    -------
    >>> h1 = HostCopyOffload(unet1, torch.device("cuda"))                   # doctest: +SKIP
    >>> h2 = HostCopyOffload(unet2, torch.device("cuda"))                   # doctest: +SKIP
    >>> h1.prev, h2.prev = h2, h1  # each call of one moves the other off   # doctest: +SKIP
    """

    def __init__(self, model: torch.nn.Module, device: torch.device | str) -> None:
        _check_frozen(model)
        self.model = model
        self.device = torch.device(device)
        self.prev: HostCopyOffload | None = None
        self.pinned = self.device.type == "cuda" and torch.cuda.is_available()
        self._host: list[torch.Tensor] = []
        self._slots: list[tuple[dict, str, int]] = []  # (a module's _parameters or _buffers, name, index)
        index: dict[int, int] = {}
        for mod in model.modules():
            for table in (mod._parameters, mod._buffers):
                for name, t in table.items():
                    if t is None:
                        continue
                    if id(t) not in index:
                        index[id(t)] = len(self._host)
                        self._host.append(_host_copy(t, self.pinned))
                    self._slots.append((table, name, index[id(t)]))
        self._resident: list[torch.Tensor] | None = None
        self._versions: list[int] = []
        self._bind(self._host)
        self._handle = model.register_forward_pre_hook(self._before_forward)

    @property
    def resident(self) -> bool:
        """Whether the model's weights are on ``device`` now."""
        return self._resident is not None

    def host_tensors(self) -> list[torch.Tensor]:
        """The host copies (one per distinct tensor, in module order); the module holds exactly
        these while it is offloaded."""
        return list(self._host)

    def onload(self) -> None:
        """Copy the weights to ``device`` and bind the copies into the model (no-op if resident)."""
        if self._resident is not None:
            return
        dev = [_device_copy(h, self.device, self.pinned) for h in self._host]
        self._versions = [d._version for d in dev]
        self._resident = dev
        self._bind(dev)

    def offload(self) -> None:
        """Bind the host copies back into the model (no-op if not resident); nothing is copied
        unless a device tensor was changed in place (see the class docstring)."""
        dev = self._resident
        if dev is None:
            return
        with torch.no_grad():
            for h, d, v in zip(self._host, dev, self._versions):
                if d._version != v:
                    h.copy_(d)
        self._resident = None
        self._bind(self._host)

    def _bind(self, tensors: list[torch.Tensor]) -> None:
        for table, name, k in self._slots:
            table[name] = tensors[k]

    def _before_forward(self, module: torch.nn.Module, args: tuple) -> None:
        if self.prev is not None:
            self.prev.offload()
        self.onload()


def _check_frozen(model: torch.nn.Module) -> None:
    """Refuse a model with a parameter that requires grad (``ConfigError``)."""
    trainable = sum(1 for p in model.parameters() if p.requires_grad)
    if trainable:
        raise ConfigError(f"model offload keeps frozen weights only, but {trainable} parameters of "
                          f"{type(model).__name__} require grad; call requires_grad_(False) first")


def _host_copy(t: torch.Tensor, pinned: bool) -> torch.Tensor:
    """``t`` in host memory (pinned if asked), a frozen Parameter again if ``t`` is one; a host
    tensor that needs no pinning is used as is."""
    h = t.detach().to("cpu")
    if pinned:
        h = h.pin_memory()
    return torch.nn.Parameter(h, requires_grad=False) if isinstance(t, torch.nn.Parameter) else h


def _device_copy(h: torch.Tensor, device: torch.device, pinned: bool) -> torch.Tensor:
    """A new copy of host tensor ``h`` on ``device`` (a copy even on the host itself, so the
    module never holds the host copy while resident), a frozen Parameter again if ``h`` is one."""
    d = h.detach().to(device, non_blocking=pinned, copy=True)
    return torch.nn.Parameter(d, requires_grad=False) if isinstance(h, torch.nn.Parameter) else d


@dataclass
class OffloadedModels:
    """What :func:`offload_models` did: ``mode`` and, for ``"model"``, the
    :class:`HostCopyOffload` hooks (one per model, in the order given)."""

    mode: str
    hooks: list[HostCopyOffload] = field(default_factory=list)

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
    """Attach offload hooks to ``models`` (torch modules with frozen weights) for execution on
    ``device``.

    ``mode="model"``: a :class:`HostCopyOffload` on each, chained in a ring (model k's hook
    offloads model k-1 before k's forward, model 0's offloads the last); the models start on the
    host. ``mode="sequential"``: ``accelerate.cpu_offload`` on each (weights streamed per
    submodule; needs the accelerate package).

    Parameters
    ----------
    models : list of torch.nn.Module.
    mode : ``"model"`` or ``"sequential"``.
    device : torch.device where the models' forwards run.

    Returns
    -------
    OffloadedModels
    """
    if mode not in OFFLOAD_MODES:
        raise ConfigError(f"offload mode must be one of {OFFLOAD_MODES}, got {mode!r}")
    if mode == "model":
        for m in models:  # all refused before any is hooked
            _check_frozen(m)
        hooks = [HostCopyOffload(m, device) for m in models]
        if len(hooks) > 1:  # a ring: before model k runs, model k-1 (before model 0, the last) leaves
            for k, h in enumerate(hooks):
                h.prev = hooks[k - 1]
        return OffloadedModels(mode, hooks)
    try:
        from accelerate import cpu_offload
    except ImportError as e:
        from radmesh.guidance.hub import TEXT_EXTRA_HINT

        raise GuidanceUnavailable(f"cpu_offload='sequential' needs the accelerate package ({e}); "
                                  f"{TEXT_EXTRA_HINT}") from None
    for m in models:
        cpu_offload(m, execution_device=device)
    return OffloadedModels(mode)
