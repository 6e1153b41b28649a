"""An epoch's own code (``Run._epoch``, ``Adam``) reads one thing back from the device: the
epoch's values in one transfer. Counted on the CPU with a dispatch mode: every ``float()``,
``int()``, ``bool()`` or ``.item()`` of a tensor is an ``aten._local_scalar_dense`` call, which on a
GPU waits for the device."""

from __future__ import annotations

import os
import traceback

import torch
from torch.utils._python_dispatch import TorchDispatchMode

import radmesh
from radmesh.config import RunConfig
from radmesh.guidance import make_guidance
from radmesh.run import Run
from tests.conftest import icosphere

PKG = os.path.dirname(radmesh.__file__)
OWN = {os.path.join(PKG, "run", "run.py"), os.path.join(PKG, "run", "adam.py")}


class _ScalarReads(TorchDispatchMode):
    """Records, for every scalar read, the innermost radmesh file and line that asked for it."""

    def __init__(self):
        super().__init__()
        self.sites: list[tuple[str, int]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten._local_scalar_dense.default:
            for fr in reversed(traceback.extract_stack()):
                if fr.filename.startswith(PKG):
                    self.sites.append((fr.filename, fr.lineno))
                    break
        return func(*args, **(kwargs or {}))


def test_an_epoch_reads_its_own_values_back_once():
    V, F = icosphere(1)
    cfg = RunConfig.preset("local").with_overrides([
        "epochs=4", "render.views=2", "render.resolution=16", "remesh.enabled=false",
        "inflate.enabled=false", "optim.accum_steps=2"])
    run = Run((V, F), V[:, 1] > 0.3, cfg, make_guidance("target", target=(V * 1.1, F)))
    own = []
    for _ in range(3):
        with _ScalarReads() as m:
            info = run.step()
        own.append([s for s in m.sites if s[0] in OWN])
        assert info.loss > 0 and set(info.losses) == {"l1", "silhouette"}
    # the first epoch of a run checks the q it was given (one read); later ones none of their own
    assert len(own[0]) == 1 and own[1] == own[2] == []
    # q edited from outside: checked again at the next epoch, and the camera distance (which
    # follows the shape's extent) measured again instead of taken from the last epoch's read
    assert run.config.render.adapt_distance
    with torch.no_grad():
        run.q.mul_(1.0)
    with _ScalarReads() as m:
        run.step()
    assert len([s for s in m.sites if s[0] in OWN]) == 2
