"""The model catalogue and ``radmesh models [list|download NAME]``.

Names: ``csd`` (DeepFloyd IF-I-XL + IF-II-L, the paper's setting), ``csd-m`` (the smaller IF-I-M +
IF-II-M), ``sds`` (Stable Diffusion 2.1 base); any Hub repo id is also accepted by ``download``.
The DeepFloyd models are *gated*: accept the licence on each model page and log in first.

Example
-------
>>> for m in list_models(): print(m["name"], m["repos"])      # doctest: +SKIP
>>> download_model("csd")                                     # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from radmesh.errors import GuidanceUnavailable
from radmesh.guidance import hub

# (name, repos, gated, approximate download, what it is)
CATALOGUE: dict[str, dict] = {
    "csd": {"repos": ["DeepFloyd/IF-I-XL-v1.0", "DeepFloyd/IF-II-L-v1.0"], "gated": True, "size": "~23 GB (fp16)",
            "about": "cascaded score distillation (the paper): IF stage I 4.3B + stage II 1.2B + T5-XXL"},
    "csd-m": {"repos": ["DeepFloyd/IF-I-M-v1.0", "DeepFloyd/IF-II-M-v1.0"], "gated": True, "size": "~12 GB (fp16)",
              "about": "smaller IF (400M + 450M) for <16 GB GPUs; set stage1_model/stage2_model"},
    "sds": {"repos": ["stabilityai/stable-diffusion-2-1-base"], "gated": False, "size": "~2.6 GB (fp16)",
            "about": "Stable Diffusion SDS, for users without DeepFloyd access"},
}

# fp16 weights and configs only; stage-II repos never need their T5 copy.
_PATTERNS_IF_I = ["model_index.json", "scheduler/*", "tokenizer/*", "unet/config.json", "unet/*fp16*",
                  "text_encoder/config.json", "text_encoder/*fp16*"]
_PATTERNS_IF_II = ["model_index.json", "scheduler/*", "image_noising_scheduler/*", "unet/config.json", "unet/*fp16*"]
_PATTERNS_SD = ["model_index.json", "scheduler/*", "tokenizer/*", "unet/config.json", "unet/*fp16*",
                "vae/config.json", "vae/*fp16*", "text_encoder/config.json", "text_encoder/*fp16*"]


def _patterns(repo: str) -> list[str] | None:
    if "IF-II" in repo or "IF-III" in repo:
        return _PATTERNS_IF_II
    if "IF-I" in repo:
        return _PATTERNS_IF_I
    if "stable-diffusion" in repo:
        return _PATTERNS_SD
    return None


def _has_weights(folder: Path, sub: str) -> bool:
    d = folder / sub
    return d.is_dir() and any(p.suffix in (".safetensors", ".bin") for p in d.iterdir())


def is_cached(repo: str) -> bool:
    """True if ``repo`` (or a local folder) has ``model_index.json`` and UNet weights, offline check."""
    snap = hub.cached_snapshot(repo)
    return snap is not None and (snap / "model_index.json").is_file() and _has_weights(snap, "unet")


def list_models() -> list[dict]:
    """One dict per catalogue entry: ``name, repos, gated, size, about, cached`` (cache checked offline)."""
    return [dict(name=n, **{k: v for k, v in e.items()}, cached=all(is_cached(r) for r in e["repos"]))
            for n, e in CATALOGUE.items()]


def download_model(name: str) -> list[Path]:
    """Download a catalogue entry (or one repo id) into the Hugging Face cache; returns the folders.

    Raises ``GuidanceUnavailable`` with what to do for gated repos (accept the licence, log in),
    offline mode, or a missing huggingface_hub.
    """
    try:
        from huggingface_hub import snapshot_download
    except ImportError:
        raise GuidanceUnavailable(f"downloading needs huggingface_hub; {hub.TEXT_EXTRA_HINT}") from None
    repos = CATALOGUE[name]["repos"] if name in CATALOGUE else [name]
    kind = name if name in CATALOGUE else ("csd" if name.startswith("DeepFloyd/") else "sds")
    if hub.is_offline():
        raise GuidanceUnavailable("HF_HUB_OFFLINE is set, so nothing can be downloaded: unset it "
                                  f"(e.g. `env -u HF_HUB_OFFLINE radmesh models download {name}`) on a machine with network")
    out = []
    for repo in repos:
        try:
            out.append(Path(snapshot_download(repo, cache_dir=str(hub.hub_cache_dir()),
                                              allow_patterns=_patterns(repo))))
        except Exception as e:  # noqa: BLE001 - every failure gets an actionable message
            raise hub.translate_error(e, repo, kind) from e
    return out


def _print_list(out) -> None:
    print(f"Hugging Face cache: {hub.hub_cache_dir()}", file=out)
    print(f"{'name':7} {'cached':6} {'gated':5} {'size':15} repos", file=out)
    for m in list_models():
        print(f"{m['name']:7} {'yes' if m['cached'] else 'no':6} {'yes' if m['gated'] else 'no':5} "
              f"{m['size']:15} {', '.join(m['repos'])}", file=out)
        print(f"        {m['about']}", file=out)
    print("DeepFloyd IF is gated: accept the licence at https://huggingface.co/DeepFloyd/IF-I-XL-v1.0 and "
          "https://huggingface.co/DeepFloyd/IF-II-L-v1.0 (each separately), then `hf auth login` or set HF_TOKEN. "
          "Download with `radmesh models download csd`.", file=out)


def models_main(argv: list[str]) -> int:
    """``radmesh models [list|download NAME]``; returns the exit status (0 ok, 1 failure, 2 usage)."""
    p = argparse.ArgumentParser(prog="radmesh models", description="List or download the guidance models.")
    sub = p.add_subparsers(dest="cmd")
    sub.add_parser("list", help="show the models and whether they are in the local cache")
    d = sub.add_parser("download", help="download a model set (csd, csd-m, sds) or a Hub repo id")
    d.add_argument("name", help="csd, csd-m, sds, or a repo id such as DeepFloyd/IF-I-L-v1.0")
    try:
        args = p.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0) if e.code in (0, None) else 2
    if args.cmd in (None, "list"):
        _print_list(sys.stdout)
        return 0
    if args.name in CATALOGUE and CATALOGUE[args.name]["gated"]:
        print(f"{args.name}: {', '.join(CATALOGUE[args.name]['repos'])} are gated; if this fails with 401/403, "
              "accept each licence on its model page and run `hf auth login` (or set HF_TOKEN).", file=sys.stderr)
    try:
        paths = download_model(args.name)
    except GuidanceUnavailable as e:
        print(f"radmesh models download: {e}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0
