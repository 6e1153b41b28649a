"""Per-thread scratch buffers of the CPU renderer.

Large image-sized temporaries (z-buffer, id buffer, gradient images) are page-faulted in afresh
on every call when allocated with numpy, which costs more than the kernels themselves at 512²
on a small VM. ``scratch`` hands back the same array for the same (name, shape, dtype) on the
same thread. Only buffers that live strictly inside one forward or one backward call may come
from here: nothing returned to the caller or saved for the backward.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import DTypeLike

_LOCAL = threading.local()


def scratch(name: str, shape: tuple[int, ...], dtype: DTypeLike) -> np.ndarray:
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


def scratch_zeros(name: str, shape: tuple[int, ...], dtype: DTypeLike) -> np.ndarray:
    """Like :func:`scratch`, zero-filled."""
    arr = scratch(name, shape, dtype)
    arr.fill(0)
    return arr


class _Pool:
    """Free lists of large arrays saved for a backward pass; see :class:`Lease`."""

    def __init__(self, keep: int = 2):
        self._free: dict[tuple, list[np.ndarray]] = {}
        self._lock = threading.Lock()
        self._keep = keep

    def take(self, shape: tuple[int, ...], dtype: DTypeLike) -> np.ndarray:
        key = (tuple(shape), np.dtype(dtype).str)
        with self._lock:
            lst = self._free.get(key)
            if lst:
                return lst.pop()
        return np.empty(shape, dtype=dtype)

    def give(self, arr: np.ndarray) -> None:
        key = (arr.shape, arr.dtype.str)
        with self._lock:
            lst = self._free.setdefault(key, [])
            if len(lst) < self._keep:
                lst.append(arr)


_POOL = _Pool()


class Lease:
    """Arrays borrowed from the pool for the lifetime of this object.

    Store the lease on an autograd ``ctx`` next to the arrays: when the graph is freed (after
    backward, or at once under ``no_grad``) the lease dies and the arrays go back to the pool,
    so a retained graph keeps its buffers and nothing is ever reused while still referenced by
    a live graph. The arrays must not escape to the caller.
    """

    def __init__(self) -> None:
        self._arrays: list[np.ndarray] = []

    def take(self, shape: tuple[int, ...], dtype: DTypeLike) -> np.ndarray:
        arr = _POOL.take(shape, dtype)
        self._arrays.append(arr)
        return arr

    def __del__(self) -> None:
        for arr in self._arrays:
            _POOL.give(arr)
        self._arrays = []
