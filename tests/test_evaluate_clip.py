"""CLIP score path with a tiny random CLIPModel and an offline byte-level tokenizer; missing weights."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch
import trimesh

from radmesh.errors import GuidanceUnavailable
from radmesh.evaluate import CLIP_AZIMUTHS, CLIP_ELEVATIONS, ClipScorer, clip_views, load_clip, load_vqa


def tiny_clip(seed: int = 0):
    """A random 2-layer CLIP (32-px images) and a byte-level CLIP tokenizer built offline."""
    from tokenizers import pre_tokenizers
    from transformers import CLIPConfig, CLIPModel, CLIPTokenizer

    chars = sorted(pre_tokenizers.ByteLevel.alphabet())
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in chars:
        vocab[c] = len(vocab)
    for c in chars:
        vocab[c + "</w>"] = len(vocab)
    tok = CLIPTokenizer(vocab=vocab, merges=[])
    cfg = CLIPConfig(
        text_config=dict(vocab_size=len(vocab), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                         num_attention_heads=2, max_position_embeddings=77, bos_token_id=0, eos_token_id=1,
                         pad_token_id=1),
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                           image_size=32, patch_size=8),
        projection_dim=16)
    torch.manual_seed(seed)
    return CLIPModel(cfg).eval(), tok


@pytest.fixture(scope="module")
def scorer():
    m, t = tiny_clip()
    return ClipScorer(m, t, name="tiny-random")


def test_clip_views_are_the_papers_32_views():
    s = trimesh.creation.icosphere(2)
    views = clip_views(s.vertices, s.faces, resolution=64)
    assert views.shape == (32, 64, 64, 3) and views.dtype == np.uint8
    assert len(CLIP_ELEVATIONS) * len(CLIP_AZIMUTHS) == 32
    # a sphere covers the centre of every view; the corners stay white background
    assert (views[:, 32, 32] < 250).all() and (views[:, 0, 0] == 255).all()


def test_clip_score_end_to_end_with_tiny_random_weights(scorer, tmp_path):
    box = trimesh.creation.box()
    views = clip_views(box.vertices, box.faces, resolution=224)
    r = scorer.score(views, "a gray cube")
    assert -100.0 <= r["clip_score"] <= 100.0 and len(r["clip_per_view"]) == 32
    assert r["clip_score"] == pytest.approx(np.mean(r["clip_per_view"]), abs=1e-9)
    # the score is 100·cos of the embeddings: recompute it from the model outputs by hand
    px = scorer._pixels(views[:3])
    tok = scorer.tokenizer(["a gray cube"], return_tensors="pt")
    with torch.no_grad():
        o = scorer.model(pixel_values=px, input_ids=tok["input_ids"], attention_mask=tok["attention_mask"])
    cos = torch.nn.functional.cosine_similarity(o.image_embeds, o.text_embeds, dim=-1) * 100
    np.testing.assert_allclose(r["clip_per_view"][:3], cos.numpy(), atol=1e-4)
    assert scorer.score(views, "a purple dragon")["clip_score"] != r["clip_score"]
    # the saved checkpoint loads through load_clip (local folder, no network) and scores identically
    scorer.model.save_pretrained(tmp_path / "clip")
    scorer.tokenizer.save_pretrained(tmp_path / "clip")
    loaded = load_clip(tmp_path / "clip")
    assert loaded.image_size == 32
    assert loaded.score(views, "a gray cube")["clip_per_view"] == pytest.approx(r["clip_per_view"], abs=1e-5)


def test_missing_weights_raise_a_clean_actionable_error(tmp_path):
    with pytest.raises(GuidanceUnavailable, match="huggingface-cli download openai/clip-vit-base-patch32"):
        load_clip(tmp_path / "no-such-folder")
    with pytest.raises(GuidanceUnavailable, match="not available locally"):
        load_clip("radmesh-tests/no-such-clip-model")
    (tmp_path / "empty").mkdir()
    with pytest.raises(GuidanceUnavailable, match="config.json"):
        load_clip(tmp_path / "empty")


def test_empty_prompt_and_bad_images_are_rejected(scorer):
    with pytest.raises(GuidanceUnavailable, match="prompt"):
        scorer.score(np.zeros((1, 32, 32, 3), np.uint8), "  ")
    from radmesh.errors import RenderError
    with pytest.raises(RenderError, match="shape"):
        scorer.score(np.zeros((32, 32, 3), np.uint8), "x")


def test_vqa_says_why_it_is_not_computed():
    if importlib.util.find_spec("t2v_metrics") is not None:   # the [test] extra never installs it
        pytest.skip("t2v_metrics is installed on this machine; the unavailable path cannot be exercised")
    with pytest.raises(GuidanceUnavailable, match="t2v_metrics"):
        load_vqa()


def test_clip_views_through_the_runs_renderer_match_the_builtin_framing():
    s = trimesh.creation.icosphere(2)
    a = clip_views(s.vertices, s.faces, resolution=48, renderer="radmesh")
    b = clip_views(s.vertices, s.faces, resolution=48)
    assert a.shape == b.shape == (32, 48, 48, 3) and a.dtype == np.uint8
    cover_a, cover_b = (a < 250).any(-1).mean((1, 2)), (b < 250).any(-1).mean((1, 2))
    # same cameras: the silhouettes cover the same share of every view (within AA/edge pixels)
    np.testing.assert_allclose(cover_a, cover_b, atol=0.03)
    assert (a[:, 0, 0] >= 250).all() and (a[:, 24, 24] < 250).all()
    from radmesh.errors import RenderError
    with pytest.raises(RenderError, match="unknown renderer"):
        clip_views(s.vertices, s.faces, renderer="nope")
