"""Stopping the local Ray that ``radmesh batch`` started: every process of it ends, workers included."""
from __future__ import annotations

import os
from pathlib import Path

from tests.machine import require

require("ray", "Ray is not installed (pip install 'radmesh[batch]')")

import ray  # noqa: E402

from radmesh.batch.driver import BatchOptions, _ray_init, _ray_stop  # noqa: E402


def _children() -> dict[int, int]:
    """pid → parent pid of every live (not zombie) process, from Linux's /proc (Ray's local node
    is a Linux and macOS thing; the suite runs on Linux)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] != "Z":
            out[int(d.name)] = int(fields[1])
    return out


def _descendants(pid: int) -> set[int]:
    parents = _children()
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def _alive(pids: set[int]) -> set[int]:
    live = _children()
    return {p for p in pids if p in live}


def test_stop_ends_every_process_of_the_local_ray(tmp_path):
    if ray.is_initialized():
        ray.shutdown()
    assert _ray_init(ray, BatchOptions(out=tmp_path, num_cpus=1)) is True
    try:
        from ray._private import ray_constants
        from ray._private import worker as ray_worker

        @ray.remote(num_cpus=1)
        def pid() -> int:
            return os.getpid()

        worker_pid = ray.get(pid.remote())
        node = ray_worker._global_node
        kinds = set(node.all_processes)
        assert {ray_constants.PROCESS_TYPE_RAYLET, ray_constants.PROCESS_TYPE_GCS_SERVER,
                ray_constants.PROCESS_TYPE_MONITOR} <= kinds
        started = _descendants(os.getpid())
        # the raylet's workers (the one that ran the task among them) and its agents are in there
        assert worker_pid in started and len(started) >= len(kinds) + 1
    except BaseException:
        ray.shutdown()
        raise
    _ray_stop(ray)
    assert not ray.is_initialized()
    # the node's own processes are reaped by now; the raylet's workers and agents exit on their own
    # once it is gone, within Ray's grace
    import time

    deadline = time.monotonic() + 15
    while _alive(started) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(started), sorted(_alive(started))
    # and a new Ray starts in this process afterwards, as for the next sweep
    assert _ray_init(ray, BatchOptions(out=tmp_path, num_cpus=1)) is True
    _ray_stop(ray)
