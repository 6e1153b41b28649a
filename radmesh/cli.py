"""The ``radmesh`` command line: ``run``, ``resume``, ``eval``, ``models`` and ``batch``.

Examples::

    radmesh run assets/spot.obj --prompt "a cow with two pegasus wings" --select back.npy \\
        --preset local --guidance csd --out runs/wings
    radmesh run sphere.obj --guidance target --target bumpy.obj --preset global --epochs 300 --out runs/t
    radmesh resume runs/wings
    radmesh eval runs/wings --json
    radmesh models list
    radmesh batch jobs.toml --out sweeps/table1
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from radmesh.errors import RadmeshError

if TYPE_CHECKING:
    import numpy as np

    from radmesh.config import RunConfig
    from radmesh.mesh import Mesh


def _run_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="optimize a mesh toward a prompt or a target (one edit)",
                       description="Grow or deform MESH inside a selected region, remeshing as it goes.")
    p.add_argument("mesh", help="input mesh (OBJ, PLY, OFF or STL)")
    p.add_argument("--prompt", default=None, help="text prompt (csd / sds guidance)")
    p.add_argument("--negative", default=None, help="negative prompt")
    p.add_argument("--select", "--selection", dest="select", default=None,
                   help="vertex selection: .npy bool mask or int indices, or a text file of vertex indices, "
                        "numbered as in the mesh file; omit for a global deformation")
    p.add_argument("--preset", choices=["local", "global", "fit"], default=None,
                   help="the paper's hyperparameters (default: local with a selection, global without); "
                        "fit: reconstruction settings for --guidance target (fit a template to a scan)")
    p.add_argument("--guidance", choices=["csd", "sds", "target"], default=None, help="guidance backend")
    p.add_argument("--target", default=None, help="reference mesh for --guidance target")
    p.add_argument("--epochs", type=int, default=None, help="number of epochs")
    p.add_argument("--seed", type=int, default=None, help="random seed")
    p.add_argument("--device", default=None, help="auto | cpu | cuda")
    p.add_argument("--config", default=None, help="a TOML/JSON config file (applied over the preset)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="dotted override, e.g. --set deform.lam=6 (repeatable)")
    from radmesh.config import ABLATIONS

    p.add_argument("--ablation", choices=sorted(ABLATIONS), default=None,
                   help="run one of the paper's ablations (the fields each sets are in the README's config "
                        "table); applied over the other options and recorded in config.json")
    p.add_argument("--out", required=True, help="run folder to write")
    _common_flags(p)


def _common_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: the deformer's small solves are fastest single-threaded; "
                        "the rasterizer's numba kernels use all cores regardless); 0 keeps torch's default")


def _build_config(a: argparse.Namespace, has_selection: bool):
    from radmesh.config import RunConfig

    preset = a.preset or ("local" if has_selection else "global")
    cfg = RunConfig.from_file(a.config, preset=preset) if a.config else RunConfig.preset(preset)
    flags = {"guidance.prompt": a.prompt, "guidance.negative_prompt": a.negative, "guidance.kind": a.guidance,
             "guidance.target": os.path.abspath(a.target) if a.target is not None else None,
             "epochs": a.epochs, "seed": a.seed, "device": a.device}
    ov = list(a.overrides) + [f"{k}={v}" for k, v in flags.items() if v is not None]
    cfg = cfg.with_overrides(ov) if ov else cfg
    cfg = cfg.with_ablation(getattr(a, "ablation", None))
    cfg.validate()
    if cfg.guidance.kind == "target" and not cfg.guidance.target:
        from radmesh.errors import ConfigError

        raise ConfigError("guidance.kind = target needs a reference mesh: pass --target MESH")
    if cfg.guidance.kind in ("csd", "sds") and not cfg.guidance.prompt:
        from radmesh.errors import ConfigError

        raise ConfigError(f"guidance {cfg.guidance.kind!r} needs a prompt: pass --prompt TEXT")
    return cfg


def _drive(run, quiet: bool) -> int:
    """Step a run to the end with a progress bar, then finish it.

    A first Ctrl-C lets the current epoch end, a second discards it (``Run.step`` rolls back);
    either way a checkpoint between two epochs is written and the exit status is 130."""
    import signal
    import threading

    from tqdm import tqdm

    presses = [0]

    def on_sigint(signum, frame):
        presses[0] += 1
        if presses[0] == 1:
            print(f"\nstopping after epoch {run.epoch + 1} (Ctrl-C again to discard it)", file=sys.stderr)
        elif presses[0] == 2:
            raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, on_sigint) if main_thread else None
    bar = tqdm(total=run.total_epochs, initial=run.epoch, disable=quiet, unit="epoch", dynamic_ncols=True)
    try:
        try:
            while not run.done and not presses[0]:
                info = run.step()
                bar.update(1)
                bar.set_postfix(loss=f"{info.loss:.4g}", faces=info.faces, remeshes=run.remesh_count)
        except KeyboardInterrupt:
            pass  # the interrupted epoch was rolled back
        presses[0] = 2  # from here on, Ctrl-C is ignored: the checkpoint or outputs get written whole
        bar.close()
        if not run.done:
            path = run.save()
            print(f"\ninterrupted at epoch {run.epoch}: checkpoint written to {path}. "
                  f"Continue with: radmesh resume {run.out_dir}", file=sys.stderr)
            return 130
        summary = run.finish()
    finally:
        bar.close()
        run.close()
        if main_thread:
            signal.signal(signal.SIGINT, previous)
    print(f"done: {summary['epochs']} epochs, {summary['faces']} faces, FQ mean {summary['fq_mean']:.3f} "
          f"(min {summary['fq_min']:.3f}); outputs in {run.out_dir}")
    return 0


def run_inputs(a: argparse.Namespace) -> tuple[Mesh, np.ndarray | None, RunConfig]:
    """The mesh, selection and config of ``radmesh run`` for parsed arguments ``a`` (the fields of
    the ``run`` parser: mesh, select, preset, config, prompt, negative, guidance, target, epochs,
    seed, device, overrides). ``radmesh batch`` builds each job's run with it too.

    Returns
    -------
    mesh : radmesh.mesh.Mesh
    selection : (V,) bool or None
    config : radmesh.config.RunConfig, validated.
    """
    from radmesh.mesh import load_mesh
    from radmesh.selection import load_selection

    mesh = load_mesh(a.mesh)
    note = mesh.weld_note()
    if note:
        print(f"{a.mesh}: {note}", file=sys.stderr)
    sel = load_selection(a.select, mesh) if a.select else None
    return mesh, sel, _build_config(a, sel is not None and not sel.all())


def cmd_run(a: argparse.Namespace) -> int:
    from radmesh.guidance import make_guidance
    from radmesh.run import Run
    from radmesh.run.lock import RunLock
    from radmesh.run.schema import snapshot_files

    mesh, sel, cfg = run_inputs(a)
    guidance = make_guidance(cfg.guidance.kind, **cfg.guidance_options())
    out = Path(a.out)
    with RunLock(_out_folder(out), command=f"radmesh run {a.mesh} --out {a.out}") as lock:
        if snapshot_files(out):
            print(f"error: {out} already holds a run; continue it with `radmesh resume {out}` or choose "
                  "another --out", file=sys.stderr)
            return 2
        if not a.quiet:
            print(f"preprocessing {a.mesh} ({len(mesh.faces)} faces): normalize, inflate, initial remesh ...",
                  file=sys.stderr)
        run = Run(mesh, sel, cfg, guidance, out_dir=out, lock=lock)
        return _drive(run, a.quiet)


def _out_folder(out: Path) -> Path:
    """``out`` if it can be a run folder; else a clear ``RunError`` (a file in the way)."""
    from radmesh.errors import RunError

    for p in (out, *out.parents):
        if p.exists() and not p.is_dir():
            raise RunError(f"--out {out}: {p} is a file, not a folder; choose another --out")
        if p.exists():
            break
    return out


def cmd_resume(a: argparse.Namespace) -> int:
    from radmesh.run import Run
    from radmesh.run.lock import RunLock

    if not Path(a.dir).is_dir():
        from radmesh.errors import RunError

        raise RunError(f"{a.dir} is not a run folder")
    lock = RunLock(a.dir, command=f"radmesh resume {a.dir}").acquire()
    try:
        run = Run.resume(a.dir, lock=lock)
        return _resumed(run, a)
    finally:
        lock.release()


def _resumed(run, a: argparse.Namespace) -> int:
    for path, why in run.skipped:
        print(f"warning: skipped the damaged {path.name.removesuffix('.damaged')} ({why}); kept as {path}",
              file=sys.stderr)
    if run.done:
        run.finish()
        print(f"{a.dir} is already finished ({run.epoch} epochs); outputs refreshed")
        return 0
    print(f"resuming {a.dir} at epoch {run.epoch}/{run.total_epochs} (from {run.resumed_from.name})",
          file=sys.stderr)
    return _drive(run, a.quiet)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # eval and models own their argument parsing.
    if argv and argv[0] == "eval":
        from radmesh.evaluate.cli import eval_main

        return _guard(lambda: eval_main(argv[1:]))
    if argv and argv[0] == "models":
        from radmesh.guidance.models import models_main

        return _guard(lambda: models_main(argv[1:]))
    if argv and argv[0] == "batch":
        from radmesh.batch.cli import batch_main

        return _guard(lambda: batch_main(argv[1:]))
    ap = argparse.ArgumentParser(prog="radmesh", description="Remesh-aware, text-guided mesh deformation.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    _run_parser(sub)
    r = sub.add_parser("resume", help="continue a killed or interrupted run from its last snapshot")
    r.add_argument("dir", help="the run folder")
    _common_flags(r)
    sub.add_parser("eval", help="metrics and reports for run folders or meshes (radmesh eval -h)")
    sub.add_parser("models", help="list or download guidance model weights (radmesh models -h)")
    sub.add_parser("batch", help="sweeps of many runs on Ray, resumable, with one results table (radmesh batch -h)")
    a = ap.parse_args(argv)
    if a.threads > 0:
        import torch

        torch.set_num_threads(a.threads)
    return _guard(lambda: cmd_run(a) if a.cmd == "run" else cmd_resume(a))


def _guard(fn) -> int:
    try:
        return int(fn() or 0)
    except RadmeshError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
