"""Whole-report tests on fake run directories written by hand (the run's on-disk layout)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from radmesh.evaluate import ClipScorer, evaluate, evaluate_run, load_run_dir, surface_distance
from radmesh.evaluate.cli import eval_main
from radmesh.mesh import Normalization, save_mesh

CENTER = np.array([1.0, 2.0, 3.0])
SCALE = 0.5  # normalized = (user - center) * scale


def _split_selected(V, F, sel):
    """Split every fully selected face at its centroid (new vertices appended, selected)."""
    inside = sel[F].all(1)
    Fs = F[inside]
    c = V[Fs].mean(1)
    idx = len(V) + np.arange(len(Fs))
    newF = np.concatenate([F[~inside], np.stack([Fs[:, 0], Fs[:, 1], idx], 1),
                           np.stack([Fs[:, 1], Fs[:, 2], idx], 1), np.stack([Fs[:, 2], Fs[:, 0], idx], 1)])
    return np.concatenate([V, c]), newF, np.r_[sel, np.ones(len(Fs), bool)]


def _snapshot(path, k, epoch, V, F, sel, V0, F0, s0, norm):
    np.savez_compressed(
        path / f"rmsh{k}-epoch{epoch}.npz", deformed_verts=V.astype(np.float64), deformed_faces=F,
        original_verts=V0, original_faces=F0, new2old_fi=np.full(len(F), -1), original_vsel=s0,
        deformed_vsel=sel, original_geometry_xyz_for_current_triangles=V, deform_by_csd_cfg=np.array("{}"),
        dataset_cfg=np.array("{}"), radmesh_remesh_index=np.array(k), radmesh_epoch=np.array(epoch),
        radmesh_normalization=np.array(json.dumps(norm.to_dict())), radmesh_avglen=np.float64(0.2),
        radmesh_avglen_post_init=np.float64(0.15))


def make_run(d, *, drift: float = 0.0, prompt="a sphere with a bump", target=None, local=True, config=None):
    """A 3-snapshot local run on an icosphere: the cap (y > 0.5) is inflated, remeshed and pushed."""
    d.mkdir(parents=True)
    (d / "snapshots").mkdir()
    ico = trimesh.creation.icosphere(2)
    V0, F0 = np.asarray(ico.vertices), np.asarray(ico.faces, np.int64)
    s0 = V0[:, 1] > 0.5 if local else np.ones(len(V0), bool)
    norm = Normalization(center=CENTER, scale=SCALE)
    V = V0 + 0.05 * V0 * s0[:, None]
    _snapshot(d / "snapshots", 0, 0, V, F0, s0, V0, F0, s0, norm)
    V1, F1, s1 = _split_selected(V, F0, s0)
    V1 = V1 + 0.1 * np.array([0, 1, 0]) * s1[:, None]
    _snapshot(d / "snapshots", 1, 5, V1, F1, s1, V0, F0, s0, norm)
    V2, F2, s2 = _split_selected(V1, F1, s1)
    V2 = V2 + 0.1 * np.array([0, 1, 0]) * s2[:, None]
    _snapshot(d / "snapshots", 2, 10, V2, F2, s2, V0, F0, s0, norm)
    Vf = V2 + 0.05 * np.array([0, 1, 0]) * s2[:, None]
    if drift:
        Vf[np.flatnonzero(~s2)[0]] += [drift, 0, 0]
    save_mesh(d / "final.ply", norm.inverse(Vf), F2, vertex_attributes={"selection": s2.astype(np.float64)})
    save_mesh(d / "final.obj", norm.inverse(Vf), F2)
    rows = ["epoch,loss,l1,faces,vertices,seconds,remeshed,lr"]
    for e in range(1, 11):
        f = len(F1) if e >= 5 else len(F0)
        rows.append(f"{e},{1.0 / e},{0.5 / e},{len(F2) if e == 10 else f},0,0.1,{str(e in (5, 10)).lower()},0.002")
    (d / "log.csv").write_text("\n".join(rows) + "\n")
    (d / "config.json").write_text(config or json.dumps({"remesh": {"target_length": 0.08}, "seed": 0}))
    summary = {"fq_mean": 0.0, "faces": int(len(F2)), "vertices": int(len(Vf)), "epochs": 10, "seconds": 1.0,
               "guidance": "target" if target else "csd", "prompt": prompt, "target": str(target) if target else None,
               "input": "ico.obj", "local": local}
    (d / "summary.json").write_text(json.dumps(summary))
    return d, Vf, F2, s2


@pytest.fixture(scope="module")
def tiny_scorer():
    from test_evaluate_clip import tiny_clip

    m, t = tiny_clip()
    return ClipScorer(m, t, name="tiny-random")


def _nonblank(p):
    im = np.asarray(Image.open(p).convert("RGB")).astype(float)
    return im.std() > 5 and (im < 240).mean() > 0.02


def test_run_report_metrics_and_files(tmp_path, tiny_scorer):
    d, Vf, Ff, sf = make_run(tmp_path / "run")
    rec = load_run_dir(d)
    assert [s.index for s in rec.snapshots] == [0, 1, 2] and rec.local
    res = evaluate_run(d, clip_scorer=tiny_scorer)
    assert res["faces"] == len(Ff) and res["vertices"] == len(Vf)
    fq = face_quality_ref(Vf, Ff)
    assert res["fq_mean"] == pytest.approx(fq.mean(), abs=1e-12) and res["fq_min"] == pytest.approx(fq.min(), abs=1e-12)
    assert res["final_frame"] == "user units" and res["genus"] == 0 and res["manifold"]
    # local run: the unselected region did not move
    assert res["drift_max"] == 0.0 and res["locality"]["snapshots_exact"]
    assert res["locality"]["input_drift"]["drift_exact"]
    # the cap moved up by 0.25 in total beyond the original selection's bbox
    assert res["locality"]["growth_max"] == pytest.approx(0.25 + 0.05 * 1.0, abs=0.02)
    assert res["locality"]["area_ratio"] > 1.0
    assert res["edges_selected"]["target_length"] == 0.08
    assert -100 <= res["clip_score"] <= 100 and res["clip"]["views"] == 32
    assert "target" in res["skipped"] and res["chamfer"] is None
    out = d / "eval"
    for name in ("turntable.png", "before_after.png", "evolution.png", "loss_faces.png"):
        assert _nonblank(out / name), name
    md = (out / "report.md").read_text()
    assert "![turntable](turntable.png)" in md and "CLIP score" in md and "VQA" in md
    assert "<img src='before_after.png'" in (out / "report.html").read_text()
    js = json.loads((out / "metrics.json").read_text())
    assert js["fq_mean"] == res["fq_mean"]


def face_quality_ref(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    A = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return 4 * np.sqrt(3) * A / (((b - a) ** 2).sum(1) + ((c - b) ** 2).sum(1) + ((a - c) ** 2).sum(1))


def test_drift_of_an_unselected_vertex_is_reported(tmp_path):
    d, *_ = make_run(tmp_path / "run", drift=0.01)
    res = evaluate_run(d, pictures=False)
    assert res["drift_max"] == pytest.approx(0.01, rel=1e-6)  # measured in the run's normalized frame
    assert res["locality"]["snapshots_exact"]


def test_target_run_chamfer_hausdorff(tmp_path):
    work = tmp_path / "w"
    work.mkdir()
    d, Vf, Ff, _ = make_run(tmp_path / "run", prompt=None, target=work / "target.ply")
    # the target is the final shape (user units) offset by 0.3 along x
    trimesh.Trimesh(Normalization(CENTER, SCALE).inverse(Vf) + [0.3, 0, 0], Ff, process=False).export(work / "target.ply")
    res = evaluate_run(d, pictures=False, samples=5000)
    Vu = Normalization(CENTER, SCALE).inverse(Vf)
    ref = surface_distance(Vu, Ff, Vu + [0.3, 0, 0], Ff, n=5000, seed=0)  # measured in user units
    assert res["chamfer"] == pytest.approx(ref["chamfer"], rel=1e-6)
    assert res["hausdorff"] == pytest.approx(ref["hausdorff"], rel=1e-6)
    assert res["target"]["frame"] == "user units"
    base = surface_distance(Vu, Ff, Vu, Ff, n=5000, seed=0)
    assert res["chamfer"] > base["chamfer"] + 0.05 and res["hausdorff"] >= 0.28
    assert res["clip_score"] is None and "prompt" in res["skipped"]["clip"]


def test_cli_json_without_weights_skips_clip_cleanly(tmp_path, capsys):
    d, Vf, Ff, _ = make_run(tmp_path / "run")
    rc = eval_main([str(d), "--json", "--clip-model", str(tmp_path / "no-weights"), "--out", str(tmp_path / "o")])
    assert rc == 0
    js = json.loads(capsys.readouterr().out)
    for k in ("fq_mean", "fq_min", "faces", "vertices"):
        assert js[k] is not None
    assert js["faces"] == len(Ff) and js["clip_score"] is None
    assert "huggingface-cli download" in js["skipped"]["clip"]
    assert "Not computed" in (tmp_path / "o" / "report.md").read_text()
    assert _nonblank(tmp_path / "o" / "turntable.png")


def test_cli_batch_table(tmp_path, capsys, tiny_scorer):
    d1, _, F1, _ = make_run(tmp_path / "a")
    d2, _, F2, _ = make_run(tmp_path / "b", local=False)
    ico = trimesh.creation.icosphere(1)
    trimesh.Trimesh(ico.vertices, ico.faces).export(tmp_path / "m.obj")
    rc = eval_main([str(d1), str(d2), str(tmp_path / "m.obj"), "--no-pictures", "--out", str(tmp_path / "t"),
                    "--clip-model", str(tmp_path / "none"), "--json"])
    assert rc == 0
    js = json.loads(capsys.readouterr().out)
    rows = list(csv.DictReader(open(tmp_path / "t" / "eval_table.csv")))
    assert [r["name"] for r in rows] == ["a", "b", "m", "mean"]
    assert list(rows[0].keys()) == ["name", "CLIP", "VQA", "FQ", "#F"]
    assert float(rows[0]["#F"]) == len(F1) and float(rows[2]["#F"]) == 80
    assert float(rows[3]["FQ"]) == pytest.approx(np.mean([js["runs"][i]["fq_mean"] for i in range(3)]))
    assert rows[0]["CLIP"] == "" and js["fq_mean"] == pytest.approx(float(rows[3]["FQ"]))
    md = (tmp_path / "t" / "eval_table.md").read_text()
    assert "| run | CLIP ↑ | VQA ↑ | FQ ↑ | #F |" in md and "CLIP n/a" in md
    global_run = js["runs"][1]
    assert global_run["drift_max"] is None and "global" in global_run["skipped"]["locality"]


def test_bad_paths_give_exit_code_2_and_a_message(tmp_path, capsys):
    assert eval_main([str(tmp_path / "nothing.obj")]) == 2
    assert "nothing.obj" in capsys.readouterr().err
    (tmp_path / "plain").mkdir()
    assert eval_main([str(tmp_path / "plain")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_mesh_file_evaluation(tmp_path, tiny_scorer):
    box = trimesh.creation.box()
    box.export(tmp_path / "box.obj")
    res = evaluate(tmp_path / "box.obj", prompt="a box", clip_scorer=tiny_scorer)
    assert res["faces"] == 12 and res["vertices"] == 8 and res["genus"] == 0
    assert res["fq_mean"] == pytest.approx(np.sqrt(3) / 2)  # all right isoceles triangles
    assert _nonblank(tmp_path / "box.eval" / "turntable.png") and -100 <= res["clip_score"] <= 100


def test_target_length_derived_from_the_runs_config(tmp_path):
    from radmesh.config import RunConfig
    from radmesh.preprocess import reference_avglen, remesh_target_length

    cfg = RunConfig.preset("local")
    d, *_ = make_run(tmp_path / "run", config=cfg.to_json())
    res = evaluate_run(d, pictures=False)
    avg = reference_avglen(cfg.remesh, original=0.2, post_init_remesh=0.15, latest=0.3)
    assert res["edges"]["target_length"] == pytest.approx(remesh_target_length(cfg.remesh, 2, avg), abs=1e-12)
    assert res["edges_selected"]["edge_mean_rel"] == pytest.approx(
        res["edges_selected"]["edge_mean"] / res["edges"]["target_length"])
