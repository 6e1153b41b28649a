"""The CUDA benches and bench/gpu_check.sh, as far as they run without a GPU: the script parses and
refuses bad options, the guidance bench builds UNets from configs that carry extra keys, and the
parity bench finds the package from any working directory."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.machine import require

REPO = Path(__file__).resolve().parents[1]


def _env_without_repo_on_path() -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return env


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash is not installed")
def test_gpu_check_script_parses_and_refuses_unknown_options():
    script = REPO / "bench" / "gpu_check.sh"
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
    h = subprocess.run(["bash", str(script), "--help"], capture_output=True, text=True)
    assert h.returncode == 0 and "--dry-run" in h.stdout and "10 minutes" in h.stdout
    bad = subprocess.run(["bash", str(script), "--fast"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown option --fast" in bad.stderr


def test_guidance_bench_builds_unets_from_configs_with_extra_keys(tmp_path):
    require("diffusers", "the [text] extra (diffusers) is not installed on this machine")
    spec = importlib.util.spec_from_file_location("guidance_cuda_bench", REPO / "bench" / "guidance_cuda_bench.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    from radmesh.guidance.tiny import tiny_if_unet

    ref = tiny_if_unet(2)
    cfg = dict(ref.config)
    # a config.json from another diffusers version: a key this UNet2DConditionModel does not take
    cfg["reverse_transformer_layers_per_block"] = None
    cfg["a_key_from_a_newer_release"] = 3
    (tmp_path / "stage2").mkdir()
    (tmp_path / "stage2" / "config.json").write_text(json.dumps(dict(cfg, _class_name="UNet2DConditionModel")))
    loaded, src = bench.unet_config(2, str(tmp_path))
    assert "a_key_from_a_newer_release" in loaded and "_class_name" not in loaded and src.endswith("config.json")
    unet = bench.build_unet(loaded, torch.device("meta"), torch.float32)
    assert bench.n_params(unet) == bench.n_params(ref)
    assert not any(p.requires_grad for p in unet.parameters())


@pytest.mark.slow
def test_parity_bench_finds_the_package_from_any_directory(tmp_path):
    # site-packages without their .pth files: an editable install of radmesh is then invisible,
    # as on a GPU machine that only has the checkout
    sites = [p for p in sys.path if p.endswith("site-packages")]
    code = ("import runpy, sys\n"
            f"sys.path.extend({sites!r})\n"
            "assert __import__('importlib').util.find_spec('radmesh') is None, 'radmesh still importable'\n"
            f"sys.argv = [{str(REPO / 'bench' / 'render_parity_cuda.py')!r}, '--help']\n"
            "runpy.run_path(sys.argv[0], run_name='__main__')\n")
    r = subprocess.run([sys.executable, "-S", "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       env=_env_without_repo_on_path(), timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "--dry-run" in r.stdout
