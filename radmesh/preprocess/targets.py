"""Remesh target lengths and iteration counts by remesh index.

When a run remeshes, and with which index, is the run loop's rule (``radmesh.run.Run.step``):
every ``remesh.every`` epochs and at the last one, the index counting the remeshes so far.
"""

from __future__ import annotations

import math

from radmesh.config import RemeshConfig
from radmesh.errors import ConfigError


def remesh_target_length(cfg: RemeshConfig, remesh_index: int, avglen: float) -> float:
    """Target edge length of a remesh: ``cfg.multiplier(remesh_index) · avglen``.

    Index -1 or 0 is the initial remesh (multiplier ``cfg.init_multiplier``, or the target schedule
    extrapolated to 0: 1.7444 local, 1.4235 global); index k >= 1 is the k-th remesh of the loop. ``avglen`` is the mean edge length chosen by ``cfg.use_avglen`` (see
    :func:`reference_avglen`).

    Example
    -------
    >>> from radmesh.config import RunConfig
    >>> round(remesh_target_length(RunConfig.preset("local").remesh, 12, 0.1), 6)
    0.1225
    """
    avglen = float(avglen)
    if not (math.isfinite(avglen) and avglen > 0):
        raise ConfigError(f"avglen must be a positive finite edge length, got {avglen!r}")
    if remesh_index < -1:
        raise ConfigError(f"remesh_index must be >= -1 (-1/0: initial remesh), got {remesh_index}")
    return cfg.multiplier(remesh_index) * avglen


def remesh_iterations(cfg: RemeshConfig, remesh_index: int) -> int:
    """Remesher iterations: ``cfg.init_iterations`` for the initial remesh (index -1 or 0), else
    ``cfg.iterations`` (local preset: 5 then 2; global: 2 throughout).

    Example
    -------
    >>> from radmesh.config import RunConfig
    >>> remesh_iterations(RunConfig.preset("local").remesh, -1), remesh_iterations(RunConfig.preset("local").remesh, 3)
    (5, 2)
    """
    if remesh_index < -1:
        raise ConfigError(f"remesh_index must be >= -1 (-1/0: initial remesh), got {remesh_index}")
    return cfg.init_iterations if remesh_index <= 0 else cfg.iterations


def reference_avglen(cfg: RemeshConfig, *, original: float, post_init_remesh: float | None = None,
                     latest: float | None = None) -> float:
    """The mean edge length that ``cfg.use_avglen`` names. ``post_init_remesh`` / ``latest`` fall
    back to ``original`` while they are unknown (before the initial remesh).

    Example
    -------
    >>> from radmesh.config import RunConfig
    >>> reference_avglen(RunConfig.preset("local").remesh, original=0.03, latest=0.05)
    0.03
    """
    if cfg.use_avglen == "post_init_remesh" and post_init_remesh is not None:
        return float(post_init_remesh)
    if cfg.use_avglen == "latest" and latest is not None:
        return float(latest)
    return float(original)
