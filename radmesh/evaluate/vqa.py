"""VQA score (CLIP-FlanT5, Lin et al. 2024), the paper's second text-alignment metric.

CLIP-FlanT5-XXL is an 11B-parameter vision-language model (~45 GB of weights, a large GPU). RADmesh
does not re-implement it: it calls the reference package ``t2v_metrics`` when that package is
installed *and* the weights are already in the Hugging Face cache. Otherwise
:func:`load_vqa` raises :class:`~radmesh.errors.GuidanceUnavailable` with the reason, and the report
says "VQA: not computed (...)" instead of a number.

The paper scores VQA on its own 16 views (elevations 30° and 60° × 8 azimuths), not CLIP's 32:
:func:`vqa_views` renders them in the CLIP views' look.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radmesh.errors import GuidanceUnavailable
from radmesh.evaluate.cameras import VQA_AZIMUTHS, VQA_ELEVATIONS

DEFAULT_VQA = "clip-flant5-xxl"
#: Render side of the VQA views: CLIP-FlanT5's image encoder is CLIP ViT-L/14 at 336 px.
VQA_RESOLUTION = 336
_HUB_IDS = {"clip-flant5-xxl": "zhiqiulin/clip-flant5-xxl", "clip-flant5-xl": "zhiqiulin/clip-flant5-xl"}


def _weights_cached(model: str) -> bool:
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:
        return False
    hub = _HUB_IDS.get(model, model)
    hit = try_to_load_from_cache(hub, "config.json")
    return isinstance(hit, str)


@dataclass
class VqaScorer:
    """Wraps a ``t2v_metrics.VQAScore`` object. ``score(images, prompt)`` returns ``vqa_score`` (mean
    P("Yes") over the views, in [0,1]) and ``vqa_per_view``."""

    metric: object
    name: str = DEFAULT_VQA

    def score(self, images: np.ndarray, prompt: str) -> dict:
        from PIL import Image

        with tempfile.TemporaryDirectory(prefix="radmesh-vqa-") as d:
            paths = []
            for i, im in enumerate(np.asarray(images, np.uint8)):
                p = Path(d) / f"view{i:02d}.png"
                Image.fromarray(im).save(p)
                paths.append(str(p))
            s = self.metric(images=paths, texts=[prompt])
        per = np.asarray(s.detach().cpu().numpy() if hasattr(s, "detach") else s, np.float64).reshape(len(paths), -1)[:, 0]
        return {"vqa_score": float(per.mean()), "vqa_per_view": per.tolist(), "vqa_model": self.name}


def vqa_views(vertices: np.ndarray, faces: np.ndarray, *, resolution: int = VQA_RESOLUTION,
              renderer: str = "builtin") -> np.ndarray:
    """The paper's 16 VQA views of a mesh: elevations 30/60° × azimuths 0..315° step 45°, rendered
    like :func:`radmesh.evaluate.clip.clip_views` (same framing, shading and ``renderer`` choice).

    Parameters
    ----------
    vertices : (V,3) float array; faces : (F,3) int array.
    resolution : image side in pixels (336 default).
    renderer : ``"builtin"`` or ``"radmesh"`` (see ``clip_views``).

    Returns
    -------
    (16, resolution, resolution, 3) uint8, elevation-major (8 views at 30°, then 8 at 60°).

    Example
    -------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(2)
    >>> vqa_views(s.vertices, s.faces, resolution=32).shape
    (16, 32, 32, 3)
    """
    from radmesh.evaluate.clip import clip_views

    return clip_views(vertices, faces, resolution=resolution, renderer=renderer, elevations=VQA_ELEVATIONS,
                      azimuths=VQA_AZIMUTHS)


def load_vqa(model: str = DEFAULT_VQA, *, device: str = "cpu") -> VqaScorer:
    """Build the VQA scorer, or raise :class:`GuidanceUnavailable` saying why it cannot run here."""
    try:
        import t2v_metrics  # type: ignore[import-not-found]
    except ImportError:
        raise GuidanceUnavailable(
            f"VQA score not computed: it needs CLIP-FlanT5 ({model}, 11B parameters, ~45 GB of weights, a GPU "
            "with >= 40 GB) through the `t2v_metrics` package, which is not installed (pip install t2v-metrics; it "
            "also needs torchvision matching your torch).") from None
    if not _weights_cached(model):
        raise GuidanceUnavailable(
            f"VQA score not computed: the {model} weights are not in your Hugging Face cache "
            f"(huggingface-cli download {_HUB_IDS.get(model, model)}).")
    try:
        metric = t2v_metrics.VQAScore(model=model, device=device)
    except Exception as e:  # third-party loader: report any failure as "unavailable", with its message
        raise GuidanceUnavailable(f"VQA score not computed: t2v_metrics could not load {model}: {e}") from None
    return VqaScorer(metric, name=model)
