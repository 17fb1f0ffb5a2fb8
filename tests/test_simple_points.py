"""keep_topology's bit-parallel neighbourhood tests (_repair_nb: _is_simple, _loss_keeps,
_gain_keeps, _flood on neighbourhood sets in the block layout; _window7_connected and
_window17_connected) against slow, obviously correct references: components counted by
scipy.ndimage.label on the 3x3x3 neighbourhood, and a plain depth-first flood of the window."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numba import config
from scipy import ndimage

from wellcomposed import _descent_nb as d
from wellcomposed import _repair_nb as r

# pure Python under NUMBA_DISABLE_JIT=1 (make coverage): fewer cases there
FEW = config.DISABLE_JIT

_L1 = np.abs(np.indices((3, 3, 3)) - 1).sum(0)  # L1 distance to the centre
_N26 = _L1 > 0
_N18 = (_L1 > 0) & (_L1 <= 2)
_FACES = _L1 == 1
_S26 = np.ones((3, 3, 3), bool)
_S6 = ndimage.generate_binary_structure(3, 1)


# --- references, from the definitions -----------------------------------------------------


def ref_object_connected(block):
    """The set's 26 neighbours of the centre are non-empty and one 26-component."""
    return ndimage.label(block & _N26, _S26)[1] == 1


def ref_background_components(block):
    """Number of 6-components of the complement within the 18-neighbourhood that hold a face
    neighbour of the centre."""
    comps, _ = ndimage.label(~block & _N18, _S6)
    return len(set(comps[_FACES].tolist()) - {0})


def ref_is_simple(block):
    """26/6 simple point (Bertrand): one object component, one background component."""
    return ref_object_connected(block) and ref_background_components(block) == 1


def ref_loss_keeps(block):
    """Taking the centre away splits no component (its 26 neighbours in the set are one
    component) and opens no cavity (a face neighbour is outside the set)."""
    return ref_object_connected(block) and bool((~block & _FACES).any())


def ref_gain_keeps(block):
    """Giving the centre to the set adds no component (it has a 26-neighbour in the set) and no
    cavity (at most one background component at its faces)."""
    return bool((block & _N26).any()) and ref_background_components(block) <= 1


def layout(block):
    """Neighbourhood set in the block layout (bit x * 16 + y * 4 + z)."""
    x, y, z = np.nonzero(block)
    return int(sum(1 << int(b) for b in x * 16 + y * 4 + z))


def compact(block):
    """_descent_nb's 27-bit set (bit x * 9 + y * 3 + z)."""
    return int(sum(1 << b for b in np.flatnonzero(block.reshape(-1))))


def blocks():
    """Random neighbourhoods of many densities, every pattern of the six face neighbours (with
    random edges and corners), and the one-voxel / all-but-one-voxel cases."""
    rng = np.random.default_rng(7)
    n = 300 if FEW else 3000
    out = [rng.random((3, 3, 3)) < rng.uniform(0.05, 0.95) for _ in range(n)]
    faces = np.argwhere(_FACES)
    for pattern in itertools.product((False, True), repeat=6):
        for _ in range(2 if FEW else 12):
            b = rng.random((3, 3, 3)) < rng.uniform(0.2, 0.8)
            for (x, y, z), on in zip(faces, pattern):
                b[x, y, z] = on
            out.append(b)
    for t in range(27):
        one = np.zeros(27, bool)
        one[t] = True
        out += [one.reshape(3, 3, 3), ~one.reshape(3, 3, 3)]
    out += [np.zeros((3, 3, 3), bool), np.ones((3, 3, 3), bool)]
    return out


# --- the tests -------------------------------------------------------------------------------


def test_neighbourhood_tests_match_the_definitions():
    seen = set()
    for block in blocks():
        want = (ref_is_simple(block), ref_loss_keeps(block), ref_gain_keeps(block))
        seen.add(want)
        for centre in (False, True):  # the centre's own bit is ignored
            blk = block.copy()
            blk[1, 1, 1] = centre
            m = layout(blk)
            got = (r._is_simple(m), r._loss_keeps(m), r._gain_keeps(m))
            assert got == want, blk.astype(int)
            # and the same answers as the descent's bit-by-bit floods (27-bit layout)
            c = compact(blk)
            assert (d._is_simple(c), d._loss_keeps(c), d._gain_keeps(c)) == want
    # every combination that can occur did occur (simple is the other two together)
    assert seen == {(True, True, True), (False, False, False), (False, True, False),
                    (False, False, True)}


def test_flood_is_the_component_of_the_seed():
    rng = np.random.default_rng(3)
    for _ in range(100 if FEW else 1000):
        block = rng.random((3, 3, 3)) < rng.uniform(0.2, 0.9)
        pts = np.argwhere(block)
        if not len(pts):
            continue
        seed = tuple(pts[rng.integers(len(pts))])
        for six, st in ((False, _S26), (True, _S6)):
            comps, _ = ndimage.label(block, st)
            want = layout(comps == comps[seed])
            assert r._flood(1 << (seed[0] * 16 + seed[1] * 4 + seed[2]), layout(block),
                            six) == want


def test_neighbourhood_read_off_the_block():
    """_nbhd(vals, b, rank) is the 3x3x3 set of ``rank`` around each centre-cube voxel b."""
    rng = np.random.default_rng(4)
    for _ in range(20 if FEW else 200):
        vals = rng.integers(-1, 3, 64).astype(np.int64)
        cube = vals.reshape(4, 4, 4)
        for b in (21, 22, 25, 26, 37, 38, 41, 42):
            x, y, z = b // 16, (b // 4) % 4, b % 4
            for rank in (-1, 0, 1, 2):
                want = layout(cube[x - 1:x + 2, y - 1:y + 2, z - 1:z + 2] == rank)
                assert r._nbhd(vals, b, rank) == want


def _window_cases(rng, n_cases):
    """Random grids, a position (i, j, k), and a hypothetical 4x4x4 block over it."""
    for _ in range(n_cases):
        shape = tuple(int(x) for x in rng.integers(4, 24, 3))
        ranks = ((rng.random(shape) < rng.uniform(0.2, 0.7))
                 + 2 * (rng.random(shape) < 0.2)).astype(np.uint8)
        i, j, k = (int(rng.integers(0, n - 1)) for n in shape)
        tmp = np.full(64, -1, np.int64)
        for x, y, z in itertools.product(range(4), repeat=3):
            g = (i - 1 + x, j - 1 + y, k - 1 + z)
            if all(0 <= g[a] < shape[a] for a in range(3)):
                tmp[x * 16 + y * 4 + z] = (rng.integers(0, 4) if rng.random() < 0.3
                                           else ranks[g])
        yield ranks, tmp, i, j, k


@pytest.mark.parametrize("wr", [3, 8])
def test_bit_parallel_windows_match_the_flood(wr):
    """_window7_connected / _window17_connected == _window_connected (a depth-first flood),
    on random grids (many inside the grid, many at its border) and hypothetical blocks."""
    rng = np.random.default_rng(11 + wr)
    mark = np.zeros(r._WMAX + 1, np.int64)
    stack = np.empty(r._WMAX, np.int64)
    work = np.empty(r._WMAX, np.int64)
    seen = set()
    for ranks, tmp, i, j, k in _window_cases(rng, 4 if FEW else 120):
        for b in (21, 22, 25, 26, 37, 38, 41, 42):
            for rank in (0, 1, 2):
                for inside, six in ((True, False), (False, True), (True, True),
                                    (False, False)):
                    want = r._window_connected(ranks, tmp, i, j, k, b, rank, inside, six, mark,
                                               stack, wr)
                    if wr == 3:
                        got = r._window7_connected(ranks, tmp, i, j, k, b, rank, inside, six,
                                                   work)
                    else:
                        got = r._window17_connected(ranks, tmp, i, j, k, b, rank, inside, six,
                                                    work)
                    assert got == want, (ranks.shape, i, j, k, b, rank, inside, six)
                    seen.add(want)
    assert seen == {True, False}
