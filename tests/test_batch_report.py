"""The worker's progress reports: throttled epoch updates, first and last epoch always sent."""
from __future__ import annotations

from types import SimpleNamespace

from radmesh.batch.worker import _Reporter


def _board(calls: list) -> SimpleNamespace:
    return SimpleNamespace(update=SimpleNamespace(remote=lambda jid, fields: calls.append((jid, dict(fields)))),
                           event=SimpleNamespace(remote=lambda jid, text: None))


def test_epoch_reports_are_throttled_but_the_first_and_last_epoch_are_sent(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr("radmesh.batch.worker.time.perf_counter", lambda: clock[0])
    calls: list = []
    rep = _Reporter(_board(calls), "job1", every=0.5)
    for e in range(0, 201):  # 200 epochs at 40 epochs/s: 5 s
        clock[0] += 0.025
        rep.epoch(e, 200)
    epochs = [f["epoch"] for _, f in calls]
    assert epochs[0] == 0 and epochs[-1] == 200
    # one report per 0.5 s (20 epochs) plus the last one
    assert epochs == list(range(0, 200, 20)) + [200]
    assert all(jid == "job1" for jid, _ in calls)
    # the rate is the smoothed epochs/s
    assert abs(calls[-1][1]["rate"] - 40.0) < 1e-6

