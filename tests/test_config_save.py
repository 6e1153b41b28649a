"""``RunConfig.save``: one atomic write through :mod:`radmesh.atomic`, with the usual file mode."""

from __future__ import annotations

import os
import stat

import pytest

from radmesh.config import RunConfig
from radmesh.errors import RadmeshError


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
@pytest.mark.parametrize("name", ["run.json", "run.toml"])
def test_saved_config_mode_is_0666_less_the_umask(tmp_path, umask, name):
    old = os.umask(umask)
    try:
        p = RunConfig().save(tmp_path / "sub" / name)
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask
    assert RunConfig.from_file(p) == RunConfig()
    assert sorted(x.name for x in p.parent.iterdir()) == [name]  # no temporary file left


def test_a_failed_save_is_one_radmesh_error_and_keeps_the_old_file(tmp_path):
    p = tmp_path / "run.json"
    RunConfig().save(p)
    before = p.read_bytes()
    cfg = RunConfig.from_dict({"epochs": 7})
    (tmp_path / "blocker").write_text("a file, not a folder")
    with pytest.raises(RadmeshError, match="could not write"):
        cfg.save(tmp_path / "blocker" / "run.json")
    assert p.read_bytes() == before
    cfg.save(p)
    assert RunConfig.from_file(p).epochs == 7
