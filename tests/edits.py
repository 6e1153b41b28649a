"""Helpers shared by the session, process-worker and viewer tests: fast run settings, waiting,
and running an edit of a session to its end."""

from __future__ import annotations

import time

import numpy as np

#: Overrides that make an edit of a small sphere take seconds.
FAST = ["render.resolution=40", "render.views=2", "device=cpu", "remesh.every=3",
        "remesh.init_iterations=2", "optim.lr=0.01", "seed=2"]
#: User units that differ from the normalized frame.
SCALE, OFFSET = 10.0, np.array([5.0, -2.0, 3.0])


def wait_until(pred, timeout: float = 60.0) -> None:
    """Poll ``pred()`` every 20 ms; fail the test after ``timeout`` seconds."""
    t0 = time.perf_counter()
    while not pred():
        if time.perf_counter() - t0 > timeout:
            raise AssertionError("timed out waiting")
        time.sleep(0.02)


def run_to_end(session, node_id: str, timeout: float = 240.0, **start_options):
    """Start an edit and drain its worker until it ends; the run must not have failed.
    Returns ``(worker, updates)``."""
    w = session.start(node_id, **start_options)
    ups = []
    wait_until(lambda: (ups.extend(w.poll()) or True) and not w.alive, timeout)
    ups.extend(w.poll())
    assert w.error is None, (w.error, [u.message for u in ups if u.kind == "error"])
    return w, ups
