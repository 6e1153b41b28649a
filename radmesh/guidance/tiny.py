"""Tiny, randomly initialised stand-ins for the guidance models (nothing is downloaded).

They have the real architectures' *shapes* (DeepFloyd IF stage I: 3→6 channels with learned
variance, stage II: 6→6 with a timestep class embedding for the noise level; Stable Diffusion: a
4-channel latent UNet and a KL VAE) but only a few hundred thousand parameters, with attention only
at the lowest resolution, so a CSD step runs in well under a second on a CPU. Tests, CI and
``bench/guidance_cuda_bench.py --tiny`` use them; they produce meaningless gradients for real
prompts.

Example
-------
>>> s1, s2 = make_tiny_if(seed=0)
>>> g = make_guidance("csd", prompt="a cow", pipelines=(s1, s2))   # doctest: +SKIP
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from diffusers import (IFPipeline, IFSuperResolutionPipeline, StableDiffusionPipeline,
                           UNet2DConditionModel)
    from transformers import T5EncoderModel, T5TokenizerFast

_PROMPTS = [
    "a 3d render of a cute chibi cow with two pegasus wings",
    "a 3d render of a big lotus flower",
    "a photo of a bumpy sphere, a mesh, a statue, low quality, blurry",
    "an armadillo with a crown, a dragon, a chair, wooden, golden, red, blue",
]


def make_tiny_tokenizer(vocab_size: int = 120) -> T5TokenizerFast:
    """A T5-style fast tokenizer trained offline on a few prompts.

    Returns a ``transformers.T5TokenizerFast`` with ``<pad>`` = 0, ``</s>`` = 1, ``<unk>`` = 2 and
    ``model_max_length`` 77, so ``IFPipeline.encode_prompt`` gives ``(1,77,D)`` embeddings.
    """
    from tokenizers import SentencePieceUnigramTokenizer
    from transformers import T5TokenizerFast

    sp = SentencePieceUnigramTokenizer()
    sp.train_from_iterator(_PROMPTS * 4, vocab_size=vocab_size, special_tokens=["<pad>", "</s>", "<unk>"],
                           unk_token="<unk>", show_progress=False)
    from tokenizers.processors import TemplateProcessing

    sp.post_processor = TemplateProcessing(single="$A </s>", pair="$A </s> $B </s>",
                                           special_tokens=[("</s>", sp.token_to_id("</s>"))])
    tok = T5TokenizerFast(tokenizer_object=sp._tokenizer, pad_token="<pad>", eos_token="</s>", unk_token="<unk>",
                          extra_ids=0, model_max_length=77)
    return tok


def make_tiny_t5(d_model: int = 32, vocab_size: int = 120, seed: int = 0) -> T5EncoderModel:
    """A 2-layer ``T5EncoderModel`` with hidden size ``d_model``, random weights."""
    from transformers import T5Config, T5EncoderModel

    torch.manual_seed(seed)
    cfg = T5Config(vocab_size=vocab_size, d_model=d_model, d_kv=8, d_ff=64, num_layers=2, num_heads=4,
                   relative_attention_num_buckets=8, dropout_rate=0.0, pad_token_id=0, eos_token_id=1,
                   decoder_start_token_id=0)
    return T5EncoderModel(cfg).eval()


def _if_scheduler(sample_max_value: float):
    from diffusers import DDPMScheduler

    return DDPMScheduler(num_train_timesteps=1000, beta_schedule="squaredcos_cap_v2",
                         variance_type="learned_range", prediction_type="epsilon", thresholding=True,
                         dynamic_thresholding_ratio=0.95, sample_max_value=sample_max_value)


def tiny_if_unet(stage: int, *, text_dim: int = 32, width: int = 8, seed: int = 0) -> UNet2DConditionModel:
    """A tiny IF-shaped ``UNet2DConditionModel``.

    ``stage=1``: 3→6 channels at 64² (ε and learned variance). ``stage=2``: 6→6 channels at 256²
    (noisy image concatenated with the noised low-res condition), ``class_embed_type="timestep"``
    for the condition's noise level. Attention only at the lowest resolution.
    """
    from diffusers import UNet2DConditionModel

    torch.manual_seed(seed)
    common = dict(out_channels=6, layers_per_block=1, addition_embed_type="text", encoder_hid_dim=text_dim,
                  encoder_hid_dim_type="text_proj", cross_attention_dim=4 * width,
                  cross_attention_norm="group_norm", resnet_time_scale_shift="scale_shift", act_fn="gelu",
                  attention_head_dim=width, addition_embed_type_num_heads=2, norm_num_groups=width // 2,
                  mid_block_type="UNetMidBlock2DSimpleCrossAttn")
    if stage == 1:
        unet = UNet2DConditionModel(
            sample_size=64, in_channels=3, block_out_channels=(width, 2 * width, 4 * width),
            down_block_types=("ResnetDownsampleBlock2D", "ResnetDownsampleBlock2D", "SimpleCrossAttnDownBlock2D"),
            up_block_types=("SimpleCrossAttnUpBlock2D", "ResnetUpsampleBlock2D", "ResnetUpsampleBlock2D"),
            **common)
    elif stage == 2:
        unet = UNet2DConditionModel(
            sample_size=256, in_channels=6, class_embed_type="timestep", mid_block_scale_factor=1.414,
            time_embedding_act_fn="gelu",
            block_out_channels=(width, width, 2 * width, 2 * width, 4 * width),
            down_block_types=("ResnetDownsampleBlock2D",) * 4 + ("SimpleCrossAttnDownBlock2D",),
            up_block_types=("SimpleCrossAttnUpBlock2D",) + ("ResnetUpsampleBlock2D",) * 4,
            **common)
    else:
        raise ValueError(f"stage must be 1 or 2, got {stage}")
    return unet.eval()


def make_tiny_if(*, text_dim: int = 32, width: int = 8, seed: int = 0,
                 stage2: bool = True) -> tuple[IFPipeline, IFSuperResolutionPipeline | None]:
    """Build ``(IFPipeline, IFSuperResolutionPipeline | None)`` from tiny random parts.

    Stage I holds the tiny T5 and the offline tokenizer (its genuine ``encode_prompt`` runs);
    stage II has no text encoder, as in the real loading path.
    """
    from diffusers import DDPMScheduler

    from radmesh.guidance.hub import import_pipelines

    IFPipeline, IFSuperResolutionPipeline = import_pipelines("IFPipeline", "IFSuperResolutionPipeline")
    tok = make_tiny_tokenizer()
    t5 = make_tiny_t5(d_model=text_dim, vocab_size=len(tok), seed=seed)
    none = dict(safety_checker=None, feature_extractor=None, watermarker=None, requires_safety_checker=False)
    s1 = IFPipeline(tokenizer=tok, text_encoder=t5, unet=tiny_if_unet(1, text_dim=text_dim, width=width, seed=seed),
                    scheduler=_if_scheduler(1.5), **none)
    s2 = None
    if stage2:
        s2 = IFSuperResolutionPipeline(
            tokenizer=None, text_encoder=None,
            unet=tiny_if_unet(2, text_dim=text_dim, width=width, seed=seed + 1),
            scheduler=_if_scheduler(1.0), image_noising_scheduler=DDPMScheduler(beta_schedule="squaredcos_cap_v2"),
            **none)
    return s1, s2


def make_tiny_sd(*, seed: int = 0, width: int = 8,
                 prediction_type: str = "epsilon") -> StableDiffusionPipeline:
    """Build a tiny ``StableDiffusionPipeline`` (CLIP text encoder, 4-channel UNet, KL VAE with 8×
    downsampling), random weights, offline tokenizer. ``prediction_type`` may be "v_prediction"."""
    from diffusers import AutoencoderKL, DDPMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    from radmesh.guidance.hub import import_pipelines

    (StableDiffusionPipeline,) = import_pipelines("StableDiffusionPipeline")

    torch.manual_seed(seed)
    tok = make_tiny_tokenizer()
    text = CLIPTextModel(CLIPTextConfig(vocab_size=len(tok), hidden_size=32, intermediate_size=64,
                                        num_hidden_layers=2, num_attention_heads=4, max_position_embeddings=77,
                                        pad_token_id=0, bos_token_id=1, eos_token_id=1)).eval()
    unet = UNet2DConditionModel(
        sample_size=8, in_channels=4, out_channels=4, layers_per_block=1,
        block_out_channels=(width, 2 * width), norm_num_groups=width // 2, cross_attention_dim=32,
        attention_head_dim=4, down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "UpBlock2D")).eval()
    vae = AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4, layers_per_block=1,
                        block_out_channels=(width, width, width, width), norm_num_groups=width // 2,
                        down_block_types=("DownEncoderBlock2D",) * 4,
                        up_block_types=("UpDecoderBlock2D",) * 4, sample_size=64).eval()
    sched = DDPMScheduler(num_train_timesteps=1000, beta_schedule="scaled_linear", beta_start=0.00085,
                          beta_end=0.012, prediction_type=prediction_type, clip_sample=False,
                          steps_offset=1)
    return StableDiffusionPipeline(vae=vae, text_encoder=text, tokenizer=tok, unet=unet, scheduler=sched,
                                   safety_checker=None, feature_extractor=None, image_encoder=None,
                                   requires_safety_checker=False)
