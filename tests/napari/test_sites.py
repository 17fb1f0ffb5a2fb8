"""label_sites (one core pass for every label) against the former one-pass-per-label merge."""

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.napari._sites import LabelSites, _origin_mask, label_sites, label_values

# --- the slow, obviously correct reference: one find_critical pass per label, merged ----------

def _keys(points, shape, extra=None, n_extra=1):
    """One int64 key per point: 2 * coordinates linearized, optionally with ``extra``."""
    twice = np.rint(points * 2).astype(np.int64)
    key = np.zeros(len(points), np.int64)
    for d, n in enumerate(shape):
        key = key * (2 * n + 1) + twice[:, d]
    if extra is not None:
        key = key * n_extra + extra
    return key


def _merge(points_per_label, axes_per_label, values, shape, ndim):
    """Merge the points of several labels; return coords, axis, bitmask of labels."""
    if not points_per_label:
        return np.empty((0, ndim)), np.empty(0, np.int64), np.empty(0, object)
    pts = np.concatenate(points_per_label) if points_per_label else np.empty((0, ndim))
    owner = np.concatenate([np.full(len(p), i, np.int64) for i, p in enumerate(points_per_label)])
    if axes_per_label is not None:
        axes = np.concatenate(axes_per_label).astype(np.int64)
        key = _keys(pts, shape, axes, ndim)
    else:
        axes = np.full(len(pts), -1, np.int64)
        key = _keys(pts, shape)
    if len(pts) == 0:
        return pts.reshape(0, ndim), axes, np.empty(0, object)
    uniq, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    # which labels each distinct configuration belongs to: a sorted tuple of label indices
    if len(values) <= 63:
        bits = np.zeros(len(uniq), np.int64)
        np.bitwise_or.at(bits, inverse, np.left_shift(np.int64(1), owner))
        combos, combo_of = np.unique(bits, return_inverse=True)
        names = []
        for c in combos:
            names.append(",".join(str(values[i]) for i in range(len(values)) if (int(c) >> i) & 1))
        labels = np.asarray(names, object)[combo_of.reshape(-1)]
    else:  # many labels: slower but general
        groups = [[] for _ in range(len(uniq))]
        for j, i in zip(inverse.tolist(), owner.tolist()):
            groups[j].append(values[i])
        labels = np.asarray([",".join(str(v) for v in sorted(set(g))) for g in groups], object)
    return pts[first], axes[first], labels


def _label_sites_per_label(data, values=None, binary=None, origin_lo=None, origin_hi=None,
                           progress=None):
    """One binary ``wc.find_critical`` pass per label, merged by position (the widget's former
    path)."""
    data = np.asarray(data)
    if values is None:
        values = label_values(data)
    ndim = data.ndim
    if binary is None:
        binary = data.dtype == np.bool_ or (len(values) == 2 and values[0] == 0)
    filtered = origin_lo is not None or origin_hi is not None
    per_label = {}
    if binary and len(values) >= 1:
        sites = wc.find_critical(data)
        p1 = np.asarray(sites.c1, float).reshape(-1, ndim)
        ax1 = np.asarray(sites.c1_axis, np.int64).reshape(-1)
        p2 = np.asarray(sites.c2, float).reshape(-1, ndim)
        if filtered:
            k1, k2 = _origin_mask(p1, origin_lo, origin_hi), _origin_mask(p2, origin_lo, origin_hi)
            p1, ax1, p2 = p1[k1], ax1[k1], p2[k2]
        counts = (len(p1), len(p2))
        names = ",".join(str(v) for v in sorted(set(values) | {0}))
        for v in values:
            per_label[v] = counts
        n1, n2 = counts
        coords = np.concatenate([p1, p2]).reshape(-1, ndim)
        kind = np.array(["C1"] * n1 + ["C2"] * n2, dtype="<U2")
        axis = np.concatenate([ax1, np.full(n2, -1, np.int64)])
        labels = np.full(n1 + n2, names, dtype=object)
        return LabelSites(coords, kind, axis, labels, per_label)
    c1, a1, c2 = [], [], []
    for k, v in enumerate(values):
        if progress is not None and progress(k, len(values)) is False:
            raise wc.RepairCancelled("cancelled")
        s = wc.find_critical(data == v)
        p1 = np.asarray(s.c1, float).reshape(-1, ndim)
        ax1 = np.asarray(s.c1_axis, np.int64).reshape(-1)
        p2 = np.asarray(s.c2, float).reshape(-1, ndim)
        if filtered:
            k1, k2 = _origin_mask(p1, origin_lo, origin_hi), _origin_mask(p2, origin_lo, origin_hi)
            p1, ax1, p2 = p1[k1], ax1[k1], p2[k2]
        per_label[v] = (len(p1), len(p2))
        c1.append(p1)
        a1.append(ax1)
        c2.append(p2)
    p1, ax1, l1 = _merge(c1, a1, values, data.shape, ndim)
    p2, ax2, l2 = _merge(c2, None, values, data.shape, ndim)
    coords = np.concatenate([p1.reshape(-1, ndim), p2.reshape(-1, ndim)])
    kind = np.array(["C1"] * len(p1) + ["C2"] * len(p2), dtype="<U2")
    axis = np.concatenate([ax1, ax2]).astype(np.int64)
    labels = np.concatenate([l1, l2]).astype(object)
    return LabelSites(coords, kind, axis, labels, per_label)


# --- tests ---------------------------------------------------------------------------------



def _rows(s):
    return sorted(zip(map(tuple, np.asarray(s.coords).tolist()), s.kind.tolist(),
                      s.axis.tolist(), list(s.labels)))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n_labels", [2, 5, 70])
def test_one_pass_equals_per_label_merge(seed, n_labels):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, n_labels, (9, 10, 11)).astype(np.uint8)
    new, old = label_sites(x), _label_sites_per_label(x)
    assert _rows(new) == _rows(old)
    assert new.per_label == old.per_label
    assert len(new) == wc.count_critical_labels(x).total


def test_binary_and_bool():
    rng = np.random.default_rng(7)
    mask = rng.random((8, 9, 10)) < 0.4
    for data in (mask, mask.astype(np.uint8) * 3):
        new, old = label_sites(data), _label_sites_per_label(data)
        assert _rows(new) == _rows(old)
        assert len(new) == wc.count_critical(mask).total


def test_origin_filter_and_progress_cancel():
    rng = np.random.default_rng(1)
    x = rng.integers(0, 4, (10, 10, 10)).astype(np.uint8)
    lo, hi = (2, None, None), (6, None, None)
    new = label_sites(x, origin_lo=lo, origin_hi=hi)
    old = _label_sites_per_label(x, origin_lo=lo, origin_hi=hi)
    assert _rows(new) == _rows(old) and len(new) > 0
    with pytest.raises(wc.RepairCancelled):
        label_sites(x, progress=lambda done, total: False)


def test_label_combos_match_a_plain_unique():
    """The packed-key path and the row-unique fallback give the same strings."""
    from wellcomposed.napari._sites import _label_combos

    rng = np.random.default_rng(3)
    values = list(range(0, 3000, 7))
    index = np.sort(rng.integers(-1, len(values), (500, 4)), axis=1)[:, ::-1].copy()
    index = np.where(index < 0, -1, index).astype(np.int32)
    expected = [",".join(str(values[k]) for k in row if k >= 0) for row in index]
    codes, combos = _label_combos(index, values)
    assert list(combos[codes]) == expected
    assert len(combos) == len(set(expected))
    # the combinations in increasing order of their rows (-1 first), as a sorted unique gives
    rows = np.unique(index, axis=0)
    assert list(combos) == [",".join(str(values[k]) for k in row if k >= 0) for row in rows]
    # many labels (keys would overflow int64): the fallback
    big = list(range(10 ** 6))
    codes, combos = _label_combos(index * 2000, big)
    assert list(combos[codes]) == [",".join(str(big[k * 2000]) for k in row if k >= 0)
                                   for row in index]
