"""Run folders never lose or corrupt work: the writer lock, exact interrupts, damaged files, an
unusable output folder, and the file modes of what a run writes."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from radmesh.config import RunConfig
from radmesh.errors import DamagedFile, RunError, RunLocked
from radmesh.guidance import make_guidance
from radmesh.run import Run
from radmesh.run.lock import RunLock, read_holder
from radmesh.run.schema import CHECKPOINT, checksum_path, damage, read_npz, snapshot_files, write_npz
from tests.shapes import bump_cap

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    d = tmp_path_factory.mktemp("integrity")
    s = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    trimesh.Trimesh(V, F, process=False).export(d / "sphere.obj")
    trimesh.Trimesh(bump_cap(V), F, process=False).export(d / "target.obj")
    sel = V[:, 1] > 0.4
    np.save(d / "sel.npy", sel)
    return d, V, F, sel


def _config(d: Path, epochs: int, every: int) -> RunConfig:
    return RunConfig.preset("local").with_overrides([
        f"epochs={epochs}", f"remesh.every={every}", "render.resolution=32", "render.views=2",
        "optim.lr=0.01", "seed=5", "device=cpu", "remesh.init_iterations=2", "guidance.kind=target",
        f"guidance.target={d / 'target.obj'}"])


def _new_run(problem, out: Path | None, epochs: int = 8, every: int = 2) -> Run:
    d, V, F, sel = problem
    cfg = _config(d, epochs, every)
    return Run((V, F), sel, cfg, make_guidance("target", **cfg.guidance_options()), out_dir=out)


def _outcome(run: Run) -> tuple:
    """What must be bit-identical between an interrupted + resumed run and an uninterrupted one."""
    hist = [(h.epoch, h.loss, tuple(sorted(h.losses.items())), h.faces, h.vertices, h.remeshed, h.nan_grads)
            for h in run.history]
    return run.vertices.tobytes(), run.faces.tobytes(), run.selection.tobytes(), run.face_origin.tobytes(), hist


@pytest.fixture(scope="module")
def reference(problem):
    run = _new_run(problem, None)
    while not run.done:
        run.step()
    return _outcome(run)


# ------------------------------------------------------------------------------------ the lock
def test_lock_refuses_a_second_writer_and_names_the_holder(tmp_path):
    with RunLock(tmp_path, command="radmesh run a.obj --out x"):
        rec = read_holder(tmp_path)
        assert rec["pid"] == os.getpid() and rec["command"] == "radmesh run a.obj --out x"
        with pytest.raises(RunLocked, match=rf"pid {os.getpid()} running `radmesh run a.obj --out x`"):
            RunLock(tmp_path).acquire()
    assert read_holder(tmp_path) is None  # released: the record is cleared
    RunLock(tmp_path).acquire().release()


def test_run_holds_its_folder_until_finish_or_close(problem, tmp_path):
    run = _new_run(problem, tmp_path / "r", epochs=2, every=2)
    with pytest.raises(RunLocked):
        Run.resume(tmp_path / "r")
    run.step()
    run.save()
    run.close()
    back = Run.resume(tmp_path / "r")
    with pytest.raises(RunLocked):
        _new_run(problem, tmp_path / "r")
    back.step()
    back.finish()  # releases
    RunLock(tmp_path / "r").acquire().release()


def test_stale_lock_of_a_killed_process_does_not_block(tmp_path):
    code = ("import sys, time; from radmesh.run.lock import RunLock; "
            f"lk = RunLock({str(tmp_path)!r}, command='holder').acquire(); print('locked', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(RunLocked, match=f"pid {p.pid} running `holder`"):
            RunLock(tmp_path).acquire()
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        assert read_holder(tmp_path)["pid"] == p.pid  # the dead holder's record is still there
        RunLock(tmp_path).acquire().release()
    finally:
        p.kill()
        p.wait()


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "radmesh.cli", *args]


def _run_args(d: Path, out: Path, epochs: int, seed: int) -> list[str]:
    return _cli("run", str(d / "sphere.obj"), "--select", str(d / "sel.npy"), "--guidance", "target",
                "--target", str(d / "target.obj"), "--epochs", str(epochs), "--seed", str(seed), "--quiet",
                "--out", str(out), "--set", "render.resolution=32", "--set", "render.views=2",
                "--set", "device=cpu", "--set", "remesh.every=3", "--set", "remesh.init_iterations=2")


def _wait_for(pred, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.05)


@pytest.mark.slow
def test_concurrent_cli_writers_are_refused_and_a_killed_one_resumes(problem, tmp_path):
    d = problem[0]
    out = tmp_path / "x"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    a = subprocess.Popen(_run_args(d, out, 100000, 7), cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: (out / "snapshots" / "rmsh1-epoch3.npz.sha256").exists() or a.poll() is not None)
        assert a.poll() is None, a.stderr.read()
        b = subprocess.run(_run_args(d, out, 6, 3), cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
        assert b.returncode == 2 and "Traceback" not in b.stderr
        assert b.stderr.startswith("error: ") and f"in use by pid {a.pid} running `radmesh run" in b.stderr
        r = subprocess.run(_cli("resume", str(out), "--quiet"), cwd=REPO, env=env, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 2 and f"in use by pid {a.pid}" in r.stderr and "Traceback" not in r.stderr
        assert a.poll() is None
        a.send_signal(signal.SIGINT)
        assert a.wait(120) == 130
    finally:
        a.kill()
        a.wait()
    # the first writer's run is whole: its own seed, a checkpoint between epochs, resumable
    assert json.loads((out / "config.json").read_text())["seed"] == 7
    ck = read_npz(out / CHECKPOINT)
    assert json.loads(str(ck["deform_by_csd_cfg"]))["seed"] == 7
    # a resume that is killed leaves a stale lock that does not block the next resume
    c = subprocess.Popen(_cli("resume", str(out), "--quiet"), cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: (read_holder(out) or {}).get("pid") == c.pid or c.poll() is not None)
        assert c.poll() is None, c.stderr.read()
        c.send_signal(signal.SIGKILL)
        c.wait(30)
    finally:
        c.kill()
        c.wait()
    back = Run.resume(out)
    assert back.epoch >= int(ck["radmesh_epoch"]) and back.config.seed == 7
    back.close()


# ------------------------------------------------------------------------------------ exact interrupts
class _Interrupt:
    """Raise KeyboardInterrupt at the ``k``-th call of a function (after running it when ``after``).
    ``hook`` is a plain function, so it binds as a method where it replaces one."""

    def __init__(self, fn, k: int, after: bool) -> None:
        self.calls, self.fired = 0, False

        def hook(*a, **kw):
            self.calls += 1
            if self.calls == k and not self.fired:
                self.fired = True
                if after:
                    fn(*a, **kw)
                raise KeyboardInterrupt
            return fn(*a, **kw)

        self.hook = hook


def _targets():
    import radmesh.deform.deformer as deformer
    import radmesh.remesh as remesh_pkg
    import radmesh.render as render
    import radmesh.run.adam as adam
    import radmesh.run.schema as schema

    return {"deform": (deformer.Deformer, "__call__"), "render": (render, "render_views"),
            "adam": (adam.Adam, "step"), "remesh": (remesh_pkg, "remesh"),
            "rebuild": (deformer.Deformer, "__init__"), "snapshot": (schema, "atomic_write_bytes")}


def _interrupted_then_resumed(problem, site: str, k: int, after: bool) -> tuple[tuple, bool]:
    owner, name = _targets()[site]
    out = Path(tempfile.mkdtemp(prefix="radmesh-int-"))
    run = _new_run(problem, out)
    orig = getattr(owner, name)
    hook = _Interrupt(orig, k, after)
    setattr(owner, name, hook.hook)
    try:
        while not run.done:
            run.step()
    except KeyboardInterrupt:
        pass
    finally:
        setattr(owner, name, orig)
    if run.done:
        run.close()
    else:
        run.save()
        run.close()
    back = Run.resume(out)
    while not back.done:
        back.step()
    back.close()
    return _outcome(back), hook.fired


def test_interrupt_inside_a_remesh_rolls_back_the_epoch(problem, reference, tmp_path):
    # the remesher returns, then the interrupt lands while the new base mesh is being built
    got, fired = _interrupted_then_resumed(problem, "rebuild", 3, after=False)
    assert fired and got == reference


@pytest.mark.slow
def test_interrupt_anywhere_then_resume_is_bit_identical(problem, reference):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(max_examples=10, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(site=st.sampled_from(sorted(_targets())), k=st.integers(1, 12), after=st.booleans())
    def check(site, k, after):
        got, _ = _interrupted_then_resumed(problem, site, k, after)
        assert got == reference, (site, k, after)

    check()


@pytest.mark.slow
def test_cli_sigint_then_resume_equals_uninterrupted(problem, tmp_path):
    d = problem[0]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    full = subprocess.run(_run_args(d, tmp_path / "full", 24, 4), cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=600)
    assert full.returncode == 0, full.stderr
    out = tmp_path / "cut"
    p = subprocess.Popen(_run_args(d, out, 24, 4), cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: (out / "snapshots" / "rmsh2-epoch6.npz.sha256").exists() or p.poll() is not None)
        p.send_signal(signal.SIGINT)
        assert p.wait(300) == 130, p.stderr.read()
    finally:
        p.kill()
        p.wait()
    r = subprocess.run(_cli("resume", str(out), "--quiet"), cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert (out / "final.obj").read_bytes() == (tmp_path / "full" / "final.obj").read_bytes()

    def losses(p):  # every column but the wall-clock seconds
        rows = [r.split(",") for r in (p / "log.csv").read_text().splitlines()]
        keep = [i for i, n in enumerate(rows[0]) if n != "seconds"]
        return [[r[i] for i in keep] for r in rows]

    assert losses(out) == losses(tmp_path / "full")


# ------------------------------------------------------------------------------------ damaged files
def _corrupt(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    else:  # flip one byte in the middle: the archive may still read, the checksum does not match
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))


def test_checksum_detects_a_flipped_byte_and_a_truncation(tmp_path):
    p = tmp_path / "a.npz"
    write_npz(p, {"x": np.arange(1000.0)}, compressed=False)
    assert damage(p) is None and checksum_path(p).read_text().endswith("  a.npz\n")
    _corrupt(p, "flip")
    assert "sha256" in damage(p)
    with pytest.raises(DamagedFile, match="a.npz is damaged"):
        read_npz(p)
    write_npz(p, {"x": np.arange(1000.0)})
    checksum_path(p).unlink()  # a file from before checksums: its archive CRCs are checked instead
    _corrupt(p, "truncate")
    assert "not a readable .npz" in damage(p)


def test_resume_skips_damaged_states_and_keeps_them(problem, reference, tmp_path):
    out = tmp_path / "r"
    run = _new_run(problem, out)
    for _ in range(5):
        run.step()
    run.save()  # checkpoint at epoch 5; snapshots at epochs 0, 2, 4
    run.close()
    names = [p.name for p in snapshot_files(out)]
    assert names == ["rmsh0-epoch0.npz", "rmsh1-epoch2.npz", "rmsh2-epoch4.npz"]
    _corrupt(out / CHECKPOINT, "flip")
    _corrupt(out / "snapshots" / "rmsh1-epoch2.npz", "truncate")
    bad = {n: (out / n).read_bytes() for n in (CHECKPOINT, "snapshots/rmsh1-epoch2.npz")}
    back = Run.resume(out)
    assert back.resumed_from.name == "rmsh2-epoch4.npz" and back.epoch == 4
    assert sorted(p.name for p, _ in back.skipped) == ["checkpoint.npz.damaged", "rmsh1-epoch2.npz.damaged"]
    assert all(why for _, why in back.skipped)
    for n, data in bad.items():  # kept, byte for byte, where nothing will overwrite them
        assert (out / (n + ".damaged")).read_bytes() == data
    assert [s.epoch for s in back.snapshots] == [0, 4]
    while not back.done:
        back.step()
    assert _outcome(back) == reference
    back.close()


def test_resume_with_no_intact_state_says_which_files_are_damaged(problem, tmp_path):
    out = tmp_path / "r"
    _new_run(problem, out).close()
    _corrupt(out / "snapshots" / "rmsh0-epoch0.npz", "flip")
    with pytest.raises(RunError, match=r"no intact state.*rmsh0-epoch0.npz: its sha256"):
        Run.resume(out)


# ------------------------------------------------------------------------------------ output folder
def test_out_is_a_file_or_read_only_gives_one_error_line(problem, tmp_path, capsys, monkeypatch):
    from radmesh.cli import main

    d = problem[0]
    args = _run_args(d, tmp_path / "f", 4, 1)[3:]  # drop "python -m radmesh.cli"
    (tmp_path / "f").write_text("not a folder")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "is a file, not a folder" in err and err.count("\n") == 1

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    real_open = os.open

    def no_write(path, flags, *a, **kw):  # root ignores the mode bits: refuse as the kernel would
        if Path(path).parent == ro / "out" and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, flags, *a, **kw)

    if os.geteuid() == 0:
        monkeypatch.setattr(os, "open", no_write)
    args[args.index("--out") + 1] = str(ro / "out")
    try:
        assert main(args) == 2
    finally:
        ro.chmod(0o755)
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Permission denied" in err and err.count("\n") == 1


def test_full_disk_stops_the_run_and_keeps_the_last_snapshot(problem, reference, tmp_path, capsys, monkeypatch):
    import radmesh.atomic as atomic
    from radmesh.cli import _drive

    out = tmp_path / "r"
    run = _new_run(problem, out)
    for _ in range(3):
        run.step()
    real_fsync = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)  # epoch 4's snapshot cannot be written
    with pytest.raises(RunError, match="disk is full"):
        _drive(run, quiet=True)
    monkeypatch.setattr(atomic.os, "fsync", real_fsync)
    assert run.epoch == 3  # the epoch that could not be saved was discarded
    assert [p.name for p in snapshot_files(out)] == ["rmsh0-epoch0.npz", "rmsh1-epoch2.npz"]
    assert all(damage(p) is None for p in snapshot_files(out))
    assert not [p for p in (out / "snapshots").iterdir() if p.name.endswith(".tmp")]
    back = Run.resume(out)
    assert back.resumed_from.name == "rmsh1-epoch2.npz"
    while not back.done:
        back.step()
    assert _outcome(back) == reference
    back.close()


def test_cli_full_disk_is_one_error_line(problem, tmp_path, capsys, monkeypatch):
    import radmesh.atomic as atomic
    from radmesh.cli import main

    calls = [0]
    real_fsync = os.fsync

    def fills_up(fd):
        calls[0] += 1
        if calls[0] > 6:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", fills_up)
    args = _run_args(problem[0], tmp_path / "r", 9, 1)[3:]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: could not write ") and "disk is full" in err and "Traceback" not in err


# ------------------------------------------------------------------------------------ file modes
def test_outputs_respect_the_umask(problem, tmp_path):
    old = os.umask(0o022)
    try:
        run = _new_run(problem, tmp_path / "r", epochs=2, every=2)
        run.step()
        run.step()
        run.finish()
    finally:
        os.umask(old)
    files = [p for p in (tmp_path / "r").rglob("*") if p.is_file() and p.name != ".lock"]
    assert {p.name for p in files} >= {"final.obj", "final.ply", "summary.json", "log.csv", "config.json",
                                       "rmsh0-epoch0.npz", "rmsh0-epoch0.npz.sha256", "turntable.png"}
    assert {oct(p.stat().st_mode & 0o777) for p in files} == {oct(0o644)}


# ------------------------------------------------------------------------------------ eval and errors
def _eval(capsys, *args: str) -> tuple[int, dict | None, str]:
    from radmesh.evaluate.cli import eval_main

    # Several paths without --out write their table into the working folder: keep it out of the repo.
    with contextlib.chdir(tempfile.mkdtemp()):
        rc = eval_main([*args, "--json", "--no-pictures", "--samples", "300"])
    cap = capsys.readouterr()
    return rc, (json.loads(cap.out) if cap.out.strip() else None), cap.err


def test_eval_reports_a_damaged_snapshot_and_goes_on(problem, tmp_path, capsys):
    out = tmp_path / "r"
    run = _new_run(problem, out, epochs=4, every=2)
    while not run.done:
        run.step()
    run.finish()
    bad = out / "snapshots" / "rmsh1-epoch2.npz"
    _corrupt(bad, "truncate")
    rc, js, err = _eval(capsys, str(out))
    assert rc == 0 and js["snapshots"] == 2 and js["fq_mean"] > 0
    assert [d["file"] for d in js["damaged"]] == [str(bad)]
    assert f"warning: {bad} is damaged" in err and "Traceback" not in err
    # several paths: an unreadable one is reported, the others are still evaluated
    rc, js, err = _eval(capsys, str(out), str(tmp_path / "missing"), str(out))
    assert rc == 2 and len(js["runs"]) == 2 and f"{tmp_path / 'missing'}:" in err


def test_eval_of_an_unfinished_target_run_measures_the_target(problem, tmp_path, capsys):
    out = tmp_path / "r"
    run = _new_run(problem, out, epochs=6, every=2)
    for _ in range(3):
        run.step()
    run.close()  # stopped before finish: no summary.json
    assert not (out / "summary.json").exists()
    rc, js, _ = _eval(capsys, str(out))
    assert rc == 0 and "target" not in js["skipped"] and js["chamfer"] > 0


def test_eval_of_a_text_file_named_obj_says_it_is_not_an_obj(tmp_path, capsys):
    p = tmp_path / "notes.obj"
    p.write_text("shopping list\n- milk\n- eggs\n")
    rc, _, err = _eval(capsys, str(p))
    assert rc == 2 and "is not a valid OBJ file" in err and "empty" not in err


def test_missing_local_model_path_says_it_does_not_exist(problem, tmp_path, capsys):
    from radmesh.cli import main

    d = problem[0]
    rc = main(["run", str(d / "sphere.obj"), "--guidance", "sds", "--prompt", "a cow", "--epochs", "2",
               "--set", "guidance.sd_model=/missing/path", "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: the model path /missing/path does not exist") and "download" not in err
