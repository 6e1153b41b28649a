"""Remesh target lengths and iteration counts by remesh index (research note §3.3)."""

from __future__ import annotations

import math

from radmesh.config import RemeshConfig
from radmesh.errors import ConfigError


def remesh_target_length(cfg: RemeshConfig, remesh_index: int, avglen: float) -> float:
    """Target edge length of a remesh: ``cfg.multiplier(remesh_index) · avglen``.

    Index -1 or 0 is the initial remesh (multiplier ``cfg.init_multiplier``, or the target schedule
    extrapolated to 0: 1.7444 local, 1.4235 global); index k >= 1 is the k-th in-loop remesh
    (epoch k·every). ``avglen`` is the mean edge length chosen by ``cfg.use_avglen`` (see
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


def remesh_index_at(cfg: RemeshConfig, epoch: int, epochs: int) -> int | None:
    """The remesh index of the in-loop remesh after 1-based ``epoch`` of an ``epochs``-long run, or
    None when that epoch does not remesh.

    As in the official code, remeshes happen when ``epoch % cfg.every == 0`` and, forced, at the
    last epoch, with index ``epoch // cfg.every`` (so a forced final remesh between multiples repeats
    the previous index's target). In-loop indices are clamped to >= 1, so a run shorter than
    ``every`` still uses the first in-loop target rather than the initial-remesh settings.

    Example
    -------
    >>> from radmesh.config import RunConfig
    >>> r = RunConfig.preset("local").remesh
    >>> remesh_index_at(r, 100, 2600), remesh_index_at(r, 150, 2600), remesh_index_at(r, 2600, 2600)
    (1, None, 26)
    """
    if not cfg.enabled or epoch < 1 or epoch > epochs:
        return None
    if epoch % cfg.every == 0 or epoch == epochs:
        return max(1, epoch // cfg.every)
    return None


def remesh_events(cfg: RemeshConfig, epochs: int) -> list[tuple[int, int]]:
    """Every in-loop remesh of an ``epochs``-long run as (epoch, remesh_index) pairs (the initial
    remesh, index 0, happens before epoch 1 and is not listed). Empty when remeshing is disabled.

    Example
    -------
    >>> from radmesh.config import RunConfig
    >>> remesh_events(RunConfig.preset("local").remesh, 250)
    [(100, 1), (200, 2), (250, 2)]
    """
    out = []
    for e in range(1, epochs + 1):
        k = remesh_index_at(cfg, e, epochs)
        if k is not None:
            out.append((e, k))
    return out
