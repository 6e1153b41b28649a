"""What the session, the workers and the viewer read from a run.

``RunLike`` is met by :class:`radmesh.run.Run` (the run itself, in the worker thread or the worker
process) and by :class:`radmesh.session.process_worker.RunMirror` (the parent process's copy of a
run stepped in a child). Code that only reads a run's state takes a ``RunLike``, so either works.

Example
-------
>>> from radmesh.run.protocols import RunLike
>>> from radmesh.session.process_worker import RunMirror
>>> isinstance(RunMirror(), RunLike)
True
"""

from __future__ import annotations

from typing import Any, Iterable, Protocol, runtime_checkable

import numpy as np

from radmesh.run.types import Snapshot


@runtime_checkable
class RunLike(Protocol):
    """The read side of a run, in the normalized frame of its input.

    Attributes
    ----------
    epoch : epochs done so far; ``total_epochs`` the planned count; ``done`` whether they are all done.
    seconds : optimization time so far (s).
    normalization : the ``radmesh.preprocess.Normalization`` mapping user units to the run's frame.
    vertices : (V,3) float64 current deformed vertices; ``faces`` (F,3) int64; ``selection`` (V,) bool.
    face_origin : (F,) int64 index into the original faces, -1 for faces a remesh made.
    original_xyz : (V,3) float64 each vertex's point on the original surface, or None.
    original_vertices : (V0,3) float64 the input's vertices (normalized), or None before known.
    snapshots : the run's remesh snapshots, oldest first.
    """

    epoch: int
    total_epochs: int
    seconds: float
    normalization: Any
    face_origin: np.ndarray | None
    original_xyz: np.ndarray | None
    original_vertices: np.ndarray | None
    snapshots: list[Snapshot]

    @property
    def vertices(self) -> np.ndarray: ...

    @property
    def faces(self) -> np.ndarray: ...

    @property
    def selection(self) -> np.ndarray: ...

    @property
    def done(self) -> bool: ...

    def layers(self, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """The attribute layers of the current state: all of them, or those in ``names``."""
        ...
