"""The paper's guarantees on the bundled real sample (ICBM152 tissue labels) and its G3 noise."""

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed import data

pytestmark = pytest.mark.slow  # the full 8.7 Mvoxel sample: far too slow without the JIT


@pytest.fixture(scope="module")
def tissue():
    return data.load_tissue()


@pytest.mark.parametrize("name, value", [("csf", 1), ("gm", 2), ("wm", 3)])
def test_binary_repair_of_each_tissue(tissue, name, value):
    mask = tissue == value
    before = wc.count_critical(mask)
    assert before.total > 0, "the real sample has defects to repair"
    result = wc.repair(mask, seed=0)
    assert wc.count_critical(result.image) == (0, 0)
    assert (result.image >= mask).all(), "binary repair only adds foreground"
    np.testing.assert_array_equal(result.changed, result.image & ~mask)
    s = result.stats
    assert s.found == before.total
    assert s.found + s.created == s.eliminated
    # Theorem 5.1 bounds the expectation by 1.5 m; on real data the paper sees about m
    assert s.changed <= 1.5 * before.total
    # every added voxel is 26-adjacent to the input foreground on clean data (paper Table 4)
    assert wc.hausdorff(mask, result.image) <= np.sqrt(3) + 1e-9
    # same seed, same output
    np.testing.assert_array_equal(wc.repair(mask, seed=0).image, result.image)


def test_multilabel_repair_of_tissue(tissue):
    order = [1, 2, 3, 0]
    result = wc.repair_labels(tissue, order=order, seed=0)
    assert wc.is_well_composed(result.image)
    assert all(c == (0, 0) for c in wc.count_critical_labels(result.image).values())
    assert result.image.dtype == tissue.dtype
    assert ((result.image == 1) >= (tissue == 1)).all(), "most important label only grows"
    assert ((result.image == 0) <= (tissue == 0)).all(), "least important label only shrinks"
    np.testing.assert_array_equal(result.changed, result.image != tissue)
    s = result.stats
    assert s.found == sum(c.total for c in wc.count_critical_labels(tissue).values())
    assert s.found + s.created == s.eliminated
    assert s.order == tuple(order)
    again = wc.repair_labels(tissue, order=order, seed=0)
    np.testing.assert_array_equal(again.image, result.image)


def test_reversed_order_changes_who_grows(tissue):
    crop = tissue[60:120, 80:140, 60:120]
    present = set(np.unique(crop).tolist())  # an order names only labels the crop holds
    a = wc.repair_labels(crop, order=[v for v in (1, 2, 3, 0) if v in present], seed=3)
    b = wc.repair_labels(crop, order=[v for v in (3, 2, 1, 0) if v in present], seed=3)
    assert wc.is_well_composed(a.image) and wc.is_well_composed(b.image)
    assert ((b.image == 3) >= (crop == 3)).all()
    assert not np.array_equal(a.image, b.image)


@pytest.mark.parametrize("sigma", [0.2, 0.3, 0.4, 0.5])
def test_g3_noisy_masks_are_repaired(tissue, sigma):
    """The paper's G3 group: Gaussian noise on the WM mask, threshold 0.5 (crop for speed)."""
    mask = data.add_noise_g3(tissue[40:140, 50:150, 40:140] == 3, sigma, seed=1)
    before = wc.count_critical(mask)
    assert before.total > 1000
    result = wc.repair(mask, seed=1)
    assert wc.count_critical(result.image) == (0, 0)
    assert (result.image >= mask).all()
    assert result.stats.found + result.stats.created == result.stats.eliminated
    assert result.stats.changed <= 1.5 * before.total + 0.01 * mask.size
