"""keep_topology's fix-up when the cut voxel went to the most important label (issue 14).

The most important label only grows, so where it surrounds a diagonal contact of another label
L the contact can only be repaired by taking one of L's voxels, and every such choice may cut L
in two. Then no voxel next to the cut can join the pieces again (its neighbours there are all
of the first label); the fix-up looks for a path of voxels through other labels instead
(repair._path_bridge), followed by a local keep_topology run. These are the cases of
``load_parcellation(200)`` (labels 1024, 1058 and 1077, cut by the left white matter), built
small, and the data set itself.

Checks use scipy's labelling (tests/test_keep_topology.split_or_new) and the slow reference
counter, independently of the package's tests.
"""

from __future__ import annotations

import importlib
import itertools

import numpy as np
import pytest
from scipy import ndimage

import wellcomposed as wc
from reference import ref_count_critical_labels
from test_keep_topology import split_or_new

rp = importlib.import_module("wellcomposed.repair")

ORDER = [1, 2, 3, 0]  # 1 first (only grows), 0 last (only shrinks)


def edge_cut(width):
    """Label 2: two 6x6x6 blocks touching along one edge only (x = 7 | 8, y = 7 | 8, z = 2..7),
    inside label 1, the first label: the six 2x2 squares across the edge are critical and only
    a voxel of 2 can change there, which cuts 2 in two. Label 3: an L-shaped strip ``width``
    voxels wide under both blocks, away from the edge (a path through it can join them)."""
    a = np.zeros((16, 16, 16), np.uint8)
    a[1:15, 1:15, 1:15] = 1
    a[2:8, 2:8, 2:8] = 2
    a[8:14, 8:14, 2:8] = 2
    a[2:2 + width, 2:14, 1] = 3
    a[2:14, 14 - width:14, 1] = 3
    return a


def _check(a, res, order, locked=(), one_sided=True):
    """The guarantees of every keep_topology result: well-composed, only the order's allowed
    changes (the first label only grows, the last only shrinks, locked labels unchanged), the
    changed mask exact, every label outside topology_breaks intact and every label in it
    broken, with voxel positions inside the image."""
    out = res.image
    assert all(c == (0, 0) for c in ref_count_critical_labels(out).values())
    np.testing.assert_array_equal(res.changed, out != a)
    assert res.stats.changed == int((out != a).sum())
    first, last = order[0], order[-1]
    if one_sided:  # (every method but "minimal", whose descent may undo either way)
        assert (out[a == first] == first).all()
        assert not ((out == last) & (a != last)).any()
    for lab in locked:
        np.testing.assert_array_equal(out == lab, a == lab)
    breaks = res.stats.topology_breaks
    for label in np.unique(a).tolist():
        if label in breaks:
            assert split_or_new(a, out, label) is not None, label
            assert all(len(v) == 3 and all(0 <= x < n for x, n in zip(v, a.shape))
                       for v in breaks[label])
        else:
            assert split_or_new(a, out, label) is None, (label, breaks)


def _without_paths(monkeypatch, a, seed, **kw):
    monkeypatch.setattr(rp, "_path_bridge", lambda *args: None)
    res = wc.repair_labels(a, order=ORDER, seed=seed, keep_topology=True, **kw)
    monkeypatch.undo()
    return res


@pytest.mark.parametrize("width", [2, 3])
@pytest.mark.parametrize("seed", range(3))
def test_a_path_through_another_label_joins_what_the_first_label_cut(monkeypatch, width, seed):
    a = edge_cut(width)
    paper = wc.repair_labels(a, order=ORDER, seed=seed)
    assert split_or_new(a, paper.image, 2) is not None  # the case: the paper's repair splits 2
    # without the path bridges the fix-up cannot join it (no voxel next to both pieces)
    assert set(_without_paths(monkeypatch, a, seed).stats.topology_breaks) == {2}
    res = wc.repair_labels(a, order=ORDER, seed=seed, keep_topology=True)
    assert res.stats.unsafe >= 1 and res.stats.reconnected >= 1
    assert res.stats.topology_breaks == {} and res.stats.topology_unchecked == ()
    _check(a, res, ORDER)
    # the path went through label 3 (the only label a voxel may be taken from here)
    took = (a != res.image) & (res.image == 2)
    assert took.any() and set(np.unique(a[took]).tolist()) == {3}
    # deterministic for a seed
    again = wc.repair_labels(a, order=ORDER, seed=seed, keep_topology=True)
    np.testing.assert_array_equal(again.image, res.image)
    assert (again.stats.reconnected, again.stats.dissolved, again.stats.changed) == (
        res.stats.reconnected, res.stats.dissolved, res.stats.changed)


def test_a_locked_label_is_no_path(monkeypatch):
    """Label 3 locked: no path may take its voxels, so label 2 stays split and is reported."""
    a = edge_cut(2)
    res = wc.repair_labels(a, order=ORDER, seed=0, keep_topology=True, locked=[3])
    _check(a, res, ORDER, locked=[3])
    assert set(res.stats.topology_breaks) == {2}


def test_monotone_paths_take_only_from_less_important_labels():
    """The chunked repair's fix-up (``monotone``) gives a voxel only to a more important rank:
    with the strip's label before label 2 in the order, no path through it is allowed."""
    a = edge_cut(2)
    ranks = np.empty(a.shape, np.uint8)
    order = [1, 3, 2, 0]
    for r, v in enumerate(order):
        ranks[a == v] = r
    values = np.array(order, np.uint8)
    flat = np.ascontiguousarray(a).reshape(-1)
    frozen, topo = np.zeros(4, np.uint8), np.ones(4, np.uint8)
    for L, monotone, want in ((2, True, None), (2, False, "path")):
        rk = ranks.copy()
        rk[7, 7, 2:8] = 0  # the cut, as the run makes it: the first label took the edge
        piece = np.flatnonzero(rk.reshape(-1) == L)
        piece = piece[np.unravel_index(piece, a.shape)[0] < 8]
        seed = int(piece[0])
        before = rk.copy()
        snap = rk.copy().reshape(-1)
        where = rp._path_bridge(rk, 4, 4, frozen, topo, seed, L, piece, flat, values[L],
                                monotone, np.zeros(a.size, np.uint8),
                                np.empty(4096 + 2, np.int64), snap)
        if want is None:
            assert where is None
            np.testing.assert_array_equal(rk, before)  # a failed try leaves nothing behind
        else:
            assert where is not None and (rk.reshape(-1)[where] != before.reshape(-1)[where]
                                          ).any()
            assert (rk[before == 0] == 0).all()  # the first rank never loses a voxel


def test_a_split_no_repair_within_the_papers_voxels_avoids_is_reported_with_its_voxel():
    """A strip one voxel wide: a path through it would split label 3. Exhaustively, no repair
    that changes at most as many voxels as "paper" keeps label 2 whole and is well-composed
    (each of the six squares across the edge needs a change of its own, so there is one per
    square, of one of its two voxels of 2, to label 1 or 3); keep_topology reports label 2
    with the voxel of the cut, and nothing else."""
    a = edge_cut(1)
    paper = wc.repair_labels(a, order=ORDER, seed=0)
    assert paper.stats.changed == 6
    squares = [((7, 7, z), (8, 8, z)) for z in range(2, 8)]
    avoided = 0
    for choice in itertools.product([(s, t) for s in range(2) for t in (1, 3)], repeat=6):
        b = a.copy()
        for (side, target), sq in zip(choice, squares):
            b[sq[side]] = target
        if wc.is_well_composed(b) and all(split_or_new(a, b, v) is None for v in (1, 2, 3)):
            avoided += 1
    assert avoided == 0
    res = wc.repair_labels(a, order=ORDER, seed=0, keep_topology=True)
    _check(a, res, ORDER)
    assert set(res.stats.topology_breaks) == {2}
    assert res.stats.changed <= paper.stats.changed + 2  # (a dissolution was not taken)
    cut = {p for sq in squares for p in sq}
    assert set(res.stats.topology_breaks[2]) <= cut


def _label_boxes(a, b, values):
    """For each label the bounding box of its voxels in ``a`` or ``b``, one voxel wider."""
    boxes = {}
    for arr in (a, b):
        for v, sl in enumerate(ndimage.find_objects(arr.astype(np.int64)), start=1):
            if sl is None:
                continue
            lo = [max(s.start - 1, 0) for s in sl]
            hi = [min(s.stop + 1, n) for s, n in zip(sl, a.shape)]
            if v in boxes:
                lo = [min(x, y) for x, y in zip(lo, boxes[v][0])]
                hi = [max(x, y) for x, y in zip(hi, boxes[v][1])]
            boxes[v] = (lo, hi)
    return {v: boxes[v] for v in values}


@pytest.fixture(scope="module")
def parcellation200():
    from wellcomposed.data import load_parcellation

    return load_parcellation(200)[0]


@pytest.mark.parametrize("seed", [0, 4])
def test_parcellation_200_no_label_split(parcellation200, seed):
    """The data set of the finding: with keep_topology no label of load_parcellation(200) is
    split or gains a component or cavity (each label checked with scipy in the box of its
    voxels before and after), the output is well-composed, the first label (2, the left white
    matter) only grows, and fewer voxels change than with "paper". (Seed 4: a piece cut 4
    voxels from the unsafe step, which the fix-up once did not look at.)"""
    a = parcellation200
    paper = wc.repair_labels(a, method="paper", seed=seed)
    res = wc.repair_labels(a, method="paper", seed=seed, keep_topology=True)
    out = res.image
    assert wc.is_well_composed(out)
    assert res.stats.topology_breaks == {} and res.stats.topology_unchecked == ()
    first = res.stats.order[0]
    assert (out[a == first] == first).all()
    assert res.stats.changed <= paper.stats.changed
    values = [v for v in np.unique(a).tolist() if v != 0]
    broken = []
    for v, (lo, hi) in _label_boxes(a, out, values).items():
        box = tuple(slice(x, y) for x, y in zip(lo, hi))
        # the box holds every voxel of v (input and output) with one voxel of margin, so its
        # components and cavities are the whole label's
        if split_or_new(a[box], out[box], v) is not None:
            broken.append(v)
    assert broken == []


@pytest.mark.parametrize("method, cases", [("paper", range(48)), ("greedy", [70, 137]),
                                           ("minimal", [52, 200])])
def test_random_images_where_a_path_joins_keep_every_guarantee(monkeypatch, method, cases):
    """Random label images (those of test_keep_topology; for greedy and minimal, cases where a
    path is used, found by a scan of 400): wherever the fix-up joined a piece by a path, the
    result keeps every guarantee (_check: well-composed, the order's one-sided changes but for
    "minimal", the report exact), and the path was needed (without it, fewer pieces joined)."""
    from test_keep_topology import _blocky

    orig = rp._path_bridge
    joined = []

    def spy(*args):
        where = orig(*args)
        joined.append(where is not None)
        return where

    used = 0
    for case in cases:
        rng = np.random.default_rng(100 + case)
        a = _blocky(rng, (14, 13, 12), int(rng.integers(3, 7))).astype(np.int16) * 3 - 2
        order = [int(v) for v in rng.permutation(np.unique(a))]
        joined.clear()
        monkeypatch.setattr(rp, "_path_bridge", spy)
        res = wc.repair_labels(a, order=order, seed=case, keep_topology=True, method=method)
        monkeypatch.undo()
        if not any(joined):
            continue
        used += 1
        _check(a, res, order, one_sided=method != "minimal")
        monkeypatch.setattr(rp, "_path_bridge", lambda *args: None)
        without = wc.repair_labels(a, order=order, seed=case, keep_topology=True,
                                   method=method)
        monkeypatch.undo()
        # the path joined a piece nothing else joins; the report never grows by it
        assert res.stats.reconnected > without.stats.reconnected
        assert set(res.stats.topology_breaks) <= set(without.stats.topology_breaks)
    assert used >= (2 if method == "paper" else 1)  # (paper: cases 6 and 43 today)
