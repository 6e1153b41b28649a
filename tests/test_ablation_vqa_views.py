"""VQA's own 16 evaluation views (elevations 30° and 60° × 8 azimuths), not CLIP's 32."""

from __future__ import annotations

import numpy as np
import trimesh

from radmesh.evaluate.cameras import CLIP_AZIMUTHS, CLIP_ELEVATIONS, VQA_AZIMUTHS, VQA_ELEVATIONS
from radmesh.evaluate.clip import clip_views
from radmesh.evaluate.vqa import VqaScorer, vqa_views


def test_vqa_views_are_the_papers_16():
    assert VQA_ELEVATIONS == (30.0, 60.0)
    assert VQA_AZIMUTHS == tuple(float(a) for a in range(0, 360, 45))
    m = trimesh.creation.box(extents=(1.0, 0.6, 0.3))        # asymmetric: every view differs
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    vqa = vqa_views(V, F, resolution=48)
    clip = clip_views(V, F, resolution=48)
    assert vqa.shape == (16, 48, 48, 3) and vqa.dtype == np.uint8
    assert clip.shape == (32, 48, 48, 3)
    # same look and framing as the CLIP views: the 30° and 60° rows of CLIP's grid, pixel for pixel
    i30, i60 = CLIP_ELEVATIONS.index(30.0), CLIP_ELEVATIONS.index(60.0)
    n = len(CLIP_AZIMUTHS)
    assert np.array_equal(vqa[:8], clip[i30 * n:(i30 + 1) * n])
    assert np.array_equal(vqa[8:], clip[i60 * n:(i60 + 1) * n])
    # and not CLIP's 15° row
    assert not np.array_equal(vqa[:8], clip[:8])
    assert all(not np.array_equal(vqa[k], vqa[k + 1]) for k in range(15))


class _MeanBrightness:
    """A stand-in VQA metric with t2v_metrics' call signature: one score per image path."""

    def __call__(self, images, texts):
        from PIL import Image

        return np.asarray([[np.asarray(Image.open(p), np.float64).mean() / 255.0] for p in images])


def test_vqa_scorer_scores_every_view():
    m = trimesh.creation.icosphere(2)
    views = vqa_views(m.vertices, m.faces, resolution=32)
    out = VqaScorer(_MeanBrightness()).score(views, "a ball")
    assert len(out["vqa_per_view"]) == 16
    assert np.allclose(out["vqa_per_view"], views.reshape(16, -1).mean(1) / 255.0)
    assert out["vqa_score"] == float(np.mean(out["vqa_per_view"]))
