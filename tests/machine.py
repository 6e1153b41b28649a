"""What this machine has for the tests: the shared folder, and what to do when something is missing
(skip on a developer's machine; fail under ``.ci/run``, which installs everything)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def shared_dir() -> Path:
    """The project's shared folder (benchmark meshes, research notes)."""
    env = os.environ.get("RADMESH_SHARED")
    return Path(env) if env else Path(__file__).parents[1].parent / "shared"


def unavailable(reason: str) -> None:
    """This machine lacks something a test needs (a display stack, the shared meshes): skip it on
    a developer's machine, but fail under ``.ci/run``, which installs all of it and sets
    ``RADMESH_REQUIRE_ALL=1`` (a skip there would hide a broken set-up)."""
    if os.environ.get("RADMESH_REQUIRE_ALL"):
        pytest.fail(f"{reason} [RADMESH_REQUIRE_ALL is set: CI provides this, so the test may not skip]",
                    pytrace=False)
    pytest.skip(reason)


def require(module: str, reason: str) -> None:
    """A module-level guard for an optional extra: :func:`unavailable` unless ``module`` imports."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        unavailable(reason)
