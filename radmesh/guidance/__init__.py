"""Guidance backends: the supervision signal of a run, behind one interface.

- ``"csd"``: cascaded score distillation with DeepFloyd IF stages I + II (the paper).
- ``"sds"``: score distillation with Stable Diffusion 1.x/2.x.
- ``"target"``: L1 image + silhouette loss against a rendered reference mesh (offline, no weights).

``make_guidance(kind, **options)`` builds one (text guidances load their models, raising
``GuidanceUnavailable`` with what to do when they cannot); every guidance has
``loss(images, *, epoch, cameras, lights=None, alpha=None)``, ``last_terms``, ``attach(normalization)``,
``rng_state()`` / ``set_rng_state(state)``. ``available_guidance()`` reports what can run here.

Options (the run config passes all of them to every kind; those a kind does not use are ignored,
unknown names are an error):

=================  ==========================================  ==================================
name               default                                     used by
=================  ==========================================  ==================================
prompt             ""                                          csd, sds
negative_prompt    ""                                          csd, sds
guidance_scale     100                                         csd, sds (ε_c + s(ε_c − ε_u))
stage1_weight      1.0                                         csd (w_I), sds (loss weight)
stage2_schedule    "0.0>0.25:1000; 0.25>0.4:700"               csd (w_II ramp; "0" = no stage II)
t_range            (0.02, 0.98)                                csd, sds
stage1_model       "DeepFloyd/IF-I-XL-v1.0"                    csd
stage2_model       "DeepFloyd/IF-II-L-v1.0"                    csd
sd_model           "stabilityai/stable-diffusion-2-1-base"     sds
cpu_offload        False (True/"model" or "sequential")        csd, sds (CUDA only)
torch_compile      False (or a (stage1, stage2) pair)          csd, sds (not with cpu_offload)
grad_clip          None                                        csd, sds (clamp of g)
dtype              "auto" (fp16 on CUDA, fp32 on CPU; bf16)    csd, sds
device             "auto"                                      all
seed               0                                           all (the guidance's generator)
cache_dir          $HF_HOME/radmesh/prompt-embeds or           csd, sds (prompt-embedding cache)
                   ~/.cache/radmesh/prompt-embeds
resize_to          224 (antialiased bicubic; None = off)       csd, sds
stage1_size        64                                          csd
stage2_size        256                                         csd
sd_resolution      512                                         sds (VAE input side)
pipelines          None: (IFPipeline, IFSuperResolution|None)  csd (inject built models)
pipeline           None: a StableDiffusionPipeline             sds (inject a built model)
text_embeddings    None: (cond (1,L,D), uncond (1,L,D))        csd, sds (skip prompt encoding)
target             None: path, Mesh or (V, F)                  target
silhouette_weight  1.0                                         target
background         1.0                                         target (must match the run)
backend            None (render_views' default)                target
=================  ==========================================  ==================================

Example
-------
>>> g = make_guidance("target", target=(V, F), device="cpu")   # doctest: +SKIP
>>> available_guidance()                                       # doctest: +SKIP
{'csd': 'DeepFloyd/IF-I-XL-v1.0 is not in the local cache ...', 'sds': '...', 'target': 'ok'}
"""

from __future__ import annotations

from typing import Any

from radmesh.errors import ConfigError
from radmesh.guidance.base import Guidance

KINDS = ("csd", "sds", "target")

_TEXT = {"prompt", "negative_prompt", "guidance_scale", "t_range", "cpu_offload", "torch_compile", "grad_clip",
         "dtype", "device", "seed", "cache_dir", "resize_to", "text_embeddings", "stage1_weight"}
_USES = {
    "csd": _TEXT | {"stage2_schedule", "stage1_model", "stage2_model", "stage1_size", "stage2_size", "pipelines"},
    "sds": _TEXT | {"sd_model", "sd_resolution", "pipeline"},
    "target": {"target", "silhouette_weight", "device", "seed", "background", "backend"},
}
OPTION_NAMES = frozenset().union(*_USES.values())


def make_guidance(kind: str, **options: Any) -> Guidance:
    """Build the guidance ``kind`` ("csd", "sds" or "target") from keyword options (see module doc).

    Raises
    ------
    ConfigError : unknown kind or option, or an invalid value (the option is named).
    GuidanceUnavailable : the models cannot be loaded (message says what to install/accept/download).

    Example
    -------
    >>> g = make_guidance("csd", prompt="a 3d render of a cow with wings")   # doctest: +SKIP
    """
    if kind not in KINDS:
        raise ConfigError(f"unknown guidance kind {kind!r}; choose one of {', '.join(KINDS)}")
    unknown = sorted(set(options) - OPTION_NAMES)
    if unknown:
        raise ConfigError(f"unknown guidance option(s) {', '.join(map(repr, unknown))}; valid options are "
                          f"{', '.join(sorted(OPTION_NAMES))}")
    opts = {k: v for k, v in options.items() if k in _USES[kind]}
    if kind == "target":
        from radmesh.guidance.target import TargetGuidance

        target = opts.pop("target", None)
        return TargetGuidance(target, **opts)
    if opts.get("dtype") in ("float16", "bfloat16", "float32"):
        opts["dtype"] = {"float16": "fp16", "bfloat16": "bf16", "float32": "fp32"}[opts["dtype"]]
    if opts.get("t_range") is not None:
        opts["t_range"] = tuple(opts["t_range"])
    if kind == "csd":
        from radmesh.guidance.csd import build_csd

        return build_csd(**opts)
    from radmesh.guidance.sds import build_sds

    return build_sds(**opts)


def available_guidance(*, stage1_model: str = "DeepFloyd/IF-I-XL-v1.0",
                       stage2_model: str | None = "DeepFloyd/IF-II-L-v1.0",
                       sd_model: str = "stabilityai/stable-diffusion-2-1-base") -> dict[str, str]:
    """Every kind → ``"ok"`` or why it cannot run here. Checks imports and the local HF cache only
    (never the network). ``stage2_model=None``: CSD without stage II (``stage2_schedule = "0"``),
    which needs stage I only.

    Example
    -------
    >>> available_guidance()["target"]     # doctest: +SKIP
    'ok'
    """
    from radmesh.guidance import hub
    from radmesh.guidance.models import is_cached

    out: dict[str, str] = {}
    text_problem = None
    try:
        hub.require_text_extra()
    except Exception as e:  # noqa: BLE001
        text_problem = str(e)
    for kind, repos in (("csd", [r for r in (stage1_model, stage2_model) if r]), ("sds", [sd_model])):
        if text_problem:
            out[kind] = text_problem
            continue
        missing = [r for r in repos if not is_cached(r)]
        if missing:
            gated = any(r.startswith(hub.GATED_PREFIXES) for r in missing)
            out[kind] = (f"{', '.join(missing)} not in the local Hugging Face cache at {hub.hub_cache_dir()}; "
                         f"run `radmesh models download {kind}`"
                         + (" after accepting the licence on each model page and `hf auth login`" if gated else ""))
        else:
            out[kind] = "ok"
    try:
        import radmesh.render  # noqa: F401

        out["target"] = "ok"
    except Exception as e:  # noqa: BLE001
        out["target"] = f"the renderer (radmesh.render) cannot be imported: {type(e).__name__}: {e}"
    return out


def encode_prompts(kind: str, model: str, texts: list[str], **options: Any) -> Any:
    """Prompt embeddings of many texts with one text-encoder load; see
    :func:`radmesh.guidance.encode.encode_prompts`."""
    from radmesh.guidance.encode import encode_prompts as encode

    return encode(kind, model, texts, **options)


__all__ = ["Guidance", "KINDS", "OPTION_NAMES", "available_guidance", "encode_prompts", "make_guidance"]
