"""``radmesh batch``: a sweep on a local Ray (2 CPUs), target guidance, tiny spheres, few epochs.

Every batch run is compared with a plain ``radmesh run`` of the same settings, bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import sys
import threading
import time

import numpy as np
import pytest
import trimesh

from radmesh.batch import BatchOptions, JobsError, load_jobs, read_manifest, run_batch, sweep_scratch
from radmesh.batch.driver import _ray_stop
from radmesh.cli import main
from radmesh.evaluate import read_mesh
from radmesh.run.lock import RunLock, read_holder
from tests.edits import FAST
from tests.machine import require
from tests.procs import descendants, wait_gone
from tests.shapes import bump_cap

require("ray", "Ray is not installed (pip install 'radmesh[batch]')")

EPOCHS = 6
SETTINGS = ["guidance=\"target\"", "target=\"target.obj\"", f"epochs={EPOCHS}"]


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(s) for s in items) + "]"


GRID = "\n".join([
    "[grid]",
    'meshes = [{ mesh = "sphere.obj", selection = "cap.npy" }, "egg.obj"]',
    *SETTINGS,
    f"set = {_toml_list(FAST)}",
    "[grid.variants]",
    "base = []",
    'fast = ["optim.lr=0.02"]',
]) + "\n"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch-in")
    s = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    trimesh.Trimesh(V, F, process=False).export(d / "sphere.obj")
    trimesh.Trimesh(V * [1.2, 0.9, 1.0], F, process=False).export(d / "egg.obj")
    trimesh.Trimesh(bump_cap(V), F, process=False).export(d / "target.obj")
    np.save(d / "cap.npy", V[:, 1] > 0.5)
    (d / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")  # no faces
    (d / "jobs.toml").write_text(GRID)
    return d


@pytest.fixture(scope="module")
def workers_hf_home(tmp_path_factory):
    """The Hugging Face home of the test Ray's workers (their prompt-embedding cache lives there)."""
    return tmp_path_factory.mktemp("workers-hf")


@pytest.fixture(scope="module")
def ray_local(workers_hf_home):
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"HF_HOME": str(workers_hf_home), "HF_HUB_OFFLINE": "1"}})
    try:
        yield ray
    finally:
        _ray_stop(ray)


def _plain_run(inputs, out, mesh, select, variant_set, epochs=EPOCHS):
    argv = ["run", str(inputs / mesh), "--guidance", "target", "--target", str(inputs / "target.obj"),
            "--epochs", str(epochs), "--out", str(out), "--quiet", "--threads", "1"]
    if select:
        argv += ["--select", str(inputs / select)]
    for s in [*FAST, *variant_set]:
        argv += ["--set", s]
    assert main(argv) == 0
    return read_mesh(out / "final.ply")


@pytest.fixture(scope="module")
def grid_sweep(inputs, ray_local, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    jobs = load_jobs(inputs / "jobs.toml")
    seen: dict[str, dict] = {}
    report = run_batch(jobs, BatchOptions(out=out, cpus_per_run=1, quiet=True), monitor=seen.update)
    return jobs, out, report, seen


@pytest.mark.slow
def test_grid_sweep_equals_plain_runs_and_reruns_nothing(inputs, grid_sweep, tmp_path, capsys):
    jobs, out, report, seen = grid_sweep
    assert len(jobs) == 4 and report.counts == {"done": 4, "failed": 0, "skipped": 0}
    assert sorted(report.started) == sorted(j.id for j in jobs)
    refs = {("sphere.obj", "base"): ("cap.npy", []), ("sphere.obj", "fast"): ("cap.npy", ["optim.lr=0.02"]),
            ("egg.obj", "base"): (None, []), ("egg.obj", "fast"): (None, ["optim.lr=0.02"])}
    for j in jobs:
        d = out / j.id
        for name in ("final.obj", "final.ply", "summary.json", "log.csv", "config.json", "renders/turntable.png"):
            assert (d / name).is_file(), (j.id, name)
        sel, extra = refs[(os.path.basename(j.mesh), j.variant)]
        ref = _plain_run(inputs, tmp_path / j.id, os.path.basename(j.mesh), sel, extra)
        got = read_mesh(d / "final.ply")
        np.testing.assert_array_equal(got.vertices, ref.vertices)
        np.testing.assert_array_equal(got.faces, ref.faces)
    # the workers reported every run's progress to the driver
    assert sorted(seen) == sorted(j.id for j in jobs)
    assert all(st["total"] == EPOCHS and st["pid"] == report.runs[jid]["pid"] for jid, st in seen.items())
    # The guidance (the same target for all four jobs) loaded once per worker process.
    loads: dict[int, int] = {}
    for rec in report.runs.values():
        loads[rec["pid"]] = max(loads.get(rec["pid"], 0), rec["guidance_loads"])
    assert set(loads.values()) == {1} and sum(loads.values()) < len(jobs)
    # A second invocation skips every finished run and starts none.
    mtimes = {j.id: (out / j.id / "final.ply").stat().st_mtime_ns for j in jobs}
    again = run_batch(load_jobs(inputs / "jobs.toml"), BatchOptions(out=out, quiet=True))
    assert again.started == [] and sorted(again.skipped) == sorted(mtimes)
    assert {j.id: (out / j.id / "final.ply").stat().st_mtime_ns for j in jobs} == mtimes
    # --status reads the manifest
    capsys.readouterr()
    assert main(["batch", str(out), "--status"]) == 0
    assert "4 done" in capsys.readouterr().out


@pytest.mark.slow
def test_results_rows_match_radmesh_eval(grid_sweep, capsys):
    import csv

    jobs, out, _, _ = grid_sweep
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["run"] for r in rows] == [j.id for j in jobs] + ["mean base", "mean fast"]
    for j, r in zip(jobs, rows):
        capsys.readouterr()
        assert main(["eval", str(out / j.id), "--json", "--no-pictures"]) == 0
        ev = json.loads(capsys.readouterr().out)
        assert float(r["FQ"]) == ev["fq_mean"] and int(r["#F"]) == ev["faces"]
        assert r["CLIP"] == "" and ev["clip_score"] is None and r["status"] == "done"
        if ev["drift_max"] is None:
            assert r["drift"] == ""
        else:
            assert float(r["drift"]) == ev["drift_max"]
        assert r["variant"] == j.variant
    for v in ("base", "fast"):
        mean = next(r for r in rows if r["run"] == f"mean {v}")
        fq = [float(r["FQ"]) for r in rows[:4] if r["variant"] == v]
        assert float(mean["FQ"]) == pytest.approx(np.mean(fq), rel=1e-12)
    md = (out / "results.md").read_text()
    assert "| **mean base** |" in md and "CLIP n/a" in md
    gallery = (out / "gallery.html").read_text()
    for j in jobs:
        assert f"{j.id}/renders/turntable.png" in gallery


@pytest.mark.slow
def test_killed_worker_is_retried_and_resumes_from_a_snapshot(inputs, ray_local, tmp_path):
    epochs = 100  # the kill comes at the first remesh (epoch 3), about a second before the run could end
    jobs = _one_job(inputs, tmp_path, epochs)
    out = tmp_path / "sweep"
    # the worker is killed by its pid (the run folder's lock names it) once a remesh snapshot exists
    t, stop, killed = _kill_after_snapshot(out / jobs[0].id)
    try:
        report = run_batch(jobs, BatchOptions(out=out, quiet=True, max_retries=2))
    finally:
        stop.set()
        t.join()
    rec = report.runs[jobs[0].id]
    assert killed and rec["status"] == "done", (killed, rec)
    assert rec["pid"] != killed[0] and rec["resumed_from"] >= 3 and rec["resumed_from"] % 3 == 0
    assert f"resumed at epoch {rec['resumed_from']}/{epochs}" in (out / "batch.log").read_text()
    ref = _plain_run(inputs, tmp_path / "ref", "sphere.obj", "cap.npy", [], epochs=epochs)
    got = read_mesh(out / jobs[0].id / "final.ply")
    np.testing.assert_array_equal(got.vertices, ref.vertices)
    np.testing.assert_array_equal(got.faces, ref.faces)
    log = (out / jobs[0].id / "log.csv").read_text().strip().splitlines()
    assert len(log) == epochs + 1


def _jobs_file(inputs, tmp_path, *entries: list[str]):
    """A jobs file of ``[[job]]`` entries (their lines) with the test settings as defaults, its file
    names taken from ``inputs``, written to ``tmp_path / "jobs.toml"``; its jobs."""
    lines = ["[defaults]", *SETTINGS, f"set = {_toml_list(FAST)}"]
    for entry in entries:
        lines += ["[[job]]", *entry]
    text = "\n".join(lines) + "\n"
    for name in ("target.obj", "sphere.obj", "egg.obj", "broken.obj", "cap.npy"):
        text = text.replace(f'"{name}"', f'"{inputs / name}"')
    (tmp_path / "jobs.toml").write_text(text)
    return load_jobs(tmp_path / "jobs.toml")


@pytest.mark.slow
def test_broken_mesh_fails_alone(inputs, ray_local, tmp_path, capsys):
    jobs = _jobs_file(inputs, tmp_path, ['mesh = "broken.obj"'], ['mesh = "broken.obj"', 'selection = "cap.npy"'],
                      ['mesh = "egg.obj"'])
    out = tmp_path / "sweep"
    capsys.readouterr()
    report = run_batch(jobs, BatchOptions(out=out))
    r = [report.runs[j.id] for j in jobs]
    assert [x["status"] for x in r] == ["failed", "failed", "done"]
    # every frame of the progress line shows as many runs ended on its bar as in its counts
    frames = [f for f in re.split(r"[\r\n]", capsys.readouterr().err) if "/2 [" in f]
    assert frames and frames[-1].startswith("100%")
    for f in frames:
        ended = int(re.search(r"(\d)/2 \[", f).group(1))
        counts = re.search(r"done (\d) · running (\d) · failed (\d) · queued (\d)", f)
        assert counts and int(counts.group(1)) + int(counts.group(3)) == ended, f
    for x in r[:2]:
        assert "broken.obj" in x["error"] and "no triangles" in x["error"]
    assert report.started == [jobs[0].id, jobs[2].id]  # the second one was known broken before it started
    assert (out / jobs[2].id / "final.ply").is_file()
    md = (out / "results.md").read_text()
    assert f"- {jobs[0].id}: " in md and "no triangles" in md
    capsys.readouterr()
    assert main(["batch", str(out), "--status"]) == 0
    text = capsys.readouterr().out
    assert "1 done, 2 failed (not running)" in text and f"failed       {jobs[1].id}" in text


@pytest.mark.slow
def test_two_writers_never_share_a_folder(inputs, ray_local, tmp_path, capsys):
    jobs = _jobs_file(inputs, tmp_path, ['mesh = "sphere.obj"', 'selection = "cap.npy"'], ['mesh = "egg.obj"'])
    out = tmp_path / "sweep"
    # a second `radmesh batch` into a sweep folder that another one is writing is refused, naming
    # the holder, before anything starts
    with RunLock(out, command="radmesh batch jobs.toml --out sweep"):
        capsys.readouterr()
        assert main(["batch", str(tmp_path / "jobs.toml"), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"pid {os.getpid()}" in err and "radmesh batch jobs.toml --out sweep" in err, err
        assert sorted(p.name for p in out.iterdir()) == [".lock"]
    # a run folder that another writer holds (a `radmesh run --out` into it): that job fails with the
    # holder named and its folder untouched; the other job runs
    held = out / jobs[0].id
    with RunLock(held, command="radmesh run sphere.obj --out somewhere"):
        report = run_batch(jobs, BatchOptions(out=out, quiet=True))
        rec = report.runs[jobs[0].id]
        assert rec["status"] == "failed" and "radmesh run sphere.obj --out somewhere" in rec["error"], rec
        assert report.runs[jobs[1].id]["status"] == "done"
        assert sorted(p.name for p in held.iterdir()) == [".lock"]
    # once it is free, the same sweep runs the job that could not, and only that one
    report = run_batch(jobs, BatchOptions(out=out, quiet=True))
    assert report.started == [jobs[0].id] and report.skipped == [jobs[1].id]
    assert report.runs[jobs[0].id]["status"] == "done" and (held / "final.ply").is_file()


@pytest.mark.slow
def test_no_shared_fs_brings_every_run_folder_back(inputs, ray_local, tmp_path):
    text = GRID.replace('meshes = [{ mesh = "sphere.obj", selection = "cap.npy" }, "egg.obj"]',
                        'meshes = [{ mesh = "sphere.obj", selection = "cap.npy" }]')
    (tmp_path / "jobs.toml").write_text(text.replace('"sphere.obj"', f'"{inputs / "sphere.obj"}"')
                                        .replace('"cap.npy"', f'"{inputs / "cap.npy"}"')
                                        .replace('"target.obj"', f'"{inputs / "target.obj"}"'))
    jobs = load_jobs(tmp_path / "jobs.toml")
    opts = BatchOptions(out=tmp_path / "home", shared_fs=False, scratch=tmp_path / "worker", quiet=True)
    report = run_batch(jobs, opts)
    assert report.counts["done"] == 2
    # each folder came home whole (the files the worker had, byte for byte) and the worker's copy is gone
    for j in jobs:
        home, rec = tmp_path / "home" / j.id, report.runs[j.id]
        files = sorted(str(p.relative_to(home)) for p in home.rglob("*") if p.is_file() and p.name != ".lock")
        assert "final.ply" in files and "log.csv" in files and any(f.startswith("snapshots/") for f in files)
        assert sorted(rec["digests"]) == files
        for f in files:
            assert hashlib.sha256((home / f).read_bytes()).hexdigest() == rec["digests"][f], f
    assert not sweep_scratch(opts).exists(), list(sweep_scratch(opts).rglob("*"))
    # the runs equal those of the grid on a shared folder
    ref = _plain_run(inputs, tmp_path / "ref", "sphere.obj", "cap.npy", ["optim.lr=0.02"])
    fast = next(j for j in jobs if j.variant == "fast")
    np.testing.assert_array_equal(read_mesh(tmp_path / "home" / fast.id / "final.ply").vertices, ref.vertices)
    assert read_manifest(tmp_path / "home")["runs"][fast.id]["metrics"]["faces"] == len(ref.faces)


def _one_job(inputs, tmp_path, epochs):
    (tmp_path / "jobs.toml").write_text("\n".join([
        "[[job]]", f'mesh = "{inputs / "sphere.obj"}"', f'selection = "{inputs / "cap.npy"}"',
        'guidance = "target"', f'target = "{inputs / "target.obj"}"', f"epochs = {epochs}",
        f"set = {_toml_list(FAST)}"]) + "\n")
    return load_jobs(tmp_path / "jobs.toml")


def _kill_after_snapshot(folder, on_kill=None, seen_in=None):
    """Start a thread that SIGKILLs the process holding ``folder``'s lock once a remesh snapshot is
    in ``seen_in`` (default ``folder``), then calls ``on_kill``; returns (thread, stop event, killed
    pids)."""
    killed: list[int] = []
    stop = threading.Event()

    def watch():
        while not stop.is_set():
            if any(((seen_in or folder) / "snapshots").glob("rmsh1-epoch*.npz")):
                holder = read_holder(folder)
                if holder and holder.get("pid") not in (None, os.getpid()):
                    os.kill(holder["pid"], signal.SIGKILL)
                    killed.append(holder["pid"])
                    if on_kill is not None:
                        on_kill()
                    return
            time.sleep(0.005)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t, stop, killed


@pytest.mark.slow
def test_no_shared_fs_resumes_on_another_node_from_the_drivers_copy(inputs, ray_local, tmp_path):
    epochs = 100  # the kill comes at the first remesh (epoch 3), about a second before the run could end
    jobs = _one_job(inputs, tmp_path, epochs)
    jid = jobs[0].id
    # 1. the run's worker dies and no retry is left: the folder's state as of its last snapshot is home
    node_a = BatchOptions(out=tmp_path / "home", shared_fs=False, scratch=tmp_path / "node-a", quiet=True,
                          max_retries=0)
    home = tmp_path / "home" / jid
    t, stop, killed = _kill_after_snapshot(sweep_scratch(node_a) / jid, seen_in=home)  # once the copy is home
    try:
        first = run_batch(jobs, node_a)
    finally:
        stop.set()
        t.join()
    assert killed and first.runs[jid]["status"] == "failed" and "worker died" in first.runs[jid]["error"]
    synced = sorted(p.name for p in (home / "snapshots").glob("*.npz"))
    assert synced and (home / "config.json").is_file()
    # 2. the same sweep again, on a node whose scratch has nothing: it resumes from the driver's copy
    node_b = BatchOptions(out=tmp_path / "home", shared_fs=False, scratch=tmp_path / "node-b", quiet=True)
    again = run_batch(jobs, node_b)
    rec = again.runs[jid]
    assert rec["status"] == "done" and rec["resumed_from"] is not None and rec["resumed_from"] >= 3, rec
    assert f"resumed at epoch {rec['resumed_from']}/{epochs}" in (tmp_path / "home" / "batch.log").read_text()
    ref = _plain_run(inputs, tmp_path / "ref", "sphere.obj", "cap.npy", [], epochs=epochs)
    got = read_mesh(home / "final.ply")
    np.testing.assert_array_equal(got.vertices, ref.vertices)
    np.testing.assert_array_equal(got.faces, ref.faces)
    assert len((home / "log.csv").read_text().strip().splitlines()) == epochs + 1


@pytest.mark.slow
def test_no_shared_fs_retry_resumes_from_the_synced_copy_when_the_node_lost_it(inputs, ray_local, tmp_path):
    import shutil

    epochs = 100  # the kill comes at the first remesh (epoch 3), about a second before the run could end
    jobs = _one_job(inputs, tmp_path, epochs)
    jid = jobs[0].id
    opts = BatchOptions(out=tmp_path / "home", shared_fs=False, scratch=tmp_path / "node", quiet=True)
    far = sweep_scratch(opts) / jid
    # the worker dies once its second snapshot is synced, and its scratch copy goes with it, as on a
    # node that is gone
    t, stop, killed = _kill_after_snapshot(far, on_kill=lambda: shutil.rmtree(far, ignore_errors=True),
                                           seen_in=tmp_path / "home" / jid)
    try:
        report = run_batch(jobs, opts)
    finally:
        stop.set()
        t.join()
    rec = report.runs[jid]
    assert killed and rec["status"] == "done" and rec["pid"] != killed[0], rec
    assert rec["resumed_from"] is not None and rec["resumed_from"] >= 3, rec
    ref = _plain_run(inputs, tmp_path / "ref", "sphere.obj", "cap.npy", [], epochs=epochs)
    np.testing.assert_array_equal(read_mesh(tmp_path / "home" / jid / "final.ply").vertices, ref.vertices)


@pytest.mark.slow
def test_guidance_that_cannot_run_on_the_workers_is_refused(inputs, ray_local, tmp_path):
    (tmp_path / "jobs.toml").write_text("\n".join([
        "[[job]]", 'name = "wings"', f'mesh = "{inputs / "sphere.obj"}"', 'guidance = "csd"',
        'prompt = "a sphere with wings"', 'set = ["guidance.stage1_model=nobody/not-cached-IF"]']) + "\n")
    with pytest.raises(JobsError, match=r"job 1 \(wings\): guidance 'csd' cannot run on the workers"):
        run_batch(load_jobs(tmp_path / "jobs.toml"), BatchOptions(out=tmp_path / "o", quiet=True))
    assert not any((tmp_path / "o").glob("wings-*")) and not (tmp_path / "o" / "batch.json").exists()


@pytest.mark.slow
def test_a_run_larger_than_any_node_is_refused(inputs, ray_local, tmp_path):
    from radmesh.batch import BatchUnavailable

    with pytest.raises(BatchUnavailable, match=r"--cpus-per-run 3 but the largest node has 2 CPUs"):
        run_batch(load_jobs(inputs / "jobs.toml"), BatchOptions(out=tmp_path / "o", cpus_per_run=3, quiet=True))
    assert not (tmp_path / "o" / "batch.json").exists()


# ------------------------------------------------------------------------- no Ray needed below
def test_progress_line():
    from radmesh.batch.progress import progress_text

    line = progress_text({"done": 3, "running": 2, "failed": 1, "queued": 4}, 2.5, 450)
    assert line == "done 3 · running 2 · failed 1 · queued 4 · 2.5 epochs/s · ETA 3m00s"
    assert progress_text({"queued": 8}, 0.0, 800).endswith("0.0 epochs/s · ETA ?")
    assert progress_text({"done": 8}, 0.0, 0).endswith("ETA 0s")


def test_jobs_file_errors_name_the_job(inputs, tmp_path, capsys):
    def bad(text: str, *needles: str) -> None:
        p = tmp_path / "j.toml"
        p.write_text(text)
        with pytest.raises(JobsError) as e:
            from radmesh.batch import validate_jobs

            validate_jobs(load_jobs(p))
        for n in needles:
            assert n in str(e.value), (n, str(e.value))
        assert "\n" not in str(e.value)

    sphere, cap, target = (json.dumps(str(inputs / n)) for n in ("sphere.obj", "cap.npy", "target.obj"))
    bad(f"[[job]]\nmesh = {sphere}\ncolour = 3\n", "job 1", "unknown key 'colour'")
    bad(f"[[job]]\nmesh = {sphere}\n[[job]]\nmesh = \"nowhere.obj\"\n", "job 2", "mesh file not found", "nowhere.obj")
    bad(f"[grid]\nmeshes = [{{ mesh = {sphere}, selection = {json.dumps(str(tmp_path / 'x.txt'))} }}]\n",
        "[grid] job 1", "selection file not found")
    (tmp_path / "big.txt").write_text("5000\n")
    bad(f"[[job]]\nmesh = {sphere}\nselection = {json.dumps(str(tmp_path / 'big.txt'))}\nguidance = \"target\"\n"
        f"target = {target}\n", "job 1 (sphere.obj)", "5000")
    bad(f"[[job]]\nmesh = {sphere}\nguidance = \"target\"\ntarget = {target}\nset = [\"deform.lamb=3\"]\n",
        "job 1", "deform.lamb")
    bad(f"[[job]]\nmesh = {sphere}\nguidance = \"target\"\n", "job 1", "--target")
    bad(f"[grid]\nmeshes = [{sphere}]\nguidance = \"target\"\ntarget = {target}\n[grid.variants]\na = []\nb = []\n",
        "[grid] job 2", "same run as [grid] job 1")
    bad("[grid]\nmeshes = []\n", "'meshes' must be a non-empty list")
    bad("[jobs]\n", "unknown top-level key 'jobs'")
    # one pass names every problem of the file, whatever check finds it, in the order of the jobs
    mixed = (f"[[job]]\nmesh = {sphere}\nguidance = \"target\"\ntarget = \"nope.obj\"\n"
             f"[[job]]\nmesh = {sphere}\ncolour = 3\n"
             f"[[job]]\nmesh = {sphere}\nguidance = \"target\"\ntarget = {target}\nset = [\"deform.lamb=3\"]\n"
             f"[[job]]\nmesh = \"nowhere.obj\"\nseed = \"x\"\n")
    bad(mixed, "job 1 (sphere.obj): target file not found", "nope.obj", "job 2: unknown key 'colour'",
        "job 3 (sphere.obj): ", "deform.lamb", "job 4: 'seed' must be an integer",
        "job 4 (nowhere.obj): mesh file not found")
    with pytest.raises(JobsError) as e:
        load_jobs(tmp_path / "j.toml")
    at = [str(e.value).index(f"job {i}") for i in (1, 2, 3, 4)]
    assert at == sorted(at)
    bad(f"[grid]\nmeshes = [{sphere}, \"nowhere.obj\"]\nguidance = \"target\"\ntarget = {target}\n"
        "[grid.variants]\na = []\nb = [\"deform.lamb=3\"]\n",
        "[grid] job 2 (sphere.obj): ", "deform.lamb", "[grid] job 3 (nowhere.obj): mesh file not found")
    # the command line prints one line and starts nothing
    (tmp_path / "j.toml").write_text(f"[[job]]\nmesh = {sphere}\ncolour = 3\n")
    capsys.readouterr()
    assert main(["batch", str(tmp_path / "j.toml"), "--check"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "job 1: unknown key 'colour'" in err


def test_jobs_name_the_papers_ablations(inputs, tmp_path):
    import argparse

    from radmesh.cli import _build_config, _run_parser

    run_parser = argparse.ArgumentParser()
    _run_parser(run_parser.add_subparsers(dest="cmd"))

    sphere, cap, target = (json.dumps(str(inputs / n)) for n in ("sphere.obj", "cap.npy", "target.obj"))
    (tmp_path / "j.toml").write_text("\n".join([
        "[grid]", f"meshes = [{{ mesh = {sphere}, selection = {cap} }}]", 'guidance = "target"', f"target = {target}",
        "[grid.variants]", "base = []", 'no_scale = { ablation = "no_scale" }',
        'both = { ablation = "remesh_once", set = ["deform.lam=40"] }',
        "[[job]]", f"mesh = {sphere}", 'guidance = "target"', f"target = {target}", 'ablation = "no_scale"']) + "\n")
    jobs = load_jobs(tmp_path / "j.toml")
    assert [(j.variant, j.ablation, j.set) for j in jobs] == [
        (None, "no_scale", ()), ("base", None, ()), ("no_scale", "no_scale", ()), ("both", "remesh_once", ("deform.lam=40",))]
    assert len({j.id for j in jobs}) == 4
    # a job's config is that of `radmesh run --ablation NAME` with the same flags
    for j in jobs:
        got = _build_config(j.run_args(), j.selection is not None)
        argv = ["run", j.mesh, "--guidance", "target", "--target", j.target, "--out", str(tmp_path / "o")]
        argv += ["--select", j.selection] if j.selection else []
        argv += ["--ablation", j.ablation] if j.ablation else []
        for x in j.set:
            argv += ["--set", x]
        a = run_parser.parse_args(argv)
        assert got.to_dict() == _build_config(a, j.selection is not None).to_dict(), j.label
        assert got.ablation == j.ablation
    (tmp_path / "bad.toml").write_text(f"[[job]]\nmesh = {sphere}\nablation = \"no_scaling\"\n")
    with pytest.raises(JobsError, match=r"job 1: unknown ablation 'no_scaling' \(the paper's: .*no_scale"):
        load_jobs(tmp_path / "bad.toml")
    (tmp_path / "bad.toml").write_text(f"[grid]\nmeshes = [{sphere}]\n[grid.variants]\nx = {{ colour = 1 }}\n")
    with pytest.raises(JobsError, match=r"\[grid.variants\] x: unknown key 'colour'"):
        load_jobs(tmp_path / "bad.toml")


def test_job_ids_are_stable_and_follow_content(inputs, tmp_path):
    a = load_jobs(inputs / "jobs.toml")
    b = load_jobs(inputs / "jobs.toml")
    assert [j.id for j in a] == [j.id for j in b] and len({j.id for j in a}) == 4
    assert a[0].id.startswith("sphere-base-") and a[3].id.startswith("egg-fast-")
    # the same job written elsewhere, with a copy of the mesh: the same id
    for n in ("sphere.obj", "egg.obj", "target.obj", "cap.npy"):
        (tmp_path / n).write_bytes((inputs / n).read_bytes())
    (tmp_path / "jobs.toml").write_text(GRID)
    assert [j.id for j in load_jobs(tmp_path / "jobs.toml")] == [j.id for j in a]
    # a changed mesh or override: a new id
    (tmp_path / "egg.obj").write_text((inputs / "egg.obj").read_text() + "\n# edited\n")
    ids = [j.id for j in load_jobs(tmp_path / "jobs.toml")]
    assert ids[:2] == [j.id for j in a[:2]] and ids[2] != a[2].id
    (tmp_path / "jobs.toml").write_text(GRID.replace("optim.lr=0.02", "optim.lr=0.03"))
    ids = [j.id for j in load_jobs(tmp_path / "jobs.toml")]
    assert ids[0] == a[0].id and ids[1] != a[1].id


def test_without_ray_the_cli_names_the_extra(inputs, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    rc = main(["batch", str(inputs / "jobs.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'radmesh[batch]'" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_guidance_cache_loads_once_per_setting_and_starts_like_new(inputs):
    import torch

    from radmesh.batch.worker import GuidanceCache
    from radmesh.config import RunConfig

    def cfg(target: str, seed: int):
        return RunConfig.preset("global").with_overrides([
            "guidance.kind=target", f"guidance.target={inputs / target}", f"seed={seed}", "device=cpu"])

    cache = GuidanceCache()
    g = cache.get(cfg("target.obj", 1))
    torch.rand(5, generator=g.generator)  # a run draws from it
    again = cache.get(cfg("target.obj", 7))  # another seed: the same guidance, restarted for seed 7
    assert again is g and cache.loads == 1
    assert torch.equal(g.generator.get_state(), torch.Generator().manual_seed(7).get_state()) and g.seed == 7
    other = cache.get(cfg("egg.obj", 7))  # another target replaces it
    assert other is not g and cache.loads == 2 and cache.current is other
    assert cache.get(cfg("target.obj", 7)) is not g and cache.loads == 3


@pytest.mark.slow
def test_text_guidance_keeps_its_models_for_a_prompt_with_cached_embeddings(tmp_path, monkeypatch):
    require("diffusers", "the [text] extra is not installed")
    import torch

    from radmesh.batch.worker import GuidanceCache
    from radmesh.config import RunConfig
    from radmesh.errors import GuidanceUnavailable
    from radmesh.guidance import hub, make_guidance
    from radmesh.guidance.tiny import make_tiny_if

    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    torch.set_num_threads(1)

    def cfg(prompt: str, seed: int = 3):
        return RunConfig.preset("global").with_overrides([
            "guidance.kind=csd", f"guidance.prompt={prompt}", "guidance.stage2_schedule=0", "device=cpu",
            "guidance.stage1_model=tiny/if-i", f"seed={seed}"])

    s1, _ = make_tiny_if(seed=0, stage2=False)
    enc = lambda t: s1.encode_prompt(t, do_classifier_free_guidance=False, device="cpu")[0]  # noqa: E731
    cow, wings, empty = enc("a cow"), enc("a cow with wings"), enc("")
    store = hub.EmbeddingCache(None)
    store.put("tiny/if-i", "a cow with wings", wings)
    store.put("tiny/if-i", "", empty)
    # a guidance as the worker would have built it for "a cow" (the tiny models stand in for IF)
    opts = {k: v for k, v in cfg("a cow").guidance_options().items() if k != "stage1_model"}
    g = make_guidance("csd", **opts, pipelines=(s1, None), text_embeddings=(cow, empty))
    cache = GuidanceCache(current_key=GuidanceCache.key(cfg("a cow")), current=g,
                          models_key=GuidanceCache.key(cfg("a cow"), prompt=False), loads=1)
    # another prompt with cached embeddings: the same models, no load, the new prompt's embeddings
    got = cache.get(cfg("a cow with wings", seed=5))
    assert got is g and cache.loads == 1 and torch.equal(got.cond, wings) and torch.equal(got.uncond, empty)
    # ... and the same loss as a guidance built afresh for that prompt and seed
    x = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    fresh = make_guidance("csd", **{**opts, "prompt": "a cow with wings", "seed": 5}, pipelines=(s1, None),
                          text_embeddings=(wings, empty))
    assert torch.equal(got.loss(x, epoch=1), fresh.loss(x, epoch=1))
    # a prompt never encoded here needs the real load (which fails offline: the models are not cached)
    with pytest.raises(GuidanceUnavailable):
        cache.get(cfg("a cow with a crown"))
    assert cache.current is None


@pytest.mark.slow
def test_text_sweep_loads_the_text_encoder_once_and_equals_plain_runs(inputs, ray_local, workers_hf_home,
                                                                       tmp_path, monkeypatch, capsys):
    require("diffusers", "the [text] extra is not installed")
    from radmesh.guidance import hub
    from radmesh.guidance.tiny import make_tiny_if

    model = tmp_path / "tiny-if"  # a local IF stage I with random weights, loaded with from_pretrained
    make_tiny_if(seed=0, stage2=False)[0].save_pretrained(model)
    prompts = ["a bumpy sphere", "a sphere with a horn", "a sphere with wings"]
    sets = [*FAST, f"guidance.stage1_model={model}", "guidance.stage2_schedule=0", "render.resolution=32"]
    (tmp_path / "jobs.toml").write_text("\n".join([
        "[grid]", f'meshes = [{{ mesh = "{inputs / "sphere.obj"}", selection = "{inputs / "cap.npy"}" }}]',
        'guidance = "csd"', "epochs = 3", f"prompts = {_toml_list(prompts)}", f"set = {_toml_list(sets)}"]) + "\n")
    jobs = load_jobs(tmp_path / "jobs.toml")
    report = run_batch(jobs, BatchOptions(out=tmp_path / "sweep", quiet=True))
    assert report.counts == {"done": 3, "failed": 0, "skipped": 0}, report.runs
    recs = list(report.runs.values())
    # T5 loaded once, up front, for the three prompts and the negative one; no worker loaded it, and
    # each worker process built the guidance (loaded the UNet) once, whatever the prompt
    assert "encode" in report.overhead
    assert all(r["encoder_loads"] == 0 for r in recs), [r["encoder_loads"] for r in recs]
    per_pid: dict[int, set] = {}  # the counts are the worker process's own, since it started
    for r in sorted(recs, key=lambda r: r["started"]):
        per_pid.setdefault(r["pid"], set()).add(r["guidance_loads"])
    assert all(len(v) == 1 for v in per_pid.values()), per_pid  # no load after a process's first run
    assert len(per_pid) < len(recs)  # so some process ran two prompts with one load
    store = hub.EmbeddingCache(workers_hf_home / "radmesh" / "prompt-embeds")
    assert store.has_all(str(model), [*prompts, ""])
    # each run equals a plain `radmesh run`, which encodes its own prompt (in a fresh cache)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "plain-hf"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    for j in jobs[::2]:
        argv = ["run", str(inputs / "sphere.obj"), "--select", str(inputs / "cap.npy"), "--guidance", "csd",
                "--prompt", j.prompt, "--epochs", "3", "--out", str(tmp_path / "plain" / j.id), "--quiet",
                "--threads", "1"]
        for x in sets:
            argv += ["--set", x]
        assert main(argv) == 0
        ref = read_mesh(tmp_path / "plain" / j.id / "final.ply")
        got = read_mesh(tmp_path / "sweep" / j.id / "final.ply")
        np.testing.assert_array_equal(got.vertices, ref.vertices)
        np.testing.assert_array_equal(got.faces, ref.faces)
    capsys.readouterr()


def test_board_mirrors_a_folder_and_the_mirror_sends_only_changes(tmp_path):
    from radmesh.batch.progress import ProgressBoard
    from radmesh.batch.worker import FolderMirror, pack_folder, read_archive, write_folder

    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    (run / "snapshots" / "rmsh0-epoch0.npz").write_bytes(b"0" * 10)
    (run / ".lock").write_text("pid")
    (run / "x.tmp").write_text("half")
    m = FolderMirror(run)
    changed, removed = m.changes()
    assert sorted(changed) == ["config.json", "snapshots/rmsh0-epoch0.npz"] and removed == []
    assert m.changes() == ({}, [])  # nothing new
    (run / "snapshots" / "rmsh1-epoch3.npz").write_bytes(b"1" * 10)
    os.utime(run / "config.json", ns=(0, 0))  # a rewrite (another mtime) counts as a change
    (run / "snapshots" / "rmsh0-epoch0.npz").unlink()
    changed, removed = m.changes()
    assert sorted(changed) == ["config.json", "snapshots/rmsh1-epoch3.npz"] and removed == ["snapshots/rmsh0-epoch0.npz"]

    board = ProgressBoard()
    board.sync("j", {"a": b"1", "b": b"2"}, [])
    board.sync("j", {"b": b"3"}, ["a"])
    states, events, fresh = board.take()
    assert board.folder("j") == {"b": b"3"} and fresh == {"j": {"a": None, "b": b"3"}}
    assert board.take()[2] == {}  # each change is handed to the driver once
    board.forget("j")
    assert board.folder("j") == {}

    # a folder written from an archive holds exactly its files; the lock stays; bad names are refused
    other = tmp_path / "other"
    other.mkdir()
    (other / ".lock").write_text("mine")
    (other / "stale.csv").write_text("old")
    write_folder(other, read_archive(pack_folder(run)))
    assert sorted(str(p.relative_to(other)) for p in other.rglob("*") if p.is_file()) == [
        ".lock", "config.json", "snapshots/rmsh1-epoch3.npz"]
    assert (other / ".lock").read_text() == "mine"
    for bad in ("../escape", "/abs", ".lock"):
        with pytest.raises(ValueError, match="not a run-folder file name"):
            write_folder(other, {bad: b"x"})


def test_a_run_finds_the_board_created_after_it_and_goes_on_without_one(ray_local):
    from radmesh.batch.progress import ProgressBoard
    from radmesh.batch.worker import find_board

    ray = ray_local
    made: list = []
    later = threading.Timer(1.0, lambda: made.append(
        ray.remote(num_cpus=0)(ProgressBoard).options(name="test-board-late").remote()))
    later.start()
    t = time.perf_counter()
    board = find_board("test-board-late", 30.0)  # asked for before the board exists: waits for it
    waited = time.perf_counter() - t
    later.join()
    assert board is not None and 0.9 < waited < 30
    board.update.remote("j", {"epoch": 2})
    assert ray.get(board.take.remote(), timeout=60)[0] == {"j": {"epoch": 2}}
    ray.kill(made[0])
    # never created: None after the wait, and the run goes on
    t = time.perf_counter()
    assert find_board("test-board-none", 0.5) is None
    assert 0.5 <= time.perf_counter() - t < 10


@pytest.mark.slow
def test_an_interrupted_sweep_loses_nothing_and_resumes(inputs, ray_local, tmp_path):
    """Ctrl-C on ``radmesh batch`` (its own local Ray) mid-run: the command stops with status 130 and
    takes its Ray down; the sweep folder's lock is free, its manifest readable, and running the
    same command again resumes the run from its snapshot to the result of an uninterrupted run."""
    import subprocess

    epochs = 100  # the interrupt comes at the first remesh (epoch 3), about a second before the run could end
    jobs = _one_job(inputs, tmp_path, epochs)  # the CLI reads tmp_path / "jobs.toml"
    out = tmp_path / "sweep"
    d = out / jobs[0].id
    # started with SIGINT ignored, as a script's `cmd &` starts it: Ctrl-C must still stop the sweep
    ignored = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "radmesh.cli", "batch", str(tmp_path / "jobs.toml"), "--out",
                                 str(out), "--quiet", "--num-cpus", "1"], stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, ignored)
    try:
        deadline = time.monotonic() + 240
        while not any((d / "snapshots").glob("rmsh1-epoch*.npz")):  # a remesh snapshot: the run is under way
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "timeout"
            time.sleep(0.01)
        holder = read_holder(d)
        assert holder and holder["pid"] != proc.pid  # a Ray worker holds the run folder
        spawned = descendants(proc.pid)
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "run the same command again to resume" in err
    # the driver's Ray went down with it, its worker too (none of its processes is left)
    assert holder["pid"] in spawned and not wait_gone(spawned)
    # nothing was lost: the run stopped mid-way, with its snapshots, and both folders are free
    for folder in (out, d):
        with RunLock(folder, command="test"):
            pass
    rec = read_manifest(out)["runs"][jobs[0].id]
    assert rec["status"] in ("queued", "running")
    assert not (d / "final.ply").exists() and any((d / "snapshots").glob("*.npz"))
    report = run_batch(jobs, BatchOptions(out=out, quiet=True))
    rec = report.runs[jobs[0].id]
    assert rec["status"] == "done" and rec["resumed_from"] is not None and rec["resumed_from"] >= 3, rec
    ref = _plain_run(inputs, tmp_path / "ref", "sphere.obj", "cap.npy", [], epochs=epochs)
    got = read_mesh(d / "final.ply")
    np.testing.assert_array_equal(got.vertices, ref.vertices)
    np.testing.assert_array_equal(got.faces, ref.faces)
    assert len((d / "log.csv").read_text().strip().splitlines()) == epochs + 1

