"""Exact values on every integer dtype, near each dtype's limits (issue 12, points 1-3).

Label values are only compared for equality and order, so an image must behave exactly like the
same image with its values replaced, in order, by 0..k-1: same counts, same repair (mapped
back), every value surviving bit for bit, ``changed == (out != in)``.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import wellcomposed as wc

SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
INT_DTYPES = [np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32, np.int64, np.uint64]


def near_limits(dtype):
    info = np.iinfo(dtype)
    lo, hi = int(info.min), int(info.max)
    pool = {lo, lo + 1, lo + 2, hi, hi - 1, hi - 2, 0, 1}
    if dtype == np.uint64:
        pool |= {2**63 - 1, 2**63, 2**63 + 1, 2**53 + 1}
    if dtype == np.int64:
        pool |= {2**53 + 1, -(2**53) - 1}
    return sorted(pool)


@st.composite
def images(draw):
    dtype = draw(st.sampled_from(INT_DTYPES))
    pool = near_limits(dtype)
    k = draw(st.integers(2, 4))
    values = sorted(draw(st.permutations(pool))[:k])
    shape = draw(st.sampled_from([(4, 5), (3, 4, 4), (2, 3, 5)]))
    idx = draw(hnp.arrays(np.int64, shape, elements=st.integers(0, k - 1)))
    return np.array(values, dtype=dtype), idx


@SETTINGS
@given(data=images(), seed=st.integers(0, 2**64 - 1))
def test_labels_near_limits_behave_like_small_labels(data, seed):
    values, idx = data
    lab = values[idx]
    small = idx.astype(np.int16)  # the same image, values replaced in order by 0..k-1
    present = np.unique(idx)
    counts = wc.count_critical_labels(lab)
    want = wc.count_critical_labels(small)
    assert list(counts) == [values[i].item() for i in present]
    assert [tuple(c) for c in counts.values()] == [tuple(c) for c in want.values()]
    assert counts.distinct == want.distinct
    assert wc.is_well_composed(lab) == wc.is_well_composed(small)
    sites = wc.find_critical_labels(lab)
    assert sites.values.dtype == lab.dtype
    assert np.array_equal(sites.values, values[present])
    assert np.array_equal(sites.label_index, wc.find_critical_labels(small).label_index)

    order = [values[i].item() for i in present[::-1]]  # an explicit order, the same for both
    result = wc.repair_labels(lab, order=order, seed=seed)
    ref = wc.repair_labels(small, order=present[::-1].tolist(), seed=seed)
    assert result.image.dtype == lab.dtype
    assert np.array_equal(result.image, values[ref.image])  # every value bit for bit
    assert np.array_equal(result.changed, result.image != lab)
    assert wc.is_well_composed(result.image)


@SETTINGS
@given(data=images(), seed=st.integers(0, 2**64 - 1))
def test_binary_masks_near_limits_keep_their_values(data, seed):
    values, idx = data
    v = values[-1] if values[-1] != 0 else values[0]
    mask = np.where(idx % 2 == 1, v, values.dtype.type(0))
    result = wc.repair(mask, seed=seed)
    ref = wc.repair(mask != 0, seed=seed)
    assert result.image.dtype == mask.dtype
    assert np.array_equal(result.image != 0, ref.image)
    assert set(np.unique(result.image).tolist()) <= {0, v.item()}
    assert np.array_equal(result.changed, result.image != mask)
    # two distinct foreground values: those kept stay bit for bit, new voxels become 1
    two = np.where(idx % 3 == 1, values[-1], np.where(idx % 3 == 2, values[-2], 0))
    two = two.astype(values.dtype)
    r2 = wc.repair(two, seed=seed)
    kept = two != 0
    assert np.array_equal(r2.image[kept], two[kept])
    assert np.array_equal(r2.changed, r2.image != two)


@pytest.mark.parametrize("base", [2**63, 2**63 + 5, 2**64 - 4])
def test_uint64_labels_all_above_2_63(base):
    lab = np.array([[[0, 1], [1, 0]], [[2, 2], [1, 3]]], np.uint64) + np.uint64(base)
    counts = wc.count_critical_labels(lab)
    assert list(counts) == [base, base + 1, base + 2, base + 3]
    assert not wc.is_well_composed(lab)
    result = wc.repair_labels(lab, seed=0)
    assert wc.is_well_composed(result.image)
    assert set(np.unique(result.image).tolist()) <= set(counts)
    assert np.array_equal(result.changed, result.image != lab)


def test_chunked_uint64_labels_above_2_63():
    da = pytest.importorskip("dask.array")
    from wellcomposed import chunked

    rng = np.random.default_rng(0)
    lab = rng.integers(0, 3, (10, 12, 9)).astype(np.uint64) + np.uint64(2**63)
    x = da.from_array(lab, chunks=5)
    want = sum(c.total for c in wc.count_critical_labels(lab).values())
    assert chunked.count_critical_labels_total(x).total == want
    out = chunked.repair_labels_chunked(x, chunks=5, seed=0).compute()
    assert out.dtype == np.uint64 and wc.is_well_composed(out)
    assert set(np.unique(out).tolist()) <= set(np.unique(lab).tolist())


def test_results_do_not_depend_on_earlier_calls():
    """A fresh process: small uint64/int64 values first (the numba specializations they make),
    then values >= 2**63 - the same answers as a process that starts with the big ones."""
    script = textwrap.dedent(
        """
        import numpy as np, wellcomposed as wc
        def run(first):
            out = []
            for x in first:
                out.append(wc.repair(x, seed=0).image.tolist())
                out.append(wc.repair_labels(x, seed=0).image.tolist())
                out.append(sorted(wc.count_critical_labels(x)))
            return out
        small = [np.array([[0, 1], [1, 0]], np.uint64), np.array([[0, 3], [3, 0]], np.int64)]
        big = [np.array([[0, 2**63], [2**63, 0]], np.uint64),
               np.array([[2**63, 2**64 - 1], [2**64 - 1, 2**63]], np.uint64),
               np.array([[0, 2**53 + 1], [2**53 + 1, 0]], np.uint64)]
        import sys
        print(run(small + big) if sys.argv[1] == "small" else run(big + small))
        """
    )
    outs = []
    for first in ("small", "big"):
        proc = subprocess.run([sys.executable, "-c", script, first], capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(eval(proc.stdout))
    a, b = outs
    assert a[:6] == b[9:] and a[6:] == b[:9]
    assert a[6] == [[0, 2**63], [2**63, 2**63]]  # the added voxel takes the mask's value
    assert a[12] == [[0, 2**53 + 1], [2**53 + 1, 2**53 + 1]]
