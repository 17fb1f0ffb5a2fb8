"""The "greedy" and "minimal" methods must agree with the slow reference bit for bit.

``tests/reference_descent.py`` implements the descent phase, the paper phase that follows and
the prune pass from docs/algorithm.md; here ``wc.repair`` / ``wc.repair_labels`` are compared to
it on small random volumes: output image, changed mask and every statistic (``moves`` and
``pruned`` included). This pins the behaviour of ``_descent_nb`` while it is being optimised.
"""

from __future__ import annotations

import numpy as np
import pytest

import wellcomposed as wc
from reference import CASES, ref_count_critical, ref_repair_ranks
from reference_descent import (
    METHODS,
    Stuck,
    hash31,
    ref_paper_phase_locked,
    ref_repair_labels_method,
    ref_repair_method,
)

SEEDS = [0, 1, 2**63 + 12345]
STAT_FIELDS = ("found", "created", "eliminated", "pops", "removals", "moves", "pruned",
               "polished")
DENSITIES = (0.1, 0.3, 0.5, 0.7, 0.9)


def literal(a):
    """A short array literal for failure messages (paste into a bug report)."""
    a = np.asarray(a)
    return f"np.array({a.astype(int).tolist()!r}, dtype=np.{a.dtype})"


def cube_pattern(bits):
    return np.array([(bits >> i) & 1 for i in range(8)], dtype=bool).reshape(2, 2, 2)


def random_shape(rng, max_side, two_d=False):
    return tuple(int(s) for s in rng.integers(2, max_side + 1, size=2 if two_d else 3))


def random_masks(n, seed, max_side=7):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        shape = random_shape(rng, max_side, two_d=(i % 6 == 5))
        out.append(rng.random(shape) < DENSITIES[i % len(DENSITIES)])
    return out


def random_labels(n, seed, max_side=7, values_pool=(0, 1, 2, 3, 7, -4, 200)):
    """3- and 4-label images, noisy or blocky with noise, int16 / int64."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        shape = random_shape(rng, max_side, two_d=(i % 6 == 5))
        k = 3 + i % 2
        values = rng.choice(values_pool, size=k, replace=False)
        if i % 3 == 2:  # noise
            lab = values[rng.integers(0, k, size=shape)]
        else:  # 2x2x2 blocks, some voxels flipped
            coarse = rng.integers(0, k, size=tuple((s + 1) // 2 for s in shape))
            lab = values[coarse[np.ix_(*[np.arange(s) // 2 for s in shape])]]
            flip = rng.random(shape) < (0.1, 0.25)[i % 2]
            lab = np.where(flip, values[rng.integers(0, k, size=shape)], lab)
        out.append(lab.astype(np.int16 if i % 2 else np.int64))
    return out


def locked_labels(n, seed, max_side=7):
    """(labels, locked value): 3-4 labels and a box of a fourth/fifth value to lock (a box is
    well-composed, so the lock can hold)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        shape = tuple(int(s) for s in rng.integers(4, max_side + 1, size=3))
        k = 2 + i % 2
        lab = rng.integers(0, k, size=shape).astype(np.int16)
        lo = [int(rng.integers(0, s - 2)) for s in shape]
        hi = [int(rng.integers(a + 1, s)) for a, s in zip(lo, shape)]
        lab[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = 9
        assert ref_count_critical(lab == 9) == (0, 0)
        out.append((lab, 9))
    return out


def check_stats(stats, ref_stats, method, seed, context):
    assert stats.method == method and stats.seed == seed, context
    assert set(stats.cases) == set(CASES), context
    assert stats.cases == ref_stats["cases"], context
    for name in STAT_FIELDS:
        assert getattr(stats, name) == ref_stats[name], (name, getattr(stats, name),
                                                         ref_stats[name], context)
    assert stats.found + stats.created == stats.eliminated, context


def check_repair(vol, method, seed, preserve=False):
    context = (f"wc.repair({literal(vol)}, method={method!r}, seed={seed}, "
               f"preserve_topology={preserve})")
    expected, ref_stats = ref_repair_method(vol, seed, method, preserve=preserve)
    result = wc.repair(vol, seed=seed, method=method, preserve_topology=preserve)
    assert result.image.shape == vol.shape and result.image.dtype == vol.dtype, context
    assert np.array_equal(result.image != 0, expected), context
    assert np.array_equal(result.changed, expected != (vol != 0)), context
    check_stats(result.stats, ref_stats, method, seed, context)
    assert result.stats.changed == int((expected != (vol != 0)).sum()), context
    if method == "greedy":
        assert (expected >= (vol != 0)).all(), context  # grow-only
    assert ref_count_critical(expected) == (0, 0), context


def check_repair_labels(lab, method, seed, order=None, locked=(), preserve=False):
    context = (f"wc.repair_labels({literal(lab)}, order={order}, method={method!r}, "
               f"seed={seed}, locked={list(locked)}, preserve_topology={preserve})")
    try:
        expected, ref_stats = ref_repair_labels_method(lab, seed, method, order, locked,
                                                       preserve=preserve)
    except Stuck as stuck:
        with pytest.raises(wc.RepairImpossible, match="cannot repair") as info:
            wc.repair_labels(lab, order=order, seed=seed, method=method, locked=locked)
        where = f"label {stuck.label} at voxel {tuple(stuck.origin)}"
        assert where in str(info.value), (str(info.value), where, context)
        return "stuck"
    result = wc.repair_labels(lab, order=order, seed=seed, method=method, locked=locked,
                              preserve_topology=preserve)
    assert result.image.shape == lab.shape and result.image.dtype == lab.dtype, context
    assert np.array_equal(result.image, expected), context
    assert np.array_equal(result.changed, expected != lab), context
    check_stats(result.stats, ref_stats, method, seed, context)
    assert result.stats.changed == int((expected != lab).sum()), context
    for value in locked:
        assert np.array_equal(expected == value, lab == value), context
    assert all(ref_count_critical(expected == v) == (0, 0) for v in np.unique(expected)), context
    return "ok"


# --------------------------------------------------------------------------------------------
# the reference's own conventions
# --------------------------------------------------------------------------------------------


def test_hash31_is_31_bits_and_seeded():
    values = {hash31(v, 7) for v in range(1000)}
    assert len(values) == 1000 and max(values) < 2**31
    assert hash31(5, 0) != hash31(5, 1)
    assert hash31(3, 2**63 + 12345) == hash31(3 ^ (2**63 + 12345), 0)


def test_locked_paper_phase_without_locks_is_the_reference():
    rng = np.random.default_rng(12)
    for n, k in enumerate((2, 3, 4, 3)):
        ranks = rng.integers(0, k, size=(4, 5, 3) if n % 2 else (3, 4, 4))
        for seed in (0, 2**63 + 12345):
            a, sa = ref_paper_phase_locked(ranks, seed, k, frozen=set())
            b, sb = ref_repair_ranks(ranks, seed, k=k)
            assert np.array_equal(a, b) and sa == sb


# --------------------------------------------------------------------------------------------
# binary: wc.repair
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_repair_all_cube_patterns(method):
    for bits in range(256):
        check_repair(cube_pattern(bits), method, bits * 0x9E3779B97F4A7C15 % 2**64)


@pytest.mark.parametrize("method", METHODS)
def test_repair_cube_patterns_embedded(method):
    rng = np.random.default_rng(40)
    for bits in range(0, 256, 5):
        vol = rng.random((4, 4, 4)) < 0.5
        vol[1:3, 1:3, 1:3] = cube_pattern(bits)
        check_repair(vol, method, bits)


MASKS = random_masks(20, seed=41)


@pytest.mark.parametrize("seed", SEEDS[:2])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("vol", MASKS, ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_random(vol, method, seed):
    check_repair(vol, method, seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("vol", random_masks(40, seed=42, max_side=8),
                         ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_random_more(vol, method, seed):
    check_repair(vol, method, seed)


def test_repair_non_bool_mask():
    rng = np.random.default_rng(43)
    vol = (rng.random((5, 6, 4)) < 0.5).astype(np.uint8) * 255
    for method in METHODS:
        expected, _ = ref_repair_method(vol, 3, method)
        result = wc.repair(vol, seed=3, method=method)
        assert np.array_equal(result.image, np.where(expected, 255, 0).astype(np.uint8))


# --------------------------------------------------------------------------------------------
# labels: wc.repair_labels
# --------------------------------------------------------------------------------------------


LABELS = random_labels(12, seed=44)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("lab", LABELS, ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_labels_random(lab, method):
    seed = SEEDS[lab.size % len(SEEDS)]
    check_repair_labels(lab, method, seed)


@pytest.mark.parametrize("method", METHODS)
def test_repair_labels_custom_order(method):
    rng = np.random.default_rng(45)
    for n, lab in enumerate(random_labels(4, seed=46, max_side=6)):
        order = [v.item() for v in rng.permutation(np.unique(lab))]
        check_repair_labels(lab, method, SEEDS[n % 3], order=order)


@pytest.mark.parametrize("method", METHODS)
def test_repair_labels_two_labels(method):
    """Two labels go through the binary descent path (one kept rank)."""
    for n, vol in enumerate(random_masks(5, seed=47, max_side=6)):
        lab = np.where(vol, 5, -1).astype(np.int16)
        check_repair_labels(lab, method, SEEDS[n % 3])
        # (an order may name only labels the image holds: one of the two may be absent)
        check_repair_labels(lab, method, SEEDS[n % 3],
                            order=[v for v in (-1, 5) if (lab == v).any()])


@pytest.mark.parametrize("method", METHODS)
def test_repair_labels_locked(method):
    outcomes = []
    for n, (lab, value) in enumerate(locked_labels(4, seed=48)):
        present = [v.item() for v in np.unique(lab)]
        orders = [None, [value] + [v for v in present if v != value],
                  [v for v in present if v != value] + [value]]
        for order in orders:
            outcomes.append(check_repair_labels(lab, method, SEEDS[n % 3], order=order,
                                                locked=[value]))
    assert outcomes.count("ok") >= len(outcomes) // 2


def test_repair_labels_locked_stuck():
    """A C1 of label 1 whose only repairs take a locked voxel: both raise at the same place."""
    square = np.array([[[1, 2], [3, 1]]])
    for method in METHODS:
        assert check_repair_labels(square, method, 0, order=[1, 2, 3], locked=[2, 3]) == "stuck"
        assert check_repair_labels(square, method, 0, order=[1, 2, 3], locked=[2]) == "ok"


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("lab", random_labels(24, seed=49, max_side=8),
                         ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_labels_random_more(lab, method, seed):
    check_repair_labels(lab, method, seed)


# found by a random search: the only case in ~2000 small images where "minimal" gives a voxel
# back its input label during the descent (the revert bit of the priority matters)
REVERT_CASE = np.array(
    [[[0, 1, 1, 2, 1], [2, 0, 1, 1, 1], [2, 0, 0, 1, 0], [1, 2, 1, 0, 2], [2, 2, 0, 1, 0]],
     [[0, 0, 0, 2, 1], [2, 0, 1, 2, 2], [2, 1, 0, 1, 0], [1, 0, 2, 1, 2], [1, 2, 0, 2, 2]],
     [[0, 0, 0, 2, 0], [2, 0, 0, 0, 2], [1, 2, 2, 0, 0], [1, 2, 0, 2, 0], [1, 0, 1, 0, 0]],
     [[2, 0, 0, 2, 2], [2, 2, 0, 2, 2], [0, 0, 1, 0, 2], [0, 2, 1, 1, 1], [1, 2, 0, 0, 2]],
     [[0, 2, 2, 1, 1], [1, 2, 2, 2, 1], [2, 0, 1, 2, 2], [1, 1, 0, 1, 1], [0, 2, 2, 0, 2]]])


def test_minimal_descent_that_undoes_a_move():
    trace = []
    ref_repair_labels_method(REVERT_CASE, 900, "minimal", trace=trace)
    order = [1, 2, 0]  # the default: non-zero ascending, then 0
    flat = REVERT_CASE.reshape(-1)
    moved = set()
    reverts = 0
    for move in trace:
        reverts += move["v"] in moved and order[move["to"]] == flat[move["v"]]
        moved.add(move["v"])
    assert reverts >= 1
    check_repair_labels(REVERT_CASE, "minimal", 900)


# --------------------------------------------------------------------------------------------
# preserve_topology: simple voxels and the locality rule, tested eagerly by the reference (the
# binary kernel defers the test to the pop; the outcome must be the same)
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("vol", MASKS[:12], ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_preserve_topology(vol, method):
    check_repair(vol, method, SEEDS[vol.size % 2], preserve=True)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("lab", LABELS[:6], ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_labels_preserve_topology(lab, method):
    check_repair_labels(lab, method, SEEDS[lab.size % 2], preserve=True)


def test_preserve_topology_changes_the_outcome():
    """The option is not a no-op on these volumes (else the two tests above prove nothing)."""
    differ = sum(not np.array_equal(ref_repair_method(v, 0, "minimal")[0],
                                    ref_repair_method(v, 0, "minimal", preserve=True)[0])
                 for v in MASKS[:12])
    assert differ >= 3



# --- the polish's seed order by slabs (repair._polish_windows against ref_polish) -----------

def _polish_case(seed, border=False):
    """A random mask after the paper's repair, as the polish takes it: (ranks uint8, pool
    linear indices, the same as a rank dict and a voxel set); the pool: the changed voxels
    off the grid's border (with ``border``, on it too). The seeds are ones where the slab
    layouts below disagree."""
    from reference import grid_voxels, linear_index

    rng = np.random.default_rng(seed)
    shape = tuple(int(rng.integers(lo, hi)) for lo, hi in ((6, 11), (5, 8), (5, 8)))
    mask = rng.random(shape) < rng.choice([0.2, 0.3, 0.4, 0.5])
    out = wc.repair(mask, seed=0, method="paper").image
    rank = {v: 0 if out[v] else 1 for v in grid_voxels(shape)}
    pool = {v for v in rank if out[v] != mask[v] and (border or all(0 < v[d] < shape[d] - 1
                                                                    for d in range(3)))}
    lin = np.array(sorted(linear_index(v, shape) for v in pool), np.int64)
    return np.where(out, 0, 1).astype(np.uint8), lin, rank, pool


@pytest.mark.parametrize("slab, phases", [(1, 2), pytest.param(2, 2, marks=pytest.mark.slow),
                                          pytest.param(2, 3, marks=pytest.mark.slow), (15, 3)])
@pytest.mark.parametrize("case", [97, 130, 228, 327])
@pytest.mark.parametrize("border", [False, True])
def test_polish_slab_order_is_the_reference(case, slab, phases, border):
    # the seeds by slab (slab t of ``slab`` planes in phase t % phases), phase by phase: the
    # same windows in the same order as ref_polish with the same layout, bit for bit (these
    # images give different results with different layouts)
    import importlib

    from reference_descent import ref_polish

    repair_mod = importlib.import_module("wellcomposed.repair")
    ranks, lin, rank, pool = _polish_case(case, border)  # (border: polish_flags flags EDGE)
    stats = np.zeros(3, np.int64)
    saved = repair_mod._polish_windows(ranks, lin, 15, 3, stats, slab=slab, phases=phases)
    want = ref_polish(rank, pool, ranks.shape, slab=slab, phases=phases)
    got = {v: int(ranks[v]) for v in rank}
    assert (saved, got) == (want, rank), (case, slab, phases)
    assert stats[2] == saved and ranks.max() <= 1  # every flag bit cleared


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS[:2])
def test_repair_greedy_two_slabs_is_the_reference(seed):
    # thicker than one polish slab (15 planes): the whole greedy path against the reference
    vol = np.random.default_rng(9).random((17, 5, 5)) < 0.45
    check_repair(vol, "greedy", seed)


@pytest.mark.parametrize("slab", [1, 2, 3, 15])
@pytest.mark.parametrize("case", [303, 350, 369, 373, 397, 414])
def test_prune_grown_by_slabs_is_the_reference(case, slab):
    # repair._prune_grown: rounds of the even then the odd slabs, each pruned by itself until
    # a pass makes no revert, as ref_prune(slab=...); the same with 1 and 3 threads (on all
    # but the first image, different layouts give different results)
    import importlib

    from reference import grid_voxels
    from reference_descent import ref_prune

    repair_mod = importlib.import_module("wellcomposed.repair")
    rng = np.random.default_rng(case)
    shape = (int(rng.integers(5, 19)), int(rng.integers(3, 8)), int(rng.integers(3, 8)))
    mask = rng.random(shape) < rng.choice([0.2, 0.4, 0.6])
    grown = wc.repair(mask, seed=case, method="paper").image  # grow-only, well-composed
    rank = {v: 0 if grown[v] else 1 for v in grid_voxels(shape)}
    orig = {v: 0 if mask[v] else 1 for v in grid_voxels(shape)}
    want = ref_prune(rank, orig, [0], set(), shape, slab=slab)
    cand = np.flatnonzero(grown != mask)
    for threads in (1, 3):
        ranks = np.where(grown, 0, 1).astype(np.uint8)
        mark = np.zeros(ranks.size, np.uint8)
        got = repair_mod._prune_grown(ranks, cand, mark, slab=slab, threads=threads)
        assert (got, {v: int(ranks[v]) for v in rank}) == (want, rank), (case, slab)
        assert not mark.any()


@pytest.mark.parametrize("shape", [(1, 9, 11), (2, 7, 9), (9, 13), (3, 2, 8), (4, 5, 1)])
def test_repair_greedy_thin_images_is_the_reference(shape):
    # every voxel (or most) on the grid's border: the polish's windows are all of EDGE voxels,
    # their cubes (and squares) past the border do not exist; the whole greedy path against
    # the reference, and the windows do save voxels on some of these images
    rng = np.random.default_rng(sum(shape))
    polished = 0
    for seed in range(12):
        vol = rng.random(shape) < rng.uniform(0.3, 0.6)
        check_repair(vol, "greedy", seed)
        polished += wc.repair(vol, seed=seed, method="greedy").stats.polished
    assert polished > 0 or shape == (4, 5, 1)  # (nothing to save there with these seeds)
