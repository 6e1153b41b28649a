"""The device-dependent parts of the text guidances, on the CPU with tiny models: the offload
hooks, their order and what they copy, where the one-off prompt encode runs, the refusals and the OOM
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

from torch.utils._python_dispatch import TorchDispatchMode  # noqa: E402

from radmesh.errors import ConfigError, GuidanceUnavailable  # noqa: E402

META = torch.device("meta")
from radmesh.guidance import hub, make_guidance  # noqa: E402
from radmesh.guidance.csd import CSDConfig, CSDGuidance  # noqa: E402
from radmesh.guidance.offload import HostCopyOffload, check_offload, offload_models, parse_offload  # noqa: E402
from radmesh.guidance.tiny import _if_scheduler, make_tiny_if, make_tiny_sd, make_tiny_t5, tiny_if_unet  # noqa: E402


@pytest.fixture(autouse=True)
def _offline(monkeypatch, tmp_path_factory):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path_factory.mktemp("hf_home")))
    monkeypatch.delenv("RADMESH_CACHE", raising=False)
    torch.set_num_threads(2)


def _unets(seed: int = 0):
    # frozen, as the guidances' builders leave them
    return tiny_if_unet(1, seed=seed).requires_grad_(False), tiny_if_unet(2, seed=seed + 1).requires_grad_(False)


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


def _call(unets, k: int, device: torch.device, x: torch.Tensor | None = None):
    """One forward of stage I (k=0) or stage II (k=1) of ``unets`` with inputs on ``device``."""
    u = unets[k]
    if x is None:
        x = torch.rand(1, u.config.in_channels, 32, 32, generator=torch.Generator().manual_seed(k)).to(device)
    kw = {"class_labels": torch.tensor([5], device=device)} if k == 1 else {}
    emb = torch.randn(1, 77, 32, generator=torch.Generator().manual_seed(2)).to(device)
    return u(x, torch.tensor([10], device=device), encoder_hidden_states=emb, **kw).sample


class _Ops(TorchDispatchMode):
    """Records the name of every tensor operation run inside it."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops.append(str(func.overloadpacket))
        return func(*args, **(kwargs or {}))


# --------------------------------------------------------------------------------------------
# offload hooks
# --------------------------------------------------------------------------------------------

def test_model_offload_chains_the_two_stages_in_a_ring():
    u1, u2 = _unets()
    off = offload_models([u1, u2], "model", torch.device("cpu"))
    h1, h2 = off.hooks
    assert off.mode == "model" and [h.model for h in off.hooks] == [u1, u2]
    assert isinstance(h1, HostCopyOffload) and isinstance(h2, HostCopyOffload)
    # before stage I's forward stage II goes back to the host, and before stage II's stage I does
    assert h1.prev is h2 and h2.prev is h1
    assert h1.device == h2.device == torch.device("cpu") and not h1.pinned and not h2.pinned
    # the models start offloaded, each holding exactly its host copies (one per distinct tensor)
    for h, u in ((h1, u1), (h2, u2)):
        held = {id(t) for t in list(u.parameters()) + list(u.buffers())}
        assert not h.resident and held == {id(t) for t in h.host_tensors()}
        assert len(h.host_tensors()) == len(held)


def test_model_offload_moves_the_other_stage_off_before_each_forward():
    """Calls I, II, I, II: each forward first sends the other UNet back to the host, then brings
    its own weights over, so only the running UNet is resident. The meta device stands for the
    GPU; every onload and offload that changes where a model lives is recorded."""
    unets = _unets()
    off = offload_models(list(unets), "model", META)
    names = ("I", "II")
    events: list[str] = []
    for n, h in zip(names, off.hooks):
        for what in ("onload", "offload"):
            def rec(real=getattr(h, what), h=h, label=f"{what} {n}", moves=what == "offload"):
                if h.resident == moves:
                    events.append(label)
                real()
            setattr(h, what, rec)
    where = lambda: "/".join(next(u.parameters()).device.type for u in unets)  # noqa: E731
    for n, u in zip(names, unets):
        u.conv_in.register_forward_pre_hook(lambda m, a, n=n: events.append(f"run {n} with {where()}"))
    for k in (0, 1, 0, 1):
        assert _call(unets, k, META).device == META
    assert events == ["onload I", "run I with meta/cpu",
                      "offload I", "onload II", "run II with cpu/meta",
                      "offload II", "onload I", "run I with meta/cpu",
                      "offload I", "onload II", "run II with cpu/meta"]


def test_model_offload_copies_no_weight_back_and_keeps_the_host_copies_bit_identical():
    """An offload runs no tensor operation at all (no device-to-host copy: on meta one would even
    fail); an onload is one copy per host tensor. After five swaps the host copies are the same
    tensors, at the same addresses, with the original values."""
    unets = _unets()
    ref = [{k: v.clone() for k, v in u.state_dict().items()} for u in unets]
    off = offload_models(list(unets), "model", META)
    host = [h.host_tensors() for h in off.hooks]
    ptrs = [[t.data_ptr() for t in hs] for hs in host]
    ops: dict[str, list[list[str]]] = {"onload": [], "offload": []}
    for h in off.hooks:
        for what in ("onload", "offload"):
            def rec(real=getattr(h, what), h=h, what=what):
                if h.resident == (what == "offload"):  # record the calls that move a model
                    with _Ops() as mode:
                        real()
                    ops[what].append(mode.ops)
                else:
                    real()
            setattr(h, what, rec)
    for k in (0, 1, 0, 1, 0):
        _call(unets, k, META)
    off.release()
    assert ops["offload"] == [[]] * 5
    assert len(ops["onload"]) == 5
    for k, o in zip((0, 1, 0, 1, 0), ops["onload"]):
        assert o.count("aten._to_copy") == len(host[k]) and set(o) <= {"aten._to_copy", "aten.detach", "aten.alias"}
    for h, hs, ps, u, r in zip(off.hooks, host, ptrs, unets, ref):
        assert not h.resident
        assert all(a is b for a, b in zip(h.host_tensors(), hs)) and [t.data_ptr() for t in hs] == ps
        sd = u.state_dict()
        assert sd.keys() == r.keys() and all(torch.equal(sd[k], r[k]) for k in r)


def test_gradients_reach_the_inputs_when_the_other_model_ran_in_between():
    """Stage I's forward, then stage II's (which offloads stage I), then the backward of stage I's
    output: the graph keeps the device weights it used, so the input gradient is the plain
    model's, bit for bit (on the CPU, where the device copies are separate copies), and on meta
    the backward runs on the device."""
    def forward_other_backward(unets, device):
        x = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(3)).to(device).requires_grad_(True)
        out = _call(unets, 0, device, x)
        _call(unets, 1, device)
        (out * out).sum().backward()
        return out.detach(), x.grad

    ref = forward_other_backward(_unets(), torch.device("cpu"))
    unets = _unets()
    off = offload_models(list(unets), "model", torch.device("cpu"))
    got = forward_other_backward(unets, torch.device("cpu"))
    assert not off.hooks[0].resident and off.hooks[1].resident  # stage I left before its backward
    assert torch.equal(got[0], ref[0]) and torch.equal(got[1], ref[1])
    assert float(got[1].abs().sum()) > 0

    unets = _unets()
    offload_models(list(unets), "model", META)
    _, g = forward_other_backward(unets, META)
    assert g.device == META and g.shape == (1, 3, 32, 32)


def test_a_tensor_changed_in_place_while_resident_is_copied_back():
    """The one case an offload copies to the host: a weight edited in place, or loaded with
    load_state_dict, while the model is resident survives the swap (the unchanged ones are not
    copied). A model with trainable weights is refused (their gradients would be dropped with
    the device copies)."""
    cpu = torch.device("cpu")
    net = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Linear(2, 2)).requires_grad_(False)
    off = offload_models([net], "model", cpu)
    (h,) = off.hooks
    host = h.host_tensors()
    before = [t.clone() for t in host]
    net(torch.rand(4, 3))
    assert h.resident and net[0].weight is not host[0]  # a separate device copy
    with torch.no_grad():
        net[0].weight.add_(1.0)
    net.load_state_dict({"1.bias": torch.tensor([5.0, 6.0])}, strict=False)
    edited = [t.clone() for t in (net[0].weight, net[1].bias)]
    with _Ops() as mode:
        off.release()
    assert mode.ops.count("aten.copy_") == 2  # the two edited tensors, nothing else
    assert net[0].weight is host[0] and net[1].bias is host[3]
    assert torch.equal(host[0], edited[0]) and torch.equal(host[3], edited[1])
    assert torch.equal(host[1], before[1]) and torch.equal(host[2], before[2])
    net(torch.rand(4, 3))  # the next onload brings the edits back to the device
    assert torch.equal(net[0].weight, edited[0]) and torch.equal(net[1].bias, edited[1])
    frozen, trainable = torch.nn.Linear(2, 2).requires_grad_(False), torch.nn.Linear(2, 2)
    w = frozen.weight
    with pytest.raises(ConfigError, match="frozen weights only.*2 parameters of Linear require grad"):
        offload_models([frozen, trainable], "model", cpu)
    assert frozen.weight is w and not frozen._forward_pre_hooks  # nothing was hooked


def test_model_offload_needs_no_accelerate(monkeypatch):
    monkeypatch.setitem(sys.modules, "accelerate", None)  # as if it were not installed
    u1, _ = _unets()
    assert offload_models([u1], "model", torch.device("cpu")).mode == "model"
    with pytest.raises(GuidanceUnavailable, match="'sequential' needs the accelerate package"):
        offload_models([u1], "sequential", torch.device("cpu"))


def test_model_offload_of_one_unet_releases_it_after_each_loss():
    u1, _ = _unets()
    off = offload_models([u1], "model", torch.device("cpu"))
    assert off.hooks[0].prev is None  # a ring of one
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
