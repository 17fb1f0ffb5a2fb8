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
