"""CLIP score as in the paper: 32 views (elevations 15/30/45/60° × 8 azimuths), CLIP ViT-B/32 via
transformers ``CLIPModel``, score = 100 · cos(image embedding, text embedding), averaged over views.

No weights ship with RADmesh. :func:`load_clip` reads them from a local folder (transformers
layout: ``config.json`` + weights + tokenizer files) or from the user's Hugging Face cache, never
from the network; when they are missing it raises :class:`~radmesh.errors.GuidanceUnavailable`
with the command that fetches them, and the report records the metric as skipped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from radmesh.errors import GuidanceUnavailable, RenderError
from radmesh.evaluate.cameras import CLIP_AZIMUTHS, CLIP_ELEVATIONS, framing, orbit_cameras
from radmesh.evaluate.raster import shade_views

#: The paper's CLIP model.
DEFAULT_CLIP = "openai/clip-vit-base-patch32"
#: OpenAI CLIP input normalization (used when the checkpoint has no preprocessor_config.json).
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


@dataclass
class ClipScorer:
    """A CLIP model + tokenizer ready to score images against a prompt.

    ``model`` is a transformers ``CLIPModel`` (eval mode) on ``device``; ``tokenizer`` any callable
    with the transformers tokenizer interface; ``image_size`` the model's input resolution;
    ``mean``/``std`` the input normalization; ``name`` where the weights came from.

    Example (tests build a tiny random one)::

        scorer = ClipScorer(CLIPModel(tiny_config).eval(), tokenizer, name="tiny")
        scorer.score(images_uint8, "a cow with wings")["clip_score"]
    """

    model: object
    tokenizer: object
    name: str = DEFAULT_CLIP
    device: str = "cpu"
    image_size: int | None = None
    mean: tuple[float, float, float] = CLIP_MEAN
    std: tuple[float, float, float] = CLIP_STD

    def __post_init__(self) -> None:
        if self.image_size is None:
            self.image_size = int(self.model.config.vision_config.image_size)

    def _pixels(self, images) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(images)) if not isinstance(images, torch.Tensor) else images
        if x.ndim != 4:
            raise RenderError(f"CLIP images must be (n,H,W,3) uint8 or (n,3,H,W) float, got shape {tuple(x.shape)}")
        if x.dtype == torch.uint8:
            x = x.permute(0, 3, 1, 2).float() / 255.0
        x = x.to(self.device, torch.float32)
        if x.shape[1] != 3:
            raise RenderError(f"CLIP images need 3 channels, got shape {tuple(x.shape)}")
        s = self.image_size
        if x.shape[-2:] != (s, s):
            x = torch.nn.functional.interpolate(x, size=(s, s), mode="bicubic", antialias=True,
                                                align_corners=False).clamp(0, 1)
        m = torch.tensor(self.mean, device=x.device).view(1, 3, 1, 1)
        sd = torch.tensor(self.std, device=x.device).view(1, 3, 1, 1)
        return (x - m) / sd

    @torch.no_grad()
    def score(self, images: np.ndarray | torch.Tensor, prompt: str) -> dict:
        """Score views against ``prompt``.

        ``images``: ``(n,H,W,3) uint8`` or ``(n,3,H,W)`` float in [0,1]. Returns ``clip_score``
        (mean over views of 100·cosine, in [-100, 100]), ``clip_per_view`` (list of n floats) and
        ``clip_model``.
        """
        if not isinstance(prompt, str) or not prompt.strip():
            raise GuidanceUnavailable("CLIP score needs a non-empty prompt (pass --prompt TEXT)")
        px = self._pixels(images)
        tok = self.tokenizer([prompt], padding=True, truncation=True,
                             max_length=int(self.model.config.text_config.max_position_embeddings),
                             return_tensors="pt")
        tok = {k: v.to(self.device) for k, v in tok.items() if k in ("input_ids", "attention_mask")}
        out = self.model(pixel_values=px, **tok)
        img = torch.nn.functional.normalize(out.image_embeds.float(), dim=-1)
        txt = torch.nn.functional.normalize(out.text_embeds.float(), dim=-1)
        cos = (img @ txt.T)[:, 0] * 100.0
        per = cos.clamp(-100.0, 100.0).cpu().double().numpy()
        return {"clip_score": float(per.mean()), "clip_per_view": per.tolist(), "clip_model": self.name}


def clip_views(vertices: np.ndarray, faces: np.ndarray, *, resolution: int = 224, fov: float = 45.0,
               renderer: str = "builtin", elevations: tuple[float, ...] = CLIP_ELEVATIONS,
               azimuths: tuple[float, ...] = CLIP_AZIMUTHS) -> np.ndarray:
    """The paper's 32 evaluation views of a mesh: elevations 15/30/45/60° × azimuths 0..315° step 45°,
    white background, gray diffuse shading lit from the camera, distance fit to the bounding sphere.

    ``renderer``: ``"builtin"`` (this package's deterministic rasterizer, any machine) or
    ``"radmesh"`` (the run's renderer ``radmesh.render.render_views`` with its default lights, i.e.
    the look the guidance saw). ``elevations``/``azimuths`` (degrees) pick another grid of views
    in the same look (the VQA score's 16, ``radmesh.evaluate.vqa.vqa_views``). Returns
    ``(len(elevations)·len(azimuths),H,W,3) uint8`` (elevation-major).
    """
    c, d = framing(vertices, fov=fov)
    if renderer == "builtin":
        cams = orbit_cameras(elevations, azimuths, distance=d, fov=fov, center=c)
        return shade_views(vertices, faces, cams, resolution=resolution)
    if renderer != "radmesh":
        raise RenderError(f"unknown renderer {renderer!r}: use 'builtin' or 'radmesh'")
    from radmesh.render import orbit_cameras as render_orbit
    from radmesh.render import render_views

    el = np.repeat(np.asarray(elevations, np.float64), len(azimuths))
    az = np.tile(np.asarray(azimuths, np.float64), len(elevations))
    cams = render_orbit(el, az, d, fov, target=c)
    with torch.no_grad():
        img = render_views(np.asarray(vertices, np.float64), np.asarray(faces), cams, resolution=resolution)
    img = img.detach().clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    return np.rint(img * 255.0).astype(np.uint8)


def _missing(source: str, err: Exception) -> GuidanceUnavailable:
    return GuidanceUnavailable(
        f"CLIP weights '{source}' are not available locally ({type(err).__name__}: {str(err).splitlines()[0][:200]}). "
        f"The CLIP score is skipped. To enable it, download the weights once with "
        f"`huggingface-cli download {DEFAULT_CLIP}` (they go to your Hugging Face cache), or pass "
        f"--clip-model PATH to a folder saved with CLIPModel.save_pretrained + tokenizer.save_pretrained.")


def load_clip(source: str | Path | None = None, *, device: str = "cpu") -> ClipScorer:
    """Load CLIP from a local folder or the Hugging Face cache (``local_files_only``; never downloads).

    ``source``: a folder path or a hub id (default ``openai/clip-vit-base-patch32``). Raises
    :class:`GuidanceUnavailable` with instructions when transformers or the weights are missing.

    Example: ``load_clip("/models/clip-vit-base-patch32").score(views, "a cow with wings")``.
    """
    src = str(source) if source is not None else DEFAULT_CLIP
    try:
        from transformers import AutoTokenizer, CLIPModel
    except ImportError as e:
        raise GuidanceUnavailable("CLIP score needs transformers: pip install 'radmesh[text]'") from e
    p = Path(src).expanduser()
    if source is not None and (p.exists() or src.startswith((".", "/", "~"))) and not (p / "config.json").exists():
        raise _missing(src, FileNotFoundError(f"{p} has no config.json"))
    try:
        model = CLIPModel.from_pretrained(src, local_files_only=True).eval().to(device)
        tokenizer = AutoTokenizer.from_pretrained(src, local_files_only=True)
    except (OSError, ValueError, EnvironmentError) as e:
        raise _missing(src, e) from None
    mean, std = CLIP_MEAN, CLIP_STD
    pre = p / "preprocessor_config.json"
    if pre.exists():
        cfg = json.loads(pre.read_text())
        mean = tuple(cfg.get("image_mean", mean))
        std = tuple(cfg.get("image_std", std))
    return ClipScorer(model, tokenizer, name=src, device=device, mean=mean, std=std)
