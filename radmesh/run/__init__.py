"""The run loop: one edit = one remesh-aware optimization, steppable (see ``Run``); its state
between epochs (``RunState``), the on-disk schema (``radmesh.run.schema``) and the folder lock
(``RunLock``)."""

from radmesh.device import resolve_device
from radmesh.run.lock import RunLock
from radmesh.run.run import Run, initial_state
from radmesh.run.state import RunState
from radmesh.run.types import EpochInfo, Snapshot, load_snapshot

__all__ = ["EpochInfo", "Run", "RunLock", "RunState", "Snapshot", "initial_state", "load_snapshot",
           "resolve_device"]
