"""Sessions: the viewer's edit tree (original → edits, with branches), its folder with autosave,
and the worker (a thread, or a spawned process) that steps a :class:`radmesh.run.Run` behind a bounded queue."""

from radmesh.session.session import NodeGeometry, Session, TexturedGeometry, TimelineEntry
from radmesh.session.tree import NODE_STATUSES, EditNode
from radmesh.session.process_worker import ProcessRunWorker, RunMirror
from radmesh.session.worker import RunWorker, Update

__all__ = ["EditNode", "NODE_STATUSES", "NodeGeometry", "ProcessRunWorker", "RunMirror", "RunWorker", "Session", "TexturedGeometry", "TimelineEntry", "Update"]
