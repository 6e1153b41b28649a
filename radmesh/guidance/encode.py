"""Prompt embeddings for many prompts with one load of a text guidance's text encoder."""

from __future__ import annotations

from typing import Any

import torch

from radmesh.errors import ConfigError, GuidanceUnavailable
from radmesh.guidance import hub

_NO_SAFETY = dict(safety_checker=None, feature_extractor=None, requires_safety_checker=False)


def encode_prompts(kind: str, model: str, texts: list[str], *, device: Any = "auto", dtype: Any = "auto",
                   cache_dir: Any = None) -> list[torch.Tensor]:
    """The embeddings of ``texts`` that guidance ``kind`` conditions on, each stored in the
    embedding cache.

    The texts already in the cache are read from it. For the others the text encoder of
    ``model`` (T5-XXL for ``"csd"``, CLIP's text tower for ``"sds"``) is loaded once, without the
    UNet or the VAE, encodes them all with the same function, device and dtype as building the
    guidance would (so a guidance built afterwards finds bit-identical embeddings in the cache),
    and is freed. A sweep of many prompts thus loads T5 once instead of once per prompt.

    Parameters
    ----------
    kind : ``"csd"`` or ``"sds"``.
    model : the stage-I model (csd) or the Stable Diffusion model (sds), a Hub id or a local path.
    texts : prompts and negative prompts, in any order; repeats are encoded once.
    device, dtype : as the guidance option of the same name (``"auto"``: CUDA when there is one;
        fp16 on CUDA, fp32 on the CPU).
    cache_dir : the embedding cache (default ``$HF_HOME/radmesh/prompt-embeds``).

    Returns
    -------
    list of torch.Tensor
        One per text, in the order given: float32 on the CPU, shape (1, L, C) or (L, C) as the
        guidance stores it ((77, 4096) for IF's T5, (1, 77, 1024) for SD 2.x).

    Raises
    ------
    GuidanceUnavailable : the text extra is missing, the model is not available, or memory ran out.
    ConfigError : ``kind`` is not a text guidance.

    Example
    -------
    >>> embeds = encode_prompts("csd", "DeepFloyd/IF-I-XL-v1.0", ["a cow", ""])   # doctest: +SKIP
    >>> [tuple(e.shape) for e in embeds]                                          # doctest: +SKIP
    [(1, 77, 4096), (1, 77, 4096)]
    """
    from radmesh.guidance.base import resolve_device, resolve_dtype

    if kind not in ("csd", "sds"):
        raise ConfigError(f"encode_prompts: guidance {kind!r} has no text encoder (expected 'csd' or 'sds')")
    cache = hub.EmbeddingCache(cache_dir)
    texts = [str(t) for t in texts]
    if cache.has_all(model, texts):
        return [cache.get(model, t) for t in texts]
    hub.require_text_extra()
    dev = resolve_device(device)
    kw = hub.pretrained_kwargs(resolve_dtype(dtype, dev))
    if kind == "csd":
        from radmesh.guidance.csd import encode_if_prompts

        (IFPipeline,) = hub.import_pipelines("IFPipeline")
        pipe = hub.load_pretrained(IFPipeline, model, "csd", unet=None, watermarker=None, **_NO_SAFETY, **kw)
        run = encode_if_prompts
    else:
        from radmesh.guidance.sds import encode_sd_prompts

        (StableDiffusionPipeline,) = hub.import_pipelines("StableDiffusionPipeline")
        pipe = hub.load_pretrained(StableDiffusionPipeline, model, "sds", unet=None, vae=None, **_NO_SAFETY, **kw)
        run = encode_sd_prompts

    def encode(missing: list[str]) -> list[torch.Tensor]:
        te = getattr(pipe, "text_encoder", None)
        if te is None:
            raise GuidanceUnavailable(f"{model} has no text encoder to encode the prompts with")
        try:
            return hub.encode_with(te, dev, lambda d: run(pipe, missing, d))
        except torch.OutOfMemoryError as e:
            raise GuidanceUnavailable(hub.oom_message(kind, str(e))) from e

    try:
        return cache.get_or_compute(model, texts, encode)
    finally:
        hub.free_module(pipe, "text_encoder")
