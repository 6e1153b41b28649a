"""ScaleClamp: the softcap and leaky clamps, presets and validation."""

from __future__ import annotations

import pytest
import torch

from radmesh.config import ScaleClampConfig
from radmesh.deform import ScaleClamp
from radmesh.errors import ConfigError


def test_softcap_constants_and_c1_joint():
    c = ScaleClamp.preset("local")
    x0, o = c.softcap_constants()
    assert x0 == pytest.approx(9.0825, abs=1e-4)
    assert o == pytest.approx(7.1721, abs=1e-4)
    x = torch.tensor([x0 - 1e-7, x0 + 1e-7], dtype=torch.float64, requires_grad=True)
    y = c(x)
    assert abs(float((y[1] - y[0]).detach())) < 1e-6                # continuous
    y.sum().backward()
    assert torch.allclose(x.grad, torch.ones(2, dtype=torch.float64), atol=1e-5)   # C¹
    v = c(torch.tensor([0.001, 1.0, 5.0, 12.0, 1e4], dtype=torch.float64))
    assert v.tolist()[:3] == [0.005, 1.0, 5.0]
    assert 9.96 < float(v[3]) < 9.98 and float(v[4]) == pytest.approx(10.0)


def test_leaky_values():
    c = ScaleClamp.preset("global")
    v = c(torch.tensor([0.5, 0.98, 1.0, 3.0, 10.0, 20.0], dtype=torch.float64)).tolist()
    assert v == pytest.approx([0.98 - 0.001 * 0.48, 0.98, 1.0, 3.0, 10.0, 10.01], abs=1e-12)


def test_none_and_from_config():
    x = torch.tensor([-3.0, 0.0, 100.0])
    assert torch.equal(ScaleClamp("none")(x), x)
    c = ScaleClamp.from_config(ScaleClampConfig(mode="leaky", min=0.98, max=10.0, slope=0.001))
    assert c == ScaleClamp.preset("global")
    assert ScaleClamp.from_config({"mode": "softcap"}) == ScaleClamp()


def test_validation_names_field():
    with pytest.raises(ConfigError, match="scale_clamp.mode"):
        ScaleClamp("hard")
    with pytest.raises(ConfigError, match="scale_clamp.k"):
        ScaleClamp("softcap", k=3.0)
    with pytest.raises(ConfigError, match="scale_clamp.min must be < scale_clamp.max"):
        ScaleClamp("leaky", min=2.0, max=1.0)
    with pytest.raises(ConfigError, match="unknown scale_clamp field"):
        ScaleClamp.from_config({"floor": 1.0})
    with pytest.raises(ConfigError, match="preset"):
        ScaleClamp.preset("medium")
