"""label_sites (one core pass for every label) against the former one-pass-per-label merge."""

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.napari._sites import _label_sites_per_label, label_sites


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
    # many labels (keys would overflow int64): the fallback
    big = list(range(10 ** 6))
    codes, combos = _label_combos(index * 2000, big)
    assert list(combos[codes]) == [",".join(str(big[k * 2000]) for k in row if k >= 0)
                                   for row in index]
