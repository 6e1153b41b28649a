"""The run's own preprocessing (``radmesh.run.run.initial_state``) and its remesh schedule: the one
implementation of each, tested directly."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from radmesh.config import RunConfig
from radmesh.errors import SelectionError
from radmesh.guidance import make_guidance
from radmesh.mesh import Normalization, mean_edge_length
from radmesh.preprocess import inflate, inflation_amount, remesh_target_length, selection_volume
from radmesh.run import Run
from radmesh.run.run import initial_state
from tests.shapes import bump_cap

IDENTITY = Normalization(center=np.zeros(3), scale=1.0)  # the input is taken as already normalized


def _sphere(sub: int):
    s = trimesh.creation.icosphere(subdivisions=sub)
    return np.asarray(s.vertices, np.float64), np.asarray(s.faces, np.int64)


def test_local_preprocessing_inflates_by_the_volume_heuristic():
    V, F = _sphere(3)
    V = V * 0.5
    sel = V[:, 1] > 0.25
    cfg = RunConfig.preset("local").with_overrides(["remesh.enabled=false"])
    st = initial_state((V, F), sel, cfg, normalization=IDENTITY)
    vol = selection_volume(V, F, sel)
    assert st.selection_volume == vol and st.inflation == inflation_amount(vol) and 0 < st.inflation < 0.4
    assert st.vertices.tobytes() == inflate(V, F, sel, st.inflation).tobytes()
    assert st.original_vertices.tobytes() == V.tobytes()
    assert st.vertices[~sel].tobytes() == V[~sel].tobytes()
    assert st.avglen == mean_edge_length(V, F) and st.avglen_post_init == st.avglen
    assert st.epoch == 0 and st.remesh_count == 0 and st.rng is None and st.last_target_length is None
    fixed = initial_state((V, F), sel, cfg.with_overrides(["inflate.amount=0.14"]), normalization=IDENTITY)
    assert fixed.inflation == 0.14
    off = initial_state((V, F), sel, cfg.with_overrides(["inflate.enabled=false"]), normalization=IDENTITY)
    assert off.inflation == 0.0 and off.vertices.tobytes() == V.tobytes()


def test_global_preprocessing_and_an_empty_selection():
    V, F = _sphere(2)
    cfg = RunConfig.preset("local").with_overrides(["remesh.enabled=false"])
    st = initial_state((V, F), None, cfg, normalization=IDENTITY)  # everything selected: no inflation
    assert st.inflation == 0.0 and st.selection.all() and st.selection_volume is None
    assert st.vertices.tobytes() == V.tobytes()
    with pytest.raises(SelectionError, match="the selection is empty"):
        initial_state((V, F), np.zeros(len(V), bool), cfg, normalization=IDENTITY)


def test_initial_remesh_uses_the_initial_target_length():
    V, F = _sphere(2)
    sel = V[:, 1] > 0.3
    cfg = RunConfig.preset("local").with_overrides(["remesh.init_iterations=2", "inflate.enabled=false"])
    st = initial_state((V, F), sel, cfg, normalization=IDENTITY)
    assert st.last_target_length == remesh_target_length(cfg.remesh, 0, mean_edge_length(V, F))
    assert st.avglen_post_init == mean_edge_length(st.vertices, st.faces) != st.avglen
    assert len(st.face_origin) == len(st.faces) and (st.face_origin == -1).any()


@pytest.mark.parametrize("epochs, every, events", [(5, 2, [(2, 1), (4, 2), (5, 3)]), (4, 2, [(2, 1), (4, 2)]),
                                                  (3, 5, [(3, 1)])])
def test_the_run_loop_remesh_schedule(tmp_path, epochs, every, events):
    # remeshes at every multiple of `every` and, forced, at the last epoch; the index counts the
    # remeshes, so a forced final remesh between multiples gets the next target, not a repeat
    V, F = _sphere(2)
    trimesh.Trimesh(bump_cap(V), F, process=False).export(tmp_path / "t.obj")
    cfg = RunConfig.preset("local").with_overrides([
        f"epochs={epochs}", f"remesh.every={every}", "render.resolution=24", "render.views=1", "device=cpu",
        "remesh.init_iterations=1", "remesh.iterations=1", "guidance.kind=target",
        f"guidance.target={tmp_path / 't.obj'}"])
    run = Run((V, F), V[:, 1] > 0.3, cfg, make_guidance("target", **cfg.guidance_options()), out_dir=tmp_path / "r")
    lengths = {}
    while not run.done:
        base_avglen = run.avglen
        info = run.step()
        if info.remeshed:
            lengths[info.epoch] = run.last_target_length
            assert run.last_target_length == remesh_target_length(cfg.remesh, info.remesh_index, base_avglen)
    assert [(h.epoch, h.remesh_index) for h in run.history if h.remeshed] == events
    assert [(s.epoch, s.index) for s in run.snapshots] == [(0, 0), *events]
    assert len(set(lengths.values())) == len(events)  # each remesh has its own target
    run.close()
