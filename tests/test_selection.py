"""radmesh.selection: file formats and errors, grow/erode ring counts, border vertices."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path

from radmesh.errors import SelectionError
from radmesh.selection import (_adjacency, boundary_vertices, erode_selection, grow_selection,
                               load_selection, save_selection)


def _grid(n: int = 20):
    """Regular n×n planar grid split by one diagonal direction: interior valence 6."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    V = np.stack([i.ravel(), j.ravel(), np.zeros(n * n)], axis=1).astype(np.float64)
    idx = lambda a, b: a * n + b  # noqa: E731
    F = []
    for a in range(n - 1):
        for b in range(n - 1):
            F.append([idx(a, b), idx(a + 1, b), idx(a + 1, b + 1)])
            F.append([idx(a, b), idx(a + 1, b + 1), idx(a, b + 1)])
    return V, np.asarray(F, dtype=np.int64)


def _dist_to(F, n, targets):
    A = _adjacency(F, n)
    return shortest_path(A, unweighted=True, indices=np.flatnonzero(targets)).min(axis=0)


# ------------------------------------------------------------------ files
def test_npy_bool_mask(tmp_path):
    m = np.zeros(10, bool)
    m[[1, 4, 7]] = True
    np.save(tmp_path / "m.npy", m)
    out = load_selection(tmp_path / "m.npy", 10)
    assert out.dtype == np.bool_ and np.array_equal(out, m)


@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.uint8, np.float32, np.float64])
def test_npy_01_masks(tmp_path, dtype):
    m = np.array([0, 1, 1, 0, 1, 0], dtype=dtype)
    np.save(tmp_path / "m.npy", m)
    assert load_selection(tmp_path / "m.npy", 6).tolist() == [False, True, True, False, True, False]


def test_npy_index_array(tmp_path):
    np.save(tmp_path / "i.npy", np.array([3, 0, 3, 9], dtype=np.int64))
    out = load_selection(tmp_path / "i.npy", 12)
    assert np.flatnonzero(out).tolist() == [0, 3, 9]
    np.save(tmp_path / "col.npy", np.array([[2], [5]], dtype=np.int32))  # (K,1) column
    assert np.flatnonzero(load_selection(tmp_path / "col.npy", 6)).tolist() == [2, 5]


def test_text_indices_with_comments_and_separators(tmp_path):
    p = tmp_path / "sel.txt"
    p.write_text("# cap of the sphere\n0 1, 2\n\n5,6   # trailing comment\n  7\n9;10\n")
    assert np.flatnonzero(load_selection(p, 11)).tolist() == [0, 1, 2, 5, 6, 7, 9, 10]


@pytest.mark.parametrize("suffix", [".npy", ".txt", ".sel"])
def test_save_load_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(1)
    m = rng.random(500) < 0.3
    p = save_selection(tmp_path / f"s{suffix}", m)
    assert np.array_equal(load_selection(p, 500), m)
    assert [x.name for x in tmp_path.iterdir()] == [f"s{suffix}"]  # atomic: no temp file left
    if suffix != ".npy":
        assert p.read_text().startswith(f"# RADmesh vertex selection: {m.sum()} of 500 vertices")


def test_errors_wrong_length(tmp_path):
    np.save(tmp_path / "m.npy", np.ones(9, bool))
    with pytest.raises(SelectionError, match="bool mask has 9 entries but the mesh has 10 vertices"):
        load_selection(tmp_path / "m.npy", 10)
    np.save(tmp_path / "f.npy", np.ones(9, np.float32))
    with pytest.raises(SelectionError, match="0/1 mask has 9 entries but the mesh has 10 vertices"):
        load_selection(tmp_path / "f.npy", 10)


def test_errors_out_of_range(tmp_path):
    (tmp_path / "s.txt").write_text("1 2 10 11 -1\n")
    with pytest.raises(SelectionError) as ei:
        load_selection(tmp_path / "s.txt", 10)
    msg = str(ei.value)
    assert "3 vertex index(es) out of range [0, 9]" in msg and "-1, 10, 11" in msg
    np.save(tmp_path / "i.npy", np.array([0, 50]))
    with pytest.raises(SelectionError, match=r"out of range \[0, 9\] \(e.g. 50\)"):
        load_selection(tmp_path / "i.npy", 10)


def test_errors_unreadable(tmp_path):
    with pytest.raises(SelectionError, match="does not exist"):
        load_selection(tmp_path / "nope.npy", 10)
    (tmp_path / "bad.txt").write_text("1 2\n3 x4\n")
    with pytest.raises(SelectionError, match=r"line 2: 'x4' is not an integer vertex index"):
        load_selection(tmp_path / "bad.txt", 10)
    (tmp_path / "fake.npy").write_text("0 1 2")
    with pytest.raises(SelectionError, match="has a numpy suffix but is not a .npy array"):
        load_selection(tmp_path / "fake.npy", 10)
    (tmp_path / "bin.dat").write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(SelectionError, match="neither a .npy array nor a text file"):
        load_selection(tmp_path / "bin.dat", 10)
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(SelectionError, match="cannot read .* as a numpy array"):
        load_selection(tmp_path / "obj.npy", 10)
    np.save(tmp_path / "two.npy", np.ones((3, 4), bool))
    with pytest.raises(SelectionError, match=r"expected a 1-D mask or index array, got shape \(3, 4\)"):
        load_selection(tmp_path / "two.npy", 12)
    np.save(tmp_path / "fl.npy", np.array([0.2, 0.9, 1.0]))
    with pytest.raises(SelectionError, match="a float array must be a 0/1 mask"):
        load_selection(tmp_path / "fl.npy", 3)


def test_empty_selection(tmp_path):
    np.save(tmp_path / "z.npy", np.zeros(8, bool))
    with pytest.raises(SelectionError, match="selects no vertices"):
        load_selection(tmp_path / "z.npy", 8)
    assert not load_selection(tmp_path / "z.npy", 8, require_nonempty=False).any()
    (tmp_path / "e.txt").write_text("# nothing here\n")
    with pytest.raises(SelectionError, match="selects no vertices"):
        load_selection(tmp_path / "e.txt", 8)


def test_save_rejects_non_masks(tmp_path):
    with pytest.raises(SelectionError, match="must be a 1-D"):
        save_selection(tmp_path / "x.npy", np.ones((2, 2), bool))
    with pytest.raises(SelectionError, match="must be a bool mask"):
        save_selection(tmp_path / "x.npy", np.array([0, 2, 1]))


# ------------------------------------------------------------------ morphology
@pytest.mark.parametrize("rings", [0, 1, 2, 3, 5])
def test_grow_matches_graph_distance(rings):
    V, F = _grid(16)
    seed = np.zeros(len(V), bool)
    seed[[8 * 16 + 8, 3 * 16 + 3]] = True
    D = _dist_to(F, len(V), seed)
    assert np.array_equal(grow_selection(F, seed, rings), D <= rings)


def test_erode_two_rings_along_a_straight_border():
    V, F = _grid(20)
    sel = V[:, 0] >= 8
    D = _dist_to(F, len(V), ~sel)  # 1 = border vertex
    er = erode_selection(F, sel, 2)
    inner = (V[:, 1] > 3) & (V[:, 1] < 16)  # away from the grid's outer boundary
    assert np.array_equal(er[inner], (D >= 3)[inner])
    # exactly two rings removed along the straight border: columns 8 and 9 go, 10.. stay
    row = V[:, 1] == 10
    assert er[row & (V[:, 0] == 9)].sum() == 0 and er[row & (V[:, 0] == 10)].all()


def test_erode_smoothing_values_and_threshold():
    V, F = _grid(20)
    sel = V[:, 0] >= 8
    from radmesh.selection import _uniform_smooth

    sigma = _uniform_smooth(_adjacency(F, len(V)), sel.astype(float), 0.5, 2)
    r = V[:, 1] == 10
    # valence-6 straight border: border 0.75, next ring 35/36, third ring 1
    assert sigma[r & (V[:, 0] == 8)] == pytest.approx([0.75], abs=1e-12)
    assert sigma[r & (V[:, 0] == 9)] == pytest.approx([35 / 36], abs=1e-12)
    assert sigma[r & (V[:, 0] == 10)] == pytest.approx([1.0], abs=1e-12)
    # a threshold just under 35/36 keeps the second ring
    assert erode_selection(F, sel, 2, threshold=0.97)[r & (V[:, 0] == 9)].all()


def test_erode_disc_keeps_deep_vertices_and_is_subset():
    V, F = _grid(21)
    disc = np.linalg.norm(V[:, :2] - [10, 10], axis=1) <= 6
    D = _dist_to(F, len(V), ~disc)
    er = erode_selection(F, disc, 2)
    assert er[D >= 3].all() and not er[D <= 1].any()
    assert not (er & ~disc).any()
    assert 0 < er[D == 2].sum() < (D == 2).sum()  # curved border: a few distance-2 vertices survive
    # lam = 1 would push unselected vertices up; the result stays a subset of the selection
    assert not (erode_selection(F, disc, 1, lam=1.0) & ~disc).any()
    assert np.array_equal(erode_selection(F, disc, 0), disc)


def test_boundary_vertices():
    V, F = _grid(12)
    sel = (V[:, 0] >= 3) & (V[:, 0] <= 7)
    D = _dist_to(F, len(V), ~sel)
    b = boundary_vertices(F, sel)
    assert b.dtype == np.int64 and np.array_equal(b, np.flatnonzero(sel & (D == 1)))
    assert boundary_vertices(F, np.ones(len(V), bool)).size == 0


def test_morphology_accepts_tensors_and_checks_inputs():
    import torch
    V, F = _grid(8)
    sel = V[:, 0] >= 4
    assert np.array_equal(grow_selection(torch.from_numpy(F), torch.from_numpy(sel), 1),
                          grow_selection(F, sel, 1))
    with pytest.raises(SelectionError, match="has 3 entries but the mesh"):
        from radmesh.selection import selection_mask
        selection_mask(np.ones(3, bool), 4)
    with pytest.raises(ValueError, match="rings must be >= 0"):
        grow_selection(F, sel, -1)
    with pytest.raises(ValueError, match="faces index vertices outside"):
        grow_selection(F, sel[:10], 1)
