"""`radmesh models` (catalogue, offline cache check, download errors) and the CUDA bench's CPU path."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from tests.machine import require

require("huggingface_hub", "the [text] extra is not installed on this machine")

from radmesh.guidance.models import CATALOGUE, download_model, is_cached, list_models, models_main  # noqa: E402
from radmesh.errors import GuidanceUnavailable  # noqa: E402


@pytest.fixture(autouse=True)
def _offline(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.delenv("HUGGINGFACE_HUB_CACHE", raising=False)


def test_list_models_offline(capsys, tmp_path):
    ms = {m["name"]: m for m in list_models()}
    assert ms["csd"]["repos"] == ["DeepFloyd/IF-I-XL-v1.0", "DeepFloyd/IF-II-L-v1.0"]
    assert ms["csd"]["gated"] and not ms["sds"]["gated"]
    assert not any(m["cached"] for m in ms.values())
    assert models_main([]) == 0 and models_main(["list"]) == 0
    out = capsys.readouterr().out
    assert str(tmp_path / "hf" / "hub") in out and "hf auth login" in out and "radmesh models download csd" in out


def test_local_folder_counts_as_cached(tmp_path):
    d = tmp_path / "my-if"
    (d / "unet").mkdir(parents=True)
    (d / "model_index.json").write_text("{}")
    assert not is_cached(str(d))
    (d / "unet" / "diffusion_pytorch_model.fp16.safetensors").write_bytes(b"x")
    assert is_cached(str(d))


def test_download_refused_offline_with_instructions(capsys):
    with pytest.raises(GuidanceUnavailable, match="HF_HUB_OFFLINE"):
        download_model("csd")
    assert models_main(["download", "csd"]) == 1
    err = capsys.readouterr().err
    assert "gated" in err and "HF_HUB_OFFLINE" in err
    assert models_main(["bogus"]) == 2
    assert set(CATALOGUE) == {"csd", "csd-m", "sds"}


def test_cuda_bench_tiny_path_runs(capsys, tmp_path):
    path = Path(__file__).resolve().parents[1] / "bench" / "guidance_cuda_bench.py"
    spec = importlib.util.spec_from_file_location("guidance_cuda_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out_json = tmp_path / "r.json"
    assert mod.main(["--tiny", "--views", "1", "--repeats", "1", "--warmup", "0", "--resize-to", "48", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "CSD step (2 passes)" in out and "stage II on" in out
    assert "\"views\": 1" in out_json.read_text()
