"""The process table, for tests that check that every process a command started has ended (read
from Linux's /proc; the suite runs on Linux)."""

from __future__ import annotations

from pathlib import Path


def live_parents() -> dict[int, int]:
    """pid → parent pid of every live process (zombies, which have exited, left out)."""
    out = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state, ppid, ...
        if fields[0] != "Z":
            out[int(p.name)] = int(fields[1])
    return out


def descendants(pid: int) -> set[int]:
    """The live processes below ``pid``: its children, theirs, and so on."""
    parents = live_parents()
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def alive(pids: set[int]) -> set[int]:
    """Those of ``pids`` that are still live processes."""
    live = live_parents()
    return {p for p in pids if p in live}


def wait_gone(pids: set[int], timeout: float = 15.0) -> set[int]:
    """Wait up to ``timeout`` seconds for ``pids`` to end; those still alive then."""
    import time

    deadline = time.monotonic() + timeout
    while alive(pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return alive(pids)
