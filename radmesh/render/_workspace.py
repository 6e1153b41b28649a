"""Per-thread scratch buffers of the CPU renderer.

Large image-sized temporaries (z-buffer, id buffer, gradient images) are page-faulted in afresh
on every call when allocated with numpy, which costs more than the kernels themselves at 512²
on a small VM. ``scratch`` hands back the same array for the same (name, shape, dtype) on the
same thread. Only buffers that live strictly inside one forward or one backward call may come
from here: nothing returned to the caller or saved for the backward.
"""

from __future__ import annotations

import threading

import numpy as np

_LOCAL = threading.local()


def scratch(name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised array of ``shape``/``dtype``, reused across calls on this thread."""
    pool = getattr(_LOCAL, "pool", None)
    if pool is None:
        pool = _LOCAL.pool = {}
    arr = pool.get(name)
    dtype = np.dtype(dtype)
    if arr is None or arr.shape != tuple(shape) or arr.dtype != dtype:
        arr = np.empty(shape, dtype=dtype)
        pool[name] = arr
    return arr


def scratch_zeros(name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """Like :func:`scratch`, zero-filled."""
    arr = scratch(name, shape, dtype)
    arr.fill(0)
    return arr
