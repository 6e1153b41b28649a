"""``radmesh batch`` keeps as many runs going as the cluster has slots, never more.

A Ray task that blocks in ``ray.get`` (its input files, the progress board's copy of its folder)
hands its CPU back to Ray, which then starts a queued task beside it. So the driver submits only
as many runs as fit on the cluster at once. This needs a Ray of its own: on a fresh one the
progress board's actor takes a while to start, which is when the runs wait on it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from radmesh.batch import BatchOptions, load_jobs, run_batch
from radmesh.batch.driver import _ray_stop
from tests.edits import FAST
from tests.machine import require
from tests.shapes import bump_cap

require("ray", "Ray is not installed (pip install 'radmesh[batch]')")


def _most_at_once(runs) -> int:
    """The largest number of runs whose [started, ended] spans overlap at one moment."""
    ev = sorted([(r["started"], 1) for r in runs] + [(r["ended"], -1) for r in runs], key=lambda e: (e[0], e[1]))
    most = now = 0
    for _, d in ev:
        now += d
        most = max(most, now)
    return most


@pytest.fixture()
def fresh_ray():
    import ray

    if ray.is_initialized():
        _ray_stop(ray)
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        _ray_stop(ray)


@pytest.mark.slow
def test_a_sweep_never_runs_more_at_once_than_the_cluster_has_slots(fresh_ray, tmp_path):
    s = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "sphere.obj")
    trimesh.Trimesh(bump_cap(V), F, process=False).export(tmp_path / "target.obj")
    np.save(tmp_path / "cap.npy", V[:, 1] > 0.5)
    seeds = list(range(4))
    (tmp_path / "jobs.toml").write_text("\n".join([
        "[grid]", 'meshes = [{ mesh = "sphere.obj", selection = "cap.npy" }]', 'guidance = "target"',
        'target = "target.obj"', "epochs = 150", f"seeds = {seeds}", f"set = {json.dumps(FAST)}"]) + "\n")
    jobs = load_jobs(tmp_path / "jobs.toml")
    report = run_batch(jobs, BatchOptions(out=tmp_path / "out", shared_fs=False, scratch=tmp_path / "worker",
                                          quiet=True))
    assert report.counts["done"] == len(seeds)
    spans = sorted((r["started"], r["ended"], r["pid"]) for r in report.runs.values())
    assert _most_at_once(report.runs.values()) == 2, spans


def test_run_slots_counts_the_runs_each_alive_node_holds_whole():
    from radmesh.batch.driver import run_slots

    nodes = [{"Alive": True, "Resources": {"CPU": 5.0, "GPU": 2.0}},
             {"Alive": True, "Resources": {"CPU": 3.0}},
             {"Alive": False, "Resources": {"CPU": 64.0, "GPU": 8.0}}]
    assert run_slots(nodes, 2, 0) == 2 + 1  # 5 CPUs hold 2 runs of 2, 3 CPUs hold 1; the dead node none
    assert run_slots(nodes, 1, 1) == 2  # only the first node has GPUs, 2 of them
    assert run_slots(nodes, 2, 0.5) == 2  # its CPUs bound it before its 4 half-GPU slots
    assert run_slots(nodes, 0.1, 0) == 80  # fractional CPUs: 50 + 30, no rounding loss
    assert run_slots(nodes, 8, 0) == 0
    assert run_slots([], 1, 0) == 0
