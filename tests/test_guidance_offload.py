"""The device-dependent parts of the text guidances, on the CPU with tiny models: accelerate's
offload hooks and their order, where the one-off prompt encode runs, the refusals and the OOM
advice, and the import that used to print transformers' torchvision warning.

The meta device stands in for a GPU where a device other than the encoder's is needed: any copy of
a meta tensor to the host fails, so a value computed there could not be returned by mistake.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from tests.machine import require

require("diffusers", "the [text] extra (diffusers) is not installed on this machine")
require("accelerate", "the [text] extra (accelerate) is not installed on this machine")

from radmesh.errors import ConfigError  # noqa: E402

META = torch.device("meta")
from radmesh.guidance import hub, make_guidance  # noqa: E402
from radmesh.guidance.csd import CSDConfig, CSDGuidance  # noqa: E402
from radmesh.guidance.offload import check_offload, offload_models, parse_offload  # noqa: E402
from radmesh.guidance.tiny import _if_scheduler, make_tiny_if, make_tiny_sd, make_tiny_t5, tiny_if_unet  # noqa: E402


@pytest.fixture(autouse=True)
def _offline(monkeypatch, tmp_path_factory):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path_factory.mktemp("hf_home")))
    monkeypatch.delenv("RADMESH_CACHE", raising=False)
    torch.set_num_threads(2)


def _unets(seed: int = 0):
    return tiny_if_unet(1, seed=seed), tiny_if_unet(2, seed=seed + 1)


def _csd(u1, u2, offload=None) -> CSDGuidance:
    g = torch.Generator().manual_seed(0)
    emb = (torch.randn(1, 77, 32, generator=g), torch.randn(1, 77, 32, generator=g))
    return CSDGuidance(stage1_unet=u1, stage1_scheduler=_if_scheduler(1.5), stage2_unet=u2,
                       stage2_scheduler=_if_scheduler(1.0), text_embeddings=emb, seed=4, offload=offload,
                       config=CSDConfig(stage2_schedule="1.0", resize_to=None, stage2_size=32))


def _loss_and_grad(guid: CSDGuidance):
    x = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(1), requires_grad=True)
    loss = guid.loss(x, epoch=1)
    loss.backward()
    return loss.detach(), x.grad


# --------------------------------------------------------------------------------------------
# offload hooks
# --------------------------------------------------------------------------------------------

def test_model_offload_chains_the_two_stages_in_a_ring():
    from accelerate.hooks import CpuOffload

    u1, u2 = _unets()
    off = offload_models([u1, u2], "model", torch.device("cpu"))
    assert off.mode == "model" and [h.model for h in off.hooks] == [u1, u2]
    h1, h2 = u1._hf_hook, u2._hf_hook
    assert isinstance(h1, CpuOffload) and isinstance(h2, CpuOffload)
    # before stage I's forward stage II goes back to the host, and before stage II's stage I does
    assert h1.prev_module_hook.model is u2
    assert h2.prev_module_hook.model is u1
    assert h1.execution_device == h2.execution_device == torch.device("cpu")
    assert all(p.device.type == "cpu" for u in (u1, u2) for p in u.parameters())


@pytest.mark.parametrize("run", [0, 1])
def test_model_offload_moves_the_other_stage_off_before_each_forward(run):
    """Stage I's forward first sends stage II back to the host, and stage II's sends stage I. The
    other UNet is put on the meta device to stand for "resident on the GPU", and each hook's
    offload is recorded (accelerate only offloads a model that is not on the host)."""
    unets = list(_unets())
    off = offload_models(unets, "model", torch.device("cpu"))
    events = []
    names = ("I", "II")
    for name, h in zip(names, off.hooks):
        h.offload = (lambda n: lambda: events.append(f"offload {n}"))(name)
    for name, u in zip(names, unets):
        u.conv_in.register_forward_pre_hook((lambda n: lambda m, a: events.append(f"run {n}"))(name))
    other = unets[1 - run]
    other.to(META)
    u = unets[run]
    x = torch.randn(1, u.config.in_channels, 32, 32)
    kw = {"class_labels": torch.tensor([5])} if run == 1 else {}
    u(x, torch.tensor([10]), encoder_hidden_states=torch.randn(1, 77, 32), **kw)
    assert events == [f"offload {names[1 - run]}", f"run {names[run]}"]


def test_model_offload_of_one_unet_releases_it_after_each_loss():
    u1, _ = _unets()
    off = offload_models([u1], "model", torch.device("cpu"))
    assert u1._hf_hook.prev_module_hook is None  # a ring of one
    released = []
    inner = off.hooks[0].offload
    off.hooks[0].offload = lambda: (released.append(True), inner())[1]
    guid = CSDGuidance(stage1_unet=u1, stage1_scheduler=_if_scheduler(1.5), text_embeddings=(
        torch.randn(1, 77, 32), torch.randn(1, 77, 32)), config=CSDConfig(stage2_schedule="0", resize_to=None),
        offload=off)
    guid.loss(torch.rand(1, 3, 32, 32), epoch=1)
    guid.loss(torch.rand(1, 3, 32, 32), epoch=2)
    assert released == [True, True]


def test_hooked_unets_compute_what_plain_ones_do():
    ref = _loss_and_grad(_csd(*_unets()))
    u1, u2 = _unets()
    hooked = _loss_and_grad(_csd(u1, u2, offload_models([u1, u2], "model", torch.device("cpu"))))
    assert torch.equal(ref[0], hooked[0]) and torch.equal(ref[1], hooked[1])


def test_sequential_offload_keeps_the_weights_off_the_module():
    ref = _loss_and_grad(_csd(*_unets()))
    u1, u2 = _unets()
    off = offload_models([u1, u2], "sequential", torch.device("cpu"))
    assert off.mode == "sequential" and off.hooks == []
    # the weights live in accelerate's host copy; the modules hold only meta placeholders
    assert {p.device.type for u in (u1, u2) for p in u.parameters()} == {"meta"}
    out = _loss_and_grad(_csd(u1, u2, off))
    assert torch.allclose(out[0], ref[0], rtol=1e-6) and torch.allclose(out[1], ref[1], rtol=1e-5, atol=1e-8)
    assert {p.device.type for u in (u1, u2) for p in u.parameters()} == {"meta"}


def test_offload_options_are_validated():
    assert parse_offload(False) is None and parse_offload(None) is None
    assert parse_offload(True) == "model" and parse_offload("sequential") == "sequential"
    with pytest.raises(ConfigError, match="cpu_offload"):
        parse_offload("layers")
    cuda = torch.device("cuda")  # a device object only; nothing runs on it
    check_offload("model", cuda, False)
    check_offload(None, cuda, True)
    with pytest.raises(ConfigError, match="torch_compile.*cpu_offload.*cannot be combined"):
        check_offload("model", cuda, True)
    with pytest.raises(ConfigError, match="torch_compile.*cpu_offload"):
        check_offload("sequential", cuda, True)
    with pytest.raises(ConfigError, match="needs a CUDA device"):
        check_offload("model", torch.device("cpu"), False)


def test_oom_advice_matches_the_offload_in_use():
    none = hub.oom_message("csd", "CUDA out of memory. Tried to allocate 2 GiB", None)
    assert "cpu_offload=True" in none and "'sequential'" in none and "IF-I-M" in none
    model = hub.oom_message("csd", "oom", "model")
    assert "cpu_offload=True" not in model and "'sequential'" in model and "with cpu_offload='model'" in model
    seq = hub.oom_message("csd", "oom", "sequential")
    assert "cpu_offload=True" not in seq and "set cpu_offload='sequential'" not in seq and "IF-I-M" in seq
    assert "UNet then leaves the GPU" in hub.oom_message("sds", "oom")


# --------------------------------------------------------------------------------------------
# where the prompt encode runs
# --------------------------------------------------------------------------------------------

def test_encode_runs_on_the_encoders_own_device():
    t5 = make_tiny_t5()
    seen = []

    def encode(dev):
        seen.append(dev)
        return [t5(torch.tensor([[3, 4, 1]], device=dev)).last_hidden_state]

    # the run's device is not the encoder's (meta stands in for an offload run's GPU here)
    out = hub.encode_with(t5, torch.device("meta"), encode)
    assert seen == [torch.device("cpu")] and out[0].device.type == "cpu"
    assert torch.isfinite(out[0]).all()


def test_sds_and_csd_build_encode_an_uncached_prompt_where_the_encoder_is(tmp_path):
    sd = make_tiny_sd(seed=0)
    ref = sd.encode_prompt("a cow", "cpu", 1, False)[0]
    guid = make_guidance("sds", prompt="a cow", pipeline=sd, device="meta", cache_dir=tmp_path / "sd")
    assert guid.device == torch.device("meta") and guid.cond.device.type == "meta"
    cached = hub.EmbeddingCache(tmp_path / "sd")
    assert len(list((tmp_path / "sd").glob("*.pt"))) == 2
    key = next(iter(torch.load(p)["model"] for p in (tmp_path / "sd").glob("*.pt")))
    assert torch.equal(cached.get(key, "a cow"), ref.float())

    s1, s2 = make_tiny_if(seed=0)
    ref1, _ = s1.encode_prompt("a cow", do_classifier_free_guidance=False, device="cpu")
    guid = make_guidance("csd", prompt="a cow", pipelines=(s1, s2), device="meta", cache_dir=tmp_path / "if")
    assert s1.text_encoder is None  # freed right after the encode
    key = next(iter(torch.load(p)["model"] for p in (tmp_path / "if").glob("*.pt")))
    assert torch.equal(hub.EmbeddingCache(tmp_path / "if").get(key, "a cow"), ref1.float())
    assert next(guid.unet1.parameters()).device.type == "meta"


def test_host_encode_casts_fp16_to_fp32_and_uses_every_thread():
    t5 = make_tiny_t5().to(torch.float16)
    seen = []

    def encode(dev):
        seen.append((dev, t5.dtype, torch.get_num_threads()))
        return [torch.zeros(1)]

    torch.set_num_threads(1)  # as in the viewer's worker
    try:
        hub.encode_with(t5, torch.device("cpu"), encode)
        assert seen == [(torch.device("cpu"), torch.float32, max(1, os.cpu_count() or 1))]
        assert torch.get_num_threads() == 1  # restored
    finally:
        torch.set_num_threads(2)


# --------------------------------------------------------------------------------------------
# the transformers warning on the text-guided path
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_text_guided_run_prints_only_its_own_message(tmp_path):
    """`radmesh run --guidance csd` without the weights: the one line a user needs, no transformers
    warning about torchvision before it."""
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_HOME=str(tmp_path / "hf"))
    r = subprocess.run([sys.executable, "-m", "radmesh.cli", "run", os.path.join(repo, "assets", "spot.obj"),
                        "--prompt", "a cow with wings", "--guidance", "csd", "--epochs", "1", "--device", "cpu",
                        "--out", str(tmp_path / "run")], capture_output=True, text=True, env=env, timeout=300,
                       cwd=tmp_path)
    out = (r.stdout + r.stderr).strip().splitlines()
    assert r.returncode != 0 and len(out) == 1, out
    assert out[0].startswith("error: model DeepFloyd/IF-I-XL-v1.0 is not (fully) in the local Hugging Face cache")


def test_pipeline_import_binds_the_pil_image_processor():
    from transformers.utils import is_torchvision_available

    (IFPipeline,) = hub.import_pipelines("IFPipeline")
    import diffusers.pipelines.deepfloyd_if.pipeline_if as m

    expect = "CLIPImageProcessor" if is_torchvision_available() else "CLIPImageProcessorPil"
    assert m.CLIPImageProcessor.__name__ == expect and IFPipeline is m.IFPipeline


# --------------------------------------------------------------------------------------------
# no host read-back inside a loss
# --------------------------------------------------------------------------------------------

def test_csd_and_sds_losses_run_on_meta_tensors_without_reading_back():
    """On the meta device any host read-back raises, so a full loss + backward there shows that a
    loss on a GPU never waits for the device; the logged terms are read only when asked for."""
    u1, u2 = (u.to(META) for u in _unets())
    g = torch.Generator().manual_seed(0)
    emb = (torch.randn(1, 77, 32, generator=g), torch.randn(1, 77, 32, generator=g))
    guid = CSDGuidance(stage1_unet=u1, stage1_scheduler=_if_scheduler(1.5), stage2_unet=u2,
                       stage2_scheduler=_if_scheduler(1.0), text_embeddings=emb, device=META,
                       config=CSDConfig(stage2_schedule="1.0", resize_to=None, stage2_size=32))
    x = torch.empty(2, 3, 32, 32, device=META, requires_grad=True)
    loss = guid.loss(x, epoch=1)
    loss.backward()
    assert loss.device == META and x.grad.shape == x.shape
    assert set(guid._terms) == {"stage1", "stage2"}
    with pytest.raises(RuntimeError):
        guid.last_terms  # reading them back is what cannot happen on meta

    sd = make_tiny_sd(seed=0)
    sguid = make_guidance("sds", prompt="a cow", pipeline=sd, device="meta", sd_resolution=64, resize_to=None,
                          text_embeddings=(torch.randn(1, 77, 32), torch.randn(1, 77, 32)))
    y = torch.empty(1, 3, 64, 64, device=META, requires_grad=True)
    sguid.loss(y, epoch=1).backward()
    assert y.grad.device == META


def test_logged_terms_are_floats_read_after_the_loss():
    guid = _csd(*_unets())
    loss, _ = _loss_and_grad(guid)
    assert all(isinstance(v, torch.Tensor) for v in guid._terms.values())  # not read back yet
    terms = guid.last_terms
    assert all(type(v) is float for v in terms.values())
    assert sum(terms.values()) == pytest.approx(float(loss), rel=1e-6)
