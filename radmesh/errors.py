"""Exception types shared across RADmesh. Every user-facing failure is one of these, with a message
that says what went wrong and what to do about it."""

from __future__ import annotations


class RadmeshError(Exception):
    """Base class of every RADmesh error a user may see."""


class MeshError(RadmeshError, ValueError):
    """An input mesh is unreadable, empty, non-manifold or degenerate. The message names the
    offending elements (vertex, edge or face indices) and the fix."""


class SelectionError(RadmeshError, ValueError):
    """A vertex selection is empty, of the wrong length, or unreadable."""


class ConfigError(RadmeshError, ValueError):
    """A configuration field is unknown or invalid; the message names the field."""


class GuidanceUnavailable(RadmeshError, RuntimeError):
    """A guidance backend cannot run here (missing extra, weights, licence, CUDA). The message says
    exactly what to install, accept or set."""


class RenderError(RadmeshError, RuntimeError):
    """Rendering failed on bad input (NaN vertices, bad shapes) or a missing backend."""


class RunError(RadmeshError, RuntimeError):
    """An optimization run cannot continue (NaN geometry, unreadable run directory)."""


class RunLocked(RunError):
    """Another process (or another open run/session in this one) is writing the same folder. The
    message names the holder's pid, host and command when its lock file records them."""


class DamagedFile(RunError):
    """A run, snapshot or session file is damaged (truncated, altered, unreadable): its checksum
    or archive no longer matches what was written. ``path`` is the file, ``reason`` what is wrong."""

    def __init__(self, path: object, reason: str) -> None:
        self.path, self.reason = path, reason
        where = f"{path} is damaged: " if path is not None else ""
        super().__init__(f"{where}{reason}")

    def __reduce__(self) -> tuple:
        return (type(self), (self.path, self.reason))
