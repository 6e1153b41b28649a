"""``radmesh batch``: a sweep on a local Ray (2 CPUs), target guidance, tiny spheres, few epochs.

Every batch run is compared with a plain ``radmesh run`` of the same settings, bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest
import trimesh

from radmesh.batch import BatchOptions, JobsError, load_jobs, read_manifest, run_batch, sweep_scratch
from radmesh.cli import main
from radmesh.evaluate import read_mesh
from radmesh.run.lock import read_holder
from tests.edits import FAST
from tests.machine import require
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
def ray_local():
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        ray.shutdown()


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
    epochs = 18
    (tmp_path / "jobs.toml").write_text("\n".join([
        "[[job]]", f'mesh = "{inputs / "sphere.obj"}"', f'selection = "{inputs / "cap.npy"}"',
        'guidance = "target"', f'target = "{inputs / "target.obj"}"', f"epochs = {epochs}",
        f"set = {_toml_list(FAST)}"]) + "\n")
    jobs = load_jobs(tmp_path / "jobs.toml")
    out = tmp_path / "sweep"
    killed: list[int] = []
    stop = threading.Event()

    def watch():  # kill the worker by its pid (the run folder's lock names it) once a remesh snapshot exists
        d = out / jobs[0].id
        while not stop.is_set():
            if any((d / "snapshots").glob("rmsh1-epoch*.npz")):
                holder = read_holder(d)
                if holder and holder.get("pid") not in (None, os.getpid()):
                    killed.append(holder["pid"])
                    os.kill(holder["pid"], signal.SIGKILL)
                    return
            time.sleep(0.005)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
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


@pytest.mark.slow
def test_broken_mesh_fails_alone(inputs, ray_local, tmp_path, capsys):
    (tmp_path / "jobs.toml").write_text("\n".join([
        "[defaults]", *SETTINGS, f"set = {_toml_list(FAST)}",
        "[[job]]", 'mesh = "broken.obj"',
        "[[job]]", 'mesh = "broken.obj"', 'selection = "cap.npy"',
        "[[job]]", 'mesh = "egg.obj"']).replace('"target.obj"', f'"{inputs / "target.obj"}"')
        .replace('"broken.obj"', f'"{inputs / "broken.obj"}"').replace('"egg.obj"', f'"{inputs / "egg.obj"}"')
        .replace('"cap.npy"', f'"{inputs / "cap.npy"}"') + "\n")
    jobs = load_jobs(tmp_path / "jobs.toml")
    out = tmp_path / "sweep"
    report = run_batch(jobs, BatchOptions(out=out, quiet=True))
    r = [report.runs[j.id] for j in jobs]
    assert [x["status"] for x in r] == ["failed", "failed", "done"]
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
    scratch = sweep_scratch(opts)
    for j in jobs:
        home, far = tmp_path / "home" / j.id, scratch / j.id
        files = sorted(str(p.relative_to(far)) for p in far.rglob("*") if p.is_file() and p.name != ".lock")
        assert "final.ply" in files and any(f.startswith("snapshots/") for f in files)
        assert sorted(str(p.relative_to(home)) for p in home.rglob("*") if p.is_file()) == files
        for f in files:
            assert (home / f).read_bytes() == (far / f).read_bytes(), f
    # the runs equal those of the grid on a shared folder
    ref = _plain_run(inputs, tmp_path / "ref", "sphere.obj", "cap.npy", ["optim.lr=0.02"])
    fast = next(j for j in jobs if j.variant == "fast")
    np.testing.assert_array_equal(read_mesh(tmp_path / "home" / fast.id / "final.ply").vertices, ref.vertices)
    assert read_manifest(tmp_path / "home")["runs"][fast.id]["metrics"]["faces"] == len(ref.faces)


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
    from radmesh.batch.driver import progress_text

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
    # the command line prints one line and starts nothing
    (tmp_path / "j.toml").write_text(f"[[job]]\nmesh = {sphere}\ncolour = 3\n")
    capsys.readouterr()
    assert main(["batch", str(tmp_path / "j.toml"), "--check"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "job 1: unknown key 'colour'" in err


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
