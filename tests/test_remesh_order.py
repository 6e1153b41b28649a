"""The memory order the remesher puts its working arrays in: Morton keys and their radix sort."""

from __future__ import annotations

import numpy as np
import pytest

from radmesh.remesh._ops import _morton3, radix_order


def _morton_reference(x: int, y: int, z: int) -> int:
    k = 0
    for b in range(21):
        k |= ((x >> b) & 1) << (3 * b) | ((y >> b) & 1) << (3 * b + 1) | ((z >> b) & 1) << (3 * b + 2)
    return k


def test_morton_key_interleaves_the_bits_of_the_three_coordinates():
    rng = np.random.default_rng(0)
    cases = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (2**21 - 1,) * 3, (2**21 - 1, 0, 5)]
    cases += [tuple(int(c) for c in rng.integers(0, 2**21, 3)) for _ in range(200)]
    for x, y, z in cases:
        assert int(_morton3(x, y, z)) == _morton_reference(x, y, z), (x, y, z)


@pytest.mark.parametrize("n,bits", [(0, 33), (1, 33), (5000, 11), (5000, 22), (20000, 33), (3000, 63)])
def test_radix_order_is_the_stable_argsort(n, bits):
    rng = np.random.default_rng(n + bits)
    # few distinct values, so that ties (which a stable sort keeps in index order) are common
    keys = rng.integers(0, 2**bits, max(n // 4, 1), dtype=np.uint64, endpoint=False)[rng.integers(0, max(n // 4, 1), n)]
    got = radix_order(keys, bits)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, np.argsort(keys, kind="stable"))
