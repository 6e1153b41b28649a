"""Backend selection for the rasterization primitives.

``"cpu"``: numba z-buffer + analytic torch/numba gradients (always available).
``"nvdiffrast"``: NVlabs nvdiffrast on CUDA tensors (optional extra, not on PyPI)::

    pip install git+https://github.com/NVlabs/nvdiffrast.git --no-build-isolation

``"auto"``: nvdiffrast for CUDA tensors when it imports, the CPU backend otherwise (CUDA inputs are
then processed on the CPU and the results moved back to their device). On a CUDA machine where
nvdiffrast cannot be imported, ``"auto"`` warns once per process, saying what failed and how
to install it.

Meta tensors are accepted by the nvdiffrast route (they carry shapes, dtypes and devices but no
values), so the wrappers' input preparation can be checked without a GPU.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import torch

from radmesh.errors import RenderError

if TYPE_CHECKING:
    from types import ModuleType

BACKENDS = ("auto", "cpu", "nvdiffrast")
NVDIFFRAST_INSTALL = ("pip install git+https://github.com/NVlabs/nvdiffrast.git "
                      "--no-build-isolation")

# One RasterizeCudaContext per CUDA device: creating one costs far more than a rasterize call.
_CONTEXTS: dict[str, object] = {}
# The outcome of importing nvdiffrast (a failed import would otherwise be retried on every call),
# and whether "auto" has warned about it.
_IMPORT: dict[str, object] = {}


def _import_nvdiffrast() -> tuple[bool, str]:
    if "status" not in _IMPORT:
        try:
            import nvdiffrast.torch  # noqa: F401
        except Exception as exc:  # ImportError, or a failed JIT build of its plugin
            _IMPORT["status"] = (False, f"nvdiffrast cannot be imported ({type(exc).__name__}: {exc})")
        else:
            _IMPORT["status"] = (True, "ok")
    return _IMPORT["status"]  # type: ignore[return-value]


def reset_nvdiffrast_status() -> None:
    """Forget the cached import outcome, the "auto" warning and the contexts (e.g. after installing
    nvdiffrast in a running process)."""
    _IMPORT.clear()
    _CONTEXTS.clear()


def nvdiffrast_status() -> tuple[bool, str]:
    """(available, reason). Available means CUDA is usable and ``nvdiffrast.torch`` imports.

    The import is attempted once per process; :func:`reset_nvdiffrast_status` forgets the outcome.
    """
    if not torch.cuda.is_available():
        return False, "CUDA is not available (torch.cuda.is_available() is False)"
    return _import_nvdiffrast()


def _warn_auto_fallback(why: str) -> None:
    if _IMPORT.get("warned"):
        return
    _IMPORT["warned"] = True
    warnings.warn(f"render backend 'auto' is using the CPU rasterizer for CUDA tensors because {why}; "
                  f"every render then copies to the host and back. Install nvdiffrast with "
                  f"`{NVDIFFRAST_INSTALL}` (it needs the CUDA toolkit and torch >= 2.7), or pass "
                  "backend='cpu' to silence this warning.", RuntimeWarning, stacklevel=4)


def resolve_backend(backend: str, device: torch.device) -> str:
    """Map ``"auto"|"cpu"|"nvdiffrast"`` and the input tensors' device to the backend to run.

    Raises :class:`RenderError` for an unknown name, or when nvdiffrast is requested but cannot
    run here (the message says how to install it).
    """
    if backend not in BACKENDS:
        raise RenderError(f"unknown render backend {backend!r}; choose one of {BACKENDS}")
    if backend == "cpu":
        return "cpu"
    if backend == "nvdiffrast":
        ok, why = nvdiffrast_status()
        if not ok:
            raise RenderError(
                f"render backend 'nvdiffrast' was requested but {why}. On a CUDA machine install "
                f"it with `{NVDIFFRAST_INSTALL}` (it needs the CUDA toolkit and torch >= 2.7), "
                "or use backend='cpu'.")
        if device.type not in ("cuda", "meta"):
            raise RenderError("render backend 'nvdiffrast' needs CUDA tensors; move the inputs "
                              "to a CUDA device or use backend='cpu'")
        return "nvdiffrast"
    if device.type == "cuda":
        ok, why = nvdiffrast_status()
        if ok:
            return "nvdiffrast"
        _warn_auto_fallback(why)
    return "cpu"


def nvdiffrast_module() -> ModuleType:
    """``nvdiffrast.torch`` (only called once :func:`resolve_backend` chose nvdiffrast)."""
    import nvdiffrast.torch as dr

    return dr


def nvdiffrast_context(device: torch.device) -> Any:
    """The cached ``nvdiffrast.torch.RasterizeCudaContext`` of a CUDA device."""
    key = str(device)
    if key not in _CONTEXTS:
        _CONTEXTS[key] = nvdiffrast_module().RasterizeCudaContext(device=device)
    return _CONTEXTS[key]
