"""The sweep's progress board: a Ray actor that the workers report to and the driver reads.

It holds each job's latest state (``state``, ``epoch``, ``total``, ``rate``, ``pid``, ``host``,
``node``), a queue of events for ``OUT/batch.log`` (a resume, an unexpected error) and, for a
sweep without a shared filesystem, the newest copy of each running job's run folder: the worker
sends the files that changed whenever it writes a snapshot, the driver writes them under
``OUT/<id>/`` as they come, and a retry of the job on any node starts from them.

This module imports nothing but the standard library, so the actor's process starts without
loading torch.

Example
-------
>>> b = ProgressBoard()
>>> b.update("job-1", {"state": "running", "epoch": 3})
>>> b.sync("job-1", {"log.csv": b"epoch\\n"}, [])
>>> states, events, files = b.take()
>>> states["job-1"]["epoch"], sorted(files["job-1"]), b.folder("job-1") == {"log.csv": b"epoch\\n"}
(3, ['log.csv'], True)
"""

from __future__ import annotations

import math


class ProgressBoard:
    """What the workers of one sweep report (see the module docstring)."""

    def __init__(self) -> None:
        self.jobs: dict[str, dict] = {}
        self.events: list[tuple[str, str]] = []
        self.files: dict[str, dict[str, bytes]] = {}
        self.fresh: dict[str, dict[str, bytes | None]] = {}

    def update(self, job_id: str, fields: dict) -> None:
        """Merge ``fields`` into the job's state."""
        self.jobs.setdefault(job_id, {}).update(fields)

    def event(self, job_id: str, text: str) -> None:
        """Queue a line (or lines) for the sweep's log."""
        self.events.append((job_id, text))

    def sync(self, job_id: str, changed: dict[str, bytes], removed: list[str]) -> None:
        """A worker's run folder changed: ``changed`` maps a path relative to the folder to the
        file's new bytes, ``removed`` lists the paths that are gone."""
        mirror = self.files.setdefault(job_id, {})
        fresh = self.fresh.setdefault(job_id, {})
        for rel, data in changed.items():
            mirror[rel] = fresh[rel] = data
        for rel in removed:
            mirror.pop(rel, None)
            fresh[rel] = None

    def folder(self, job_id: str) -> dict[str, bytes]:
        """The newest copy of the job's run folder (empty when nothing was synced)."""
        return dict(self.files.get(job_id, {}))

    def forget(self, job_id: str) -> None:
        """Drop the copy of a job whose finished folder reached the driver."""
        self.files.pop(job_id, None)
        self.fresh.pop(job_id, None)

    def take(self) -> tuple[dict[str, dict], list[tuple[str, str]], dict[str, dict[str, bytes | None]]]:
        """Every job's state, the events queued since the last call, and the files synced since the
        last call (path → bytes, or None for a removed file)."""
        ev, self.events = self.events, []
        fresh, self.fresh = self.fresh, {}
        return {k: dict(v) for k, v in self.jobs.items()}, ev, fresh


def duration_text(s: float) -> str:
    """``42s``, ``12m05s``, ``3h07m``; ``?`` for an infinite or NaN duration."""
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def progress_text(counts: dict[str, int], rate: float, remaining_epochs: float) -> str:
    """The progress line: ``done 3 · running 2 · failed 0 · queued 5 · 41.2 epochs/s · ETA 12m05s``."""
    eta = remaining_epochs / rate if rate > 0 else float("inf")
    return (f"done {counts.get('done', 0)} · running {counts.get('running', 0)} · failed {counts.get('failed', 0)} · "
            f"queued {counts.get('queued', 0)} · {rate:.1f} epochs/s · "
            f"ETA {duration_text(eta) if remaining_epochs else '0s'}")
