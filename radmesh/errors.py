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
