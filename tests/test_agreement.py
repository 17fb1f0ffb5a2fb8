"""The fast public API must agree with the slow reference (tests/reference.py) bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import wellcomposed as wc
from reference import (
    CASES,
    ref_count_critical,
    ref_count_critical_labels,
    ref_find_critical,
    ref_repair,
    ref_repair_labels,
)

SEEDS = [0, 1, 2**63 + 12345]
STAT_FIELDS = ("found", "created", "eliminated", "pops", "removals")


def literal(a):
    """A short array literal for failure messages (paste into a bug report)."""
    a = np.asarray(a)
    return f"np.array({a.astype(int).tolist()!r}, dtype=np.{a.dtype})"


def cube_pattern(bits):
    return np.array([(bits >> i) & 1 for i in range(8)], dtype=bool).reshape(2, 2, 2)


def random_shape(rng, max_side=8, two_d=False):
    if two_d:
        return tuple(int(s) for s in rng.integers(1, max_side + 1, size=2))
    return tuple(int(s) for s in rng.integers(1, max_side + 1, size=3))


def random_masks(n, seed, max_side=8, densities=(0.1, 0.3, 0.5, 0.7, 0.9)):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        shape = random_shape(rng, max_side, two_d=(i % 4 == 3))
        out.append(rng.random(shape) < densities[i % len(densities)])
    return out


def random_labels(n, seed, max_side=8):
    rng = np.random.default_rng(seed)
    out = []
    values_pool = [0, 1, 2, 3, 7, -4, 200, 1000]
    for i in range(n):
        shape = random_shape(rng, max_side, two_d=(i % 4 == 3))
        k = int(rng.integers(2, 6))
        values = rng.choice(values_pool, size=k, replace=False)
        # blocky labels (more realistic, fewer defects) every other image
        if i % 2:
            coarse = rng.integers(0, k, size=tuple(max(1, s // 2) for s in shape))
            idx = np.ix_(*[np.minimum(np.arange(s) // 2, c - 1)
                           for s, c in zip(shape, coarse.shape)])
            lab = values[coarse[idx]]
            flip = rng.random(shape) < 0.15
            lab = np.where(flip, values[rng.integers(0, k, size=shape)], lab)
        else:
            lab = values[rng.integers(0, k, size=shape)]
        out.append(lab.astype(np.int16 if i % 3 else np.int64))
    return out


def check_stats(stats, ref_stats, seed, context):
    assert stats.cases == ref_stats["cases"], context
    assert set(stats.cases) == set(CASES), context
    for name in STAT_FIELDS:
        assert getattr(stats, name) == ref_stats[name], (name, context)
    assert stats.seed == seed, context
    assert stats.seconds >= 0


# --------------------------------------------------------------------------------------------
# detection
# --------------------------------------------------------------------------------------------


def check_count_and_sites(vol):
    context = literal(vol)
    expected = ref_count_critical(vol)
    got = wc.count_critical(vol)
    assert (got.c1, got.c2) == expected, context
    assert tuple(got) == expected

    c1, axis, c2 = ref_find_critical(vol)
    if vol.ndim == 2:  # the package reports 2D sites in the 2 input coordinates
        c1, c2 = c1[:, 1:], c2[:, 1:]
    sites = wc.find_critical(vol)
    assert sites.c1.dtype == np.float64 and sites.c2.dtype == np.float64
    assert sites.c1.shape == c1.shape and sites.c2.shape == c2.shape, context
    assert sites.c1_axis.shape == axis.shape
    got1 = sorted(zip(map(tuple, sites.c1.tolist()), sites.c1_axis.tolist()))
    exp1 = sorted(zip(map(tuple, c1.tolist()), axis.tolist()))
    assert got1 == exp1, context
    assert sorted(map(tuple, sites.c2.tolist())) == sorted(map(tuple, c2.tolist())), context

    assert wc.is_well_composed(vol) == (expected == (0, 0)), context

    if vol.ndim == 3:  # Fortran order and non-bool dtypes take other code paths
        f = np.asfortranarray(vol.astype(np.uint8) * 3)
        assert tuple(wc.count_critical(f)) == expected, context
        fs = wc.find_critical(f)
        assert sorted(zip(map(tuple, fs.c1.tolist()), fs.c1_axis.tolist())) == exp1, context
        assert sorted(map(tuple, fs.c2.tolist())) == sorted(map(tuple, c2.tolist())), context


@pytest.mark.parametrize("embed", [None, 0, 1, 2], ids=["alone", "env0", "env1", "env2"])
def test_count_find_all_cube_patterns(embed):
    rng = None if embed is None else np.random.default_rng(100 + embed)
    for bits in range(256):
        pattern = cube_pattern(bits)
        if rng is None:
            vol = pattern
        else:
            vol = rng.random((4, 4, 4)) < 0.5
            vol[1:3, 1:3, 1:3] = pattern
        check_count_and_sites(vol)


@pytest.mark.parametrize("vol", random_masks(80, seed=1), ids=lambda v: "x".join(map(str, v.shape)))
def test_count_find_random(vol):
    check_count_and_sites(vol)


def test_count_degenerate_shapes():
    for shape in [(1, 1), (1, 5), (5, 1), (1, 1, 1), (1, 1, 7), (2, 1, 2), (0, 3), (0, 2, 2)]:
        vol = np.ones(shape, bool)
        assert tuple(wc.count_critical(vol)) == ref_count_critical(vol)


def test_count_non_bool_masks_use_nonzero():
    rng = np.random.default_rng(2)
    for _ in range(20):
        vol = rng.integers(0, 3, size=random_shape(rng, 6)).astype(np.int32) * 100
        assert tuple(wc.count_critical(vol)) == ref_count_critical(vol != 0)


@pytest.mark.parametrize("lab", random_labels(40, seed=3), ids=lambda v: "x".join(map(str, v.shape)))
def test_count_critical_labels_random(lab):
    expected = ref_count_critical_labels(lab)
    got = wc.count_critical_labels(lab)
    assert set(got) == set(expected), literal(lab)
    for value, counts in expected.items():
        assert (got[value].c1, got[value].c2) == counts, (value, literal(lab))
    assert wc.is_well_composed(lab) == all(c == (0, 0) for c in expected.values())


def test_count_critical_labels_cube_patterns():
    for bits in range(256):
        lab = cube_pattern(bits).astype(np.uint8) * 3
        lab[1, 1, 1] += 1 if bits & 1 else 0  # sometimes a third label
        expected = ref_count_critical_labels(lab)
        got = wc.count_critical_labels(lab)
        assert {k: tuple(v) for k, v in got.items()} == expected, literal(lab)


# --------------------------------------------------------------------------------------------
# binary repair
# --------------------------------------------------------------------------------------------


def check_repair(vol, seed):
    context = f"wc.repair({literal(vol)}, seed={seed})"
    expected, ref_stats = ref_repair(vol, seed, return_stats=True)
    result = wc.repair(vol, seed=seed)
    assert result.image.shape == vol.shape and result.image.dtype == vol.dtype, context
    assert np.array_equal(result.image != 0, expected), context
    assert np.array_equal(result.changed, (result.image != 0) != (vol != 0)), context
    check_stats(result.stats, ref_stats, seed, context)


@pytest.mark.parametrize("seed", SEEDS)
def test_repair_all_cube_patterns(seed):
    for bits in range(256):
        check_repair(cube_pattern(bits), seed)


@pytest.mark.parametrize("seed", SEEDS)
def test_repair_cube_patterns_embedded(seed):
    rng = np.random.default_rng(seed % 1000)
    for bits in range(256):
        vol = rng.random((4, 4, 4)) < 0.5
        vol[1:3, 1:3, 1:3] = cube_pattern(bits)
        check_repair(vol, seed + bits)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("vol", random_masks(36, seed=4), ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_random(vol, seed):
    check_repair(vol, seed)


def test_repair_uint8_255_mask():
    rng = np.random.default_rng(5)
    for seed in range(10):
        vol = (rng.random((5, 6, 4)) < 0.5).astype(np.uint8) * 255
        expected = ref_repair(vol, seed)
        result = wc.repair(vol, seed=seed)
        assert result.image.dtype == np.uint8
        assert np.array_equal(result.image, np.where(expected, 255, 0).astype(np.uint8))


# --------------------------------------------------------------------------------------------
# multi-label repair
# --------------------------------------------------------------------------------------------


def check_repair_labels(lab, order, seed):
    context = f"wc.repair_labels({literal(lab)}, order={order}, seed={seed})"
    expected, ref_stats = ref_repair_labels(lab, order, seed, return_stats=True)
    result = wc.repair_labels(lab, order=order, seed=seed)
    assert result.image.shape == lab.shape and result.image.dtype == lab.dtype, context
    assert np.array_equal(result.image, expected), context
    assert np.array_equal(result.changed, result.image != lab), context
    check_stats(result.stats, ref_stats, seed, context)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("lab", random_labels(30, seed=6), ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_labels_default_order(lab, seed):
    check_repair_labels(lab, None, seed)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("lab", random_labels(20, seed=7), ids=lambda v: "x".join(map(str, v.shape)))
def test_repair_labels_custom_order(lab, seed):
    rng = np.random.default_rng(seed % 997 + lab.size)
    order = [v.item() for v in rng.permutation(np.unique(lab))]
    check_repair_labels(lab, order, seed)


def test_repair_labels_order_with_absent_label():
    """wc.repair_labels refuses an order naming a label the image lacks; the chunked repair's
    blocks (the whole file's order, wellcomposed.repair._BlockOrder) drop it, as the
    reference does."""
    from wellcomposed.repair import _BlockOrder

    rng = np.random.default_rng(8)
    for seed in range(6):
        lab = rng.choice([1, 2], size=(5, 5, 5)).astype(np.int16)
        with pytest.raises(ValueError, match="order lists label 9, not in the image"):
            wc.repair_labels(lab, order=[2, 9, 1], seed=seed)
        check_repair_labels(lab, _BlockOrder([2, 9, 1]), seed)
        check_repair_labels(lab, _BlockOrder([9, 1, 2]), seed)


@pytest.mark.parametrize("seed", SEEDS)
def test_repair_labels_cube_patterns(seed):
    rng = np.random.default_rng(seed % 1000 + 1)
    for bits in range(256):
        # two labels (binary through the label path) and three labels
        two = np.where(cube_pattern(bits), 5, 0).astype(np.int64)
        check_repair_labels(two, None, seed)
        three = np.where(rng.random((4, 4, 4)) < 0.5, 2, 0)
        three[1:3, 1:3, 1:3] = np.where(cube_pattern(bits), 1, 3)
        check_repair_labels(three.astype(np.int16), None, seed + bits)


def test_removal_case_is_recorded_for_the_complement():
    """docs/algorithm.md, fall-back removal: the case recorded is that of J(q) for the complement
    of X_r, the image whose background is flipped.

    Minimal example: X_2 = {(0,1,1), (1,0,0)} is a C2 with two voxels in X_2, i.e. B(2) for
    X_2; every choice is a voxel of rank 0 or 1, so the fall-back removal runs on the
    complement of X_2, for which the same cube is B(1).
    """
    lab = np.array([[[0, 0], [0, 2]], [[2, 0], [1, 1]]])
    expected, ref_stats = ref_repair_labels(lab, [0, 1, 2], 0, return_stats=True)
    assert ref_stats["removals"] == 1 and ref_stats["cases"]["B(1)"] == 1
    result = wc.repair_labels(lab, order=[0, 1, 2], seed=0)
    assert np.array_equal(result.image, expected)
    assert result.stats.removals == 1
    assert result.stats.cases == ref_stats["cases"]


@pytest.mark.parametrize("seed", SEEDS)
def test_binary_through_labels_equals_repair(seed):
    for vol in random_masks(12, seed=9):
        if vol.all() or not vol.any():
            continue
        lab = vol.astype(np.uint8)
        a = wc.repair(vol, seed=seed)
        b = wc.repair_labels(lab, order=[1, 0], seed=seed)
        assert np.array_equal(a.image, b.image == 1), literal(vol)
        for name in STAT_FIELDS + ("cases",):
            assert getattr(a.stats, name) == getattr(b.stats, name), (name, literal(vol))
