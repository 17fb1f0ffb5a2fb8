"""One pass for every label: find_critical_labels / count_critical_labels against the reference.

The reference (tests/reference.py) runs the per-label definitions label by label and merges the
sites; the fast kernel scans the volume once for all labels. They must agree on the distinct
sites, the labels of each site and the per-label counts, for 2D and 3D, binary, many labels,
negative values and extreme integers.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import wellcomposed as wc
from reference import ref_count_critical_labels, ref_find_critical_labels

SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)

DTYPES = [np.bool_, np.uint8, np.int8, np.int16, np.uint16, np.int32, np.uint32, np.int64,
          np.uint64]


def _pool(dtype):
    """Label values for ``dtype``: small ones and the extremes of its range."""
    if dtype == np.bool_:
        return [False, True]
    info = np.iinfo(dtype)
    pool = {0, 1, 2, 3, 7, int(info.max), int(info.max) - 1, int(info.min), int(info.min) + 1}
    if info.min < 0:
        pool |= {-1, -4}
    return sorted(pool)


@st.composite
def label_images(draw):
    dtype = draw(st.sampled_from(DTYPES))
    pool = _pool(dtype)
    k = draw(st.integers(1, min(len(pool), 9)))
    values = draw(st.permutations(pool))[:k]
    two_d = draw(st.booleans())
    side = st.integers(1, 5 if not two_d else 7)
    shape = (draw(side), draw(side)) if two_d else (draw(side), draw(side), draw(side))
    idx = draw(hnp.arrays(np.int64, shape, elements=st.integers(0, k - 1)))
    return np.array(values, dtype=dtype)[idx]


def _rows(sites):
    """CriticalLabelSites -> reference rows (kind, position, axis, label values)."""
    out = []
    for p, kind, axis, idx in zip(sites.points.tolist(), sites.kind.tolist(),
                                  sites.axis.tolist(), sites.label_index.tolist()):
        labs = tuple(sites.values[i].item() for i in idx if i >= 0)
        out.append((kind, tuple(p), axis, labs))
    return out


def check(labels):
    rows, values = ref_find_critical_labels(labels)
    sites = wc.find_critical_labels(labels)
    assert sites.values.dtype == labels.dtype
    assert sites.values.tolist() == values
    assert sites.points.shape == (len(rows), labels.ndim)
    assert sites.points.dtype == np.float64 and sites.kind.dtype == np.uint8
    assert sites.axis.dtype == np.int8 and sites.label_index.dtype == np.int32
    assert sites.label_index.shape == (len(rows), 4)
    assert _rows(sites) == rows  # same sites, same order, same labels
    counts = wc.count_critical_labels(labels)
    assert isinstance(counts, wc.LabelCounts)
    expected = ref_count_critical_labels(labels)
    assert {k: tuple(v) for k, v in counts.items()} == expected
    assert list(counts) == [v for v in values]
    n1 = sum(1 for r in rows if r[0] == 1)
    assert counts.distinct == (n1, len(rows) - n1)
    assert (counts.c1, counts.c2, counts.total) == (n1, len(rows) - n1, len(rows))
    assert len(sites.points) == counts.total
    # (a bool array is read as one binary image, whose configurations are the same)
    assert wc.is_well_composed(labels) == (not rows)
    return rows, sites, counts


@SETTINGS
@given(labels=label_images())
def test_one_pass_matches_per_label_reference(labels):
    check(labels)


@SETTINGS
@given(labels=label_images())
def test_matches_find_critical_label_by_label(labels):
    """The same as running the public binary find_critical once per label and merging."""
    sites = wc.find_critical_labels(labels)
    merged = {}
    for value in np.unique(labels).tolist():
        s = wc.find_critical(labels == value)
        for p, d in zip(s.c1.tolist(), s.c1_axis.tolist()):
            merged.setdefault((1, tuple(p), d), []).append(value)
        for p in s.c2.tolist():
            merged.setdefault((2, tuple(p), -1), []).append(value)
    want = sorted(((k, p, d, tuple(sorted(v))) for (k, p, d), v in merged.items()),
                  key=lambda r: (r[0], r[1]))
    assert _rows(sites) == want


def test_binary_image_counts_each_configuration_once():
    rng = np.random.default_rng(5)
    for _ in range(20):
        mask = rng.random((6, 7, 5)) < 0.5
        counts = wc.count_critical_labels(mask.astype(np.uint8))
        binary = wc.count_critical(mask)
        assert counts.distinct == binary  # foreground and background share every configuration
        assert counts[0] == counts[1] == binary  # and each label has them all
        sites = wc.find_critical_labels(mask)
        assert len(sites.points) == binary.total
        assert (sites.label_index[:, :2] == [0, 1]).all() and (sites.label_index[:, 2:] == -1).all()
        s = wc.find_critical(mask)
        assert np.array_equal(sites.points, np.concatenate([s.c1, s.c2]))
        assert np.array_equal(sites.axis[: len(s.c1)], s.c1_axis)


def test_cube_critical_for_four_labels():
    lab = np.zeros((2, 2, 2), np.int64)
    # four labels, each on two opposite corners of the cube
    for v, (a, b) in enumerate([((0, 0, 0), (1, 1, 1)), ((0, 0, 1), (1, 1, 0)),
                                ((0, 1, 0), (1, 0, 1)), ((0, 1, 1), (1, 0, 0))]):
        lab[a] = lab[b] = 10 * v - 5
    sites = wc.find_critical_labels(lab)
    c2 = sites.kind == 2
    assert c2.sum() == 1
    assert sites.label_index[c2].tolist() == [[0, 1, 2, 3]]
    assert sites.points[c2].tolist() == [[0.5, 0.5, 0.5]]
    counts = wc.count_critical_labels(lab)
    assert all(c.c2 == 1 for c in counts.values())
    assert counts.c2 == 1 and counts.total == len(sites.points)


def test_all_cube_patterns_of_three_labels():
    for bits in range(256):
        lab = np.array([(bits >> i) & 1 for i in range(8)], np.int16).reshape(2, 2, 2) * 3
        lab[1, 1, 1] += 5 if bits & 1 else 0
        check(lab)


def test_empty_and_degenerate_shapes():
    for shape in [(0, 3, 3), (3, 0), (1, 1, 1), (1, 5), (4, 1, 1)]:
        lab = np.zeros(shape, np.int32)
        sites = wc.find_critical_labels(lab)
        assert sites.points.shape == (0, len(shape))
        assert wc.count_critical_labels(lab).total == 0
        assert wc.is_well_composed(lab)


def test_layouts_and_input_untouched():
    rng = np.random.default_rng(2)
    lab = rng.integers(-3, 3, (5, 6, 7)).astype(np.int32)
    want = _rows(wc.find_critical_labels(lab))
    for view in (np.asfortranarray(lab), lab.astype(">i4"), lab[:, ::-1][:, ::-1]):
        before = view.copy()
        assert _rows(wc.find_critical_labels(view)) == want
        assert np.array_equal(view, before)


def test_label_counts_is_a_dict_with_distinct_totals():
    counts = wc.count_critical_labels(np.array([[1, 2], [2, 1]]))
    assert counts == {1: (1, 0), 2: (1, 0)}
    assert repr(counts) == "{1: CriticalCounts(c1=1, c2=0), 2: CriticalCounts(c1=1, c2=0)}"
    assert counts.distinct == (1, 0) and counts.total == 1
    back = pickle.loads(pickle.dumps(counts))
    assert back == counts and back.distinct == counts.distinct


def test_progress_and_cancel(monkeypatch):
    from wellcomposed import detection

    monkeypatch.setattr(detection, "_SLAB_VOXELS", 50)  # many slabs
    rng = np.random.default_rng(3)
    lab = rng.integers(0, 4, (12, 6, 7))
    seen = []
    sites = wc.find_critical_labels(lab, progress=lambda d, t: seen.append((d, t)))
    assert seen[0][0] == 0 and seen[-1][0] == seen[-1][1] and len(seen) > 3
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)
    assert _rows(sites) == ref_find_critical_labels(lab)[0]  # slab edges change nothing
    counts = wc.count_critical_labels(lab, progress=lambda d, t: None)
    assert counts.total == len(sites.points)
    calls = []

    def stop(done, total):
        calls.append(done)
        return done < 3

    with pytest.raises(wc.RepairCancelled):
        wc.find_critical_labels(lab, progress=stop)
    assert calls[-1] == 3
    with pytest.raises(wc.RepairCancelled):
        wc.count_critical_labels(lab, progress=lambda d, t: False)


def test_small_capacity_rescans_the_slab(monkeypatch):
    """More sites in a slab than the first buffer holds: the slab is scanned again, same result."""
    lab = np.indices((8, 40, 40)).sum(axis=0) % 2  # a 3D checkerboard: every square is C1
    counts = wc.count_critical_labels(lab)
    sites = wc.find_critical_labels(lab)
    assert counts.total > 4096 and len(sites.points) == counts.total
    assert len(np.unique(sites.points, axis=0)) == counts.total


def test_is_well_composed_stops_at_the_first_configuration():
    lab = np.zeros((40, 40, 40), np.int16)
    lab[:20] = 1
    assert wc.is_well_composed(lab)
    lab[0, 0, 0], lab[1, 1, 0] = 2, 2  # a C1 of label 2... and of the rest
    assert not wc.is_well_composed(lab)


def test_site_merge_order_equals_a_sort():
    """find's sites come from the scan in increasing key per kind: the O(N) merge gives the
    sort's order, and says so when a stream is out of order or keys tie (then a sort runs);
    the compiled kernel and its Python body agree."""
    from wellcomposed import _detect_nb

    rng = np.random.default_rng(5)
    for trial in range(30):
        n = int(rng.integers(0, 300))
        kinds = rng.integers(0, 4, n).astype(np.int64)
        key = rng.choice(10 ** 6, n, replace=False).astype(np.int64)
        key[kinds == 3] += 10 ** 7  # cubes after every square
        for d in range(4):  # each kind's keys increasing in emission order
            at = np.flatnonzero(kinds == d)
            key[at] = np.sort(key[at])
        plain = getattr(_detect_nb.merge_order, "py_func", _detect_nb.merge_order)
        for merge in (_detect_nb.merge_order, plain):  # plain: NUMBA_DISABLE_JIT has no py_func
            order = np.empty(n, np.int64)
            assert merge(kinds, key, order)
            np.testing.assert_array_equal(order, np.argsort(key))
        if n > 3:
            at = np.flatnonzero(kinds == kinds[0])
            if len(at) > 1:
                bad = key.copy()
                bad[at[0]], bad[at[1]] = bad[at[1]], bad[at[0]]
                assert not _detect_nb.merge_order(kinds, bad, np.empty(n, np.int64))
    kinds = np.array([0, 1], np.int64)  # a tie between two streams
    assert not _detect_nb.merge_order(kinds, np.array([5, 5], np.int64), np.empty(2, np.int64))
