"""Property-based tests of the public repair API (hypothesis).

Well-composedness of the outputs is checked with the reference counter (tests/reference.py),
independently of the package's own detection kernels.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import wellcomposed as wc
from reference import ref_count_critical, ref_count_critical_labels

SETTINGS = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

sides = st.integers(1, 8)
shapes = st.one_of(st.tuples(sides, sides), st.tuples(sides, sides, sides))
seeds = st.integers(min_value=0, max_value=2**64 - 1)
layouts = st.sampled_from(["C", "F", "readonly", "F-readonly"])

# Two sources of arrays: hypothesis-built ones (small, shrink well) and ones drawn i.i.d. by
# numpy from a hypothesis-drawn seed (uniform sizes up to 8x8x8, many critical configurations).


def _numpy_shape(rng):
    if rng.random() < 0.3:
        return tuple(int(x) for x in rng.integers(1, 9, size=2))
    return tuple(int(x) for x in rng.integers(1, 9, size=3))


@st.composite
def bits_and_indices(draw, k_values):
    """(bool array, int index array in 0..k-1) of the same shape; k drawn from k_values."""
    k = draw(st.sampled_from(k_values))
    if draw(st.integers(0, 3)) == 3:  # (hypothesis favours small integers: mostly numpy)
        shape = draw(shapes)
        bits = draw(hnp.arrays(np.bool_, shape))
        idx = draw(hnp.arrays(np.int64, shape, elements=st.integers(0, k - 1)))
        return bits, idx, k
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    shape = _numpy_shape(rng)
    bits = rng.random(shape) < rng.choice([0.1, 0.3, 0.5, 0.7, 0.9])
    if rng.random() < 0.5:
        idx = rng.integers(0, k, size=shape)
    else:  # blocky labels with some noise
        coarse = rng.integers(0, k, size=tuple((x + 1) // 2 for x in shape))
        idx = coarse[np.ix_(*[np.arange(x) // 2 for x in shape])]
        idx = np.where(rng.random(shape) < 0.2, rng.integers(0, k, size=shape), idx)
    return bits, idx, k


def apply_layout(a, layout):
    if layout.startswith("F"):
        a = np.asfortranarray(a)
    if layout.endswith("readonly"):
        a.setflags(write=False)
    return a


@st.composite
def masks(draw):
    """Binary masks: bool, or 0/v integers (uint8 / int16 / int64), C or Fortran, maybe read-only."""
    dtype = draw(st.sampled_from([np.bool_, np.uint8, np.int16, np.int64]))
    # a single foreground value, or several
    values = draw(st.sampled_from([(1,), (255,) if dtype is np.uint8 else (-3,), (1, 2, 7)]))
    bits, idx, _ = draw(bits_and_indices([len(values)]))
    if dtype is np.bool_:
        a = bits
    else:
        a = np.where(bits, np.array(values, dtype=dtype)[idx], dtype(0)).astype(dtype)
    return apply_layout(a, draw(layouts))


@st.composite
def label_images(draw):
    dtype = draw(st.sampled_from([np.uint8, np.int16, np.int64]))
    pool = {np.uint8: [0, 1, 2, 3, 255], np.int16: [0, 1, 5, -7, 300], np.int64: [0, 2, 9, -1, 10**12]}[
        dtype
    ]
    _, idx, k = draw(bits_and_indices([1, 2, 3, 4, 5]))
    values = draw(st.permutations(pool))[:k]
    a = np.array(values, dtype=dtype)[idx]
    return apply_layout(a, draw(layouts))


def binary_of(a):
    return np.asarray(a) != 0


def labels_well_composed(a):
    return all(c == (0, 0) for c in ref_count_critical_labels(a).values())


# --------------------------------------------------------------------------------------------
# binary repair
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(mask=masks(), seed=seeds)
def test_repair_binary_properties(mask, seed):
    before = mask.copy()
    result = wc.repair(mask, seed=seed)
    image = result.image
    assert np.array_equal(mask, before)  # input never modified
    assert image.shape == mask.shape and image.dtype == mask.dtype
    # well-composed (reference counter)
    assert ref_count_critical(binary_of(image)) == (0, 0)
    # only background -> foreground; unchanged voxels keep their value
    assert (binary_of(image) >= binary_of(mask)).all()
    assert np.array_equal(result.changed, image != mask)
    assert np.array_equal(image[~result.changed], mask[~result.changed])
    # new foreground: the input's single non-zero value, else 1
    nonzero = np.unique(mask[mask != 0])
    fill = nonzero[0] if len(nonzero) == 1 else 1
    if mask.dtype != np.bool_:
        assert (image[result.changed] == fill).all()
    assert result.stats.changed == int(result.changed.sum())
    assert result.stats.found == sum(ref_count_critical(binary_of(mask)))
    assert result.stats.found + result.stats.created - result.stats.eliminated == 0
    assert result.stats.removals == 0
    # same seed, same output
    again = wc.repair(mask, seed=seed)
    assert np.array_equal(again.image, image) and np.array_equal(again.changed, result.changed)
    # repairing a well-composed image changes nothing
    twice = wc.repair(image, seed=seed + 1 if seed < 2**64 - 1 else 0)
    assert np.array_equal(twice.image, image)
    assert not twice.changed.any() and twice.stats.pops == 0


@SETTINGS
@given(mask=masks())
def test_well_composed_binary_is_fixed_point(mask):
    if ref_count_critical(binary_of(mask)) != (0, 0):
        mask = wc.repair(mask, seed=0).image
    for seed in (0, 1, 2**63):
        result = wc.repair(mask, seed=seed)
        assert np.array_equal(result.image, mask) and not result.changed.any()
    assert wc.is_well_composed(binary_of(mask))


# --------------------------------------------------------------------------------------------
# multi-label repair
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(labels=label_images(), seed=seeds, data=st.data())
def test_repair_labels_properties(labels, seed, data):
    present = [v.item() for v in np.unique(labels)]
    use_default = data.draw(st.booleans())
    if use_default:
        order = None
        expected_order = [v for v in present if v != 0] + [v for v in present if v == 0]
    else:
        order = data.draw(st.permutations(present))
        expected_order = list(order)
    before = labels.copy()
    result = wc.repair_labels(labels, order=order, seed=seed)
    image = result.image
    assert np.array_equal(labels, before)
    assert image.shape == labels.shape and image.dtype == labels.dtype
    assert labels_well_composed(image)
    assert wc.is_well_composed(image)
    assert set(np.unique(image).tolist()) <= set(present)
    assert list(result.stats.order) == expected_order
    most, least = expected_order[0], expected_order[-1]
    assert ((labels == most) <= (image == most)).all()  # most important never loses
    assert ((image == least) <= (labels == least)).all()  # least important never gains
    # every change moves a voxel to a more important label
    rank = {v: i for i, v in enumerate(expected_order)}
    changed = image != labels
    assert np.array_equal(result.changed, changed)
    if changed.any():
        r_in = np.vectorize(rank.__getitem__)(labels[changed])
        r_out = np.vectorize(rank.__getitem__)(image[changed])
        assert (r_out < r_in).all()
    stats = result.stats
    assert stats.found + stats.created - stats.eliminated == 0
    if len(present) == 2:  # k == 2: Q_1 is not kept, only X_0's configurations are counted
        assert stats.found == sum(ref_count_critical(labels == most))
    else:
        assert stats.found == sum(sum(c) for c in ref_count_critical_labels(labels).values())
    again = wc.repair_labels(labels, order=order, seed=seed)
    assert np.array_equal(again.image, image)
    kept = set(np.unique(image).tolist())  # a label may vanish; an order names present ones
    twice = wc.repair_labels(image, order=[v for v in expected_order if v in kept],
                             seed=seed ^ 1)
    assert np.array_equal(twice.image, image) and not twice.changed.any()


@SETTINGS
@given(mask=masks(), seed=seeds)
def test_binary_through_labels(mask, seed):
    """A 0/1 image repaired as labels with order [1, 0] is the binary repair."""
    b = binary_of(mask)
    if b.all() or not b.any():
        return
    lab = apply_layout(b.astype(np.uint8), "C")
    a = wc.repair(mask, seed=seed)
    l = wc.repair_labels(lab, order=[1, 0], seed=seed)
    assert np.array_equal(binary_of(a.image), l.image == 1)
    assert a.stats.cases == l.stats.cases and a.stats.pops == l.stats.pops


@SETTINGS
@given(labels=label_images())
def test_layout_does_not_matter(labels):
    """Fortran order / read-only inputs give the same result as a C-ordered writable copy."""
    c = np.ascontiguousarray(labels).copy()
    for seed in (3, 2**64 - 5):
        a = wc.repair_labels(labels, seed=seed)
        b = wc.repair_labels(c, seed=seed)
        assert np.array_equal(a.image, b.image)
        assert a.stats.cases == b.stats.cases and a.stats.pops == b.stats.pops
    assert wc.count_critical_labels(labels) == wc.count_critical_labels(c)
    m = labels != labels.flat[0] if labels.size else labels.astype(bool)
    assert tuple(wc.count_critical(np.asfortranarray(m))) == ref_count_critical(m)


# --- issue 12: every integer value survives bit for bit, on every dtype -----------------------

INT_DTYPES = [np.bool_, np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32, np.int64,
              np.uint64]


def _extreme_values(dtype):
    """Values near the dtype's limits (and 2**53 +- 1, where float64 stops being exact)."""
    if dtype == np.bool_:
        return [False, True]
    info = np.iinfo(dtype)
    lo, hi = int(info.min), int(info.max)
    out = {lo, lo + 1, lo + 2, hi, hi - 1, hi - 2, 0, 1}
    for x in (2**53 - 1, 2**53, 2**53 + 1, 2**63 - 1, 2**63, -(2**53) - 1):
        if lo <= x <= hi:
            out.add(x)
    return sorted(out)


@st.composite
def extreme_images(draw):
    dtype = draw(st.sampled_from(INT_DTYPES))
    values = _extreme_values(dtype)
    # two to four distinct values, some of them huge: a mask (0 and one or more values) or labels
    chosen = draw(st.lists(st.sampled_from(values), min_size=1, max_size=4, unique=True))
    if draw(st.booleans()) and dtype != np.bool_:
        chosen = sorted(set(chosen) | {0})
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    shape = _numpy_shape(rng)
    a = np.array(chosen, dtype=dtype)[rng.integers(0, len(chosen), size=shape)]
    return a, draw(st.sampled_from(["C", "F", "readonly"]))


def _check_exact(a, before, res, allowed):
    out = res.image
    assert out.dtype == a.dtype and out.shape == a.shape
    np.testing.assert_array_equal(a, before)  # input untouched
    # every output value is an input value (or the documented fill), compared bit for bit
    as_int = {int(v) for v in np.unique(out)}
    assert as_int <= allowed, (as_int - allowed)
    diff = out != a
    np.testing.assert_array_equal(res.changed, diff)
    assert res.stats.changed == int(diff.sum())


@SETTINGS
@given(extreme_images(), st.integers(0, 2**32 - 1))
def test_repair_keeps_every_value_exact(image, seed):
    a, layout = image
    a = apply_layout(a, layout)
    before = a.copy()
    res = wc.repair(a, seed=seed)
    nonzero = {int(v) for v in np.unique(a) if v != 0}
    fill = next(iter(nonzero)) if len(nonzero) == 1 else 1
    _check_exact(a, before, res, nonzero | {0, fill})
    # the input's foreground voxels keep their exact value
    keep = a != 0
    np.testing.assert_array_equal(res.image[keep], a[keep])
    assert ref_count_critical(res.image != 0) == (0, 0)


@SETTINGS
@given(extreme_images(), st.integers(0, 2**32 - 1), st.sampled_from(["paper", "greedy",
                                                                       "minimal"]))
def test_repair_labels_keeps_every_value_exact(image, seed, method):
    a, layout = image
    a = apply_layout(a, layout)
    before = a.copy()
    res = wc.repair_labels(a, seed=seed, method=method)
    _check_exact(a, before, res, {int(v) for v in np.unique(a)})
    assert labels_well_composed(res.image)
