"""What to do when this machine lacks something a test needs (skip on a developer's machine; fail
under ``.ci/run``, which installs everything)."""

from __future__ import annotations

import os

import pytest


def unavailable(reason: str) -> None:
    """This machine lacks something a test needs (a display stack, an optional extra): skip it on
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
