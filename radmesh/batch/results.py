"""The results of a sweep: ``OUT/results.csv`` and ``OUT/results.md`` (one row per run and a mean
row per variant, in the layout of the paper's Table 1: CLIP, VQA, FQ, #F, then locality drift,
time and status) and ``OUT/gallery.html`` (each run's turntable thumbnail).

The numbers are those of ``radmesh eval`` on each run folder (``radmesh.evaluate.evaluate``): the
workers compute them when a run finishes and the manifest keeps them; a finished run the manifest
has no numbers for is evaluated here.

Example
-------
>>> files = write_results("sweeps/t1", read_manifest("sweeps/t1"))   # doctest: +SKIP
>>> open(files["md"]).read()                                          # doctest: +SKIP
"""

from __future__ import annotations

import csv
import html
import io
import os
from pathlib import Path
from typing import Any

from radmesh.batch.worker import evaluate_metrics, run_finished

#: Columns of ``results.csv`` (raw numbers; empty when a metric is missing).
COLUMNS = ("run", "variant", "mesh", "prompt", "seed", "CLIP", "VQA", "FQ", "#F", "drift", "time", "status")


def _value(v: Any) -> str:
    return "" if v is None else str(v)


def result_rows(out: str | Path, manifest: dict, *, vqa: bool = False, device: str = "cpu") -> list[dict]:
    """The table's rows: one per run (in the manifest's job order), then one ``mean`` row per
    variant (``mean`` alone when no run has a variant). A finished run without numbers is
    evaluated now and its numbers stored in ``manifest``. Failed and unfinished runs have None
    metrics and are left out of the means."""
    from radmesh.evaluate.batch import table_rows

    out = Path(out)
    rows = []
    for jid, rec in manifest["runs"].items():
        job = rec.get("job", {})
        status = rec.get("status", "queued")
        if run_finished(out / jid) is not None:
            status = rec["status"] = "done"
            if not rec.get("metrics"):
                rec["metrics"] = evaluate_metrics(out / jid, vqa=vqa, device=device)
        elif status == "done":  # the manifest says done but the folder is not (yet) there
            status = "missing"
        m = (rec.get("metrics") or {}) if status == "done" else {}
        base = table_rows([{"name": jid, "clip_score": m.get("clip_score"), "vqa_score": m.get("vqa_score"),
                            "fq_mean": m.get("fq_mean"), "faces": m.get("faces")}])[0]
        rows.append({"run": jid, "variant": job.get("variant"), "mesh": Path(job.get("mesh", "")).name,
                     "prompt": job.get("prompt"), "seed": job.get("seed"), "CLIP": base["CLIP"], "VQA": base["VQA"],
                     "FQ": base["FQ"], "#F": base["#F"], "drift": m.get("drift_max"), "time": m.get("seconds"),
                     "status": status, "error": rec.get("error"), "skipped": m.get("skipped") or {}})
    variants: list[Any] = []
    for r in rows:
        if r["variant"] not in variants:
            variants.append(r["variant"])
    for v in variants:
        group = [r for r in rows if r["variant"] == v and r["status"] == "done"]
        mean = table_rows([{"name": r["run"], "clip_score": r["CLIP"], "vqa_score": r["VQA"], "fq_mean": r["FQ"],
                            "faces": r["#F"]} for r in group])
        mean = mean[-1] if mean else {"CLIP": None, "VQA": None, "FQ": None, "#F": None}
        drift = [r["drift"] for r in group if r["drift"] is not None]
        times = [r["time"] for r in group if r["time"] is not None]
        rows.append({"run": "mean" if v is None else f"mean {v}", "variant": v, "mesh": None, "prompt": None,
                     "seed": None, "CLIP": mean["CLIP"], "VQA": mean["VQA"], "FQ": mean["FQ"], "#F": mean["#F"],
                     "drift": sum(drift) / len(drift) if drift else None,
                     "time": sum(times) / len(times) if times else None,
                     "status": f"{len(group)} done", "error": None, "skipped": {}})
    return rows


def _write(path: Path, text: str) -> None:
    from radmesh.atomic import atomic_write_text

    atomic_write_text(path, text)


def write_results(out: str | Path, manifest: dict, *, vqa: bool = False, device: str = "cpu") -> dict[str, str]:
    """Write ``results.csv``, ``results.md`` and ``gallery.html`` into the sweep folder ``out``;
    return their paths (keys ``csv``, ``md``, ``gallery``)."""
    from radmesh.evaluate.batch import _cell

    out = Path(out)
    rows = result_rows(out, manifest, vqa=vqa, device=device)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_value(r[k]) for k in COLUMNS])
    md = ["| run | variant | CLIP ↑ | VQA ↑ | FQ ↑ | #F | drift | time (s) | status |",
          "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        name = f"**{r['run']}**" if r["run"].startswith("mean") else r["run"]
        drift = "n/a" if r["drift"] is None else f"{float(r['drift']):.3g}"
        secs = "n/a" if r["time"] is None else f"{float(r['time']):.1f}"
        md.append("| " + " | ".join([name, r["variant"] or "", *(_cell(k, r[k]) for k in ("CLIP", "VQA", "FQ", "#F")),
                                     drift, secs, r["status"]]) + " |")
    notes = [f"- {r['run']}: {r['error']}" for r in rows if r["error"]]
    reasons: dict[str, set] = {}
    for r in rows:
        for key, metric in (("clip", "CLIP"), ("vqa", "VQA")):
            if r["skipped"].get(key):
                reasons.setdefault(metric, set()).add(r["skipped"][key])
    skipped = [f"- {m} n/a: " + "; ".join(sorted(v)) for m, v in reasons.items()]
    text = "# Sweep results\n\n" + "\n".join(md) + "\n"
    if notes:
        text += "\n## Failed\n\n" + "\n".join(notes) + "\n"
    if skipped:
        text += "\n## Not computed\n\n" + "\n".join(skipped) + "\n"
    paths = {"csv": out / "results.csv", "md": out / "results.md", "gallery": out / "gallery.html"}
    _write(paths["csv"], buf.getvalue())
    _write(paths["md"], text)
    _write(paths["gallery"], gallery_html(out, rows))
    return {k: str(v) for k, v in paths.items()}


def gallery_html(out: Path, rows: list[dict]) -> str:
    """An HTML page of the runs' ``renders/turntable.png`` with their id, prompt and numbers."""
    from radmesh.evaluate.batch import _cell

    cards = []
    for r in rows:
        if r["run"].startswith("mean"):
            continue
        thumb = out / r["run"] / "renders" / "turntable.png"
        img = (f"<img src='{html.escape(os.path.relpath(thumb, out))}' alt='{html.escape(r['run'])}'>"
               if thumb.exists() else "<div class='none'>no picture</div>")
        facts = [f"variant {r['variant']}" if r["variant"] else "", f"seed {r['seed']}" if r["seed"] is not None else "",
                 f"FQ {_cell('FQ', r['FQ'])}", f"#F {_cell('#F', r['#F'])}", f"CLIP {_cell('CLIP', r['CLIP'])}",
                 r["status"]]
        cap = " · ".join(html.escape(f) for f in facts if f)
        prompt = f"<div class='p'>{html.escape(r['prompt'])}</div>" if r["prompt"] else ""
        err = f"<div class='e'>{html.escape(r['error'])}</div>" if r["error"] else ""
        link = html.escape(r["run"])
        cards.append(f"<figure>{img}<figcaption><a href='{link}/'>{link}</a>{prompt}<div>{cap}</div>{err}"
                     "</figcaption></figure>")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>RADmesh sweep</title><style>"
            "body{font-family:sans-serif;margin:1em}figure{display:inline-block;width:520px;margin:8px;"
            "vertical-align:top}img{width:100%;border:1px solid #ddd}.p{font-style:italic}.e{color:#b00}"
            ".none{height:65px;background:#eee;text-align:center;line-height:65px}</style></head><body>"
            f"<h1>RADmesh sweep: {html.escape(str(out))}</h1>" + "".join(cards) + "</body></html>\n")
