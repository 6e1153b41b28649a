"""The one back-pressure rule every producer of worker updates follows (the thread worker, the
process worker's child and its receiver): wait while the consumer drains; once stopping, drop
live frames after the patience; a final update makes room instead of deadlocking."""

from __future__ import annotations

import queue
import threading
import time

from radmesh.session.worker import RunWorker, Update, put_with_backpressure
from tests.edits import wait_until
from tests.test_session import _ScriptRun


def test_live_updates_wait_for_the_consumer_in_order():
    q: queue.Queue = queue.Queue(maxsize=2)
    got: list[int] = []

    def consumer():
        time.sleep(0.3)                                   # slow: the producer must wait, not drop
        while len(got) < 6:
            try:
                got.append(q.get(timeout=2).epoch)
            except queue.Empty:
                return

    t = threading.Thread(target=consumer)
    t.start()
    assert all(put_with_backpressure(q, Update("epoch", e), lambda: False, patience=0.0) for e in range(6))
    t.join()
    assert got == list(range(6))


def test_stopping_drops_live_frames_and_a_final_update_makes_room():
    q: queue.Queue = queue.Queue(maxsize=2)
    for e in (1, 2):
        q.put(Update("epoch", e))
    stop = threading.Event()
    # not stopping: a live frame keeps waiting (it is still waiting when Stop comes)
    res: list[bool] = []
    t = threading.Thread(target=lambda: res.append(put_with_backpressure(q, Update("epoch", 3), stop.is_set,
                                                                         patience=0.1)))
    t.start()
    time.sleep(0.3)
    assert t.is_alive() and not res
    stop.set()
    t.join(5)
    assert res == [False] and [u.epoch for u in list(q.queue)] == [1, 2]     # dropped, the queue untouched
    # the final update drops the oldest queued one and is delivered last
    assert put_with_backpressure(q, Update("stopped", 3), stop.is_set, patience=0.1)
    assert [(u.kind, u.epoch) for u in list(q.queue)] == [("epoch", 2), ("stopped", 3)]


def test_a_run_that_ends_while_nobody_drains_still_ends():
    """A final update on a full queue nobody reads: the worker thread ends (it used to block on
    the "done" message forever, so join() never returned), and "done" is what is left last."""
    run = _ScriptRun(5)
    w = RunWorker(lambda: run, queue_size=1).start()
    t0 = time.perf_counter()
    while run.epoch < 1 and time.perf_counter() - t0 < 10:
        time.sleep(0.01)
    # drain just enough for the run to reach its end, then stop reading
    seen = []
    wait_until(lambda: (seen.extend(w.poll(1)) or True) and run.done, 20)
    wait_until(lambda: not w.alive, 20)
    left = w.poll()
    assert left and left[-1].kind == "done" and w.state == "done"
