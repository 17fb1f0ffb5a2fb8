"""The fast detection paths against a vectorized numpy transcription of the definitions.

The bit-packed binary scan works on 64-voxel words, so rows of 63, 64, 65, 127, 128, 130 voxels
and many slabs matter here (tests/test_agreement.py covers the small volumes of the pure-Python
reference). Every result must be the same for any number of threads and any slab size.
"""

from __future__ import annotations

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed import detection


def numpy_sites(mask):
    """{(kind, origin)}: kind 0, 1, 2 a C1 square of that normal axis, 3 a C2 cube (padded:
    outside is background)."""
    m = np.pad(np.asarray(mask) != 0, ((0, 1), (0, 1), (0, 1)))
    n0, n1, n2 = mask.shape

    def at(a, b, c):
        return m[a:a + n0, b:b + n1, c:c + n2]

    x = {(a, b, c): at(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)}
    found = set()
    for d in range(3):
        # the square through the origin with normal d: offsets with 0 on axis d
        sq = [o for o in x if o[d] == 0]
        p, q = sq[0], sq[3]  # (0,0) and (1,1) in the square's own coordinates: diagonal
        r, s = sq[1], sq[2]
        crit = (x[p] == x[q]) & (x[r] == x[s]) & (x[p] != x[r])
        found |= {(d, tuple(int(v) for v in o)) for o in np.argwhere(crit)}
    total = sum(v.astype(np.int8) for v in x.values())
    for o in [(0, 0, 0), (0, 0, 1), (0, 1, 0), (0, 1, 1)]:
        opp = tuple(1 - v for v in o)
        pair_in = x[o] & x[opp] & (total == 2)
        pair_out = ~x[o] & ~x[opp] & (total == 6)
        found |= {(3, tuple(int(v) for v in p)) for p in np.argwhere(pair_in | pair_out)}
    return found


def sites_of(mask):
    s = wc.find_critical(mask)
    pts = set()
    for p, d in zip(s.c1.tolist(), s.c1_axis.tolist()):
        origin = tuple(int(round(v - (0.0 if e == d else 0.5))) for e, v in enumerate(p))
        pts.add((d, origin))
    for p in s.c2.tolist():
        pts.add((3, tuple(int(round(v - 0.5)) for v in p)))
    return pts


SHAPES = [(3, 4, 63), (2, 3, 64), (3, 3, 65), (2, 2, 127), (2, 5, 128), (4, 3, 130), (1, 7, 70),
          (70, 2, 3), (5, 66, 2)]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "x".join(map(str, s)))
@pytest.mark.parametrize("density", [0.1, 0.5, 0.9])
def test_binary_against_numpy_definitions(shape, density):
    rng = np.random.default_rng(hash((shape, density)) % 2**32)
    mask = rng.random(shape) < density
    want = numpy_sites(mask)
    n1 = sum(1 for k, _ in want if k < 3)
    assert tuple(wc.count_critical(mask)) == (n1, len(want) - n1)
    assert sites_of(mask) == want
    assert wc.is_well_composed(mask) == (not want)
    # the same set as a label image: the one-pass label scan, distinct = binary
    counts = wc.count_critical_labels(mask.astype(np.int32) * 7)
    assert counts.distinct == (n1, len(want) - n1)


def test_sorted_and_shaped_like_before():
    rng = np.random.default_rng(1)
    mask = rng.random((4, 6, 130)) < 0.5
    s = wc.find_critical(mask)
    for pts in (s.c1, s.c2):
        assert pts.dtype == np.float64 and pts.shape[1] == 3
        assert np.array_equal(pts, pts[np.lexsort(pts.T[::-1])])
    assert s.c1_axis.dtype == np.int64 and len(s.c1_axis) == len(s.c1)


def _everything(x):
    out = [tuple(wc.count_critical(x))]
    s = wc.find_critical(x)
    out += [s.c1.tolist(), s.c1_axis.tolist(), s.c2.tolist(), wc.is_well_composed(x)]
    lab = wc.find_critical_labels(x)
    out += [lab.points.tolist(), lab.kind.tolist(), lab.axis.tolist(), lab.label_index.tolist(),
            lab.values.tolist()]
    counts = wc.count_critical_labels(x)
    out += [dict(counts), counts.distinct, wc.is_well_composed(x.astype(np.int16))]
    return out


@pytest.mark.parametrize("slab", [1, 7, 50, 1 << 21])
def test_results_do_not_depend_on_threads_or_slabs(monkeypatch, slab):
    rng = np.random.default_rng(4)
    vols = [rng.random((9, 10, 70)) < 0.4, rng.integers(0, 5, (9, 8, 7)),
            np.kron(rng.integers(0, 3, (4, 4, 4)), np.ones((3, 3, 3), int))]
    want = [_everything(v) for v in vols]
    monkeypatch.setattr(detection, "_SLAB_VOXELS", slab)
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("WELLCOMPOSED_THREADS", threads)
        for v, w in zip(vols, want):
            assert _everything(v) == w


def test_threads_argument():
    rng = np.random.default_rng(6)
    lab = rng.integers(0, 3, (6, 6, 6))
    want = wc.count_critical_labels(lab)
    for t in (1, 2, 5):
        assert wc.count_critical_labels(lab, threads=t) == want
        assert wc.count_critical(lab, threads=t) == wc.count_critical(lab)
    for bad in (0, -1):
        with pytest.raises(ValueError, match="threads"):
            wc.count_critical(lab, threads=bad)
    with pytest.raises(TypeError, match="threads"):
        wc.count_critical_labels(lab, threads="many")


def test_any_dtype_layout_and_stride_binary():
    rng = np.random.default_rng(7)
    mask = rng.random((5, 6, 67)) < 0.5
    want = sites_of(mask)
    for x in (mask.astype(">i4") * 3, mask.astype(np.uint64) << np.uint64(63),
              np.asfortranarray(mask), np.ascontiguousarray(mask[:, ::-1])[:, ::-1],
              mask.astype(np.float32)):
        assert sites_of(x) == want
    big = np.zeros((4, 4, 200), np.int16)
    big[..., ::2] = 1
    before = big.copy()
    wc.count_critical(big)
    assert np.array_equal(big, before)


def test_is_well_composed_binary_stops_early():
    mask = np.zeros((60, 60, 60), bool)
    mask[0, 0, 0] = mask[1, 1, 0] = True
    assert not wc.is_well_composed(mask)
    mask[1, 1, 0] = False
    assert wc.is_well_composed(mask)


@pytest.mark.parametrize("n2", [1, 7, 63, 64, 65, 130, 192, 200])
@pytest.mark.parametrize("values", [[0], [0, 1], [0, 0, 0, 0, 0, 0, 0, 0, 0, 9], [0, 3, 5, 255]])
def test_pack_slab_matches_packbits(n2, values):
    # the repair's fused first pass: bits as _packed_planes (numpy.packbits) gives them, the
    # ranks, and the slab's first nonzero value and whether another one follows
    from wellcomposed import _detect_nb

    rng = np.random.default_rng(n2 + len(values))
    vol = rng.choice(np.array(values, np.uint8), size=(5, 4, n2))
    n0, n1 = vol.shape[:2]
    nw = (n2 + 63) // 64
    for i0, i1 in [(0, n0), (0, 1), (1, 4), (n0 - 1, n0)]:
        for zero_rank in (-1, 0, 1):
            packed = np.full((i1 - i0 + 1, n1 + 1, nw + 1), 7, np.uint64)
            ranks = np.full(vol.shape, 9, np.uint8)
            find = np.array([1, 0, 0], np.int64)
            _detect_nb.pack_slab(vol, i0, i1, packed, ranks, zero_rank, find)
            np.testing.assert_array_equal(packed, detection._packed_planes(vol, i0, i1))
            expect = np.full(vol.shape, 9, np.uint8)
            if zero_rank >= 0:
                expect[i0:i1] = (vol[i0:i1] != 0) ^ zero_rank
            np.testing.assert_array_equal(ranks, expect)
            nonzero = vol[i0:i1][vol[i0:i1] != 0]  # in C order
            first = nonzero[0] if nonzero.size else 0
            assert find[1] == first and find[2] == int(np.any(nonzero != first))


def test_vector_intrinsics_have_a_pure_python_fallback():
    # under NUMBA_DISABLE_JIT=1 (make coverage) the kernels run as Python and the @intrinsic
    # helpers (_nonzero64, _cttz, ...) are replaced by numpy equivalents: same results
    import json
    import os
    import subprocess
    import sys

    script = (
        "import json, numpy as np, wellcomposed as wc\n"
        "m = np.random.default_rng(0).random((5, 6, 70)) < 0.4\n"
        "lab = np.random.default_rng(1).integers(0, 3, (4, 5, 70)).astype(np.uint8)\n"
        "r = wc.repair(m.astype(np.uint8), seed=1)\n"
        "q = wc.repair_labels(lab, seed=1)\n"
        "print(json.dumps([list(wc.count_critical(m)), wc.count_critical_labels(lab).total,"
        " int(r.image.sum()), r.stats.changed, int(q.image.astype(int).sum()), "
        "q.stats.changed]))\n"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, check=True, timeout=300)
    m = np.random.default_rng(0).random((5, 6, 70)) < 0.4
    lab = np.random.default_rng(1).integers(0, 3, (4, 5, 70)).astype(np.uint8)
    r = wc.repair(m.astype(np.uint8), seed=1)
    q = wc.repair_labels(lab, seed=1)
    expect = [list(wc.count_critical(m)), wc.count_critical_labels(lab).total,
              int(r.image.sum()), r.stats.changed, int(q.image.astype(int).sum()),
              q.stats.changed]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == expect
