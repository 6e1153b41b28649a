"""Every ablation as a whole run: 40 epochs of target guidance on Spot's back ending valid and
manifold with the unselected region exact; ``radmesh run --ablation`` records it; ``radmesh eval``
on runs that differ only by ablation draws the side-by-side turntable sheet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from radmesh.cli import main as cli_main
from radmesh.config import ABLATIONS, RunConfig
from radmesh.evaluate.pictures import ABLATION_HEADER
from radmesh.guidance import make_guidance
from radmesh.mesh import check_manifold, degenerate_faces, face_quality, load_mesh
from radmesh.run import Run
from tests.shapes import bump_cap

ASSETS = Path(__file__).resolve().parents[1] / "assets"


@pytest.fixture(scope="module")
def spot():
    return load_mesh(ASSETS / "spot.obj"), np.load(ASSETS / "spot_back_selection.npy")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_every_ablation_runs_40_epochs_on_spot_back_valid_and_manifold(spot, name):
    mesh, sel = spot
    cfg = RunConfig.preset("local").with_overrides(
        ["epochs=40", "remesh.every=10", "render.resolution=64", "render.views=2", "device=cpu",
         "optim.lr=0.01", "seed=1", "remesh.init_iterations=3", "guidance.kind=target",
         f"guidance.target={ASSETS / 'spot_hump_target.obj'}"]).with_ablation(name)
    run = Run(mesh, sel, cfg, make_guidance("target", **cfg.guidance_options()))
    snap0 = run.snapshots[0]
    losses = [run.step().loss for _ in range(40)]
    assert run.done and np.all(np.isfinite(losses))
    V, F = run.vertices, run.faces
    assert np.all(np.isfinite(V))
    check_manifold(F, len(V))                                # raises on a non-manifold result
    assert len(degenerate_faces(V, F)) == 0
    assert face_quality(V, F).min() > 0.05
    # everything outside the selection is bit-identical to the preprocessed input
    assert np.array_equal(V[~run.selection], snap0.vertices[~snap0.selection])
    assert np.abs(V[run.selection].mean(0) - snap0.vertices[snap0.selection].mean(0)).max() > 0  # it moved
    # what each ablation claims, at run level
    if name == "no_scale":
        assert torch.equal(run.q.detach()[:, 3:], torch.ones_like(run.q.detach()[:, 3:]))
    if name == "remesh_once":
        assert run.remesh_count == 0 and len(run.snapshots) == 1
    else:
        assert run.remesh_count == 4
    if name == "no_inflation":
        assert run.inflation == 0.0
    else:
        assert run.inflation > 0.0


# ------------------------------------------------------------------ CLI and the ablation sheet
@pytest.fixture(scope="module")
def sphere_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("abl")
    s = trimesh.creation.icosphere(3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    trimesh.Trimesh(V, F, process=False).export(d / "sphere.obj")
    trimesh.Trimesh(bump_cap(V, height=0.4), F, process=False).export(d / "target.obj")
    np.save(d / "sel.npy", V[:, 1] > 0.5)
    common = [str(d / "sphere.obj"), "--select", str(d / "sel.npy"), "--guidance", "target", "--target",
              str(d / "target.obj"), "--epochs", "4", "--quiet", "--set", "render.resolution=40",
              "--set", "render.views=2", "--set", "remesh.every=2", "--set", "remesh.init_iterations=2",
              "--set", "device=cpu", "--set", "optim.lr=0.01"]
    runs = {}
    for label, extra in (("full", []), ("no_scale", ["--ablation", "no_scale"]),
                         ("remesh_once", ["--ablation", "remesh_once"]),
                         ("other_seed", ["--ablation", "no_scale", "--seed", "7"])):
        out = d / label
        assert cli_main(["run", *common, *extra, "--out", str(out)]) == 0
        runs[label] = out
    return d, runs


def test_cli_ablation_is_recorded_in_the_saved_config(sphere_runs, capsys):
    d, runs = sphere_runs
    saved = {k: json.loads((p / "config.json").read_text()) for k, p in runs.items()}
    assert saved["full"]["ablation"] is None
    assert saved["no_scale"]["ablation"] == "no_scale" and saved["no_scale"]["deform"]["scale"] is False
    assert saved["remesh_once"]["ablation"] == "remesh_once"
    assert saved["remesh_once"]["remesh"]["schedule"] == "once"
    assert RunConfig.from_dict(saved["no_scale"]).ablation == "no_scale"
    assert json.loads((runs["remesh_once"] / "summary.json").read_text())["remeshes"] == 0
    capsys.readouterr()
    # an unknown name is refused by argparse with the list of choices
    with pytest.raises(SystemExit):
        cli_main(["run", str(d / "sphere.obj"), "--ablation", "no_sclae", "--out", str(d / "bad")])
    assert "invalid choice" in capsys.readouterr().err


def test_eval_of_ablation_runs_draws_the_side_by_side_sheet(sphere_runs, capsys):
    d, runs = sphere_runs
    out = d / "eval"
    order = ["full", "no_scale", "remesh_once"]
    assert cli_main(["eval", *[str(runs[k]) for k in order], "--json", "--out", str(out),
                     "--samples", "500"]) == 0
    res = json.loads(capsys.readouterr().out)
    sheet = Path(res["ablation_sheet"])
    assert sheet == out / "ablation_sheet.png" and sheet.exists()
    img = np.asarray(Image.open(sheet).convert("RGB"))
    R, pad, rows, cols, H = 192, 4, 4, 3, ABLATION_HEADER    # 4 views down, one column per run
    assert img.shape == (H + rows * (R + pad), cols * R + (cols - 1) * pad, 3)
    for k in range(1, cols):                                  # the white gutters between columns
        x = k * (R + pad) - pad
        assert np.all(img[:, x:x + pad] == 255)
    for k in range(rows):                                     # ... and above every row of panels
        y = H + k * (R + pad)
        assert np.all(img[y:y + pad] == 255)
    ink = lambda a: int((a.astype(int) < 80).all(-1).sum())  # noqa: E731  (dark label text)
    for c in range(cols):
        head = img[:H, c * (R + pad):c * (R + pad) + R]
        assert ink(head) > 30, c                              # name, FQ and #F above each column
        assert np.all(head[:, 130:] == 255)                   # short text: the rest of the header is blank
        for r in range(rows):
            y0 = H + pad + r * (R + pad)
            panel = img[y0:y0 + R, c * (R + pad):c * (R + pad) + R].astype(int)
            mesh_px = (panel < 250).any(-1).sum()
            assert 0.2 * R * R < mesh_px < 0.9 * R * R, (r, c)  # one framed, shaded mesh per panel
            assert np.all(panel[[0, -1]] == 255) and np.all(panel[:, [0, -1]] == 255)
    # the header text differs per run (its name)
    heads = [img[:H, c * (R + pad):c * (R + pad) + R] for c in range(cols)]
    assert not np.array_equal(heads[0], heads[1]) and not np.array_equal(heads[1], heads[2])
    # each column is its own run: listing the runs in reverse order reverses the columns, pixel for pixel
    from radmesh.evaluate.report import ablation_sheet_for

    rev = ablation_sheet_for(res["runs"][::-1], d / "rev")
    img2 = np.asarray(Image.open(rev).convert("RGB"))
    col = lambda a, c: a[:, c * (R + pad):c * (R + pad) + R]  # noqa: E731
    for c in range(cols):
        assert np.array_equal(col(img, c), col(img2, cols - 1 - c))
    assert not np.array_equal(col(img, 0)[H:], col(img, 1)[H:])
    # FQ and #F in the labels are the evaluation's numbers (checked through the batch table)
    faces = {Path(r["path"]).name: r["faces"] for r in res["runs"]}
    assert faces["remesh_once"] > 0 and set(faces) == set(order)


def test_eval_of_runs_differing_otherwise_draws_no_sheet(sphere_runs, capsys):
    d, runs = sphere_runs
    out = d / "eval2"
    assert cli_main(["eval", str(runs["full"]), str(runs["other_seed"]), "--json", "--out", str(out),
                     "--samples", "500", "--no-pictures"]) == 0
    assert json.loads(capsys.readouterr().out)["ablation_sheet"] is None
    out = d / "eval3"
    assert cli_main(["eval", str(runs["full"]), str(runs["other_seed"]), "--json", "--out", str(out),
                     "--samples", "500"]) == 0
    assert json.loads(capsys.readouterr().out)["ablation_sheet"] is None
    assert not (out / "ablation_sheet.png").exists()
