"""Batch table over many evaluations, in the layout of the paper's Table 1 (CLIP, VQA, FQ, #F)."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from radmesh.atomic import atomic_write_text

if TYPE_CHECKING:
    import os

COLUMNS = ("name", "CLIP", "VQA", "FQ", "#F")


def _mean(vals) -> float | None:
    v = [x for x in vals if x is not None]
    return float(np.mean(v)) if v else None


def table_rows(results: list[dict]) -> list[dict]:
    """One row per evaluation plus a final ``mean`` row (means over the rows that have the metric).
    Missing metrics are None (written as ``n/a``)."""
    rows = [{"name": r.get("name") or Path(r.get("path", "?")).name, "CLIP": r.get("clip_score"),
             "VQA": r.get("vqa_score"), "FQ": r.get("fq_mean"), "#F": r.get("faces")} for r in results]
    if rows:
        rows.append({"name": "mean", **{k: _mean(r[k] for r in rows) for k in COLUMNS[1:]}})
    return rows


def _cell(k: str, v) -> str:
    if v is None:
        return "n/a"
    if k == "#F":
        return f"{float(v):.0f}"
    if k == "FQ":
        return f"{float(v):.3f}"
    return f"{float(v):.2f}" if k == "CLIP" else (f"{float(v):.3f}" if isinstance(v, float) else str(v))


def batch_table(results: list[dict], out_dir: str | os.PathLike[str]) -> dict:
    """Write ``eval_table.csv`` and ``eval_table.md`` into ``out_dir`` and return
    ``{"csv": path, "md": path, "rows": rows, "markdown": text}``. CSV cells are raw numbers (empty
    when missing); the Markdown table shows CLIP ×100 scores with 2 decimals, VQA and FQ with 3,
    #F as an integer, and notes the metrics no row could compute.

    Example: ``batch_table([evaluate(d) for d in dirs], "results/")["markdown"]``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(results)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow(["" if r[k] is None else r[k] for k in COLUMNS])
    md = ["| " + " | ".join(("run", "CLIP ↑", "VQA ↑", "FQ ↑", "#F")) + " |", "|---|---:|---:|---:|---:|"]
    for r in rows:
        name = f"**{r['name']}**" if r is rows[-1] else r["name"]
        md.append("| " + " | ".join([name] + [_cell(k, r[k]) for k in COLUMNS[1:]]) + " |")
    notes = []
    for key, metric in (("clip", "CLIP"), ("vqa", "VQA")):
        reasons = {r.get("skipped", {}).get(key) for r in results if r.get("skipped", {}).get(key)}
        if reasons:
            notes.append(f"- {metric} n/a: " + "; ".join(sorted(reasons)))
    text = "\n".join(md) + ("\n\n" + "\n".join(notes) if notes else "") + "\n"
    paths = {}
    for name, content in (("eval_table.csv", buf.getvalue()), ("eval_table.md", text)):
        p = out / name
        atomic_write_text(p, content)
        paths[name] = str(p)
    return {"csv": paths["eval_table.csv"], "md": paths["eval_table.md"], "rows": rows, "markdown": text}
