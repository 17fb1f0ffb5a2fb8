"""The window build of _descent_nb.polish: which elements through a window voxel it looks at
(_live20_block, from the voxel's block) and
how it reads a window voxel's 3x3x3 block (_block27 / _masks27 / _compact27), against direct,
obviously correct computations. (The windows, constraints and results as a whole are pinned
by tests/test_descent_reference.py against reference_descent.ref_polish.)"""

import numpy as np
import pytest
from numba import njit

from wellcomposed import _descent_nb as D


@njit(cache=True)
def _masks27(out, p):  # (an intrinsic: callable from compiled code only)
    return D._masks27(out, p)


@njit(cache=True)
def _masks27_live(out, p):
    return D._masks27_live(out, p)


@njit(cache=True)
def _live_of_block(flat, v, n2, plane, out):
    """_live20_block of voxel v as polish's window build computes it."""
    D._block27(flat, v, n2, plane, out)
    _, _, one, inpool, _ = D._masks27_live(out, 0)
    c1 = D._cube_codes(D._compact27(one))
    cp = D._cube_codes(D._compact27(inpool))
    return D._live20_block(cp | ~c1, cp | c1)


def _live_want(flat0, in_pool, offs, v, e):
    """Whether some assignment of the pool corners of element e through v (the others as in
    flat0) makes it critical."""
    bits = [b for b in range(27) if (int(D.ELEMENTS20[e]) >> b) & 1]
    free = [b for b in bits if v + offs[b] in in_pool]
    fixed0 = sum(1 << b for b in bits if v + offs[b] not in in_pool and flat0[v + offs[b]] == 0)
    crit = set(int(p) for p in D.CRITICAL20[e] if p >= 0)
    return any((fixed0 | sum(1 << b for r, b in enumerate(free) if (a >> r) & 1)) in crit
               for a in range(1 << len(free)))


def _offsets(shape):
    n0, n1, n2 = shape
    return [int(a) * n1 * n2 + int(b) * n2 + int(c) for a, b, c in D.OFFSETS27]


def _random_pool(rng, shape, density):
    """Random two-rank image (uint8 0/1) and a sorted pool of off-border voxels."""
    ranks = (rng.random(shape) < rng.uniform(0.2, 0.8)).astype(np.uint8)
    inner = np.zeros(shape, bool)
    inner[1:-1, 1:-1, 1:-1] = True
    pool = np.flatnonzero(inner.reshape(-1) & (rng.random(ranks.size) < density))
    return ranks, pool.astype(np.int64)


@pytest.mark.parametrize("shape, density, seed", [((6, 7, 8), 0.3, 0), ((7, 6, 9), 0.7, 1),
                                                  ((5, 4, 70), 0.4, 2), ((3, 3, 3), 1.0, 4),
                                                  ((4, 5, 6), 0.9, 5), ((5, 5, 5), 0.05, 6)])
def test_live20_block_is_exactly_the_elements_some_assignment_makes_critical(shape, density,
                                                                             seed):
    # the window build's live elements of a pool voxel from its own block (_live20_block):
    # an element is live iff some assignment of its pool corners makes it critical, whatever
    # polish's flag bits on the pool (to revisit, in the window with an index)
    rng = np.random.default_rng(seed)
    ranks, pool = _random_pool(rng, shape, density)
    if pool.size == 0:
        pool = np.array([np.ravel_multi_index((1, 1, 1), shape)], np.int64)
    flat0 = ranks.reshape(-1).copy()
    D.polish_flags(ranks, pool, 0, len(pool), 0)
    flat = ranks.reshape(-1)
    for i, v in enumerate(rng.permutation(pool)[:15]):  # some in a window, as polish marks
        flat[v] = (flat[v] & 15) | ((i + 1) << 4)
    offs = _offsets(shape)
    in_pool = set(int(v) for v in pool)
    plane = shape[1] * shape[2]
    out = np.zeros(64, np.uint8)
    seen = set()
    for v in pool:
        got = int(_live_of_block(flat, int(v), shape[2], plane, out))
        for e in range(20):
            want = _live_want(flat0, in_pool, offs, int(v), e)
            assert bool((got >> e) & 1) == want, (shape, int(v), e)
            seen.add(want)
    assert seen == {True, False} or shape == (3, 3, 3)
    D.polish_flags(ranks, pool, 0, len(pool), 2)
    assert np.array_equal(ranks.reshape(-1), flat0 & 1)


@pytest.mark.parametrize("shape", [(3, 3, 3), (5, 6, 7), (4, 4, 70)])
def test_block27_reads_the_flags_of_the_3x3x3_block(shape):
    # _block27 copies a voxel's 3x3x3 block (the last block of the array byte by byte: its
    # fourth bytes would be past the end); _masks27 / _compact27 give the window build's
    # masks over OFFSETS27: in the window (flag byte >= 16), in it before voxel p (window
    # index 1..p), of rank 0 outside it, in the pool outside it
    rng = np.random.default_rng(len(shape) + shape[2])
    flat = rng.integers(0, 256, size=int(np.prod(shape)), dtype=np.uint8)
    offs = _offsets(shape)
    n0, n1, n2 = shape
    voxels = [(n0 - 2, n1 - 2, n2 - 2), (1, 1, 1)]
    voxels += [tuple(int(rng.integers(1, n - 1)) for n in shape) for _ in range(20)]
    out = np.zeros(64, np.uint8)
    for vox in voxels:
        v = int(np.ravel_multi_index(vox, shape))
        D._block27(flat, v, n2, n1 * n2, out)
        g = [int(flat[v + offs[b]]) for b in range(27)]
        assert [int(out[D.NIBBLE27[b]]) for b in range(27)] == g
        for p in (0, 3, 14):
            masks = [int(D._compact27(m)) for m in _masks27(out, p)]
            want = [sum(1 << b for b in range(27) if cond(g[b])) for cond in (
                lambda x: x >= 16, lambda x: 1 <= x >> 4 <= p, lambda x: (x & 0xF1) == 0,
                lambda x: (x & 0xF2) == 2)]
            assert masks == want, (vox, p)
            live_masks = [int(D._compact27(m)) for m in _masks27_live(out, p)]
            assert live_masks[:2] == want[:2], (vox, p)
            assert live_masks[2:] == [sum(1 << b for b in range(27) if cond(g[b]))
                                      for cond in (lambda x: x & 1, lambda x: x & 2,
                                                   lambda x: (x & 10) == D.EDGE)], (vox, p)


def test_cube_codes_are_q9_of_both_slabs():
    # _cube_codes: the 8 cubes' local codes of a 27-bit mask in one word (byte c: cube c),
    # as the window build used to compute them one by one from Q9
    rng = np.random.default_rng(5)
    for _ in range(500):
        m = int(rng.integers(0, 1 << 27))
        codes = int(D._cube_codes(m))
        for c in range(8):
            lo, sq = 9 * (c >> 2), c & 3
            want = int(D.Q9[(m >> lo) & 511, sq]) | (int(D.Q9[(m >> (lo + 9)) & 511, sq]) << 4)
            assert (codes >> (8 * c)) & 255 == want


@pytest.mark.parametrize("shape", [(3, 3, 3), (4, 5, 6), (1, 4, 5), (2, 2, 9)])
def test_edge_block27_marks_the_voxels_past_the_border_outside(shape):
    # a pool voxel on the grid's border (flag EDGE): _block27 reads its block voxel by voxel,
    # OUTSIDE (rank 1, not in the pool, flag EDGE) past the border, the voxels' bytes inside
    rng = np.random.default_rng(shape[2])
    flat = (rng.integers(0, 256, size=int(np.prod(shape)), dtype=np.uint8) & ~np.uint8(8))
    n0, n1, n2 = shape
    out = np.zeros(64, np.uint8)
    seen = 0
    for vox in np.ndindex(shape):
        if all(0 < vox[d] < shape[d] - 1 for d in range(3)):
            continue
        v = int(np.ravel_multi_index(vox, shape))
        f = flat.copy()
        f[v] |= D.EDGE | 2  # (an EDGE voxel is in the pool)
        D._block27(f, v, n2, n1 * n2, out)
        for b, (a, c, e) in enumerate(D.OFFSETS27):
            u = (vox[0] + a, vox[1] + c, vox[2] + e)
            inside = all(0 <= u[d] < shape[d] for d in range(3))
            want = int(f[np.ravel_multi_index(u, shape)]) if inside else D.OUTSIDE
            assert int(out[D.NIBBLE27[b]]) == want, (vox, b)
        masks = [int(D._compact27(m)) for m in _masks27_live(out, 0)]
        past = sum(1 << b for b, (a, c, e) in enumerate(D.OFFSETS27)
                   if not all(0 <= (vox[d] + (a, c, e)[d]) < shape[d] for d in range(3)))
        assert masks[4] == past and masks[3] & past == 0, vox
        seen += 1
    assert seen > 0
