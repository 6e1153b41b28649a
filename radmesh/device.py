"""Which torch device a config's ``device`` names: the one place ``"auto"`` is resolved."""

from __future__ import annotations

import torch

from radmesh.errors import ConfigError

__all__ = ["resolve_device"]


def resolve_device(device: str | torch.device | None, *, field: str = "device") -> torch.device:
    """``"auto"`` (or None) is CUDA when torch sees a GPU, else the CPU; anything else is passed to
    ``torch.device``.

    Parameters
    ----------
    device : str, torch.device or None
        ``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or a ``torch.device``.
    field : str
        The config field named in error messages (``"device"``, ``"guidance option 'device'"``).

    Returns
    -------
    torch.device

    Raises
    ------
    ConfigError
        The name is not a torch device, or CUDA is asked for where torch has none.

    Example
    -------
    >>> resolve_device("cpu")
    device(type='cpu')
    """
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ConfigError(f"{field} {device!r} is not a torch device ({e}); use 'auto', 'cpu', "
                          f"'cuda' or 'cuda:N'") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{field} {str(device)!r} was requested but CUDA is not available here; "
                          f"set device = \"cpu\" or \"auto\" (e.g. --set device=auto)")
    return dev
