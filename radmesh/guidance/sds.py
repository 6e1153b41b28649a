"""Score distillation sampling (SDS) with a Stable Diffusion 1.x/2.x checkpoint.

For users without DeepFloyd IF access. For renders R (B,3,H,W) in [0,1]: resize to ``resize_to``²
(antialiased bicubic, as for CSD), then bilinearly to ``sd_resolution``² (512), VAE-encode 2R − 1
(the posterior mean, times the VAE's scaling factor) to latents z (B,4,64,64), and apply SDS with the
same t range, weighting w(t) = 1 − ᾱ_t and CFG form ε_c + s(ε_c − ε_u) as CSD. ``v_prediction``
checkpoints (SD 2.x 768) are converted to ε. The gradient is injected on the latents,
L = ½‖z − sg(z − g)‖²/B, so ∂L/∂z = g/B; it reaches the render through the VAE encoder.

Random draws per call, from the guidance's CPU generator: t (B), then ε (B,4,h,w).

Example
-------
>>> g = make_guidance("sds", prompt="a 3d render of a big lotus flower")   # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as Fn

from radmesh.errors import ConfigError, GuidanceUnavailable
from radmesh.guidance import hub
from radmesh.guidance.base import (Guidance, add_noise, cfg, check_grad_clip, check_images, finalize_grad,
                                   no_autocast, resolve_device, resolve_dtype, sample_noise, sample_timesteps, sds_loss,
                                   step_range)
from radmesh.guidance.offload import OffloadedModels, check_offload, offload_models, parse_offload


@dataclass(frozen=True)
class SDSConfig:
    """Validated SDS settings."""

    guidance_scale: float = 100.0
    t_range: tuple[float, float] = (0.02, 0.98)
    grad_clip: float | None = None
    resize_to: int | None = 224
    sd_resolution: int = 512
    weight: float = 1.0

    def __post_init__(self) -> None:
        for name in ("guidance_scale", "weight"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not (v >= 0):
                raise ConfigError(f"guidance option {name!r} must be a number >= 0, got {v!r}")
        step_range(self.t_range, 1000)
        check_grad_clip(self.grad_clip)
        if self.resize_to is not None and (not isinstance(self.resize_to, int) or self.resize_to < 8):
            raise ConfigError(f"guidance option 'resize_to' must be an int >= 8 or None, got {self.resize_to!r}")
        if not isinstance(self.sd_resolution, int) or self.sd_resolution < 8 or self.sd_resolution % 8:
            raise ConfigError(f"guidance option 'sd_resolution' must be a multiple of 8, got {self.sd_resolution!r}")


class SDSGuidance(Guidance):
    """SDS on an already-built UNet, VAE and scheduler. Build it through ``make_guidance("sds", ...)``.

    ``text_embeddings`` is ``(cond (1,77,D), uncond (1,77,D))``. ``offload`` holds the UNet's
    accelerate hooks when it is offloaded (the VAE always stays on ``device``: the gradient flows
    back through its encoder after the UNet call).
    """

    kind = "sds"

    def __init__(self, *, unet: Any, vae: Any, scheduler: Any, text_embeddings: tuple[torch.Tensor, torch.Tensor],
                 config: SDSConfig | None = None, seed: int = 0, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32, offload: OffloadedModels | None = None) -> None:
        super().__init__(seed=seed, device=device)
        self.config = config or SDSConfig()
        self.dtype = dtype
        self.offload = offload
        self.unet, self.vae, self.scheduler = unet, vae, scheduler
        cond, uncond = text_embeddings
        if cond.dim() == 2:
            cond, uncond = cond[None], uncond[None]
        self.cond = cond.to(self.device, dtype)
        self.uncond = uncond.to(self.device, dtype)
        self.ab = scheduler.alphas_cumprod.float().to(self.device)
        self.range = step_range(self.config.t_range, int(scheduler.config.num_train_timesteps))
        self.prediction_type = getattr(scheduler.config, "prediction_type", "epsilon")
        if self.prediction_type not in ("epsilon", "v_prediction"):
            raise ConfigError(f"SDS supports epsilon and v_prediction checkpoints, not {self.prediction_type!r}")
        self.scaling = float(getattr(vae.config, "scaling_factor", 0.18215))
        self.last_draws: dict[str, torch.Tensor] = {}

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """[0,1] renders → scaled VAE latents (B,4,h,w) float32, differentiable."""
        x = images.to(self.device, torch.float32)
        r = self.config.resize_to
        if r is not None and tuple(x.shape[-2:]) != (r, r):
            x = Fn.interpolate(x, size=(r, r), mode="bicubic", align_corners=False, antialias=True)
        n = self.config.sd_resolution
        if tuple(x.shape[-2:]) != (n, n):
            x = Fn.interpolate(x, size=(n, n), mode="bilinear", align_corners=False)
        try:
            with no_autocast(self.device):
                post = self.vae.encode((2.0 * x - 1.0).to(self.dtype)).latent_dist
        except torch.OutOfMemoryError as e:
            raise GuidanceUnavailable(hub.oom_message("sds", str(e), self._offload_mode)) from e
        return post.mean.float() * self.scaling

    @property
    def _offload_mode(self) -> str | None:
        return self.offload.mode if self.offload is not None else None

    @torch.no_grad()
    def gradient(self, latents: torch.Tensor) -> torch.Tensor:
        """g = (1−ᾱ_t)(ε̂ − ε) on ``latents (B,4,h,w)``; t and ε go to ``last_draws``."""
        B = latents.shape[0]
        t = sample_timesteps(self.generator, B, *self.range)
        noise = sample_noise(self.generator, tuple(latents.shape), self.device)
        z_t = add_noise(latents.float(), noise, t, self.ab)
        inp = torch.cat([z_t, z_t]).to(self.dtype)
        tt = torch.cat([t, t]).to(self.device)
        emb = torch.cat([self.cond.expand(B, -1, -1), self.uncond.expand(B, -1, -1)])
        try:
            with no_autocast(self.device):
                out = self.unet(inp, tt, encoder_hidden_states=emb, return_dict=False)[0].float()
        except torch.OutOfMemoryError as e:
            raise GuidanceUnavailable(hub.oom_message("sds", str(e), self._offload_mode)) from e
        if self.offload is not None:
            self.offload.after_calls()
        if self.prediction_type == "v_prediction":
            ab = self.ab[tt].view(-1, 1, 1, 1)
            out = ab.sqrt() * out + (1.0 - ab).sqrt() * torch.cat([z_t, z_t])
        eps_c, eps_u = out.chunk(2)
        eps_hat = cfg(eps_c, eps_u, self.config.guidance_scale)
        w = (1.0 - self.ab[t.to(self.device)]).view(B, 1, 1, 1)
        self.last_draws = {"t": t, "noise": noise}
        return finalize_grad(w * (eps_hat - noise), self.config.grad_clip)

    def loss(self, images: torch.Tensor, *, epoch: int, cameras: Any = None, lights: Any = None,
             alpha: torch.Tensor | None = None) -> torch.Tensor:
        """SDS loss; ``last_terms = {"sds": value}``."""
        check_images(images)
        z = self.encode(images)
        g = self.gradient(z.detach())
        loss = self.config.weight * sds_loss(z, g)
        self.last_terms = {"sds": loss.detach()}
        return loss


def encode_sd_prompts(pipe: Any, texts: list[str], device: torch.device) -> list[torch.Tensor]:
    out = []
    for text in texts:
        emb, _ = pipe.encode_prompt(text, device, 1, False)
        out.append(emb.detach().float().cpu())
    return out


def build_sds(*, prompt: str = "", negative_prompt: str = "", guidance_scale: float = 100.0,
              t_range: tuple[float, float] = (0.02, 0.98), sd_model: str = "stabilityai/stable-diffusion-2-1-base",
              cpu_offload: Any = False, torch_compile: Any = False, grad_clip: float | None = None,
              dtype: Any = "auto", device: Any = "auto", seed: int = 0, cache_dir: Any = None,
              resize_to: int | None = 224, sd_resolution: int = 512, stage1_weight: float = 1.0,
              pipeline: Any = None, text_embeddings: tuple[torch.Tensor, torch.Tensor] | None = None) -> SDSGuidance:
    """Construct an :class:`SDSGuidance` from ``pipeline`` (a built ``StableDiffusionPipeline``) or
    by loading ``sd_model`` with ``StableDiffusionPipeline.from_pretrained`` (fp16 files, no safety
    checker). Prompt embeddings are computed once, cached on disk, and the text encoder freed.
    ``stage1_weight`` scales the SDS loss."""
    from radmesh.guidance.csd import _fingerprint, _prepare_unet

    negative_prompt = negative_prompt or ""
    if not isinstance(prompt, str) or not isinstance(negative_prompt, str):
        raise ConfigError("guidance options 'prompt' and 'negative_prompt' must be strings")
    config = SDSConfig(guidance_scale=float(guidance_scale), t_range=tuple(t_range), grad_clip=grad_clip,
                       resize_to=(int(resize_to) if resize_to else None), sd_resolution=int(sd_resolution),
                       weight=float(stage1_weight))
    dev = resolve_device(device)
    dt = resolve_dtype(dtype, dev)
    offload = parse_offload(cpu_offload)
    check_offload(offload, dev, bool(torch_compile))
    cache = hub.EmbeddingCache(cache_dir)
    if pipeline is None:
        hub.require_text_extra()
        (StableDiffusionPipeline,) = hub.import_pipelines("StableDiffusionPipeline")

        kw = hub.pretrained_kwargs(dt)
        have = text_embeddings is not None or cache.has_all(sd_model, [prompt, negative_prompt])
        extra = dict(text_encoder=None, tokenizer=None) if have else {}
        pipeline = hub.load_pretrained(StableDiffusionPipeline, sd_model, "sds", safety_checker=None,
                                       feature_extractor=None, requires_safety_checker=False, **extra, **kw)
        key = sd_model
    else:
        te = getattr(pipeline, "text_encoder", None)
        key = _fingerprint(te) if te is not None else "injected-unknown"
    if text_embeddings is None:
        def encode(texts: list[str]) -> list[torch.Tensor]:
            te = getattr(pipeline, "text_encoder", None)
            if te is None:
                raise GuidanceUnavailable("no text encoder is available and the prompt embeddings are not "
                                          f"cached in {cache.directory}")
            try:
                return hub.encode_with(te, dev, lambda enc_dev: encode_sd_prompts(pipeline, texts, enc_dev))
            except torch.OutOfMemoryError as e:
                raise GuidanceUnavailable(hub.oom_message("sds", str(e))) from e

        text_embeddings = tuple(cache.get_or_compute(key, [prompt, negative_prompt], encode))
    hub.free_module(pipeline, "text_encoder")
    try:
        unet = _prepare_unet(pipeline.unet, dev, dt, bool(offload), bool(torch_compile))
        vae = pipeline.vae
        vae.requires_grad_(False)
        vae.eval()
        vae.to(dev)
        if vae.dtype != dt:
            vae.to(dt)
    except torch.OutOfMemoryError as e:
        raise GuidanceUnavailable(hub.oom_message("sds", str(e))) from e
    hooks = offload_models([unet], offload, dev) if offload else None
    return SDSGuidance(unet=unet, vae=vae, scheduler=pipeline.scheduler, text_embeddings=text_embeddings,
                       config=config, seed=seed, device=dev, dtype=dt, offload=hooks)
