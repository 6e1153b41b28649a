"""Stopping the local Ray that ``radmesh batch`` started: every process of it ends, workers included."""
from __future__ import annotations

import os

from tests.machine import require
from tests.procs import descendants, wait_gone

require("ray", "Ray is not installed (pip install 'radmesh[batch]')")

import ray  # noqa: E402

from radmesh.batch.driver import BatchOptions, _ray_init, _ray_stop  # noqa: E402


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
        started = descendants(os.getpid())
        # the raylet's workers (the one that ran the task among them) and its agents are in there
        assert worker_pid in started and len(started) >= len(kinds) + 1
    except BaseException:
        ray.shutdown()
        raise
    _ray_stop(ray)
    assert not ray.is_initialized()
    # the node's own processes are reaped by now; the raylet's workers and agents exit on their own
    # once it is gone, within Ray's grace
    left = wait_gone(started)
    assert not left, sorted(left)
    # and a new Ray starts in this process afterwards, as for the next sweep
    assert _ray_init(ray, BatchOptions(out=tmp_path, num_cpus=1)) is True
    _ray_stop(ray)
