"""The window under polyscope: GLFW's event stream, the primary monitor and the GL renderer.

Polyscope's Python API reads the mouse once per frame (imgui merges the cursor moves queued
between two frames into the last one), and its only way to wait is to draw. Its bindings module
also exports the GLFW and GL entry points it was built with, so this module reaches them through
``ctypes``:

- :class:`WindowEvents` chains a callback in front of each of imgui's GLFW callbacks (imgui still
  gets every event). It records the cursor path at the event rate (with the left button's state at
  each move) and counts events, and :meth:`WindowEvents.wait` sleeps in ``glfwWaitEventsTimeout``
  (the GIL released) until an event arrives: an idle viewer draws nothing and still wakes at once
  on input.
- :func:`gl_renderer` reads ``GL_RENDERER`` of the current context (GLFW or EGL);
  :func:`is_software_renderer` tells Mesa's llvmpipe and the like from a GPU.
- :func:`primary_monitor_size` and :func:`default_window_size` pick the first window size.

Only the main thread calls these (the GLFW callbacks run in it, inside ``frame_tick`` or
:meth:`WindowEvents.wait`).
"""

from __future__ import annotations

import ctypes
import time
from typing import Any

__all__ = ["WindowEvents", "gl_renderer", "is_software_renderer", "primary_monitor_size",
           "default_window_size", "SMALL_WINDOW"]

#: The first window under software GL (fill-bound: every pixel costs CPU), or when the monitor is unknown.
SMALL_WINDOW = (960, 600)
#: Lower-case fragments of ``GL_RENDERER`` strings of CPU rasterizers.
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software rasterizer", "swiftshader", "lavapipe",
                      "gdi generic")
_GL_RENDERER = 0x1F01

_ptr = ctypes.c_void_p
_CURSOR = ctypes.CFUNCTYPE(None, _ptr, ctypes.c_double, ctypes.c_double)
_BUTTON = ctypes.CFUNCTYPE(None, _ptr, ctypes.c_int, ctypes.c_int, ctypes.c_int)
_KEY = ctypes.CFUNCTYPE(None, _ptr, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int)
_CHAR = ctypes.CFUNCTYPE(None, _ptr, ctypes.c_uint)
_INT = ctypes.CFUNCTYPE(None, _ptr, ctypes.c_int)
_INT2 = ctypes.CFUNCTYPE(None, _ptr, ctypes.c_int, ctypes.c_int)
_VOID = ctypes.CFUNCTYPE(None, _ptr)
_DROP = ctypes.CFUNCTYPE(None, _ptr, ctypes.c_int, ctypes.POINTER(ctypes.c_char_p))


class _VideoMode(ctypes.Structure):
    _fields_ = [(n, ctypes.c_int) for n in ("width", "height", "red", "green", "blue", "refresh")]


def _bindings() -> Any | None:
    """Polyscope's bindings module as a ctypes library (None if it cannot be loaded)."""
    try:
        import polyscope_bindings

        return ctypes.CDLL(polyscope_bindings.__file__)
    except (ImportError, OSError, AttributeError):
        return None


def _glfw_window(lib: Any) -> int | None:
    """Polyscope's GLFW window (its context is the current one), or None (another backend)."""
    import polyscope as ps

    try:
        if "glfw" not in ps.get_render_engine_backend_name().lower():
            return None
        lib.glfwGetCurrentContext.restype = _ptr
        return lib.glfwGetCurrentContext() or None
    except (AttributeError, RuntimeError):
        return None


def gl_renderer() -> str:
    """``GL_RENDERER`` of the current OpenGL context (polyscope's), e.g.
    ``"llvmpipe (LLVM 15.0.6, 256 bits)"``; ``""`` when it cannot be read.

    Example
    -------
    >>> gl_renderer()  # doctest: +SKIP
    'NVIDIA GeForce RTX 4090/PCIe/SSE2'
    """
    addr = None
    lib = _bindings()
    if lib is not None and _glfw_window(lib) is not None:
        lib.glfwGetProcAddress.restype, lib.glfwGetProcAddress.argtypes = _ptr, [ctypes.c_char_p]
        addr = lib.glfwGetProcAddress(b"glGetString")
    if not addr:
        try:
            egl = ctypes.CDLL("libEGL.so.1")
            egl.eglGetProcAddress.restype, egl.eglGetProcAddress.argtypes = _ptr, [ctypes.c_char_p]
            addr = egl.eglGetProcAddress(b"glGetString")
        except (OSError, AttributeError):
            addr = None
    if not addr:
        return ""
    s = ctypes.CFUNCTYPE(ctypes.c_char_p, ctypes.c_uint)(addr)(_GL_RENDERER)
    return s.decode(errors="replace") if s else ""


def is_software_renderer(renderer: str) -> bool:
    """Whether a ``GL_RENDERER`` string names a CPU rasterizer (Mesa llvmpipe, softpipe, ...).

    Example
    -------
    >>> is_software_renderer("llvmpipe (LLVM 15.0.6, 256 bits)"), is_software_renderer("NVIDIA H100/PCIe/SSE2")
    (True, False)
    """
    r = renderer.lower()
    return any(s in r for s in SOFTWARE_RENDERERS)


def primary_monitor_size() -> tuple[int, int] | None:
    """Pixels of the primary monitor's current video mode (GLFW backend), else None."""
    lib = _bindings()
    if lib is None or _glfw_window(lib) is None:
        return None
    lib.glfwGetPrimaryMonitor.restype = _ptr
    mon = lib.glfwGetPrimaryMonitor()
    if not mon:
        return None
    lib.glfwGetVideoMode.restype, lib.glfwGetVideoMode.argtypes = ctypes.POINTER(_VideoMode), [_ptr]
    mode = lib.glfwGetVideoMode(mon)
    if not mode:
        return None
    return int(mode.contents.width), int(mode.contents.height)


def default_window_size(renderer: str, monitor: tuple[int, int] | None, share: float = 0.8) -> tuple[int, int]:
    """The first window: ``share`` of the primary monitor on a GPU renderer; :data:`SMALL_WINDOW`
    under software GL (fill-bound) or when the monitor or renderer is unknown.

    Parameters
    ----------
    renderer : ``GL_RENDERER`` (see :func:`gl_renderer`). monitor : (width, height) or None.
    share : fraction of each monitor side, in (0, 1].

    Returns
    -------
    (width, height) int pixels.

    Example
    -------
    >>> default_window_size("NVIDIA GeForce RTX 4090/PCIe/SSE2", (2560, 1440))
    (2048, 1152)
    >>> default_window_size("llvmpipe (LLVM 15.0.6, 256 bits)", (2560, 1440))
    (960, 600)
    """
    if not 0 < share <= 1:
        raise ValueError(f"share must be in (0, 1], got {share}")
    if not renderer or is_software_renderer(renderer) or not monitor or min(monitor) <= 0:
        return SMALL_WINDOW
    return int(round(monitor[0] * share)), int(round(monitor[1] * share))


class WindowEvents:
    """Event-rate input from polyscope's GLFW window (see the module docstring).

    Use :meth:`attach` (None under EGL or the mock backend, which have no event stream); call
    :meth:`detach` before the window goes. ``trail`` holds ``(x, y, left_down)`` window-pixel
    cursor samples since the last :meth:`take_trail`; ``events`` counts every event received.
    """

    #: GLFW setters chained, with the callback type each takes.
    _SETTERS = (("glfwSetCursorPosCallback", _CURSOR), ("glfwSetMouseButtonCallback", _BUTTON),
                ("glfwSetScrollCallback", _CURSOR), ("glfwSetKeyCallback", _KEY),
                ("glfwSetCharCallback", _CHAR), ("glfwSetWindowFocusCallback", _INT),
                ("glfwSetCursorEnterCallback", _INT), ("glfwSetWindowSizeCallback", _INT2),
                ("glfwSetFramebufferSizeCallback", _INT2), ("glfwSetWindowRefreshCallback", _VOID),
                ("glfwSetWindowCloseCallback", _VOID), ("glfwSetDropCallback", _DROP))

    def __init__(self, lib: Any, window: int) -> None:
        self._lib, self._win = lib, window
        self.trail: list[tuple[float, float, bool]] = []
        self.events = 0
        self._left = False
        self._installed: list[tuple[str, Any, Any, int | None]] = []   # setter, type, ours, previous
        lib.glfwWaitEventsTimeout.argtypes = [ctypes.c_double]
        lib.glfwWaitEventsTimeout.restype = None
        for name, kind in self._SETTERS:
            setter = getattr(lib, name)
            setter.restype, setter.argtypes = _ptr, [_ptr, _ptr]
            holder: list[Any] = [None]
            cb = kind(self._make(name, holder))
            prev = setter(window, ctypes.cast(cb, _ptr))
            holder[0] = kind(prev) if prev else None
            self._installed.append((name, kind, cb, prev))

    @classmethod
    def attach(cls) -> "WindowEvents | None":
        """Chain onto polyscope's GLFW window; None when polyscope runs another backend."""
        lib = _bindings()
        win = None if lib is None else _glfw_window(lib)
        return None if win is None else cls(lib, win)

    def _make(self, name: str, holder: list[Any]) -> Any:
        def on_event(*args: Any) -> None:
            self.events += 1
            if name == "glfwSetMouseButtonCallback" and args[1] == 0:
                self._left = args[2] != 0                      # GLFW_PRESS 1 (REPEAT 2), RELEASE 0
            elif name == "glfwSetCursorPosCallback":
                self.trail.append((float(args[1]), float(args[2]), self._left))
            if holder[0] is not None:
                holder[0](*args)

        return on_event

    def take_trail(self) -> list[tuple[float, float, bool]]:
        """The cursor samples recorded since the last call, oldest first (and forget them)."""
        out, self.trail = self.trail, []
        return out

    def wait(self, timeout: float) -> bool:
        """Sleep until a window event arrives or ``timeout`` seconds pass (GIL released);
        returns whether an event arrived (imgui has it queued for the next frame)."""
        n = self.events
        if timeout > 0:
            self._lib.glfwWaitEventsTimeout(ctypes.c_double(timeout))
        return self.events != n

    def detach(self) -> None:
        """Give the window its previous callbacks back."""
        for name, _kind, _cb, prev in reversed(self._installed):
            getattr(self._lib, name)(self._win, prev)
        self._installed = []


def sleep_or_wait(events: WindowEvents | None, timeout: float) -> bool:
    """Wait ``timeout`` seconds: on window events when there is a stream (returns early, True),
    else ``time.sleep`` (returns False)."""
    if events is not None:
        return events.wait(timeout)
    if timeout > 0:
        time.sleep(timeout)
    return False
