"""The run loop: one edit = one remesh-aware optimization, steppable (see ``Run``)."""

from radmesh.run.run import Run, resolve_device
from radmesh.run.types import EpochInfo, Snapshot, load_snapshot

__all__ = ["EpochInfo", "Run", "Snapshot", "load_snapshot", "resolve_device"]
