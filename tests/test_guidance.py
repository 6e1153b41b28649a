"""Text guidances (CSD with DeepFloyd IF, SDS with Stable Diffusion) on tiny random models, offline.

Nothing is downloaded: the UNets, schedulers, T5/CLIP and tokenizer are built in
``radmesh.guidance.tiny`` and put into real diffusers pipelines.
"""

from __future__ import annotations

import sys

import pytest
import torch
import torch.nn.functional as Fn

from tests.machine import require

require("diffusers", "the [text] extra (diffusers) is not installed on this machine")

from radmesh.errors import ConfigError, GuidanceUnavailable  # noqa: E402
from radmesh.guidance import OPTION_NAMES, available_guidance, make_guidance  # noqa: E402
from radmesh.guidance import hub  # noqa: E402
from radmesh.guidance.base import add_noise, sds_loss  # noqa: E402
from radmesh.guidance.csd import CSDConfig, CSDGuidance  # noqa: E402
from radmesh.guidance.sds import SDSConfig, SDSGuidance  # noqa: E402
from radmesh.guidance.tiny import make_tiny_if, make_tiny_sd  # noqa: E402


@pytest.fixture(autouse=True)
def _offline(monkeypatch, tmp_path_factory):
    home = tmp_path_factory.mktemp("hf_home")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(home))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.delenv("HUGGINGFACE_HUB_CACHE", raising=False)
    monkeypatch.delenv("RADMESH_CACHE", raising=False)
    torch.set_num_threads(2)


@pytest.fixture(scope="module")
def tiny_if_and_embeds():
    s1, s2 = make_tiny_if(seed=0)
    # embeddings from the tiny pipeline's genuine encode_prompt (guidances built from these
    # shared pipelines get them injected, since building frees the pipeline's encoder)
    c, _ = s1.encode_prompt("a 3d render of a cow", do_classifier_free_guidance=False, device="cpu")
    u, _ = s1.encode_prompt("blurry", do_classifier_free_guidance=False, device="cpu")
    return (s1, s2), (c, u)


@pytest.fixture(scope="module")
def tiny_if(tiny_if_and_embeds):
    return tiny_if_and_embeds


@pytest.fixture(scope="module")
def csd_embeds(tiny_if_and_embeds):
    return tiny_if_and_embeds[1]


def _csd(tiny_if, tmp_path, **kw):
    (s1, s2), emb = tiny_if
    opts = dict(prompt="a 3d render of a cow", negative_prompt="blurry", pipelines=(s1, s2), device="cpu",
                seed=3, cache_dir=tmp_path / "emb", stage2_size=64, text_embeddings=emb)
    opts.update(kw)
    return make_guidance("csd", **opts)


class FakeUNet(torch.nn.Module):
    """Returns ε_c = a for the conditional half, ε_u = b for the unconditional half (6 channels,
    the last 3 garbage), and records its inputs."""

    def __init__(self, a: float, b: float):
        super().__init__()
        self.a, self.b = a, b
        self.calls = []

    def forward(self, sample, timestep, encoder_hidden_states=None, class_labels=None, return_dict=True):
        self.calls.append(dict(sample=sample.clone(), timestep=timestep.clone(),
                               class_labels=None if class_labels is None else class_labels.clone(),
                               emb=encoder_hidden_states.clone()))
        n = sample.shape[0] // 2
        out = torch.empty(sample.shape[0], 6, *sample.shape[2:])
        out[:n, :3], out[n:, :3] = self.a, self.b
        out[:, 3:] = 1e6
        return (out,)


def _sched():
    from radmesh.guidance.tiny import _if_scheduler

    return _if_scheduler(1.5)


def _emb():
    return torch.randn(1, 77, 8), torch.randn(1, 77, 8)


# --------------------------------------------------------------------------------------------
# CSD
# --------------------------------------------------------------------------------------------

def test_sds_trick_gradient_is_g_over_B():
    x = torch.randn(5, 3, 8, 8, requires_grad=True)
    g = torch.randn(5, 3, 8, 8)
    sds_loss(x, g).backward()
    assert torch.allclose(x.grad, g / 5, atol=1e-7, rtol=0)


def test_csd_stage1_gradient_wrt_image_is_g_over_B(tiny_if, tmp_path, csd_embeds):
    guid = _csd(tiny_if, tmp_path, stage2_schedule="0", resize_to=None, stage1_weight=0.5)
    B = 3
    x = torch.rand(B, 3, 64, 64, generator=torch.Generator().manual_seed(0), requires_grad=True)
    loss = guid.loss(x, epoch=1, cameras=None)
    loss.backward()
    d = guid.last_draws["stage1"]
    # recompute g from the UNet directly: the paper's CFG form, eps channels only, w = 1 - abar
    z0 = 2 * x.detach() - 1
    ab = guid.sched1.alphas_cumprod[d["t"]].view(B, 1, 1, 1)
    zt = ab.sqrt() * z0 + (1 - ab).sqrt() * d["noise"]
    c, u = csd_embeds
    with torch.no_grad():
        out = guid.unet1(torch.cat([zt, zt]), torch.cat([d["t"], d["t"]]),
                         encoder_hidden_states=torch.cat([c.expand(B, -1, -1), u.expand(B, -1, -1)])).sample
    ec, eu = out[:B, :3], out[B:, :3]
    g = (1 - ab) * (ec + 100.0 * (ec - eu) - d["noise"])
    # z0 = 2x - 1 (the 64->64 bilinear resize is the identity), weight 0.5: dL/dx = 0.5 * 2 g / B
    err = (x.grad - 0.5 * 2 * g / B).abs().max().item()
    assert err < 1e-5 * max(1.0, g.abs().max().item() / B)
    assert x.grad.abs().max() > 0
    assert guid.last_terms["stage2"] == 0.0
    assert abs(guid.last_terms["stage1"] - 0.5 * 0.5 * float((g ** 2).sum()) / B) < 1e-3 * guid.last_terms["stage1"]


def test_csd_cfg_form_and_variance_channels_dropped():
    a, b, s = 0.3, -0.2, 7.0
    unet = FakeUNet(a, b)
    sched = _sched()
    guid = CSDGuidance(stage1_unet=unet, stage1_scheduler=sched, text_embeddings=_emb(),
                       config=CSDConfig(guidance_scale=s), seed=0)
    z0 = torch.zeros(4, 3, 64, 64)
    g = guid.stage1_gradient(z0)
    d = guid.last_draws["stage1"]
    w = (1 - sched.alphas_cumprod[d["t"]]).view(4, 1, 1, 1)
    expect = w * ((a + s * (a - b)) - d["noise"])
    assert torch.allclose(g, expect, atol=1e-6)
    # text embeddings first, negative second; same noisy image and timestep in both halves
    call = unet.calls[-1]
    assert torch.equal(call["emb"][:4], guid.cond.expand(4, -1, -1))
    assert torch.equal(call["emb"][4:], guid.uncond.expand(4, -1, -1))
    assert torch.equal(call["sample"][:4], call["sample"][4:])
    assert torch.equal(call["timestep"], torch.cat([d["t"], d["t"]]))
    assert call["class_labels"] is None


def test_csd_grad_clip_and_nan_to_num():
    unet = FakeUNet(float("nan"), 0.0)
    guid = CSDGuidance(stage1_unet=unet, stage1_scheduler=_sched(), text_embeddings=_emb(), seed=0)
    assert torch.equal(guid.stage1_gradient(torch.zeros(2, 3, 8, 8)), torch.zeros(2, 3, 8, 8))
    unet = FakeUNet(5.0, -5.0)
    guid = CSDGuidance(stage1_unet=unet, stage1_scheduler=_sched(), text_embeddings=_emb(),
                       config=CSDConfig(grad_clip=0.25), seed=0)
    g = guid.stage1_gradient(torch.zeros(2, 3, 8, 8))
    assert g.abs().max().item() == pytest.approx(0.25)


def test_csd_timestep_range():
    guid = CSDGuidance(stage1_unet=FakeUNet(0, 0), stage1_scheduler=_sched(), text_embeddings=_emb(), seed=0)
    guid.stage1_gradient(torch.zeros(20000, 3, 1, 1))
    t = guid.last_draws["stage1"]["t"]
    assert (t.min().item(), t.max().item()) == (20, 980)
    assert len(torch.unique(t)) == 961
    assert abs(t.float().mean().item() - 500.0) < 5.0
    guid = CSDGuidance(stage1_unet=FakeUNet(0, 0), stage1_scheduler=_sched(), text_embeddings=_emb(),
                       config=CSDConfig(t_range=(0.5, 0.5)), seed=0)
    guid.stage1_gradient(torch.zeros(50, 3, 1, 1))
    assert torch.all(guid.last_draws["stage1"]["t"] == 500)


def test_csd_stage2_class_label_condition_and_gradient():
    a, b, s = 0.1, 0.4, 3.0
    u1, u2 = FakeUNet(0.0, 0.0), FakeUNet(a, b)
    sched = _sched()
    guid = CSDGuidance(stage1_unet=u1, stage1_scheduler=sched, stage2_unet=u2, stage2_scheduler=sched,
                       text_embeddings=_emb(), config=CSDConfig(guidance_scale=s, stage2_schedule="1.0",
                                                                resize_to=None, stage2_size=32), seed=5)
    B = 2
    x = torch.rand(B, 3, 32, 32, requires_grad=True)
    guid.loss(x, epoch=1).backward()
    d = guid.last_draws["stage2"]
    call = u2.calls[-1]
    assert call["sample"].shape == (2 * B, 6, 32, 32)
    assert torch.equal(call["class_labels"], torch.cat([d["s"], d["s"]]))
    assert torch.equal(call["timestep"], torch.cat([d["t"], d["t"]]))
    assert not torch.equal(d["s"], d["t"])  # independent draws
    I = 2 * x.detach() - 1
    z0 = Fn.interpolate(I, size=(64, 64), mode="bilinear", align_corners=False)
    up = Fn.interpolate(z0, size=(32, 32), mode="bilinear", align_corners=True)  # as IFSuperResolutionPipeline
    zs = add_noise(up, d["noise_s"], d["s"], sched.alphas_cumprod.float())
    xt = add_noise(I, d["noise_t"], d["t"], sched.alphas_cumprod.float())
    assert torch.allclose(call["sample"][:B, 3:], zs, atol=1e-6)
    assert torch.allclose(call["sample"][:B, :3], xt, atol=1e-6)
    # total gradient = stage-I part (through the 64² resize) + stage-II part g2/B on x0 = 2x-1
    w2 = (1 - sched.alphas_cumprod[d["t"]]).view(B, 1, 1, 1)
    g2 = w2 * ((a + s * (a - b)) - d["noise_t"])
    d1 = guid.last_draws["stage1"]
    w1 = (1 - sched.alphas_cumprod[d1["t"]]).view(B, 1, 1, 1)
    g1 = w1 * (0.0 - d1["noise"])
    xs = x.detach().clone().requires_grad_(True)
    z = Fn.interpolate(2 * xs - 1, size=(64, 64), mode="bilinear", align_corners=False)
    (z * g1).sum().div(B).backward()
    expect = xs.grad + 2 * g2 / B  # the condition z_s carries no gradient
    assert (x.grad - expect).abs().max().item() < 1e-5


def test_csd_stage2_schedule_weights_and_skipping():
    u2 = FakeUNet(0.2, 0.1)
    sched = _sched()
    guid = CSDGuidance(stage1_unet=FakeUNet(0, 0), stage1_scheduler=sched, stage2_unet=u2, stage2_scheduler=sched,
                       text_embeddings=_emb(), config=CSDConfig(stage2_schedule="0.0>1.0:11", stage2_size=16), seed=0)
    x = torch.rand(2, 3, 32, 32)
    guid.loss(x, epoch=1)
    assert guid.last_terms["stage2"] == 0.0 and len(u2.calls) == 0  # weight 0: not even evaluated
    state = guid.rng_state()
    guid.loss(x, epoch=6)  # w = 0.5
    half = guid.last_terms["stage2"]
    guid.set_rng_state(state)
    guid.loss(x, epoch=11)  # w = 1.0, same draws
    assert half > 0 and guid.last_terms["stage2"] == pytest.approx(2 * half, rel=1e-6)
    guid.set_rng_state({k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in state.items()})
    guid.loss(x, epoch=500)  # held at the end value (state restored from numpy, as from an npz)
    assert guid.last_terms["stage2"] == pytest.approx(2 * half, rel=1e-6)


def test_csd_stage2_not_loaded_when_schedule_zero(tiny_if, tmp_path):
    (s1, _), emb = tiny_if
    guid = make_guidance("csd", prompt="a cow", pipelines=(s1, None), device="cpu", text_embeddings=emb,
                         stage2_schedule="0.0")
    assert not guid.has_stage2
    with pytest.raises(ConfigError, match="stage-II pipeline"):
        make_guidance("csd", prompt="a cow", pipelines=(s1, None), device="cpu", text_embeddings=emb,
                      stage2_schedule="0.0>0.25:1000")


def test_csd_real_tiny_pipeline_end_to_end_and_determinism(tiny_if, tmp_path):
    x = torch.rand(1, 3, 96, 96, generator=torch.Generator().manual_seed(1))

    def run(seed):
        guid = _csd(tiny_if, tmp_path, seed=seed, stage2_schedule="0.5", resize_to=80, stage1_size=32,
                    stage2_size=64)
        xi = x.clone().requires_grad_(True)
        loss = guid.loss(xi, epoch=1, cameras=None)
        loss.backward()
        return loss.detach(), xi.grad, guid

    l_a, g_a, guid = run(7)
    l_b, g_b, _ = run(7)
    assert torch.equal(l_a, l_b) and torch.equal(g_a, g_b)
    assert torch.isfinite(g_a).all() and g_a.abs().sum() > 0
    assert set(guid.last_terms) == {"stage1", "stage2"} and guid.last_terms["stage2"] > 0
    assert float(l_a) == pytest.approx(guid.last_terms["stage1"] + guid.last_terms["stage2"], rel=1e-5)
    # rng_state round trip reproduces the next call bit for bit
    st = guid.rng_state()
    l1 = guid.loss(x, epoch=1)
    guid.set_rng_state(st)
    assert torch.equal(guid.loss(x, epoch=1), l1)
    # another seed draws other timesteps and noise
    other = _csd(tiny_if, tmp_path, seed=8, stage2_schedule="0.5", resize_to=80, stage1_size=32, stage2_size=64)
    assert not torch.equal(other.loss(x, epoch=1), l_a)


def test_csd_resize_is_antialiased_bicubic(tiny_if, tmp_path):
    guid = _csd(tiny_if, tmp_path, stage2_schedule="0", resize_to=24)
    x = torch.rand(1, 3, 64, 64)
    ref = Fn.interpolate(x, size=(24, 24), mode="bicubic", align_corners=False, antialias=True) * 2 - 1
    assert torch.equal(guid.preprocess(x), ref)


def test_prompt_embeddings_cached_and_encoder_freed(tmp_path, monkeypatch):
    import radmesh.guidance.csd as csd_mod

    s1, s2 = make_tiny_if(seed=0)
    expect, _ = s1.encode_prompt("a cow", do_classifier_free_guidance=False, device="cpu")
    guid = make_guidance("csd", prompt="a cow", negative_prompt="", pipelines=(s1, s2), device="cpu",
                         cache_dir=tmp_path)
    assert s1.text_encoder is None  # freed after encoding
    assert torch.equal(guid.cond, expect)
    assert len(list(tmp_path.glob("*.pt"))) == 2
    # a second build from identical weights hits the cache: the encoder is never called
    s1b, s2b = make_tiny_if(seed=0)
    monkeypatch.setattr(csd_mod, "encode_if_prompts", lambda *a, **k: pytest.fail("encoder called on a cache hit"))
    guid2 = make_guidance("csd", prompt="a cow", negative_prompt="", pipelines=(s1b, s2b), device="cpu",
                          cache_dir=tmp_path)
    assert torch.equal(guid2.cond, guid.cond) and torch.equal(guid2.uncond, guid.uncond)
    # different weights → different key → no stale hit
    s1c, _ = make_tiny_if(seed=1, stage2=False)
    monkeypatch.undo()
    make_guidance("csd", prompt="a cow", pipelines=(s1c, None), device="cpu", cache_dir=tmp_path, stage2_schedule="0")
    assert len(list(tmp_path.glob("*.pt"))) == 4


def test_embedding_cache_roundtrip(tmp_path):
    cache = hub.EmbeddingCache(tmp_path)
    calls = []

    def enc(texts):
        calls.append(list(texts))
        return [torch.full((1, 77, 4), float(len(t))) for t in texts]

    a = cache.get_or_compute("m", ["ab", "", "ab"], enc)
    b = cache.get_or_compute("m", ["ab", ""], enc)
    assert calls == [["ab", ""]]
    assert float(a[0][0, 0, 0]) == 2.0 and float(b[1][0, 0, 0]) == 0.0
    assert cache.get("other-model", "ab") is None


# --------------------------------------------------------------------------------------------
# Errors and options
# --------------------------------------------------------------------------------------------

def test_missing_weights_message_offline(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path))
    for kind, repo in (("csd", "DeepFloyd/IF-I-XL-v1.0"), ("sds", "stabilityai/stable-diffusion-2-1-base")):
        with pytest.raises(GuidanceUnavailable) as ei:
            make_guidance(kind, prompt="a cow", device="cpu", cache_dir=tmp_path / "emb")
        msg = str(ei.value)
        assert repo in msg and str(tmp_path / "hub") in msg and f"radmesh models download {kind}" in msg
        assert "HF_HUB_OFFLINE" in msg
    av = available_guidance()
    assert "radmesh models download csd" in av["csd"] and "licence" in av["csd"]
    assert "radmesh models download sds" in av["sds"]
    assert set(av) == {"csd", "sds", "target"}


def test_error_translation_gated_oom_and_missing_extra(monkeypatch):
    e = OSError("403 Client Error. DeepFloyd/IF-I-XL-v1.0 is restricted and you are not in the authorized list.")
    msg = str(hub.translate_error(e, "DeepFloyd/IF-I-XL-v1.0", "csd"))
    assert "accept its licence" in msg and "hf auth login" in msg and "HF_TOKEN" in msg
    msg = str(hub.translate_error(torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2 GiB"),
                                  "DeepFloyd/IF-I-XL-v1.0", "csd"))
    assert "cpu_offload" in msg and "IF-I-M-v1.0" in msg and "IF-II-M-v1.0" in msg
    # OOM inside a loss call becomes the same actionable error
    class OOMUNet(FakeUNet):
        def forward(self, *a, **k):
            raise torch.OutOfMemoryError("CUDA out of memory")
    guid = CSDGuidance(stage1_unet=OOMUNet(0, 0), stage1_scheduler=_sched(), text_embeddings=_emb())
    with pytest.raises(GuidanceUnavailable, match="cpu_offload"):
        guid.loss(torch.rand(1, 3, 16, 16), epoch=1)
    monkeypatch.setitem(sys.modules, "sentencepiece", None)
    with pytest.raises(GuidanceUnavailable, match=r"radmesh\[text\]"):
        make_guidance("csd", prompt="a cow", device="cpu")
    assert "radmesh[text]" in available_guidance()["csd"]


def test_option_validation(tiny_if, tmp_path):
    with pytest.raises(ConfigError, match="guidanc_scale"):
        make_guidance("csd", guidanc_scale=3)
    with pytest.raises(ConfigError, match="unknown guidance kind"):
        make_guidance("clip")
    with pytest.raises(ConfigError, match="fp16 does not run on CPU"):
        _csd(tiny_if, tmp_path, dtype="fp16")
    with pytest.raises(ConfigError, match="t_range"):
        _csd(tiny_if, tmp_path, t_range=(0.9, 0.1))
    with pytest.raises(ConfigError, match="stage2_schedule|schedule"):
        _csd(tiny_if, tmp_path, stage2_schedule="0>1")
    with pytest.raises(ConfigError, match="grad_clip"):
        _csd(tiny_if, tmp_path, grad_clip=-1)
    with pytest.raises(ConfigError, match="cpu_offload"):
        _csd(tiny_if, tmp_path, cpu_offload=True, stage2_schedule="0")
    # the run passes every option to every kind: those of other kinds are ignored
    assert {"target", "silhouette_weight", "sd_model", "stage1_model"} <= OPTION_NAMES
    g = _csd(tiny_if, tmp_path, target="x.obj", silhouette_weight=2.0, sd_model="x", dtype="float32",
             stage2_schedule="0")
    assert g.dtype == torch.float32


def test_bf16_on_cpu_runs(tiny_if, tmp_path):
    s1, s2 = make_tiny_if(seed=0)
    g = make_guidance("csd", prompt="a cow", pipelines=(s1, s2), device="cpu", dtype="bf16", cache_dir=tmp_path,
                      stage2_schedule="1.0", stage2_size=32, stage1_size=32, resize_to=None)
    x = torch.rand(1, 3, 32, 32, requires_grad=True)
    g.loss(x, epoch=1).backward()
    assert g.unet1.dtype == torch.bfloat16 and x.grad.dtype == torch.float32 and torch.isfinite(x.grad).all()


# --------------------------------------------------------------------------------------------
# SDS
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_sd():
    return make_tiny_sd(seed=0)


def test_sds_gradient_is_vjp_of_g_over_B(tiny_sd, tmp_path):
    pipe = tiny_sd
    c, _ = pipe.encode_prompt("a lotus", "cpu", 1, False)
    u, _ = pipe.encode_prompt("", "cpu", 1, False)
    guid = SDSGuidance(unet=pipe.unet, vae=pipe.vae, scheduler=pipe.scheduler, text_embeddings=(c, u),
                       config=SDSConfig(guidance_scale=10.0, resize_to=None, sd_resolution=64), seed=2)
    B = 2
    x = torch.rand(B, 3, 64, 64, requires_grad=True)
    guid.loss(x, epoch=1).backward()
    d = guid.last_draws
    xs = x.detach().clone().requires_grad_(True)
    z = guid.encode(xs)
    assert z.shape == (B, 4, 8, 8)
    ab = pipe.scheduler.alphas_cumprod[d["t"]].view(B, 1, 1, 1)
    zt = ab.sqrt() * z.detach() + (1 - ab).sqrt() * d["noise"]
    with torch.no_grad():
        out = pipe.unet(torch.cat([zt, zt]), torch.cat([d["t"], d["t"]]),
                        encoder_hidden_states=torch.cat([c.expand(B, -1, -1), u.expand(B, -1, -1)])).sample
    ec, eu = out[:B], out[B:]
    g = (1 - ab) * (ec + 10.0 * (ec - eu) - d["noise"])
    (z * g).sum().div(B).backward()  # vector-Jacobian product of g/B through the VAE encoder
    scale = xs.grad.abs().max().item()
    assert scale > 0 and (x.grad - xs.grad).abs().max().item() < 1e-5 * max(1.0, scale)


def test_sds_v_prediction_converted_to_eps():
    class V(torch.nn.Module):
        def forward(self, sample, t, encoder_hidden_states=None, return_dict=True):
            return (torch.full_like(sample, 0.5),)

    class Vae(torch.nn.Module):
        class config:  # noqa: N801 - mimics a diffusers config
            scaling_factor = 1.0

    from diffusers import DDPMScheduler

    sched = DDPMScheduler(prediction_type="v_prediction")
    guid = SDSGuidance(unet=V(), vae=Vae(), scheduler=sched, text_embeddings=_emb(),
                       config=SDSConfig(guidance_scale=0.0), seed=0)
    z = torch.randn(3, 4, 4, 4)
    g = guid.gradient(z)
    d = guid.last_draws
    ab = sched.alphas_cumprod[d["t"]].view(3, 1, 1, 1)
    zt = ab.sqrt() * z + (1 - ab).sqrt() * d["noise"]
    eps = ab.sqrt() * 0.5 + (1 - ab).sqrt() * zt
    assert torch.allclose(g, (1 - ab) * (eps - d["noise"]), atol=1e-6)


def test_sds_make_guidance_determinism_and_cache(tmp_path):
    x = torch.rand(1, 3, 48, 48, generator=torch.Generator().manual_seed(0))
    grads = []
    for seed in (4, 4, 5):
        pipe = make_tiny_sd(seed=0)
        guid = make_guidance("sds", prompt="a lotus", pipeline=pipe, device="cpu", seed=seed, cache_dir=tmp_path,
                             sd_resolution=64, resize_to=32)
        assert pipe.text_encoder is None
        xi = x.clone().requires_grad_(True)
        guid.loss(xi, epoch=1).backward()
        grads.append(xi.grad)
        assert set(guid.last_terms) == {"sds"}
    assert torch.equal(grads[0], grads[1]) and not torch.equal(grads[0], grads[2])
    assert len(list(tmp_path.glob("*.pt"))) == 2
