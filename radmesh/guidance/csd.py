"""Cascaded score distillation (CSD) with DeepFloyd IF stage I (64²) and stage II (64→256²).

Method (docs/method.md, "Guidance"). For renders R (B,3,H,W) in [0,1]:

1. R is resized to ``resize_to``² (antialiased bicubic; the paper's 512²→224²) and mapped to
   I = 2R − 1.
2. **Stage I.** z₀ = bilinear(I, 64²). Per image t ~ U{⌊T·lo⌋..⌊T·hi⌋} (20..980) and ε ~ N(0,I);
   z_t = √ᾱ_t z₀ + √(1−ᾱ_t) ε. The UNet sees [z_t; z_t] with the text / negative embeddings; of its
   6 output channels the first 3 are ε (the rest is the learned variance). CFG
   ε̂ = ε_c + s(ε_c − ε_u) (s = 100), g = (1 − ᾱ_t)(ε̂ − ε).
3. **Stage II.** x₀ = bilinear(I, 256²) with its own t and ε_t; the condition is z₀ (no gradient)
   upsampled bilinearly to 256² with ``align_corners=True`` (as diffusers'
   ``IFSuperResolutionPipeline`` prepares the condition image the IF-II UNet was trained on) and
   noised at an independent level s with noise ε_s; the UNet input is cat(x_t, z̃_s) (6 channels),
   timestep t and ``class_labels = s``. Same CFG and weighting.
4. Each stage's gradient is injected with the SDS trick, L = ½‖x − sg(x − g)‖²/B, so ∂L/∂x = g/B,
   and L = w_I·L_I + w_II(epoch)·L_II with w_II a ramp schedule (stage II is skipped when its
   weight is 0, and not even loaded when the schedule is identically 0).

All timesteps and noises come from the guidance's own seeded CPU generator, in this order per call:
stage-I t (B), stage-I ε (B,3,64,64), then, if stage II runs, t (B), s (B), ε_t (B,3,256,256),
ε_s (B,3,256,256). A CPU run is bit-reproducible from ``seed`` / ``rng_state()``.

Example
-------
>>> from radmesh.guidance import make_guidance
>>> g = make_guidance("csd", prompt="a 3d render of a cow with wings")     # doctest: +SKIP
>>> loss = g.loss(images, epoch=1, cameras=cams); loss.backward()          # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import json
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
from radmesh.schedule import Schedule


@dataclass(frozen=True)
class CSDConfig:
    """Validated CSD settings (see :func:`radmesh.guidance.make_guidance` for the option names)."""

    guidance_scale: float = 100.0
    stage1_weight: float = 1.0
    stage2_schedule: str = "0.0>0.25:1000; 0.25>0.4:700"
    t_range: tuple[float, float] = (0.02, 0.98)
    grad_clip: float | None = None
    resize_to: int | None = 224
    stage1_size: int = 64
    stage2_size: int = 256

    def __post_init__(self) -> None:
        for name in ("guidance_scale", "stage1_weight"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not (v >= 0):
                raise ConfigError(f"guidance option {name!r} must be a number >= 0, got {v!r}")
        try:
            Schedule.parse(self.stage2_schedule)
        except ConfigError as e:
            raise ConfigError(f"guidance option 'stage2_schedule': {e}") from None
        step_range(self.t_range, 1000)
        check_grad_clip(self.grad_clip)
        if self.resize_to is not None and (not isinstance(self.resize_to, int) or self.resize_to < 8):
            raise ConfigError(f"guidance option 'resize_to' must be an int >= 8 or None, got {self.resize_to!r}")
        for name in ("stage1_size", "stage2_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 8:
                raise ConfigError(f"guidance option {name!r} must be an int >= 8, got {v!r}")


class CSDGuidance(Guidance):
    """CSD on already-built models. Build it through ``make_guidance("csd", ...)``.

    Parameters
    ----------
    stage1_unet, stage1_scheduler : the IF-I UNet (3→6 channels) and its DDPM scheduler.
    text_embeddings : ``(cond (1,77,D), uncond (1,77,D))`` float tensors (T5 embeddings).
    stage2_unet, stage2_scheduler : the IF-II UNet (6→6, timestep class embedding) or None.
    config : :class:`CSDConfig`.
    seed : seed of the guidance's CPU generator.
    device : where inputs are placed (the models may be offloaded by accelerate hooks).
    dtype : the UNets' compute dtype; inputs are cast to it, outputs back to float32.
    offload : the :class:`~radmesh.guidance.offload.OffloadedModels` of the UNets, or None.
    """

    kind = "csd"

    def __init__(self, *, stage1_unet: Any, stage1_scheduler: Any, text_embeddings: tuple[torch.Tensor, torch.Tensor],
                 stage2_unet: Any = None, stage2_scheduler: Any = None, config: CSDConfig | None = None,
                 seed: int = 0, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32,
                 offload: OffloadedModels | None = None) -> None:
        super().__init__(seed=seed, device=device)
        self.config = config or CSDConfig()
        self.dtype = dtype
        self.offload = offload
        self.unet1, self.sched1 = stage1_unet, stage1_scheduler
        self.unet2, self.sched2 = stage2_unet, stage2_scheduler
        self.weight2 = Schedule.parse(self.config.stage2_schedule)
        cond, uncond = text_embeddings
        if cond.dim() == 2:
            cond, uncond = cond[None], uncond[None]
        if cond.shape != uncond.shape or cond.shape[0] != 1:
            raise ConfigError(f"text_embeddings must be two (1,L,D) tensors, got {tuple(cond.shape)} and "
                              f"{tuple(uncond.shape)}")
        self.cond = cond.to(self.device, dtype)
        self.uncond = uncond.to(self.device, dtype)
        self.ab1 = stage1_scheduler.alphas_cumprod.float().to(self.device)
        self.range1 = step_range(self.config.t_range, int(stage1_scheduler.config.num_train_timesteps))
        if stage2_unet is not None:
            self.ab2 = stage2_scheduler.alphas_cumprod.float().to(self.device)
            self.range2 = step_range(self.config.t_range, int(stage2_scheduler.config.num_train_timesteps))
        self.last_draws: dict[str, dict[str, torch.Tensor]] = {}

    @property
    def has_stage2(self) -> bool:
        return self.unet2 is not None

    # -- the UNet call with CFG ---------------------------------------------------------------
    def _guided_eps(self, unet: Any, x_in: torch.Tensor, t: torch.Tensor,
                    class_labels: torch.Tensor | None = None) -> torch.Tensor:
        B = x_in.shape[0]
        inp = torch.cat([x_in, x_in]).to(self.dtype)
        tt = torch.cat([t, t]).to(self.device)
        emb = torch.cat([self.cond.expand(B, -1, -1), self.uncond.expand(B, -1, -1)])
        kw: dict[str, Any] = {}
        if class_labels is not None:
            kw["class_labels"] = torch.cat([class_labels, class_labels]).to(self.device)
        try:
            with no_autocast(self.device):
                out = unet(inp, tt, encoder_hidden_states=emb, return_dict=False, **kw)[0]
        except torch.OutOfMemoryError as e:
            raise GuidanceUnavailable(hub.oom_message("csd", str(e), self.offload and self.offload.mode)) from e
        eps = out[:, :3].float()
        eps_c, eps_u = eps.chunk(2)
        return cfg(eps_c, eps_u, self.config.guidance_scale)

    # -- the two stages -----------------------------------------------------------------------
    @torch.no_grad()
    def stage1_gradient(self, z0: torch.Tensor) -> torch.Tensor:
        """g = (1−ᾱ_t)(ε̂ − ε) for the 64² image ``z0 (B,3,h,w)`` in [-1,1] (float32, no grad).
        Draws t and ε from the generator; they are kept in ``last_draws["stage1"]``."""
        B = z0.shape[0]
        t = sample_timesteps(self.generator, B, *self.range1)
        noise = sample_noise(self.generator, tuple(z0.shape), self.device)
        z_t = add_noise(z0.float(), noise, t, self.ab1)
        eps_hat = self._guided_eps(self.unet1, z_t, t)
        w = (1.0 - self.ab1[t.to(self.device)]).view(B, 1, 1, 1)
        self.last_draws["stage1"] = {"t": t, "noise": noise}
        return finalize_grad(w * (eps_hat - noise), self.config.grad_clip)

    @torch.no_grad()
    def stage2_gradient(self, x0: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        """g for the 256² image ``x0`` conditioned on the 64² image ``z0`` (both in [-1,1]).
        Draws t, s, ε_t, ε_s (kept in ``last_draws["stage2"]``)."""
        if self.unet2 is None:
            raise ConfigError("stage II is not loaded (its schedule is identically 0)")
        B = x0.shape[0]
        t = sample_timesteps(self.generator, B, *self.range2)
        s = sample_timesteps(self.generator, B, *self.range2)
        noise_t = sample_noise(self.generator, tuple(x0.shape), self.device)
        noise_s = sample_noise(self.generator, tuple(x0.shape), self.device)
        up = Fn.interpolate(z0.float(), size=tuple(x0.shape[-2:]), mode="bilinear", align_corners=True)
        z_s = add_noise(up, noise_s, s, self.ab2)
        x_t = add_noise(x0.float(), noise_t, t, self.ab2)
        eps_hat = self._guided_eps(self.unet2, torch.cat([x_t, z_s], dim=1), t, class_labels=s)
        w = (1.0 - self.ab2[t.to(self.device)]).view(B, 1, 1, 1)
        self.last_draws["stage2"] = {"t": t, "s": s, "noise_t": noise_t, "noise_s": noise_s, "cond": z_s}
        return finalize_grad(w * (eps_hat - noise_t), self.config.grad_clip)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """[0,1] renders → the ``resize_to``² image in [-1,1] (differentiable)."""
        x = images.to(self.device, torch.float32)
        r = self.config.resize_to
        if r is not None and tuple(x.shape[-2:]) != (r, r):
            x = Fn.interpolate(x, size=(r, r), mode="bicubic", align_corners=False, antialias=True)
        return 2.0 * x - 1.0

    def loss(self, images: torch.Tensor, *, epoch: int, cameras: Any = None, lights: Any = None,
             alpha: torch.Tensor | None = None) -> torch.Tensor:
        """w_I·L_I + w_II(epoch)·L_II for renders ``images (B,3,H,W)`` in [0,1]; ∂L/∂z₀ = w_I·g_I/B.

        ``last_terms`` gets ``{"stage1": w_I·L_I, "stage2": w_II·L_II}`` (stage2 is 0.0 when skipped).
        """
        check_images(images)
        I = self.preprocess(images)
        s1 = self.config.stage1_size
        z0 = Fn.interpolate(I, size=(s1, s1), mode="bilinear", align_corners=False)
        g1 = self.stage1_gradient(z0.detach())
        l1 = self.config.stage1_weight * sds_loss(z0, g1)
        total = l1
        terms: dict[str, Any] = {"stage1": l1.detach()}
        w2 = float(self.weight2(int(epoch))) if self.has_stage2 else 0.0
        if w2 > 0:
            s2 = self.config.stage2_size
            x0 = Fn.interpolate(I, size=(s2, s2), mode="bilinear", align_corners=False)
            g2 = self.stage2_gradient(x0.detach(), z0.detach())
            l2 = w2 * sds_loss(x0, g2)
            total = total + l2
            terms["stage2"] = l2.detach()
        else:
            terms["stage2"] = 0.0
        if self.offload is not None:
            self.offload.after_calls()
        self.last_terms = terms
        return total


# --------------------------------------------------------------------------------------------
# Building from pipelines or from the Hub
# --------------------------------------------------------------------------------------------

def _fingerprint(module: Any) -> str:
    """A key for embeddings computed by an injected (not Hub-loaded) text encoder."""
    h = hashlib.sha256()
    cfgd = getattr(module, "config", None)
    try:
        h.update(json.dumps(cfgd.to_dict() if hasattr(cfgd, "to_dict") else dict(cfgd), sort_keys=True,
                            default=str).encode())
    except Exception:  # noqa: BLE001 - best effort
        h.update(type(module).__name__.encode())
    with torch.no_grad():
        for p in list(module.parameters())[:8]:
            h.update(f"{float(p.double().sum()):.12e}".encode())
    return "injected-" + h.hexdigest()[:24]


def encode_if_prompts(pipe: Any, texts: list[str], device: torch.device) -> list[torch.Tensor]:
    """T5 embeddings (1,77,D) for each text with a pipeline's genuine ``encode_prompt``."""
    out = []
    for text in texts:
        emb, _ = pipe.encode_prompt(text, do_classifier_free_guidance=False, device=device)
        out.append(emb.detach().float().cpu())
    return out


def _prompt_embeddings(pipe: Any, key: str, prompt: str, negative: str, cache: hub.EmbeddingCache,
                       device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Cached T5 embeddings of the prompt and the negative prompt; the missing ones are encoded
    with the pipeline's text encoder on its own device (see :func:`radmesh.guidance.hub.encode_with`)."""
    def encode(texts: list[str]) -> list[torch.Tensor]:
        te = getattr(pipe, "text_encoder", None) if pipe is not None else None
        if te is None:
            raise GuidanceUnavailable("no T5 text encoder is available to encode the prompt and its "
                                      f"embeddings are not cached in {cache.directory}")
        try:
            return hub.encode_with(te, device, lambda dev: encode_if_prompts(pipe, texts, dev))
        except torch.OutOfMemoryError as e:
            raise GuidanceUnavailable(hub.oom_message("csd", str(e))) from e

    cond, uncond = cache.get_or_compute(key, [prompt, negative], encode)
    return cond, uncond


def _prepare_unet(unet: Any, device: torch.device, dtype: torch.dtype, offloaded: bool, compile_: bool) -> Any:
    """Frozen, eval-mode UNet in ``dtype``; moved to ``device`` unless it is to be offloaded (then it
    stays on the host until accelerate's hooks move it)."""
    if hasattr(unet, "requires_grad_"):
        unet.requires_grad_(False)
        unet.eval()
        if getattr(unet, "dtype", dtype) != dtype:
            unet.to(dtype)
        if not offloaded:
            unet.to(device)
    if compile_:
        unet = torch.compile(unet)
    return unet


def build_csd(*, prompt: str = "", negative_prompt: str = "", guidance_scale: float = 100.0,
              stage1_weight: float = 1.0, stage2_schedule: str = "0.0>0.25:1000; 0.25>0.4:700",
              t_range: tuple[float, float] = (0.02, 0.98), stage1_model: str = "DeepFloyd/IF-I-XL-v1.0",
              stage2_model: str = "DeepFloyd/IF-II-L-v1.0", cpu_offload: Any = False, torch_compile: Any = False,
              grad_clip: float | None = None, dtype: Any = "auto", device: Any = "auto", seed: int = 0,
              cache_dir: Any = None, resize_to: int | None = 224, stage1_size: int = 64, stage2_size: int = 256,
              pipelines: tuple[Any, Any] | None = None,
              text_embeddings: tuple[torch.Tensor, torch.Tensor] | None = None) -> CSDGuidance:
    """Construct a :class:`CSDGuidance`, loading IF from the Hub unless ``pipelines`` are given.

    Hub loading (``pipelines=None``): stage I ``IFPipeline.from_pretrained(stage1_model,
    variant="fp16", torch_dtype=dtype, safety_checker=None, watermarker=None, ...)``; its T5 is
    loaded only if the prompt embeddings are not cached yet, used once and freed. Stage II
    ``IFSuperResolutionPipeline.from_pretrained(stage2_model, text_encoder=None, tokenizer=None, ...)``,
    only when ``stage2_schedule`` is not identically 0.
    """
    if not isinstance(prompt, str) or not isinstance(negative_prompt or "", str):
        raise ConfigError("guidance options 'prompt' and 'negative_prompt' must be strings")
    negative_prompt = negative_prompt or ""
    config = CSDConfig(guidance_scale=float(guidance_scale), stage1_weight=float(stage1_weight),
                       stage2_schedule=str(stage2_schedule), t_range=tuple(t_range), grad_clip=grad_clip,
                       resize_to=(int(resize_to) if resize_to else None), stage1_size=stage1_size,
                       stage2_size=stage2_size)
    dev = resolve_device(device)
    dt = resolve_dtype(dtype, dev)
    compile1, compile2 = (tuple(torch_compile) if isinstance(torch_compile, (tuple, list))
                          else (bool(torch_compile), bool(torch_compile)))
    offload = parse_offload(cpu_offload)
    check_offload(offload, dev, bool(compile1 or compile2))
    want2 = not Schedule.parse(config.stage2_schedule).is_zero()
    cache = hub.EmbeddingCache(cache_dir)

    if pipelines is not None:
        s1, s2 = (tuple(pipelines) + (None,))[:2] if isinstance(pipelines, (tuple, list)) else (pipelines, None)
        if want2 and s2 is None:
            raise ConfigError("stage2_schedule is not 0 but no stage-II pipeline was given in 'pipelines'")
        if text_embeddings is None:
            te = getattr(s1, "text_encoder", None)
            key = _fingerprint(te) if te is not None else "injected-unknown"
            if te is None:
                raise ConfigError("the stage-I pipeline has no text_encoder; pass text_embeddings=(cond, uncond)")
            text_embeddings = _prompt_embeddings(s1, key, prompt, negative_prompt, cache, dev)
            hub.free_module(s1, "text_encoder")
    else:
        hub.require_text_extra()
        IFPipeline, IFSuperResolutionPipeline = hub.import_pipelines("IFPipeline", "IFSuperResolutionPipeline")

        no_safety = dict(safety_checker=None, feature_extractor=None, watermarker=None, requires_safety_checker=False)
        kw = hub.pretrained_kwargs(dt)
        have = text_embeddings is not None or cache.has_all(stage1_model, [prompt, negative_prompt])
        extra = dict(text_encoder=None, tokenizer=None) if have else {}
        s1 = hub.load_pretrained(IFPipeline, stage1_model, "csd", **no_safety, **extra, **kw)
        if text_embeddings is None:
            text_embeddings = _prompt_embeddings(s1, stage1_model, prompt, negative_prompt, cache, dev)
        hub.free_module(s1, "text_encoder")
        s2 = None
        if want2:
            s2 = hub.load_pretrained(IFSuperResolutionPipeline, stage2_model, "csd", text_encoder=None,
                                     tokenizer=None, **no_safety, **kw)
    try:
        unet1 = _prepare_unet(s1.unet, dev, dt, bool(offload), compile1)
        unet2 = _prepare_unet(s2.unet, dev, dt, bool(offload), compile2) if want2 else None
    except torch.OutOfMemoryError as e:
        raise GuidanceUnavailable(hub.oom_message("csd", str(e))) from e
    hooks = offload_models([u for u in (unet1, unet2) if u is not None], offload, dev) if offload else None
    return CSDGuidance(stage1_unet=unet1, stage1_scheduler=s1.scheduler, text_embeddings=text_embeddings,
                       stage2_unet=unet2, stage2_scheduler=(s2.scheduler if want2 else None), config=config,
                       seed=seed, device=dev, dtype=dt, offload=hooks)
