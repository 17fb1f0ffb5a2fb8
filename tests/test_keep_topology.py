"""keep_topology=True (issue 14): no label split, no new component or cavity, wherever a local
choice can; every other place reported in ``stats.topology_breaks``.

The checks use scipy's connected-component labelling (26-connected labels, 6-connected
complements, outside the grid belonging to every complement), independently of the package's
simple-point tests.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

import wellcomposed as wc
from reference import ref_count_critical_labels

FULL = np.ones((3, 3, 3), bool)
FACE = ndimage.generate_binary_structure(3, 1)


def as3d(a):
    return a[None] if a.ndim == 2 else a


def split_or_new(before, after, label):
    """Why the topology of ``label`` got worse from ``before`` to ``after`` (None if it did not):
    an input component whose remaining voxels lie in two output components, more components
    than in the input, or a new cavity (more complement components)."""
    a, b = as3d(before) == label, as3d(after) == label
    ca, na = ndimage.label(a, FULL)
    cb, nb = ndimage.label(b, FULL)
    for c in range(1, na + 1):
        kept = np.unique(cb[(ca == c) & b])
        if len(kept) > 1:
            return f"input component {c} split into {len(kept)}"
    if nb > na:  # (a component may move by a voxel: counts, as wc.topology's b0)
        return f"components {na} -> {nb}"
    pa = ndimage.label(np.pad(~a, 1, constant_values=True), FACE)[1]
    pb = ndimage.label(np.pad(~b, 1, constant_values=True), FACE)[1]
    if pb > pa:
        return f"complement components {pa} -> {pb}"
    return None


def chain():
    """Label 2 (a thick block) holding a one-voxel diagonal strand of label 3: the paper's
    repair of label 2 cuts the strand; giving voxels of 2 to 3 keeps both in one piece."""
    a = np.full((12, 12, 12), 2, np.uint8)
    a[0] = a[-1] = 0
    a[:, 0] = a[:, -1] = 0
    a[:, :, 0] = a[:, :, -1] = 0
    a[1:4, 1:4, 1:4] = 1
    for t in range(6):
        a[6, 3 + t, 3 + t] = 3
    return a


ORDER = [1, 2, 3, 0]


@pytest.mark.parametrize("seed", range(4))
def test_the_paper_splits_the_strand_keep_topology_does_not(seed):
    a = chain()
    paper = wc.repair_labels(a, order=ORDER, seed=seed)
    assert split_or_new(a, paper.image, 3) is not None  # the case fails without the option
    kept = wc.repair_labels(a, order=ORDER, seed=seed, keep_topology=True)
    assert kept.stats.topology_breaks == {} and kept.stats.unsafe == 0
    for label in (0, 1, 2, 3):
        assert split_or_new(a, kept.image, label) is None
    assert all(c == (0, 0) for c in ref_count_critical_labels(kept.image).values())


def _blocky(rng, shape, k):
    coarse = rng.integers(0, k, size=tuple((x + 2) // 3 for x in shape))
    idx = coarse[np.ix_(*[np.arange(x) // 3 for x in shape])]
    return np.where(rng.random(shape) < 0.15, rng.integers(0, k, size=shape), idx)


def _check_guarantees(a, res, order, locked=(), one_sided=True):
    out = res.image
    assert out.shape == a.shape and out.dtype == a.dtype
    assert all(c == (0, 0) for c in ref_count_critical_labels(out).values())
    np.testing.assert_array_equal(res.changed, out != a)
    assert set(np.unique(out).tolist()) <= set(np.unique(a).tolist())
    # the order's guarantees ("paper", "greedy"): the first label only grows, the last only
    # shrinks; locks hold
    if one_sided:
        first, last = order[0], order[-1]
        assert (out[a == first] == first).all()
        assert not ((out == last) & (a != last)).any()
    for lab in locked:
        np.testing.assert_array_equal(out == lab, a == lab)
    # every label outside topology_breaks keeps its components and cavities (an unsafe step
    # need not be reported: the fix-up pass may mend it, checked here on the whole image)
    breaks = res.stats.topology_breaks
    assert res.stats.topology_unchecked == ()  # every label of a small image is checked
    for label in np.unique(a).tolist():
        if label not in breaks:
            assert split_or_new(a, out, label) is None, (label, breaks)
    for label, where in breaks.items():
        # the report is exact on images this small: a reported label did break
        assert split_or_new(a, out, label) is not None, (label, where)
        assert where and all(len(v) == a.ndim for v in where)
        for v in where:
            assert all(0 <= x < n for x, n in zip(v, a.shape))


@pytest.mark.parametrize("method", ["paper", "greedy", "minimal"])
@pytest.mark.parametrize("case", range(12))
def test_labels_outside_the_report_keep_their_topology(method, case):
    rng = np.random.default_rng(100 + case)
    shape = (14, 13, 12) if case % 4 else (17, 19)
    k = int(rng.integers(3, 7))
    a = _blocky(rng, shape, k).astype(np.int16) * 3 - 2
    order = [int(v) for v in rng.permutation(np.unique(a))]
    res = wc.repair_labels(a, order=order, seed=case, method=method, keep_topology=True)
    _check_guarantees(a, res, order, one_sided=method != "minimal")


def test_locks_and_seed_determinism():
    rng = np.random.default_rng(7)
    a = _blocky(rng, (16, 16, 16), 5).astype(np.uint8)
    # lock a label free of critical configurations of its own: a solid block
    a[1:5, 1:5, 1:5] = 9
    order = [1, 2, 9, 3, 4, 0]
    r1 = wc.repair_labels(a, order=order, seed=11, locked=[9], keep_topology=True)
    r2 = wc.repair_labels(a, order=order, seed=11, locked=[9], keep_topology=True)
    _check_guarantees(a, r1, order, locked=[9])
    np.testing.assert_array_equal(r1.image, r2.image)
    assert r1.stats.topology_breaks == r2.stats.topology_breaks


def test_on_a_crop_of_the_bundled_brain():
    from wellcomposed import data

    a = np.ascontiguousarray(data.load_tissue()[80:112, 90:122, 60:92])
    order = [v for v in (1, 2, 3, 0) if (a == v).any()]  # an order names present labels only
    res = wc.repair_labels(a, order=order, seed=0, keep_topology=True)
    _check_guarantees(a, res, order)
    paper = wc.repair_labels(a, order=order, seed=0)
    worse = [lab for lab in (1, 2, 3) if split_or_new(a, paper.image, lab)]
    kept = [lab for lab in (1, 2, 3) if split_or_new(a, res.image, lab)]
    assert len(kept) <= len(worse)


@pytest.mark.parametrize("direction", ["grow", "shrink"])
@pytest.mark.parametrize("method", ["paper", "greedy"])
def test_binary_keep_topology(direction, method):
    from wellcomposed.data import noisy_phantom

    mask = noisy_phantom((20, 20, 20), sigma=0.4, seed=3)
    res = wc.repair(mask, seed=0, method=method, direction=direction, keep_topology=True)
    assert wc.count_critical(res.image) == (0, 0)
    assert (res.image >= mask).all() if direction == "grow" else (res.image <= mask).all()
    if not res.stats.topology_breaks:
        assert split_or_new(mask, res.image, True) is None
    else:
        assert set(res.stats.topology_breaks) == {1}


def test_keep_topology_errors():
    a = np.array([[1, 2], [2, 1]], np.uint8)
    with pytest.raises(TypeError, match="keep_topology must be True or False"):
        wc.repair_labels(a, keep_topology="yes")
    with pytest.raises(ValueError, match="keep_topology applies to method='paper'"):
        wc.repair_labels(a, method="exact", keep_topology=True)
    with pytest.raises(ValueError, match="keep_topology applies"):
        wc.repair(a != 1, method="exact", keep_topology=True)


def _line_cut():
    """Label 2 a straight line inside label 1, label 3 a block in a corner; the "repair" gave
    one voxel of the line to label 1, cutting off a piece of two voxels at one end."""
    a = np.ones((9, 9, 12), np.uint8)
    a[4, 4, 1:11] = 2
    a[:3, :3, :3] = 3
    out = a.copy()
    out[4, 4, 8] = 1  # pieces 1..7 and 9..10
    return a, out


def test_fix_up_dissolves_a_small_piece_cut_off():
    import importlib

    rp = importlib.import_module("wellcomposed.repair")
    a, out = _line_cut()
    order = [1, 2, 3]
    ranks = np.zeros(out.shape, np.uint8)
    for r, v in enumerate(order):
        ranks[out == v] = r
    flat = np.ascontiguousarray(a).reshape(-1)
    values = np.array(order, np.uint8)
    cut = np.ravel_multi_index((4, 4, 8), a.shape)
    moved, bridged, dissolved = rp._fix_splits(ranks, 3, np.zeros(3, np.uint8),
                                               np.ones(3, np.uint8), [cut * 3 + 1], flat,
                                               values)
    fixed = values[ranks]
    assert split_or_new(a, out, 2) is not None  # the case: label 2 was split
    assert dissolved == 1 and bridged == 0
    assert sorted(moved.tolist()) == sorted(np.ravel_multi_index(
        ([4, 4], [4, 4], [9, 10]), a.shape).tolist())
    assert (fixed[4, 4, 9:11] == 1).all()  # given to the label around them
    for label in (1, 2, 3):
        assert split_or_new(a, fixed, label) is None, label
    assert all(c == (0, 0) for c in ref_count_critical_labels(fixed).values())


def test_fix_up_reconnects_when_a_voxel_can_bridge():
    """The cut voxel went to label 3 (not the most important label): giving it back to 2
    keeps 3 whole and well-composed, so the piece is joined instead of dissolved."""
    import importlib

    rp = importlib.import_module("wellcomposed.repair")
    a, out = _line_cut()
    a[3:6, 3:6, 8] = 3  # label 3: a 3x3 plate the line goes through
    a[4, 4, 8] = 2
    a[:3, :3, :3] = 1
    out = a.copy()
    out[4, 4, 8] = 3  # the plate took the line's voxel
    order = [1, 2, 3]
    ranks = np.zeros(out.shape, np.uint8)
    for r, v in enumerate(order):
        ranks[out == v] = r
    flat = np.ascontiguousarray(a).reshape(-1)
    values = np.array(order, np.uint8)
    cut = np.ravel_multi_index((4, 4, 8), a.shape)
    assert split_or_new(a, out, 2) is not None
    moved, bridged, dissolved = rp._fix_splits(ranks, 3, np.zeros(3, np.uint8),
                                               np.ones(3, np.uint8), [cut * 3 + 1], flat,
                                               values)
    fixed = values[ranks]
    assert bridged == 1 and dissolved == 0 and moved.tolist() == [cut]
    np.testing.assert_array_equal(fixed, a)


def test_fix_up_never_takes_from_the_first_label_or_gives_to_the_last():
    """The same cut with the line as the most important label: nothing may take its voxels,
    so the piece stays, and the run's report keeps it."""
    import importlib

    rp = importlib.import_module("wellcomposed.repair")
    a, out = _line_cut()
    order = [2, 3, 1]  # 2 first (only grows), 1 last (only shrinks)
    ranks = np.zeros(out.shape, np.uint8)
    for r, v in enumerate(order):
        ranks[out == v] = r
    before = ranks.copy()
    flat = np.ascontiguousarray(a).reshape(-1)
    values = np.array(order, np.uint8)
    cut = np.ravel_multi_index((4, 4, 8), a.shape)
    moved, bridged, dissolved = rp._fix_splits(ranks, 3, np.zeros(3, np.uint8),
                                               np.ones(3, np.uint8), [cut * 3 + 0], flat,
                                               values)
    assert (bridged, dissolved, moved.size) == (0, 0, 0)
    np.testing.assert_array_equal(ranks, before)


@pytest.mark.parametrize("case", range(30))
def test_label_intact_matches_the_reference(case):
    """_repair_nb.label_intact (the check that drops a label from topology_breaks) agrees with
    split_or_new (scipy labelling) on random label pairs."""
    from wellcomposed import _repair_nb as r

    rng = np.random.default_rng(900 + case)
    shape = tuple(int(x) for x in rng.integers(5, 12, 3))
    a = _blocky(rng, shape, 3).astype(np.uint8)
    b = a.copy()
    flip = rng.random(shape) < rng.uniform(0.01, 0.2)
    b[flip] = rng.integers(0, 3, size=int(flip.sum()))
    for label in (0, 1, 2):
        where = np.argwhere((a == label) | (b == label))
        if not len(where):
            continue
        lo = np.maximum(where.min(0) - 1, 0).astype(np.int64)
        hi = np.minimum(where.max(0) + 2, shape).astype(np.int64)
        got = r.label_intact(a.reshape(-1), np.uint8(label), b.reshape(-1), np.uint8(label),
                             shape, lo, hi)
        assert got == (split_or_new(a, b, label) is None), (case, label)


@pytest.mark.parametrize("case", range(40))
def test_run_components_match_scipy(case):
    """label_intact's components (union-find over the runs along the last axis of a box of the
    grid, _repair_nb._run_components) and its complement's (_gap_runs): the counts and the
    count touching the box's faces are scipy's (26-adjacency for the set, 6 for the
    complement), with a run per voxel, one per row, boxes at the grid's edge and inside it."""
    from wellcomposed import _repair_nb as r

    rng = np.random.default_rng(4100 + case)
    shape = tuple(int(x) for x in rng.integers(3, 14, 3))
    density = rng.uniform(0.05, 0.95)
    a = (rng.random(shape) < density).astype(np.uint8)
    if case % 4 == 1:
        a = (_blocky(rng, shape, 3) == 1).astype(np.uint8)
    lo = np.array([int(rng.integers(0, n)) for n in shape], np.int64)
    hi = np.array([int(rng.integers(l + 1, n + 1)) for l, n in zip(lo, shape)], np.int64)
    if case % 4 == 2:
        lo[:], hi[:] = 0, shape
    box = a[tuple(slice(l, h) for l, h in zip(lo, hi))] == 1
    b0, b1, b2 = (hi - lo).tolist()
    cap = b0 * b1 * ((b2 + 2) // 2)
    rs, re, row0 = (np.empty(cap, np.int64), np.empty(cap, np.int64),
                    np.empty(b0 * b1 + 1, np.int64))
    cs, ce, crow = (np.empty(cap, np.int64), np.empty(cap, np.int64),
                    np.empty(b0 * b1 + 1, np.int64))
    parent, root = np.empty(cap, np.int64), np.empty(cap, np.int64)
    r._box_runs(a.reshape(-1), np.uint8(1), shape, lo, hi, rs, re, row0)
    r._gap_runs(rs, re, row0, b0 * b1, b2, cs, ce, crow)
    face = np.zeros(box.shape, bool)
    face[[0, -1]] = face[:, [0, -1]] = face[:, :, [0, -1]] = True
    for runs, want, conn in (((rs, re, row0), box, FULL), ((cs, ce, crow), ~box, FACE)):
        lab, n = ndimage.label(want, conn)
        touching = len(np.setdiff1d(np.unique(lab[face & want]), [0]))
        got = r._run_components(*runs, b0, b1, b2, conn is FACE, parent, root)
        assert got == (n, touching), (case, conn is FACE)
        # every run's component is its voxels' scipy component, one to one
        pairs = set()
        for row in range(b0 * b1):
            x, y = divmod(row, b1)
            for u in range(runs[2][row], runs[2][row + 1]):
                z0, z1 = runs[0][u], runs[1][u]
                assert want[x, y, z0:z1 + 1].all()
                assert len(np.unique(lab[x, y, z0:z1 + 1])) == 1
                pairs.add((int(root[u]), int(lab[x, y, z0])))
        assert len(pairs) == n == len({p[0] for p in pairs}) == len({p[1] for p in pairs})


@pytest.mark.parametrize("case", range(20))
def test_box_reach_is_the_components_holding_a_seed(case):
    """The path bridges' target (_repair_nb.box_reach): the union of the 26-components of a set
    that hold a seed voxel, as scipy labels them; the fix-up's flood (_fix_flood, with its
    fast neighbour walk away from the grid's faces) finds each component whole, and only it."""
    from wellcomposed import _repair_nb as r

    rng = np.random.default_rng(5100 + case)
    shape = tuple(int(x) for x in rng.integers(2, 13, 3))
    within = rng.random(shape) < rng.uniform(0.1, 0.6)
    seeds = rng.random(shape) < 0.03
    out = np.empty(shape, np.uint8)
    n = r.box_reach(within.view(np.uint8), seeds.view(np.uint8), out)
    lab, _ = ndimage.label(within, FULL)
    ids = np.setdiff1d(np.unique(lab[seeds & within]), [0])
    want = np.isin(lab, ids)
    np.testing.assert_array_equal(out.view(bool), want)
    assert n == want.sum()
    visited = np.zeros(within.size, np.uint8)
    comp = np.empty(within.size + 2, np.int64)
    flat = within.reshape(-1).view(np.uint8)
    for seed in np.flatnonzero(within)[:5]:
        size = r._fix_flood(flat, 1, shape, seed, within.size, visited, comp)
        got = np.zeros(within.size, bool)
        got[comp[:size]] = True
        np.testing.assert_array_equal(got, (lab == lab.reshape(-1)[seed]).reshape(-1))
        visited[comp[:size]] = 0


@pytest.mark.parametrize("case", range(30))
def test_change_box_check_matches_the_reference(case):
    """The report's check on the box of _repair_nb.change_box (grown from the changed voxels
    only, not the label's whole bounding box) agrees with split_or_new (scipy labelling) when
    the changes sit in one corner of a larger image."""
    from wellcomposed import _repair_nb as r

    rng = np.random.default_rng(1900 + case)
    shape = tuple(int(x) for x in rng.integers(10, 18, 3))
    # labels 1 and 2: scattered blobs on 0, so that a box around one corner's changes need
    # not hold every component of the label
    a = np.zeros(shape, np.uint8)
    for _ in range(int(rng.integers(4, 12))):
        p = [int(rng.integers(0, n - 3)) for n in shape]
        blob = tuple(slice(x, x + int(rng.integers(2, 5))) for x in p)
        a[blob] = np.where(rng.random(a[blob].shape) < 0.8, rng.integers(1, 3), 0)
    b = a.copy()
    c = tuple(int(x) for x in rng.integers(0, 6, 3))
    sub = tuple(slice(x, x + 5) for x in c)
    flip = np.zeros(shape, bool)
    flip[sub] = rng.random(flip[sub].shape) < rng.uniform(0.02, 0.3)
    b[flip] = rng.integers(0, 3, size=int(flip.sum()))
    where = np.flatnonzero(a != b).astype(np.int64)
    lo, hi = np.empty(3, np.int64), np.empty(3, np.int64)
    boxed = 0
    for label in (0, 1, 2):
        found = r.change_box(a.reshape(-1), np.uint8(label), b.reshape(-1), np.uint8(label),
                             shape, where, 1 << 30, lo, hi)
        ref = split_or_new(a, b, label) is None
        if found == 0:
            assert ref, (case, label)
            continue
        assert found == 1
        got = r.label_intact(a.reshape(-1), np.uint8(label), b.reshape(-1), np.uint8(label),
                             shape, lo, hi)
        assert got == ref, (case, label)
        boxed += label > 0 and np.prod(hi - lo) < a.size
    assert boxed  # the case this test is for: a box smaller than the image


def test_labels_too_big_to_check_are_listed_as_unchecked(monkeypatch):
    """With the check's box limit at one voxel, no label can be checked: every label with an
    unsafe step stays in topology_breaks and is named in topology_unchecked (the report says
    "may be split", not "split"); with the limit back, the same run reports only labels that
    did break, none unchecked."""
    import importlib

    rp = importlib.import_module("wellcomposed.repair")
    found = 0
    for case in range(40):
        rng = np.random.default_rng(100 + case)
        a = _blocky(rng, (14, 13, 12), int(rng.integers(3, 7))).astype(np.int16)
        res = wc.repair_labels(a, seed=case, keep_topology=True)
        if not res.stats.unsafe:
            continue
        monkeypatch.setattr(rp, "_VERIFY_MAX", 1)
        tight = wc.repair_labels(a, seed=case, keep_topology=True)
        monkeypatch.undo()
        np.testing.assert_array_equal(tight.image, res.image)
        assert set(res.stats.topology_breaks) <= set(tight.stats.topology_breaks)
        assert set(tight.stats.topology_unchecked) <= set(tight.stats.topology_breaks)
        # a label left out of topology_unchecked was checked (its box was empty: unchanged)
        for label in set(tight.stats.topology_breaks) - set(tight.stats.topology_unchecked):
            assert split_or_new(a, res.image, label) is not None
        assert res.stats.topology_unchecked == ()
        found += len(tight.stats.topology_unchecked)
    assert found  # some label had to be listed unchecked


def test_report_check_does_not_depend_on_the_threads(monkeypatch):
    """The per-label checks of the report run on the scan's threads: with 1 and with 3 threads
    the report (topology_breaks, topology_unchecked) and the image are the same, and every
    label dropped from it keeps its components and cavities (whole-image check)."""
    import importlib

    rp = importlib.import_module("wellcomposed.repair")
    orig = rp._verify_breaks
    checked = []

    def spy(breaks, *args):
        checked.append(len(breaks))
        return orig(breaks, *args)

    monkeypatch.setattr(rp, "_verify_breaks", spy)
    several = 0
    for case in range(30):
        rng = np.random.default_rng(300 + case)
        a = _blocky(rng, (14, 13, 12), int(rng.integers(4, 8))).astype(np.int16)
        runs = []
        for threads in ("1", "3"):
            monkeypatch.setenv("WELLCOMPOSED_THREADS", threads)
            checked.clear()
            runs.append(wc.repair_labels(a, seed=case, keep_topology=True))
        several += bool(checked) and checked[0] >= 2
        one, three = runs
        np.testing.assert_array_equal(one.image, three.image)
        assert one.stats.topology_breaks == three.stats.topology_breaks
        assert one.stats.topology_unchecked == three.stats.topology_unchecked == ()
        for label in np.unique(a).tolist():
            if label not in one.stats.topology_breaks:
                assert split_or_new(a, one.image, label) is None, (case, label)
    assert several  # some repair had several labels to check


def test_fix_splits_never_takes_part_of_a_big_piece_for_a_small_one():
    """fix_splits floods the pieces of L around an unsafe step once, and skips a piece's second
    flood when nothing moved since. A flood that stops early (a piece bigger than the budget)
    leaves flags on part of it, and the next seed's flood of the same piece is cut short by
    them: that flood must not stand for the piece. Here L is one U of 31 voxels (budget 20):
    no piece is small, nothing may move (the fix-up reused the short flood once and bridged)."""
    from wellcomposed import _repair_nb as r

    ranks = np.full((9, 9, 40), 2, np.uint8)
    ranks[0, 0, 0] = 0
    ranks[4, 3, 2:17] = 1  # two arms along z, joined at z = 2
    ranks[4, 5, 2:17] = 1
    ranks[4, 4, 2] = 1
    before = ranks.copy()
    lin = np.ravel_multi_index((4, 4, 10), ranks.shape)  # between the arms, not of L
    moved = np.empty(1000, np.int64)
    visited = np.zeros(ranks.size, np.uint8)
    left = np.empty(8, np.int64)
    got = r.fix_splits(ranks, 3, np.zeros(3, np.uint8), np.ones(3, np.uint8),
                       np.array([lin * 3 + 1], np.int64), before.reshape(-1),
                       np.arange(3).astype(np.uint8), 20, moved, visited, left, False, 128)
    assert tuple(got) == (0, 0, 0, 0)
    np.testing.assert_array_equal(ranks, before)
    assert not visited.any()
