"""radmesh.config: presets, overrides, validation messages, file round trips."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from radmesh.config import (GuidanceConfig, OptimConfig, RemeshConfig, RunConfig, ScaleClampConfig)
from radmesh.errors import ConfigError


# ------------------------------------------------------------------ presets
def test_local_preset_values():
    c = RunConfig.preset("local")
    assert c.preset == "local"
    assert c.epochs == 2600
    assert c.seed == 0 and c.device == "auto"
    assert c.optim.lr == 0.00175
    assert c.optim.lr_schedule is None
    assert c.optim.betas == (0.95, 0.999)
    assert c.optim.eps == 1e-8
    assert c.optim.accum_steps == 2 and c.optim.zero_between is False
    assert c.deform.lam == 8.0 and c.deform.rotation == "official"
    sc = c.deform.scale_clamp
    assert (sc.mode, sc.min, sc.max, sc.k) == ("softcap", 0.005, 10.0, 12.0)
    r = c.render
    assert r.views == 8 and r.resolution == 512
    assert r.elevation == (0.0, 60.0) and r.azimuth == (0.0, 360.0)
    assert r.distance == (2.2, 2.8) and r.fov == (55.0, 80.0)
    assert r.light_power == 5.0 and r.adapt_distance is True and r.fov_truncation_bug is False
    assert r.backend == "auto"
    m = c.remesh
    assert m.enabled and m.every == 100 and m.iterations == 2 and m.init_iterations == 5
    assert m.target_schedule == "1.7>1.3:10; 1.3>1:5"
    assert m.init_multiplier is None and m.use_avglen == "original"
    assert m.smooth is True and m.interpolate_optimizer_state is True
    i = c.inflate
    assert i.enabled is True and (i.a, i.b, i.cap) == (4.3, 5.2, 0.4) and i.amount is None
    assert (i.erode_iters, i.erode_lambda, i.offset_smooth_iters, i.offset_lambda) == (2, 0.5, 1, 0.5)
    g = c.guidance
    assert g.kind == "csd" and g.guidance_scale == 100.0 and g.stage1_weight == 1.0
    assert g.stage2_schedule == "0.0>0.25:1000; 0.25>0.4:700"
    assert g.t_range == (0.02, 0.98)
    assert g.stage1_model == "DeepFloyd/IF-I-XL-v1.0" and g.stage2_model == "DeepFloyd/IF-II-L-v1.0"
    assert g.sd_model == "stabilityai/stable-diffusion-2-1-base"
    assert g.resize_to == 224 and g.dtype == "auto" and g.grad_clip is None and g.target is None
    assert g.cpu_offload is False and g.torch_compile is False and g.silhouette_weight == 1.0


def test_global_preset_values():
    c = RunConfig.preset("global")
    assert c.preset == "global"
    assert c.epochs == 2200
    assert c.optim.lr == 0.0015 and c.optim.betas == (0.95, 0.999)
    sc = c.deform.scale_clamp
    assert (sc.mode, sc.min, sc.max, sc.slope) == ("leaky", 0.98, 10.0, 0.001)
    assert c.deform.lam == 8.0
    assert c.render.views == 8 and c.render.elevation == (0.0, 45.0) and c.render.fov == (80.0, 80.0)
    assert c.remesh.every == 100 and c.remesh.iterations == 2 and c.remesh.init_iterations == 2
    assert c.remesh.target_schedule == "1.4>1.0:18"
    assert c.inflate.enabled is False
    assert c.guidance.stage2_schedule == "0.0>0.2:1000; 0.2>0.3:700"


def test_default_constructor_equals_local_preset():
    assert RunConfig() == RunConfig.preset("local")


def test_unknown_preset():
    with pytest.raises(ConfigError, match="preset must be one of 'local', 'global'"):
        RunConfig.preset("loca")


def test_schedules_by_epoch():
    c = RunConfig.preset("local")
    w = c.guidance.stage2_weight
    assert w(1) == 0.0 and w(1000) == pytest.approx(0.25, abs=1e-15)
    assert w(1001) == 0.25 and w(1700) == pytest.approx(0.4, abs=1e-15) and w(2600) == 0.4
    assert w(501) == pytest.approx(0.25 * 500 / 999, abs=1e-15)
    g = RunConfig.preset("global").guidance.stage2_weight
    assert g(1000) == pytest.approx(0.2) and g(1001) == 0.2 and g(2200) == pytest.approx(0.3)
    assert c.lr_at(1) == 0.00175 and c.lr_at(2600) == 0.00175
    c2 = c.with_overrides(["optim.lr_schedule=0.002>0.001:11"])
    assert c2.lr_at(1) == 0.002 and c2.lr_at(6) == pytest.approx(0.0015) and c2.lr_at(50) == 0.001


# ------------------------------------------------------------------ overrides
def test_overrides_parse_json_literals_and_strings():
    c = RunConfig.preset("local")
    c2 = c.with_overrides(["deform.lam=6", "render.elevation=[0,30]",
                           "guidance.prompt=a cow with wings", "remesh.smooth=false",
                           "guidance.grad_clip=1.5", "epochs=60", "seed=7", "device=cuda:1"])
    assert c2.deform.lam == 6.0 and isinstance(c2.deform.lam, float)
    assert c2.render.elevation == (0.0, 30.0)
    assert c2.guidance.prompt == "a cow with wings"
    assert c2.remesh.smooth is False and c2.guidance.grad_clip == 1.5
    assert (c2.epochs, c2.seed, c2.device) == (60, 7, "cuda:1")
    # the original is untouched
    assert c.deform.lam == 8.0 and c.render.elevation == (0.0, 60.0) and c.epochs == 2600


def test_string_fields_keep_raw_text():
    c = RunConfig.preset("local").with_overrides(["guidance.prompt=123", "guidance.target=spot.obj",
                                                   "optim.lr_schedule=0.001",
                                                   'guidance.negative_prompt="blurry"'])
    assert c.guidance.prompt == "123"
    assert c.guidance.target == "spot.obj"
    assert c.optim.lr_schedule == "0.001" and c.lr_at(3) == 0.001
    assert c.guidance.negative_prompt == "blurry"
    assert c.with_overrides(["guidance.target=null"]).guidance.target is None
    # '=' inside the value is kept
    assert c.with_overrides(["guidance.prompt=a=b"]).guidance.prompt == "a=b"


def test_section_override_merges_and_mapping_form():
    c = RunConfig.preset("local").with_overrides(['deform.scale_clamp={"mode": "leaky", "min": 0.9}'])
    assert c.deform.scale_clamp == ScaleClampConfig(mode="leaky", min=0.9, max=10.0, k=12.0, slope=0.001)
    c2 = RunConfig.preset("local").with_overrides({"deform.lam": 3, "render.fov": (60, 70)})
    assert c2.deform.lam == 3.0 and c2.render.fov == (60.0, 70.0)


def test_override_preset_file_keeps_other_fields(tmp_path):
    p = tmp_path / "run.toml"
    p.write_text('preset = "global"\nepochs = 300\n[deform]\nlam = 6.5\n[render]\nelevation = [0, 30]\n')
    c = RunConfig.from_file(p)
    assert c.preset == "global" and c.epochs == 300 and c.deform.lam == 6.5
    assert c.render.elevation == (0.0, 30.0)
    assert c.optim.lr == 0.0015 and c.remesh.target_schedule == "1.4>1.0:18"  # from the preset
    assert c.deform.scale_clamp.mode == "leaky"


@pytest.mark.parametrize("override, fragment", [
    ("deform.lamb=6", "unknown config field 'deform.lamb'; did you mean 'deform.lam'?"),
    ("lam=6", "unknown config field 'lam'; did you mean 'deform.lam'?"),
    ("render.view=4", "did you mean 'render.views'?"),
    ("deform.scale_clamp.mn=0.1", "unknown config field 'deform.scale_clamp.mn'; did you mean 'deform.scale_clamp.min'?"),
    ("rendr.views=4", "unknown config field 'rendr'; did you mean 'render'?"),
    ("zzz=1", "unknown config field 'zzz' (valid fields in the top level: preset, epochs"),
])
def test_unknown_fields_are_named(override, fragment):
    with pytest.raises(ConfigError) as ei:
        RunConfig.preset("local").with_overrides([override])
    assert fragment in str(ei.value)


@pytest.mark.parametrize("override, fragment", [
    ("optim.lr=0", "optim.lr must be > 0.0, got 0.0"),
    ("optim.lr=-1e-3", "optim.lr must be > 0.0"),
    ("optim.lr=fast", "optim.lr must be a number, got 'fast'"),
    ("optim.betas=[0.9, 1.0]", "optim.betas[1] must lie in [0, 1), got 1.0"),
    ("optim.betas=[0.9]", "optim.betas must be a pair [min, max] of numbers"),
    ("optim.accum_steps=0", "optim.accum_steps must be >= 1, got 0"),
    ("optim.lr_schedule=0.1>0.2", "optim.lr_schedule: ramp phase '0.1>0.2'"),
    ("optim.lr_schedule=0.1>0:5", "optim.lr_schedule must stay > 0 in every phase"),
    ("epochs=0", "epochs must be >= 1, got 0"),
    ("epochs=2.5", "epochs must be an integer, got 2.5"),
    ("epochs=true", "epochs must be an integer, got True"),
    ("seed=-1", "seed must lie in [0, 9223372036854775807], got -1"),
    ("device=gpu", "device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got 'gpu'"),
    ("preset=medium", "preset must be one of 'local', 'global', 'fit', 'custom'; got 'medium'"),
    ("deform.rotation=textbok", "deform.rotation must be one of 'official', 'textbook'; got 'textbok' (did you mean 'textbook'?)"),
    ("deform.lam=0", "deform.lam must be > 0.0"),
    ("deform.scale_clamp.mode=hard", "deform.scale_clamp.mode must be one of 'softcap', 'leaky', 'none'"),
    ("deform.scale_clamp.min=20", "deform.scale_clamp.min must be < deform.scale_clamp.max"),
    ("deform.scale_clamp.k=3", "deform.scale_clamp.k must be >= 4 for mode 'softcap'"),
    ("render.views=0", "render.views must be >= 1, got 0"),
    ("render.elevation=[60,0]", "render.elevation is a range [min, max] and needs min <= max, got [60.0, 0.0]"),
    ("render.elevation=[0,95]", "render.elevation values must lie in [-90.0, 90.0]"),
    ("render.distance=[0,2]", "render.distance values must lie in (0.0, None]"),
    ("render.fov=[10,180]", "render.fov values must lie in (0.0, 180.0)"),
    ("render.backend=opengl", "render.backend must be one of 'auto', 'cpu', 'nvdiffrast'"),
    ("render.resolution=4", "render.resolution must lie in [8, 8192], got 4"),
    ("render.elevation=[0,Infinity]", "render.elevation[1] must be a finite number, got inf"),
    ("remesh.every=0", "remesh.every must be >= 1"),
    ("remesh.target_schedule=abc", "remesh.target_schedule: bad schedule phase 'abc'"),
    ("remesh.target_schedule=0.2>2:2", "extrapolates to -1.6 at remesh index 0"),
    ("remesh.use_avglen=newest", "remesh.use_avglen must be one of 'original', 'inflated', 'post_init_remesh', 'latest'"),
    ("remesh.init_multiplier=0", "remesh.init_multiplier must be > 0.0"),
    ("inflate.erode_lambda=1.5", "inflate.erode_lambda must lie in (0.0, 1.0], got 1.5"),
    ("inflate.amount=-0.1", "inflate.amount must be >= 0.0"),
    ("guidance.kind=clip", "guidance.kind must be one of 'csd', 'sds', 'target'"),
    ("guidance.t_range=[0.5,0.2]", "guidance.t_range must satisfy 0 <= min < max <= 1"),
    ("guidance.stage2_schedule=-0.1", "guidance.stage2_schedule must stay >= 0"),
    ("guidance.dtype=fp16", "guidance.dtype must be one of 'auto', 'float16', 'bfloat16', 'float32'"),
    ("guidance.grad_clip=0", "guidance.grad_clip must be > 0.0"),
    ("guidance.target=", "guidance.target must be a mesh path or null"),
    ("guidance.stage1_model=", "guidance.stage1_model must be a non-empty model id"),
    ("guidance.cpu_offload=yes", "guidance.cpu_offload must be true or false, got 'yes'"),
    ("deform.lam.x=1", "'deform.lam' is a value, not a section"),
])
def test_invalid_values_name_the_field(override, fragment):
    with pytest.raises(ConfigError) as ei:
        RunConfig.preset("local").with_overrides([override])
    assert fragment in str(ei.value)


def test_malformed_override_strings():
    c = RunConfig.preset("local")
    with pytest.raises(ConfigError, match="must look like 'section.field=value'"):
        c.with_overrides(["deform.lam"])
    with pytest.raises(ConfigError, match="must be a dotted field name"):
        c.with_overrides(["deform..lam=3"])


def test_override_section_with_a_value_is_an_error():
    with pytest.raises(ConfigError, match="deform must be a table / object of fields, got 3"):
        RunConfig.preset("local").with_overrides(["deform=3"])


def test_direct_construction_validates_with_dotted_names():
    with pytest.raises(ConfigError, match=r"optim\.lr must be > 0"):
        OptimConfig(lr=0.0)
    with pytest.raises(ConfigError, match=r"deform\.scale_clamp\.mode must be one of"):
        ScaleClampConfig(mode="x")
    with pytest.raises(ConfigError, match=r"guidance\.kind"):
        GuidanceConfig(kind="x")
    with pytest.raises(ConfigError, match=r"render.views must be an integer"):
        RunConfig().with_overrides({"render.views": 8.0})


def test_frozen():
    c = RunConfig.preset("local")
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.epochs = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.deform.lam = 3.0  # type: ignore[misc]


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("name", ["local", "global"])
def test_json_and_dict_round_trip(name):
    c = RunConfig.preset(name).with_overrides(["guidance.prompt=a \"quoted\" ünïcode prompt",
                                               "optim.eps=1e-12", "guidance.target=t.obj",
                                               "remesh.init_multiplier=1.23456789012345678"])
    assert RunConfig.from_json(c.to_json()) == c
    assert RunConfig.from_dict(c.to_dict()) == c
    assert RunConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    d = c.to_dict()
    assert d["render"]["elevation"] == list(c.render.elevation)
    assert d["deform"]["scale_clamp"]["k"] == 12.0


@pytest.mark.parametrize("name", ["local", "global"])
def test_file_round_trip_json_and_toml(tmp_path, name):
    c = RunConfig.preset(name).with_overrides(["guidance.prompt=a cow\twith \\ wings", "seed=12",
                                               "render.azimuth=[-30, 30.5]"])
    pj = c.save(tmp_path / "cfg.json")
    pt = c.save(tmp_path / "sub" / "cfg.toml")
    assert RunConfig.from_file(pj) == c
    assert RunConfig.from_file(pt) == c
    assert tomllib.loads(pt.read_text())["render"]["azimuth"] == [-30.0, 30.5]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg.json", "sub"]  # no temp files left


def test_custom_preset_round_trip_with_optional_values(tmp_path):
    c = RunConfig.from_dict({"preset": "custom", "inflate": {"amount": 0.14}, "epochs": 10})
    assert c.preset == "custom" and c.inflate.amount == 0.14 and c.optim.lr == 0.00175
    assert RunConfig.from_file(c.save(tmp_path / "c.toml")) == c
    assert RunConfig.from_file(c.save(tmp_path / "c.json")) == c


def test_from_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config file"):
        RunConfig.from_file(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("epochs = = 3")
    with pytest.raises(ConfigError, match="is not valid TOML"):
        RunConfig.from_file(bad)
    badj = tmp_path / "bad.json"
    badj.write_text("{epochs: 3}")
    with pytest.raises(ConfigError, match="is not valid JSON"):
        RunConfig.from_file(badj)
    arr = tmp_path / "arr.json"
    arr.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="must hold a JSON object"):
        RunConfig.from_file(arr)
    unk = tmp_path / "unk.json"
    unk.write_text(json.dumps({"preset": "local", "remesh": {"evry": 50}}))
    with pytest.raises(ConfigError) as ei:
        RunConfig.from_file(unk)
    assert "unk.json" in str(ei.value) and "'remesh.evry'; did you mean 'remesh.every'?" in str(ei.value)


def test_from_file_without_known_suffix(tmp_path):
    p = tmp_path / "cfg.conf"
    p.write_text('preset = "global"\n[optim]\nlr = 0.01\n')
    c = RunConfig.from_file(p)
    assert c.preset == "global" and c.optim.lr == 0.01
    p.write_text('{"preset": "local", "epochs": 5}')
    assert RunConfig.from_file(p).epochs == 5


def test_numeric_schedules_in_files_become_text():
    c = RunConfig.from_dict({"guidance": {"stage2_schedule": 0}, "remesh": {"target_schedule": 1.5}})
    assert c.guidance.stage2_schedule == "0.0" and c.guidance.stage2_weight(500) == 0.0
    assert c.remesh.target_schedule == "1.5" and c.remesh.multiplier(0) == 1.5
    assert RunConfig.from_json(c.to_json()) == c


@settings(max_examples=40, deadline=None)
@given(lam=st.floats(1e-6, 1e6, allow_nan=False), seed=st.integers(0, 2**40),
       lo=st.floats(-90, 90), width=st.floats(0, 90), prompt=st.text(max_size=30))
def test_round_trip_property(lam, seed, lo, width, prompt):
    hi = min(90.0, lo + width)
    c = RunConfig.preset("local").with_overrides({"deform.lam": lam, "seed": seed,
                                                  "render.elevation": [lo, hi], "guidance.prompt": prompt})
    back = RunConfig.from_json(c.to_json())
    assert back == c and back.deform.lam == lam and back.render.elevation == (lo, hi)


# ------------------------------------------------------------------ guidance options / validate
def test_guidance_options():
    c = RunConfig.preset("local").with_overrides(["guidance.prompt=a lotus", "seed=5", "device=cpu"])
    opts = c.guidance_options()
    expected = {f.name for f in dataclasses.fields(GuidanceConfig)} - {"kind"} | {"device", "seed"}
    assert set(opts) == expected
    assert opts["prompt"] == "a lotus" and opts["seed"] == 5 and opts["device"] == "cpu"
    assert opts["t_range"] == (0.02, 0.98) and opts["guidance_scale"] == 100.0
    assert opts["stage2_schedule"] == "0.0>0.25:1000; 0.25>0.4:700"
    auto = RunConfig.preset("local").guidance_options()["device"]
    assert auto in ("cpu", "cuda")


def test_validate_for_run():
    c = RunConfig.preset("local")
    assert c.validate() is c
    with pytest.raises(ConfigError, match="guidance.prompt must be non-empty"):
        c.validate(for_run=True)
    t = c.with_overrides(["guidance.kind=target"])
    with pytest.raises(ConfigError, match="guidance.target must name a reference mesh"):
        t.validate(for_run=True)
    assert t.with_overrides(["guidance.target=bump.obj"]).validate(for_run=True).guidance.target == "bump.obj"


def test_remesh_multiplier_helper():
    r = RemeshConfig()
    assert r.multiplier(-1) == r.multiplier(0) == pytest.approx(1.7 + 0.4 / 9, abs=1e-15)
    assert RemeshConfig(init_multiplier=2.0).multiplier(0) == 2.0
    assert math.isclose(RunConfig.preset("global").remesh.multiplier(0), 1.4 + 0.4 / 17, abs_tol=1e-15)


def test_preset_argument_for_files_without_a_preset_key(tmp_path):
    p = tmp_path / "partial.toml"
    p.write_text("epochs = 40\n[deform]\nlam = 5\n")
    g = RunConfig.from_file(p, preset="global")
    assert g.preset == "global" and g.epochs == 40 and g.deform.lam == 5.0
    assert g.optim.lr == 0.0015 and g.deform.scale_clamp.mode == "leaky"
    loc = RunConfig.from_file(p)
    assert loc.preset == "local" and loc.optim.lr == 0.00175 and loc.epochs == 40
    # the file's own preset key wins over the argument
    p.write_text('preset = "local"\nepochs = 40\n')
    assert RunConfig.from_file(p, preset="global").optim.lr == 0.00175
    with pytest.raises(ConfigError, match="preset must be one of"):
        RunConfig.from_file(p, preset="nope")


def test_field_names_and_changed_fields():
    names = RunConfig.field_names()
    assert len(names) == len(set(names)) == 5 + 6 + 3 + 5 + 10 + 14 + 9 + 17
    assert "deform.scale_clamp.k" in names and "guidance.silhouette_weight" in names
    for n in names:  # every listed name is overridable with its own current value
        c = RunConfig.preset("local")
        node = c
        for part in n.split("."):
            node = getattr(node, part)
        assert c.with_overrides({n: node}) == c
    c = RunConfig.preset("local").with_overrides(["deform.lam=6", "render.fov=[60,70]", "epochs=60"])
    assert c.changed_fields() == {"deform.lam": 6.0, "render.fov": [60.0, 70.0], "epochs": 60}
    assert RunConfig.preset("global").changed_fields() == {}
    assert RunConfig.from_dict({"preset": "custom", "seed": 4}).changed_fields() == {"seed": 4}


@settings(max_examples=60, deadline=None)
@given(prompt=st.text(max_size=40), neg=st.text(alphabet=st.characters(max_codepoint=0x9F), max_size=20))
def test_toml_text_round_trip_property(prompt, neg):
    c = RunConfig.preset("global").with_overrides({"guidance.prompt": prompt, "guidance.negative_prompt": neg})
    back = RunConfig.from_dict(tomllib.loads(c.to_toml()))
    assert back == c and back.guidance.prompt == prompt and back.guidance.negative_prompt == neg


def test_numpy_scalars_are_accepted():
    import numpy as np
    c = RunConfig.preset("local").with_overrides({"epochs": np.int64(12), "deform.lam": np.float32(6.5),
                                                  "remesh.smooth": np.bool_(False)})
    assert c.epochs == 12 and type(c.epochs) is int
    assert c.deform.lam == 6.5 and type(c.deform.lam) is float
    assert c.remesh.smooth is False
    assert RunConfig.from_json(c.to_json()) == c
    with pytest.raises(ConfigError, match="remesh.smooth must be true or false"):
        RunConfig.preset("local").with_overrides({"remesh.smooth": np.int64(1)})


def test_pickle_hash_and_replace():
    import pickle

    c = RunConfig.preset("global")
    assert pickle.loads(pickle.dumps(c)) == c and hash(c) == hash(RunConfig.preset("global"))
    assert dataclasses.replace(c, epochs=3).epochs == 3
    with pytest.raises(ConfigError, match="epochs must be >= 1"):
        dataclasses.replace(c, epochs=0)
