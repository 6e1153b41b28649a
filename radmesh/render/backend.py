"""Backend selection for the rasterization primitives.

``"cpu"``: numba z-buffer + analytic torch/numba gradients (always available).
``"nvdiffrast"``: NVlabs nvdiffrast on CUDA tensors (optional extra, not on PyPI)::

    pip install git+https://github.com/NVlabs/nvdiffrast.git --no-build-isolation

``"auto"``: nvdiffrast for CUDA tensors when it imports, the CPU backend otherwise (CUDA inputs are
then processed on the CPU and the results moved back to their device).
"""

from __future__ import annotations

import torch

from radmesh.errors import RenderError

BACKENDS = ("auto", "cpu", "nvdiffrast")
NVDIFFRAST_INSTALL = ("pip install git+https://github.com/NVlabs/nvdiffrast.git "
                      "--no-build-isolation")

# One RasterizeCudaContext per CUDA device: creating one costs far more than a rasterize call.
_CONTEXTS: dict[str, object] = {}


def nvdiffrast_status() -> tuple[bool, str]:
    """(available, reason). Available means CUDA is usable and ``nvdiffrast.torch`` imports."""
    if not torch.cuda.is_available():
        return False, "CUDA is not available (torch.cuda.is_available() is False)"
    try:
        import nvdiffrast.torch  # noqa: F401
    except Exception as exc:  # ImportError, or a failed JIT build of its plugin
        return False, f"nvdiffrast cannot be imported ({type(exc).__name__}: {exc})"
    return True, "ok"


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
        if device.type != "cuda":
            raise RenderError("render backend 'nvdiffrast' needs CUDA tensors; move the inputs "
                              "to a CUDA device or use backend='cpu'")
        return "nvdiffrast"
    if device.type == "cuda" and nvdiffrast_status()[0]:
        return "nvdiffrast"
    return "cpu"


def nvdiffrast_context(device: torch.device):
    """The cached ``nvdiffrast.torch.RasterizeCudaContext`` of a CUDA device."""
    import nvdiffrast.torch as dr
    key = str(device)
    if key not in _CONTEXTS:
        _CONTEXTS[key] = dr.RasterizeCudaContext(device=device)
    return _CONTEXTS[key]
