"""``encode_prompts``: many prompts, one text-encoder load, the embeddings a guidance would build."""

from __future__ import annotations

import pytest
import torch

from tests.machine import require

require("diffusers", "the [text] extra is not installed")

from radmesh.errors import ConfigError  # noqa: E402
from radmesh.guidance import encode_prompts, hub, make_guidance  # noqa: E402
from radmesh.guidance.tiny import make_tiny_if, make_tiny_sd  # noqa: E402


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """Tiny IF stage I and SD pipelines saved as local model folders (loaded with from_pretrained)."""
    d = tmp_path_factory.mktemp("models")
    make_tiny_if(seed=0, stage2=False)[0].save_pretrained(d / "if-i")
    make_tiny_sd(seed=0).save_pretrained(d / "sd")
    return d


@pytest.fixture
def offline(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    torch.set_num_threads(1)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["csd", "sds"])
def test_one_load_for_many_prompts_and_the_guidances_own_embeddings(saved, offline, tmp_path, monkeypatch, kind):
    model = str(saved / ("if-i" if kind == "csd" else "sd"))
    model_opt = {"csd": {"stage1_model": model, "stage2_schedule": "0"}, "sds": {"sd_model": model}}[kind]
    texts = ["a cow", "a cow with wings", "", "a cow"]
    loads = []
    real = hub.load_pretrained
    monkeypatch.setattr(hub, "load_pretrained", lambda *a, **k: loads.append(k) or real(*a, **k))
    got = encode_prompts(kind, model, texts, device="cpu", cache_dir=tmp_path / "emb")
    assert len(loads) == 1 and loads[0].get("unet", "absent") is None  # the text encoder alone
    assert len(got) == 4 and torch.equal(got[0], got[3]) and not torch.equal(got[0], got[1])
    assert all(e.dtype == torch.float32 and e.device.type == "cpu" for e in got)
    # a guidance built in a fresh cache encodes its prompt itself: the same numbers, bit for bit
    for text, e in zip(texts[:2], got[:2]):
        g = make_guidance(kind, prompt=text, device="cpu", cache_dir=tmp_path / f"fresh-{len(loads)}", **model_opt)
        assert torch.equal(g.cond.float().reshape(e.shape), e) and torch.equal(g.uncond.float().reshape(got[2].shape),
                                                                              got[2])
    # everything cached: nothing is loaded again
    n = len(loads)
    again = encode_prompts(kind, model, ["a cow with wings", ""], device="cpu", cache_dir=tmp_path / "emb")
    assert len(loads) == n and torch.equal(again[0], got[1]) and torch.equal(again[1], got[2])
    # and a guidance built on that cache loads its models without a text encoder
    make_guidance(kind, prompt="a cow with wings", device="cpu", cache_dir=tmp_path / "emb", **model_opt)
    assert loads[-1].get("text_encoder", "absent") is None


def test_only_text_guidances_have_an_encoder(tmp_path):
    with pytest.raises(ConfigError, match="'target' has no text encoder"):
        encode_prompts("target", "x", ["a cow"], cache_dir=tmp_path)
