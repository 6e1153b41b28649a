"""Time one CSD step (8 views, two loss+backward passes, as the run does per epoch) on full-size
DeepFloyd IF-I-XL + IF-II-L architectures with random fp16 weights. Nothing is downloaded.

Architectures: the real ``unet/config.json`` of each repo when it is in the local Hugging Face
cache (or ``--config-dir DIR`` with ``stage1/config.json`` and ``stage2/config.json``); otherwise
built-in configs of the same family (printed with their parameter counts next to the published
4.3B / 1.2B, so the size is visible). Prompt embeddings are random (1,77,4096).

    python bench/guidance_cuda_bench.py                 # CUDA, fp16, 8 views at 512², stage II on
    python bench/guidance_cuda_bench.py --tiny          # CPU smoke test of the same code path
    python bench/guidance_cuda_bench.py --count-only    # parameter counts only (meta device, no memory)
    python bench/guidance_cuda_bench.py --offload model # UNets offloaded with radmesh's accelerate hook ring

Prints a table: per-part median/min seconds over --repeats steps after --warmup, and peak memory.
Reference: the paper's whole epoch is about 2.0 s on an L40S; the goal is <= 1.0 s per epoch on an H100.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from radmesh.guidance import hub  # noqa: E402
from radmesh.guidance.csd import CSDConfig, CSDGuidance  # noqa: E402
from radmesh.guidance.offload import offload_models  # noqa: E402
from radmesh.guidance.tiny import _if_scheduler, tiny_if_unet  # noqa: E402

_SIMPLE = dict(addition_embed_type="text", encoder_hid_dim=4096, encoder_hid_dim_type="text_proj",
               cross_attention_norm="group_norm", resnet_time_scale_shift="scale_shift", act_fn="gelu",
               mid_block_type="UNetMidBlock2DSimpleCrossAttn", out_channels=6, attention_head_dim=64)

# Built-in fallbacks (same block family as IF; used only when the real config is not cached).
# Widths/depths are approximations chosen to land near the published parameter counts
# (stage I 3.57B vs 4.3B, stage II 1.14B vs 1.2B); the real configs are used whenever cached.
IF_I_XL = dict(_SIMPLE, sample_size=64, in_channels=3, block_out_channels=(640, 1280, 1920, 2560),
               layers_per_block=3, cross_attention_dim=2560, addition_embed_type_num_heads=64,
               down_block_types=("ResnetDownsampleBlock2D",) + ("SimpleCrossAttnDownBlock2D",) * 3,
               up_block_types=("SimpleCrossAttnUpBlock2D",) * 3 + ("ResnetUpsampleBlock2D",))
IF_II_L = dict(_SIMPLE, sample_size=256, in_channels=6, class_embed_type="timestep", mid_block_scale_factor=1.414,
               time_embedding_act_fn="gelu", block_out_channels=(320, 640, 1280, 1280, 1280),
               layers_per_block=2, cross_attention_dim=1280, addition_embed_type_num_heads=64,
               down_block_types=("ResnetDownsampleBlock2D",) * 3 + ("SimpleCrossAttnDownBlock2D",) * 2,
               up_block_types=("SimpleCrossAttnUpBlock2D",) * 2 + ("ResnetUpsampleBlock2D",) * 3)
PUBLISHED = {1: 4.3e9, 2: 1.2e9}
REPOS = {1: "DeepFloyd/IF-I-XL-v1.0", 2: "DeepFloyd/IF-II-L-v1.0"}


def unet_config(stage: int, config_dir: str | None) -> tuple[dict, str]:
    from diffusers import UNet2DConditionModel

    if config_dir:
        p = Path(config_dir) / f"stage{stage}" / "config.json"
        return {k: v for k, v in json.loads(p.read_text()).items() if not k.startswith("_")}, str(p)
    snap = hub.cached_snapshot(REPOS[stage])
    if snap is not None and (snap / "unet" / "config.json").is_file():
        cfg = UNet2DConditionModel.load_config(str(snap), subfolder="unet")
        return {k: v for k, v in dict(cfg).items() if not k.startswith("_")}, f"{REPOS[stage]} (cached config)"
    return dict(IF_I_XL if stage == 1 else IF_II_L), "built-in fallback config"


def build_unet(cfg: dict, device: torch.device, dtype: torch.dtype):
    from diffusers import UNet2DConditionModel

    old = torch.get_default_dtype()
    torch.set_default_dtype(dtype if device.type != "meta" else torch.float32)
    try:
        with torch.device(device):  # from_config: a cached config.json carries keys the constructor lacks
            unet = UNet2DConditionModel.from_config(cfg)
    finally:
        torch.set_default_dtype(old)
    if device.type != "meta" and unet.dtype != dtype:
        unet = unet.to(dtype)
    return unet.eval().requires_grad_(False)


def n_params(m) -> int:
    return sum(p.numel() for p in m.parameters())


def n_params_any(m) -> int:
    """Parameter count, also of a module whose weights sequential offload keeps outside it."""
    hook = getattr(m, "_hf_hook", None)
    n = n_params(m)
    return n if n or hook is None else sum(t.numel() for t in getattr(hook, "weights_map", {}).values())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="tiny random UNets on the CPU (smoke test)")
    ap.add_argument("--count-only", action="store_true", help="only print parameter counts (meta device)")
    ap.add_argument("--views", type=int, default=None, help="views per batch (default 8; 2 with --tiny)")
    ap.add_argument("--resolution", type=int, default=None, help="render side (default 512; 64 with --tiny)")
    ap.add_argument("--resize-to", type=int, default=224)
    ap.add_argument("--stage2-weight", type=float, default=0.4, help="0 skips stage II")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--device", default=None)
    ap.add_argument("--dtype", default=None, help="fp16 (CUDA default), bf16, fp32 (CPU default)")
    ap.add_argument("--compile", action="store_true", help="torch.compile the UNets")
    ap.add_argument("--offload", choices=("none", "model", "sequential"), default="none",
                    help="offload the UNets as cpu_offload=True ('model') or 'sequential' does")
    ap.add_argument("--config-dir", default=None)
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    a = ap.parse_args(argv)

    if a.count_only:
        for stage in (1, 2):
            cfg, src = unet_config(stage, a.config_dir)
            u = build_unet(cfg, torch.device("meta"), torch.float32)
            print(f"stage {stage}: {n_params(u) / 1e9:.3f}B parameters (published {PUBLISHED[stage] / 1e9:.1f}B) from {src}")
        return 0

    dev = torch.device(a.device or ("cuda" if torch.cuda.is_available() and not a.tiny else "cpu"))
    dtype = {"fp16": torch.float16, "bf16": torch.bfloat16, "fp32": torch.float32}[
        a.dtype or ("fp16" if dev.type == "cuda" else "fp32")]
    views = a.views or (2 if a.tiny else 8)
    res = a.resolution or (64 if a.tiny else 512)
    torch.manual_seed(0)
    if a.tiny:
        text_dim = 32
        u1 = tiny_if_unet(1, text_dim=text_dim).to(dev, dtype).requires_grad_(False)
        u2 = tiny_if_unet(2, text_dim=text_dim).to(dev, dtype).requires_grad_(False)
        sources = ("tiny", "tiny")
    else:
        text_dim = 4096
        (c1, s1), (c2, s2) = unet_config(1, a.config_dir), unet_config(2, a.config_dir)
        text_dim = int(c1.get("encoder_hid_dim") or text_dim)
        u1, u2 = build_unet(c1, dev, dtype), build_unet(c2, dev, dtype)
        sources = (s1, s2)
    if a.compile and a.offload != "none":
        ap.error("--compile and --offload cannot be combined (the guidance refuses torch_compile with cpu_offload)")
    if a.compile:
        u1, u2 = torch.compile(u1), torch.compile(u2)
    emb = (torch.randn(1, 77, text_dim), torch.randn(1, 77, text_dim))
    use2 = a.stage2_weight > 0
    offload = None
    if a.offload != "none":  # built on the device (fast random init), then handed to the hooks on the host
        u1, u2 = u1.to("cpu"), u2.to("cpu")
        if dev.type == "cuda":
            torch.cuda.empty_cache()
        offload = offload_models([u1, u2] if use2 else [u1], a.offload, dev)
    guid = CSDGuidance(stage1_unet=u1, stage1_scheduler=_if_scheduler(1.5),
                       stage2_unet=u2 if use2 else None, stage2_scheduler=_if_scheduler(1.0) if use2 else None,
                       text_embeddings=emb, seed=0, device=dev, dtype=dtype, offload=offload,
                       config=CSDConfig(stage2_schedule=repr(float(a.stage2_weight)), resize_to=a.resize_to,
                                        stage2_size=(64 if a.tiny else 256)))
    if dev.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base_mem = torch.cuda.memory_allocated()

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    images = torch.rand(views, 3, res, res, device=dev, requires_grad=True)
    rows: dict[str, list[float]] = {"loss pass 1": [], "backward 1": [], "loss pass 2": [], "backward 2": [],
                                    "CSD step (2 passes)": []}
    for i in range(a.warmup + a.repeats):
        images.grad = None
        sync()
        t0 = time.perf_counter()
        times = []
        for _ in range(2):
            t = time.perf_counter()
            loss = guid.loss(images, epoch=1)
            sync()
            times.append(time.perf_counter() - t)
            t = time.perf_counter()
            loss.backward()
            sync()
            times.append(time.perf_counter() - t)
        total = time.perf_counter() - t0
        if i >= a.warmup:
            for k, v in zip(list(rows)[:4], times):
                rows[k].append(v)
            rows["CSD step (2 passes)"].append(total)
    assert images.grad is not None and torch.isfinite(images.grad).all(), "non-finite image gradient"

    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu"
    print(f"device: {name}, dtype {str(dtype).replace('torch.', '')}, {views} views at {res}² -> {a.resize_to}², "
          f"stage II {'on (w=%g)' % a.stage2_weight if use2 else 'off'}, compile={a.compile}, offload={a.offload}")
    print(f"stage I : {n_params_any(u1) / 1e9:.3f}B params from {sources[0]}")
    print(f"stage II: {n_params_any(u2) / 1e9:.3f}B params from {sources[1]}")
    print(f"{'part':22} {'median s':>9} {'min s':>9}")
    result = {"device": name, "dtype": str(dtype), "views": views, "resolution": res, "stage2": use2,
              "offload": a.offload, "params": [n_params_any(u1), n_params_any(u2)]}
    for k, v in rows.items():
        print(f"{k:22} {statistics.median(v):9.4f} {min(v):9.4f}")
        result[k] = {"median": statistics.median(v), "min": min(v)}
    if dev.type == "cuda":
        peak = torch.cuda.max_memory_allocated() / 2 ** 30
        print(f"peak GPU memory: {peak:.2f} GiB allocated ({base_mem / 2 ** 30:.2f} GiB weights + embeddings), "
              f"{torch.cuda.max_memory_reserved() / 2 ** 30:.2f} GiB reserved")
        result["peak_gib"] = peak
    step = statistics.median(rows["CSD step (2 passes)"])
    print(f"guidance part of an epoch: {step:.3f} s (paper's full epoch on an L40S: ~2.0 s; goal on an H100: <= 1.0 s)")
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
