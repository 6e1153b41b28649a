"""The remesher's refinement of long edges: a face whose three edges are all too long becomes four
similar triangles (red refinement), not a cascade of bisections that the collapse step undoes again."""
from __future__ import annotations

import numpy as np
import trimesh

from radmesh.remesh import remesh
from tests.test_remesh import check_common, fq, mean_edge


def test_all_long_edges_give_one_to_four_subdivision():
    m = trimesh.creation.icosphere(2)
    V, F = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    L = 0.5 * mean_edge(V, F)  # every edge is > 4/3 L, every half is in [4/5 L, 4/3 L]
    r = remesh(V, F, L, iterations=1, smooth=False)
    check_common(V, F, r)
    assert len(r.faces) == 4 * len(F)
    E = np.sort(np.concatenate([r.faces[:, [0, 1]], r.faces[:, [1, 2]], r.faces[:, [2, 0]]]), 1)
    val = np.bincount(np.unique(E, axis=0).ravel())
    assert np.array_equal(np.bincount(val), np.bincount(np.r_[np.full(12, 5), np.full(len(r.vertices) - 12, 6)]))
    # the four children of a face are similar to it: the same qualities, four times over
    assert np.allclose(np.sort(fq(r.vertices, r.faces)), np.sort(np.repeat(fq(V, F), 4)), atol=1e-12)


def test_split_after_refine_visits_only_what_refine_changed(monkeypatch):
    """``split_long_edges(after_refine=True)`` skips, in its first pass, the faces refinement left alone;
    the mesh it leaves is bit-identical to a first pass over every face."""
    import radmesh.remesh._core as core
    from radmesh.remesh._ops import Work, split_long_edges
    from tests.conftest import spot_stretch

    V, F = spot_stretch()
    sel = V[:, 1] >= np.quantile(V[:, 1], 0.4)
    splits = []

    def both(w, hi, after_refine=False, surf=None):
        assert after_refine
        full = Work(*[a.copy() for a in w])
        expect = split_long_edges(full, hi, False, surf)
        got = split_long_edges(w, hi, True, surf)
        assert got == expect
        for name, a, b in zip(Work._fields, w, full):
            # scratch (stamps, smoothing and fan buffers) is not part of the mesh; the rest is compared
            # bit for bit, so uninitialised slots past the counts (NaN patterns included) must match too
            if name not in ("tch", "mark", "Q", "W", "buf", "buf2"):
                assert a.tobytes() == b.tobytes(), name
        splits.append(got[1])
        return got

    monkeypatch.setattr(core, "split_long_edges", both)
    remesh(V, F, 0.5 * mean_edge(V, F), selection=sel)
    assert len(splits) == 2 and splits[0] > 1000  # the first iteration bisects many edges after refinement


def test_a_split_whose_midpoint_projects_onto_an_endpoint_still_halves_the_edge():
    """New vertices are put on the input surface at once; where the closest input point of an edge's
    midpoint is one of its endpoints (the midpoint lies in that vertex's Voronoi region of the input),
    that placement would not shorten the edge, and bisecting the new edge again gave the same point:
    the split pass never ended (seen at a thin feature of a stretched Spot at 0.5x its mean edge)."""
    import radmesh.remesh._core as core
    from radmesh.remesh._assemble import input_maps
    from radmesh.remesh._ops import split_long_edges
    from radmesh.remesh._project import Surface
    from radmesh.remesh._topology import build_topology

    # the input: one triangle with a corner at the origin, seen from -x only through that corner
    V0 = np.array([[0.0, 0, 0], [1, 1, 0], [1, -1, 0]])
    F0 = np.array([[0, 1, 2]])
    opp0 = build_topology(F0, 3)[0]
    vstart, vfaces, _, _, bprev, bnext = input_maps(F0, 3, opp0)
    surf = Surface(V0, *(a.astype(core._INDEX) for a in (F0, opp0, vstart, vfaces, bprev, bnext)))
    # the working mesh: two faces on the long edge a = (-2, 0, 0), b = (0, 0, 0) (the input's corner)
    P = np.array([[-2.0, 0, 0], [0, 0, 0], [-1, 0.5, 0.1], [-1, -0.5, 0.1]])
    F = np.array([[0, 1, 2], [1, 0, 3]])
    opp, vhe, val, vb = build_topology(F, 4)
    L = 0.5
    w = core._work(P, F, opp, vhe, val, vb, np.ones(4, bool), np.zeros(4, bool), np.full(4, L),
                   np.zeros(4, np.int64), np.full(4, -1, np.int64), 200, 400, 32)
    w.moved[:4] = True  # none of them is an input vertex
    w.vorig[:4] = -1
    w.forig[:2] = -1
    status, n = split_long_edges(w, core.SPLIT_ABOVE, False, surf)
    assert status == 0 and 0 < n < 60, (status, n)
    nv, nf = int(w.cnt[0]), int(w.cnt[1])
    Fw = w.F[:nf][w.F[:nf, 0] >= 0]
    lens = np.linalg.norm(w.P[Fw] - w.P[np.roll(Fw, -1, axis=1)], axis=2)
    assert lens.max() <= core.SPLIT_ABOVE * L and lens.min() > 0.1 * L, (lens.min(), lens.max())
