"""``radmesh eval DIR_OR_MESH [more paths...] [--json] [--out DIR] [--clip-model PATH_OR_ID] [--prompt TEXT]``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from radmesh.errors import RadmeshError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="radmesh eval", description=(
        "Evaluate RADmesh run folders or mesh files: FQ, faces, topology, locality, target distance, "
        "CLIP/VQA scores (when weights are available locally), pictures and a report. With several "
        "paths, also writes a batch table (CSV + Markdown) in the layout of the paper's Table 1."))
    p.add_argument("paths", nargs="+", metavar="DIR_OR_MESH", help="run directories or mesh files")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a text summary")
    p.add_argument("--out", metavar="DIR", help="output folder (default: <run>/eval, or ./ for the batch table)")
    p.add_argument("--clip-model", metavar="PATH_OR_ID", default=None,
                   help="CLIP checkpoint folder or hub id in your HF cache (default openai/clip-vit-base-patch32)")
    p.add_argument("--prompt", metavar="TEXT", default=None, help="text for CLIP/VQA (default: the run's prompt)")
    p.add_argument("--vqa", action="store_true", help="also try the VQA score (CLIP-FlanT5-XXL via t2v_metrics)")
    p.add_argument("--no-pictures", action="store_true", help="metrics only: no PNGs or report files")
    p.add_argument("--samples", type=int, default=20000, help="surface samples per mesh for Chamfer/Hausdorff")
    p.add_argument("--device", default="cpu", help="torch device for CLIP/VQA (e.g. cuda)")
    p.add_argument("--renderer", choices=("builtin", "radmesh"), default="builtin",
                   help="renderer of the 32 CLIP views: builtin (deterministic) or radmesh (the run's renderer)")
    return p


def _text(res: dict) -> str:
    from radmesh.evaluate.report import _summary_rows

    lines = [f"{res.get('name')}: {res.get('path')}"] + [f"  {k:38s} {v}" for k, v in _summary_rows(res)]
    for k, v in res.get("skipped", {}).items():
        lines.append(f"  [not computed] {k}: {v}")
    if res.get("files", {}).get("report_md"):
        lines.append(f"  report: {res['files']['report_md']}")
    return "\n".join(lines)


def eval_main(argv: list[str]) -> int:
    """Entry point of ``radmesh eval``. Returns the exit status (0 ok, 2 bad input/unreadable run)."""
    args = _parser().parse_args(argv)
    from radmesh.evaluate.batch import batch_table
    from radmesh.evaluate.report import ablation_sheet_for, evaluate, jsonable

    if args.samples <= 0:
        print("radmesh eval: --samples must be a positive integer", file=sys.stderr)
        return 2
    many = len(args.paths) > 1
    results = []
    failed = 0
    for i, path in enumerate(args.paths):
        out = None
        if args.out:
            out = Path(args.out) / (f"{i:02d}-{Path(path).stem}" if many else "")
        try:
            res = evaluate(path, out_dir=out, prompt=args.prompt, clip_model=args.clip_model, vqa=args.vqa,
                           pictures=not args.no_pictures, samples=args.samples, device=args.device,
                           renderer=args.renderer)
        except RadmeshError as e:  # reported; the other paths are still evaluated
            print(f"radmesh eval: {path}: {e}", file=sys.stderr)
            failed += 1
            continue
        for d in res.get("damaged", []):
            print(f"radmesh eval: warning: {d['file']} is damaged ({d['reason']}); evaluated without it",
                  file=sys.stderr)
        results.append(res)
        if not args.json:
            print(_text(res))
    if not results:
        return 2
    if not many:
        if args.json:
            print(json.dumps(jsonable(results[0])))
        return 0
    table = batch_table(results, Path(args.out) if args.out else Path("."))
    # runs that differ only by ablation also get the paper's side-by-side ablation figure
    sheet = None if args.no_pictures else ablation_sheet_for(results, Path(args.out) if args.out else Path("."))
    mean = table["rows"][-1]
    if args.json:
        fq_min = [r["fq_min"] for r in results if r.get("fq_min") is not None]
        print(json.dumps(jsonable({
            "fq_mean": mean["FQ"], "fq_min": min(fq_min) if fq_min else None, "faces": mean["#F"],
            "vertices": sum(r["vertices"] for r in results) / len(results), "clip_score": mean["CLIP"],
            "vqa_score": mean["VQA"], "table_csv": table["csv"], "table_md": table["md"],
            "rows": table["rows"][:-1], "ablation_sheet": sheet, "runs": results})))
    else:
        print()
        print(table["markdown"])
        print(f"table: {table['csv']}  {table['md']}")
        if sheet:
            print(f"ablation sheet: {sheet}")
    return 2 if failed else 0


def main() -> None:  # pragma: no cover - convenience for `python -m radmesh.evaluate.cli`
    raise SystemExit(eval_main(sys.argv[1:]))


if __name__ == "__main__":  # pragma: no cover
    main()
