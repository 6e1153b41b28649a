"""Ramp schedule strings (the grammar is in radmesh/schedule.py's docstring)."""

import pytest

from radmesh.errors import ConfigError
from radmesh.schedule import Schedule


def test_local_target_length_multipliers():
    s = Schedule.parse("1.7>1.3:10; 1.3>1:5")
    got = [round(s(i), 4) for i in range(0, 17)]
    assert got == [1.7444, 1.7, 1.6556, 1.6111, 1.5667, 1.5222, 1.4778, 1.4333, 1.3889, 1.3444, 1.3,
                   1.3, 1.225, 1.15, 1.075, 1.0, 1.0]


def test_global_multipliers_and_stage2_ramp():
    g = Schedule.parse("1.4>1.0:18")
    assert round(g(0), 4) == 1.4235 and g(1) == 1.4 and g(18) == pytest.approx(1.0) and g(22) == 1.0
    w = Schedule.parse("0.0>0.25:1000; 0.25>0.4:700")
    assert w(1) == 0.0 and w(1000) == pytest.approx(0.25) and w(1001) == pytest.approx(0.25)
    assert w(1700) == pytest.approx(0.4) and w(5000) == pytest.approx(0.4)
    assert w(500) == pytest.approx(0.25 * 499 / 999)


def test_constants_and_single_step_phases():
    assert Schedule.parse("1.0")(7) == 1.0
    assert Schedule.parse(0.5)(3) == 0.5
    s = Schedule.parse("2:3; 1>5:1")
    assert [s(e) for e in (1, 3, 4, 9)] == [2.0, 2.0, 5.0, 5.0]
    assert Schedule.parse("0.0").is_zero() and Schedule.parse("0").is_zero()
    assert not Schedule.parse("0>1:2").is_zero()


@pytest.mark.parametrize("bad", ["", "abc", "1>2", "1:0", "1; 2", "nan", "1>2:x"])
def test_bad_schedules_raise(bad):
    with pytest.raises(ConfigError):
        Schedule.parse(bad)
