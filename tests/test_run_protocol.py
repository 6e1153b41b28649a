"""The typed contracts between a run, its guidance and its readers.

``Run`` and the process worker's ``RunMirror`` both satisfy ``RunLike`` (what the session, the
workers and the viewer read), and the run talks to its guidance only through ``Guidance``'s
declared members.
"""

from __future__ import annotations

import inspect
import typing

import numpy as np
import pytest
import torch

from radmesh.config import RunConfig
from radmesh.guidance import make_guidance
from radmesh.guidance.base import Guidance
from radmesh.run import Run, RunState
from radmesh.run.protocols import RunLike
from radmesh.session.process_worker import MirrorState, RunMirror
from tests.conftest import icosphere

MEMBERS = {"epoch", "total_epochs", "seconds", "normalization", "vertices", "faces", "selection",
           "face_origin", "original_xyz", "original_vertices", "snapshots", "done", "layers"}


def _tiny_config():
    return RunConfig.preset("local").with_overrides([
        "epochs=2", "render.views=1", "render.resolution=16", "remesh.enabled=false",
        "inflate.enabled=false", "guidance.kind=target"])


def test_the_protocol_lists_what_the_readers_use():
    names = {n for n in dir(RunLike) if not n.startswith("_")} | set(typing.get_type_hints(RunLike))
    assert names == MEMBERS


def test_run_and_the_mirror_are_run_like():
    V, F = icosphere(1)
    cfg = _tiny_config()
    run = Run((V, F), V[:, 1] > 0.3, cfg, make_guidance("target", target=(V * 1.1, F)))
    assert isinstance(run, RunLike)
    m = RunMirror()
    assert isinstance(m, RunLike)
    assert not isinstance(object(), RunLike)
    # the mirror of the run's state answers as the run does
    state = MirrorState(run.epoch, run.total_epochs, run.seconds, run.normalization, run.vertices,
                        run.faces, run.selection, run.face_origin, run.original_xyz, run.layers(),
                        run.original_vertices, list(run.snapshots))
    m.apply(state)
    for name in MEMBERS - {"layers", "normalization"}:
        a, b = getattr(m, name), getattr(run, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, name
    assert set(m.layers()) == set(run.layers())
    assert MirrorState is not RunState  # the mirror's message is not the run's resumable state


def test_run_constructor_is_typed_with_the_real_types():
    from radmesh.mesh import Mesh
    from radmesh.mesh.normalize import Normalization

    names = {"Mesh": Mesh, "Normalization": Normalization, "RunConfig": RunConfig, "Guidance": Guidance}
    hints = typing.get_type_hints(Run.__init__, localns=names)
    assert hints["guidance"] is Guidance
    assert hints["config"] is RunConfig
    assert set(typing.get_args(hints["mesh"])) == {Mesh, tuple[np.ndarray, np.ndarray]}
    assert typing.get_type_hints(Run.from_state, localns=names)["guidance"] is Guidance
    assert "Any" not in str(inspect.signature(Run.__init__))


def test_guidance_declares_deterministic_on_the_base():
    assert Guidance.deterministic is False
    assert make_guidance("target", target=icosphere(1)).deterministic is True


class _Counting(Guidance):
    """A stochastic-looking guidance (``deterministic`` left at the base's False): the loss runs on
    every accumulation step, and its own generator state goes into the run's state."""

    def __init__(self):
        super().__init__(seed=5)
        self.calls = 0
        self.attached = None

    def attach(self, normalization):
        self.attached = normalization

    def loss(self, images, *, epoch, cameras, lights=None, alpha=None):
        self.calls += 1
        torch.rand(1, generator=self.generator)
        val = images.mean()
        self.last_terms = {"mean": val}
        return val


def test_run_uses_the_declared_guidance_members():
    V, F = icosphere(1)
    cfg = _tiny_config().with_overrides(["optim.accum_steps=2"])
    g = _Counting()
    run = Run((V, F), V[:, 1] > 0.3, cfg, g)
    assert g.attached is run.normalization
    info = run.step()
    assert g.calls == 2  # not deterministic: no gradient reuse
    assert set(info.losses) == {"mean"}
    st = run.state()
    assert torch.equal(st.guidance_rng["generator"], g.generator.get_state())
    g2 = _Counting()
    Run.from_state(st, g2)
    assert torch.equal(g2.generator.get_state(), g.generator.get_state())
