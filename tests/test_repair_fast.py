"""The lean paths of ``repair(method="paper")`` give what the general path gives."""

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed import detection


def _mask(seed=0, shape=(14, 15, 16)):
    return np.random.default_rng(seed).random(shape) < 0.35


@pytest.mark.parametrize("direction", ["grow", "shrink"])
@pytest.mark.parametrize(
    "dtype,values",
    [(np.uint8, [1]), (np.uint8, [255]), (np.int8, [-3]), (np.bool_, [True]),
     (np.uint8, [1, 2, 7])],  # the last: several foreground values, the copy path
)
def test_one_byte_output_matches_a_wide_dtype(dtype, values, direction):
    # a one-byte mask of one foreground value gets its output in place in the rank buffer;
    # the same mask as int32 takes the copy-and-rewrite path: same ranks, same run, same output
    mask = _mask()
    fg = np.random.default_rng(1).choice(np.array(values, np.int64), size=mask.shape)
    small = np.where(mask, fg, 0).astype(dtype)
    small.setflags(write=False)
    before = small.copy()
    wide = np.where(mask, fg, 0).astype(np.int32)
    a = wc.repair(small, seed=3, direction=direction)
    b = wc.repair(wide, seed=3, direction=direction)
    assert a.image.dtype == small.dtype and a.image.shape == small.shape
    np.testing.assert_array_equal(a.image.astype(np.int32), b.image)
    np.testing.assert_array_equal(a.changed, b.changed)
    np.testing.assert_array_equal(a.changed, a.image != small)
    assert a.stats.changed == b.stats.changed == int(a.changed.sum()) > 0
    assert wc.count_critical(a.image).total == 0
    np.testing.assert_array_equal(small, before)  # the input is never modified


def test_clean_mask_is_returned_unchanged_and_not_shared():
    mask = np.zeros((6, 7, 8), np.uint8)
    mask[1:4, 2:5, 3:6] = 9
    result = wc.repair(mask, seed=0)
    assert result.stats.changed == 0 and not result.changed.any()
    np.testing.assert_array_equal(result.image, mask)
    assert not np.shares_memory(result.image, mask)


@pytest.mark.parametrize("dtype", [np.uint8, np.int8, np.int16, np.uint32, np.int64, np.uint64])
@pytest.mark.parametrize("n_labels,step", [(1, 1), (2, 1), (3, 3), (4, 1), (8, 1), (8, 2),
                                           (9, 1)])
@pytest.mark.parametrize("at", ["low", "high"])
def test_label_values_and_ranks_few_and_many(dtype, n_labels, step, at):
    # labels within a span of 8 are found, and up to 8 labels ranked, by branch-free kernels;
    # more by lookup tables. The labels sit at either end of the dtype's range (so lo + 7 wraps)
    from wellcomposed._labels import label_values, to_ranks

    info = np.iinfo(dtype)
    first = int(info.min) if at == "low" else int(info.max) - step * (n_labels - 1)
    labels = np.array([first + step * q for q in range(n_labels)], dtype)
    if n_labels > 3:
        labels = np.delete(labels, n_labels // 2)  # one missing between lo and hi
    vol = np.random.default_rng(n_labels).choice(labels, size=(6, 7, 8))
    values, _ = label_values(vol)
    np.testing.assert_array_equal(values, np.unique(vol))
    order = list(np.unique(vol))[::-1]
    ranks, kept = to_ranks(vol, order)
    np.testing.assert_array_equal(kept, np.array(order, dtype))
    np.testing.assert_array_equal(kept[ranks], vol)


@pytest.mark.parametrize("values", [(5, 5), (5, 6), (0, 200), (7, 0)])
def test_fill_value_found_across_slabs(values):
    # the one-byte path finds the fill value slab by slab while it scans: the foreground of
    # the first and the last slab hold values[0] and values[1]; the same as the int32 path
    # (which takes foreground_value over the whole mask)
    n0 = 2 * (detection._SLAB_VOXELS // (64 * 70)) + 3
    mask = np.random.default_rng(2).random((n0, 64, 70)) < 0.3
    fg = np.where(np.arange(n0)[:, None, None] < n0 // 2, values[0], values[1])
    small = np.where(mask, fg, 0).astype(np.uint8)
    a = wc.repair(small, seed=4)
    b = wc.repair(small.astype(np.int32), seed=4)
    np.testing.assert_array_equal(a.image.astype(np.int32), b.image)
    np.testing.assert_array_equal(a.changed, b.changed)
    assert a.stats.found == b.stats.found > 0 and a.stats.changed == b.stats.changed > 0
    added = a.image[a.changed]
    assert set(np.unique(added)) == {values[0] if values[0] == values[1] or not values[1]
                                     else values[1] if not values[0] else 1}


@pytest.mark.parametrize("dtype,offset", [(np.uint8, 0), (np.uint8, 250), (np.int8, -4),
                                          (np.bool_, 0)])
@pytest.mark.parametrize("n_labels", [2, 3, 5, 8, 9])
def test_label_output_in_place_matches_the_copy_path(dtype, offset, n_labels):
    # one-byte labels, at most 8 of them: the rank buffer becomes the output in place; as int32
    # the output is a copy of the input rewritten at the logged voxels: the same result
    if dtype == np.bool_:
        n_labels = 2
    labels = np.random.default_rng(n_labels).integers(0, n_labels, (12, 13, 14)) + offset
    small = labels.astype(dtype)
    small.setflags(write=False)
    a = wc.repair_labels(small, seed=5)
    b = wc.repair_labels(small.astype(np.int32), seed=5)  # the same values (uint8 wraps)
    assert a.image.dtype == small.dtype
    np.testing.assert_array_equal(a.image.astype(np.int32), b.image)
    np.testing.assert_array_equal(a.changed, b.changed)
    np.testing.assert_array_equal(a.changed, a.image != small)
    assert a.stats.changed == b.stats.changed == int(a.changed.sum()) > 0
    assert wc.is_well_composed(a.image)
