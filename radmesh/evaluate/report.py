"""Evaluate a run directory or a mesh file: all metrics, pictures, and a Markdown + HTML report."""

from __future__ import annotations

import html
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from radmesh.atomic import atomic_write_text
from radmesh.errors import GuidanceUnavailable, MeshError, RunError, SelectionError
from radmesh.evaluate.cameras import VQA_AZIMUTHS, VQA_ELEVATIONS
from radmesh.evaluate.clip import ClipScorer, clip_views, load_clip
from radmesh.evaluate.distance import surface_distance
from radmesh.evaluate.edges import edge_length_metrics
from radmesh.evaluate.locality import growth_metrics, unselected_drift
from radmesh.evaluate.pictures import before_after, evolution_strip, plot_log, turntable_grid
from radmesh.evaluate.quality import face_quality_stats
from radmesh.evaluate.rundir import RunRecord, find_target_length, is_run_dir, load_run_dir, read_mesh
from radmesh.evaluate.topology import topology_metrics
from radmesh.evaluate.vqa import load_vqa, vqa_views

#: Tolerance (relative to the mesh size) under which a drift of the final export, which went through
#: a float unit conversion, still counts as "unchanged". Snapshot drift is checked bit for bit.
EXPORT_DRIFT_TOL = 1e-6


def jsonable(x: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats (→ None) so ``json.dumps`` accepts ``x``."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    return x


def _mesh_metrics(V, F, *, target_length=None, selection=None) -> dict:
    q = face_quality_stats(V, F)
    topo = topology_metrics(V, F)
    res = {"quality": q, "topology": topo, "edges": edge_length_metrics(V, F, target_length)}
    if selection is not None and np.asarray(selection).any() and not np.asarray(selection).all():
        s = np.asarray(selection, bool)
        res["quality_selected"] = face_quality_stats(V, F, mask=s[np.asarray(F)].all(1))
        res["edges_selected"] = edge_length_metrics(V, F, target_length, selection=s)
    res.update(fq_mean=q["fq_mean"], fq_min=q["fq_min"], fq_below_half=q["fq_below_half"],
               faces=topo["faces"], vertices=topo["vertices"], manifold=topo["manifold"], genus=topo["genus"])
    return res


def _text_metrics(res: dict, V, F, prompt, *, clip_model, clip_scorer, vqa: bool, device: str,
                  renderer: str = "builtin") -> None:
    skipped = res.setdefault("skipped", {})
    res["clip_score"] = None
    res["vqa_score"] = None
    if not prompt:
        skipped["clip"] = skipped["vqa"] = "no text prompt (target-guided run, or pass --prompt TEXT)"
        return
    try:
        scorer = clip_scorer if clip_scorer is not None else load_clip(clip_model, device=device)
        views = clip_views(V, F, resolution=max(224, int(scorer.image_size)), renderer=renderer)
        res["clip"] = scorer.score(views, prompt)
        res["clip"]["views"] = len(views)
        res["clip"]["renderer"] = renderer
        res["clip_score"] = res["clip"]["clip_score"]
    except GuidanceUnavailable as e:
        skipped["clip"] = str(e)
    if not vqa:
        skipped["vqa"] = ("VQA score not requested (CLIP-FlanT5-XXL, 11B parameters: needs t2v_metrics, its "
                          "weights and a large GPU; pass vqa=True / --vqa to try)")
        return
    try:
        vs = load_vqa(device=device)
        res["vqa"] = vs.score(vqa_views(V, F, renderer=renderer), prompt)
        res["vqa"]["views"] = len(VQA_ELEVATIONS) * len(VQA_AZIMUTHS)
        res["vqa_score"] = res["vqa"]["vqa_score"]
    except GuidanceUnavailable as e:
        skipped["vqa"] = str(e)


def _final_in_run_frame(rec: RunRecord) -> tuple[np.ndarray, str]:
    """The final mesh's vertices in the run's normalized frame, and which frame the file was in."""
    V = rec.final.vertices
    if rec.frame is None or not rec.snapshots:
        return V, "as stored"
    ref = rec.snapshots[-1].vertices
    box = lambda X: np.concatenate([X.min(0), X.max(0)])  # noqa: E731
    cand = {"run (normalized)": V, "user units": rec.frame.apply(V)}
    name = min(cand, key=lambda k: float(np.abs(box(cand[k]) - box(ref)).max()))
    return cand[name], name


def evaluate_run(path: str | os.PathLike[str], *, out_dir: str | os.PathLike[str] | None = None,
                 prompt: str | None = None, clip_model: str | os.PathLike[str] | None = None,
                 clip_scorer: ClipScorer | None = None, vqa: bool = False, pictures: bool = True,
                 samples: int = 20000, seed: int = 0, device: str = "cpu", renderer: str = "builtin") -> dict:
    """Evaluate a run directory; write pictures and ``report.md``/``report.html``/``metrics.json``
    into ``out_dir`` (default ``<run>/eval``).

    Returns one dict: top level ``fq_mean``, ``fq_min``, ``fq_below_half``, ``faces``, ``vertices``,
    ``manifold``, ``genus``, ``clip_score``, ``vqa_score``, ``drift_max`` (local runs), ``chamfer``,
    ``hausdorff`` (target runs) plus sections ``quality``, ``topology``, ``edges``, ``locality``,
    ``target``, ``clip``, ``skipped`` (metric → reason) and ``files``. Metrics that cannot be
    computed here (no weights, no prompt, no target) are None with a reason in ``skipped``.

    Example: ``evaluate_run("runs/cow-wings")["fq_mean"]``.
    """
    rec = load_run_dir(path)
    out = Path(out_dir) if out_dir is not None else rec.path / "eval"
    s = rec.summary
    prompt = prompt if prompt is not None else (rec.guidance_field("prompt") or None)
    target_len = find_target_length(s, rec.config, rec)
    if rec.final is not None:
        Vf, final_frame = _final_in_run_frame(rec)
        Ff = rec.final.faces
        sel_f = rec.final.selection
    else:
        last = rec.snapshots[-1]
        Vf, Ff, sel_f, final_frame = last.vertices, last.faces, last.selection, "last snapshot"
    if sel_f is None and rec.snapshots and len(rec.snapshots[-1].selection) == len(Vf):
        sel_f = rec.snapshots[-1].selection
    res: dict = {"kind": "run", "path": str(rec.path), "name": rec.path.name, "prompt": prompt,
                 "guidance": s.get("guidance") or s.get("guidance_kind"), "epochs": s.get("epochs"),
                 "seconds": s.get("seconds"), "local": rec.local, "final_frame": final_frame,
                 "snapshots": len(rec.snapshots), "skipped": {},
                 "damaged": [{"file": str(f), "reason": why} for f, why in rec.damaged]}
    res.update(_mesh_metrics(Vf, Ff, target_length=target_len, selection=sel_f if rec.local else None))

    # Locality.
    loc: dict = {}
    res["drift_max"] = None
    if rec.local and rec.snapshots:
        s0 = rec.snapshots[0]
        per = []
        for sn in rec.snapshots[1:]:
            d = unselected_drift(s0.vertices, s0.selection, sn.vertices, sn.selection)
            per.append({"snapshot": sn.name, **d})
        loc["snapshot_drift"] = per
        dmax = max([d["drift_max"] for d in per], default=0.0)
        loc["snapshots_exact"] = all(d["drift_exact"] for d in per)
        if sel_f is not None:
            try:
                # an export of a run that recorded the user's input writes their own numbers for the
                # unselected vertices: compare those in user units, bit for bit
                user = (final_frame == "user units" and rec.user_vertices is not None
                        and rec.original_selection is not None
                        and len(rec.user_vertices) == len(rec.original_selection))
                if user:
                    fd = unselected_drift(rec.user_vertices, rec.original_selection, rec.final.vertices, sel_f)
                else:
                    fd = unselected_drift(s0.vertices, s0.selection, Vf, sel_f)
                loc["final_drift"] = fd
                loc["final_drift_units"] = "user" if user else "run"
                size = float(np.ptp(s0.vertices, axis=0).max())
                exported = final_frame == "user units" and not user
                tol = EXPORT_DRIFT_TOL * size if exported else 0.0
                loc["final_drift_tolerance"] = tol
                dmax = max(dmax, fd["drift_max"] if fd["drift_max"] > tol else 0.0)
            except SelectionError as e:
                loc["final_drift_error"] = str(e)
                dmax = float("inf")
        if rec.original_vertices is not None and len(rec.original_vertices) and rec.original_selection is not None:
            try:
                loc["input_drift"] = unselected_drift(rec.original_vertices, rec.original_selection,
                                                      s0.vertices, s0.selection)
            except SelectionError as e:
                loc["input_drift_error"] = str(e)
        res["drift_max"] = dmax
        if rec.original_vertices is not None and sel_f is not None and rec.original_selection.any():
            loc.update(growth_metrics(rec.original_vertices, rec.original_faces, rec.original_selection, Vf, Ff, sel_f))
    elif not rec.local:
        res["skipped"]["locality"] = "global run (everything selected): no unselected region to compare"
    res["locality"] = loc

    # Target distance.
    res["chamfer"] = res["hausdorff"] = None
    tpath = rec.guidance_field("target") or s.get("target_path")
    if tpath:
        tp = Path(tpath)
        if not tp.is_absolute() and not tp.exists():
            tp = rec.path / tp
        try:
            tm = read_mesh(tp)
            Vu = rec.frame.inverse(Vf) if rec.frame is not None else Vf
            dist = surface_distance(Vu, Ff, tm.vertices, tm.faces, n=samples, seed=seed)
            dist["target"] = str(tp)
            dist["frame"] = "user units" if rec.frame is not None else "as stored"
            res["target"] = dist
            res["chamfer"], res["hausdorff"] = dist["chamfer"], dist["hausdorff"]
        except MeshError as e:
            res["skipped"]["target"] = f"target mesh unreadable: {e}"
    else:
        res["skipped"]["target"] = "not a target-guided run"

    _text_metrics(res, Vf, Ff, prompt, clip_model=clip_model, clip_scorer=clip_scorer, vqa=vqa, device=device,
                  renderer=renderer)

    files: dict = {}
    if pictures:
        out.mkdir(parents=True, exist_ok=True)
        files["turntable"] = str(out / "turntable.png")
        turntable_grid(Vf, Ff, files["turntable"], colors=None)
        if rec.original_vertices is not None:
            files["before_after"] = str(out / "before_after.png")
            before_after((rec.original_vertices, rec.original_faces, rec.original_selection if rec.local else None),
                         (Vf, Ff, sel_f if rec.local else None), files["before_after"])
        if rec.snapshots:
            states = [(f"rmsh{sn.index} ep{sn.epoch}", sn.vertices, sn.faces, sn.selection if rec.local else None)
                      for sn in rec.snapshots]
            states.append(("final", Vf, Ff, sel_f if rec.local else None))
            files["evolution"] = str(out / "evolution.png")
            evolution_strip(states, files["evolution"])
        if rec.log.get("epoch") is not None and len(rec.log["epoch"]):
            files["log_plot"] = str(plot_log(rec.log, out / "loss_faces.png"))
        else:
            res["skipped"]["log_plot"] = "log.csv missing or empty"
    res["files"] = files
    if pictures:
        files.update(write_report(res, out))
    return jsonable(res)


def evaluate_mesh(path: str | os.PathLike[str], *, out_dir: str | os.PathLike[str] | None = None,
                  prompt: str | None = None, clip_model: str | os.PathLike[str] | None = None,
                  clip_scorer: ClipScorer | None = None, vqa: bool = False, pictures: bool = True,
                  target_length: float | None = None, device: str = "cpu", renderer: str = "builtin") -> dict:
    """Evaluate a single mesh file (quality, topology, edges, CLIP if a prompt is given). Same keys as
    :func:`evaluate_run` where they apply; pictures go to ``out_dir`` (default ``<mesh>.eval/``)."""
    m = read_mesh(path)
    p = Path(path)
    out = Path(out_dir) if out_dir is not None else p.with_name(p.stem + ".eval")
    res: dict = {"kind": "mesh", "path": str(p), "name": p.stem, "prompt": prompt, "skipped": {}}
    res.update(_mesh_metrics(m.vertices, m.faces, target_length=target_length))
    res["drift_max"] = res["chamfer"] = res["hausdorff"] = None
    _text_metrics(res, m.vertices, m.faces, prompt, clip_model=clip_model, clip_scorer=clip_scorer, vqa=vqa,
                  device=device, renderer=renderer)
    files: dict = {}
    if pictures:
        out.mkdir(parents=True, exist_ok=True)
        files["turntable"] = str(out / "turntable.png")
        turntable_grid(m.vertices, m.faces, files["turntable"],
                       colors=None if m.selection is None else np.where(m.selection[:, None], (0.95, 0.55, 0.15), (0.78, 0.78, 0.8)))
    res["files"] = files
    if pictures:
        files.update(write_report(res, out))
    return jsonable(res)


def evaluate(path: str | os.PathLike[str], **kw: Any) -> dict:
    """Evaluate a run directory or a mesh file (dispatches to :func:`evaluate_run` / :func:`evaluate_mesh`)."""
    p = Path(path)
    if p.is_dir():
        if not is_run_dir(p):
            raise RunError(f"{p} is a folder but not a run directory (no summary.json, config.json, snapshots/ or final mesh)")
        return evaluate_run(p, **kw)
    if not p.exists():
        raise MeshError(f"{p} does not exist (expected a run directory or a mesh file)")
    kw.pop("samples", None)
    kw.pop("seed", None)
    return evaluate_mesh(p, **kw)


def ablation_labels(configs: list[dict]) -> list[str] | None:
    """If the run configs (``config.json`` dicts) differ only by their ablation, the label of each
    (its ablation name, or ``"full"`` for the paper's method), else None.

    "Only by ablation": with every field that one of the named ablations sets removed (and the
    ``ablation`` record itself), the configs are equal; at least one run names an ablation.

    Example
    -------
    >>> from radmesh.config import RunConfig
    >>> c = RunConfig.preset("local")
    >>> ablation_labels([c.to_dict(), c.with_ablation("no_scale").to_dict()])
    ['full', 'no_scale']
    >>> ablation_labels([c.to_dict(), c.with_overrides(["seed=4"]).with_ablation("no_scale").to_dict()]) is None
    True
    """
    from radmesh.config import ABLATIONS, RunConfig
    from radmesh.errors import ConfigError

    if len(configs) < 2:
        return None
    try:
        cfgs = [RunConfig.from_dict(c) for c in configs]
    except ConfigError:
        return None
    names = [c.ablation for c in cfgs]
    if all(n is None for n in names):
        return None
    touched = {"ablation"} | {k for n in names if n is not None for k in ABLATIONS[n]}

    def rest(c) -> dict:
        flat: dict = {}

        def walk(d: dict, prefix: str) -> None:
            for k, v in d.items():
                if isinstance(v, dict):
                    walk(v, f"{prefix}{k}.")
                elif f"{prefix}{k}" not in touched:
                    flat[f"{prefix}{k}"] = v

        walk(c.to_dict(), "")
        return flat

    first = rest(cfgs[0])
    if any(rest(c) != first for c in cfgs[1:]):
        return None
    return [n if n is not None else "full" for n in names]


def ablation_sheet_for(results: list[dict], out_dir: str | os.PathLike[str]) -> str | None:
    """Write ``ablation_sheet.png`` into ``out_dir`` when ``results`` (from :func:`evaluate`) are
    runs that differ only by ablation (:func:`ablation_labels`): their final meshes side by side
    as turntables with FQ and #F (:func:`radmesh.evaluate.pictures.ablation_sheet`). Returns the
    path, or None when the runs are not such a set."""
    from radmesh.evaluate.pictures import ablation_sheet

    if len(results) < 2 or any(r.get("kind") != "run" for r in results):
        return None
    recs = [load_run_dir(r["path"]) for r in results]
    labels = ablation_labels([rec.config for rec in recs])
    if labels is None:
        return None
    runs = []
    for label, rec, r in zip(labels, recs, results):
        if rec.final is not None:
            V, F = _final_in_run_frame(rec)[0], rec.final.faces
        elif rec.snapshots:
            V, F = rec.snapshots[-1].vertices, rec.snapshots[-1].faces
        else:
            return None
        runs.append((label, V, F, r.get("fq_mean"), len(F)))
    path = Path(out_dir) / "ablation_sheet.png"
    ablation_sheet(runs, path)
    return str(path)


def _fmt(v, nd=4) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}g}" if abs(v) < 1e-3 and v != 0 else f"{v:.{nd}f}"
    return str(v)


def _summary_rows(res: dict) -> list[tuple[str, str]]:
    topo = res.get("topology", {})
    e = res.get("edges", {})
    rows = [("faces", _fmt(res.get("faces"))), ("vertices", _fmt(res.get("vertices"))),
            ("FQ mean / min", f"{_fmt(res.get('fq_mean'))} / {_fmt(res.get('fq_min'))}"),
            ("FQ < 0.5 (fraction)", _fmt(res.get("fq_below_half"))),
            ("manifold / genus", f"{_fmt(res.get('manifold'))} / {_fmt(res.get('genus'))}"),
            ("components / boundary loops", f"{_fmt(topo.get('components'))} / {_fmt(topo.get('boundary_loops'))}"),
            ("valence-6 fraction (interior)", _fmt(topo.get("valence6_fraction"))),
            ("edge length mean / cv", f"{_fmt(e.get('edge_mean'))} / {_fmt(e.get('edge_cv'))}")]
    es = res.get("edges_selected", e)
    if es.get("target_length"):
        rows.append(("edges in [4/5 L, 4/3 L] (selected)", _fmt(es.get("edge_in_band"))))
        rows.append(("edge mean / L (selected)", _fmt(es.get("edge_mean_rel"))))
    if res.get("kind") == "run":
        rows.append(("unselected drift (max)", _fmt(res.get("drift_max"))))
        loc = res.get("locality", {})
        if "growth_max" in loc:
            rows.append(("growth beyond selection bbox (max)", _fmt(loc["growth_max"])))
            rows.append(("selected area ratio", _fmt(loc.get("area_ratio"))))
    rows += [("Chamfer / Hausdorff", f"{_fmt(res.get('chamfer'))} / {_fmt(res.get('hausdorff'))}"),
             ("CLIP score", _fmt(res.get("clip_score"), 2)), ("VQA score", _fmt(res.get("vqa_score"), 3))]
    return rows


def write_report(res: dict, out_dir: str | os.PathLike[str]) -> dict:
    """Write ``report.md``, ``report.html`` and ``metrics.json`` for one evaluation into ``out_dir``.
    Pictures listed in ``res['files']`` are linked relative to ``out_dir``. Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = jsonable(res)
    rows = _summary_rows(res)
    pics = {k: os.path.relpath(v, out) for k, v in res.get("files", {}).items() if v and Path(v).exists()}
    titles = {"turntable": "Turntable", "before_after": "Before / after (selection highlighted)",
              "evolution": "Evolution across snapshots", "log_plot": "Loss and face count"}
    title = f"RADmesh evaluation: {res.get('name', '')}"
    md = [f"# {title}", "", f"- source: `{res.get('path')}`"]
    if res.get("prompt"):
        md.append(f"- prompt: \"{res['prompt']}\"")
    if res.get("guidance"):
        md.append(f"- guidance: {res['guidance']}")
    md += ["", "| metric | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows]
    if res.get("skipped"):
        md += ["", "## Not computed", ""] + [f"- **{k}**: {v}" for k, v in res["skipped"].items()]
    for k, rel in pics.items():
        md += ["", f"## {titles.get(k, k)}", "", f"![{k}]({rel})"]
    md_path = out / "report.md"
    h = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
         "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}td,th{padding:2px 10px;"
         "border-bottom:1px solid #ddd;text-align:left}img{max-width:100%}</style></head><body>",
         f"<h1>{html.escape(title)}</h1><p>source: <code>{html.escape(str(res.get('path')))}</code></p>"]
    if res.get("prompt"):
        h.append(f"<p>prompt: &ldquo;{html.escape(res['prompt'])}&rdquo;</p>")
    h.append("<table>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows) + "</table>")
    if res.get("skipped"):
        h.append("<h2>Not computed</h2><ul>" + "".join(
            f"<li><b>{html.escape(k)}</b>: {html.escape(v)}</li>" for k, v in res["skipped"].items()) + "</ul>")
    for k, rel in pics.items():
        h.append(f"<h2>{html.escape(titles.get(k, k))}</h2><img src='{html.escape(rel)}' alt='{k}'>")
    h.append("</body></html>")
    html_path = out / "report.html"
    json_path = out / "metrics.json"
    for p, text in ((md_path, "\n".join(md) + "\n"), (html_path, "\n".join(h)), (json_path, json.dumps(res, indent=1))):
        atomic_write_text(p, text)
    res.setdefault("files", {}).update(report_md=str(md_path), report_html=str(html_path), metrics_json=str(json_path))
    return {"report_md": str(md_path), "report_html": str(html_path), "metrics_json": str(json_path)}


__all__ = ["evaluate", "evaluate_mesh", "evaluate_run", "jsonable", "write_report"]
