"""Binary "greedy"'s paper phase by slabs (repair._paper_slabs, _repair_nb.run_slab).

The phase takes §5's pops slab by slab (docs/algorithm.md "Slabs and threads"); its result must
be the slow reference's (``reference_descent.ref_paper_slabs``) for every layout, whatever the
threads or the order the slabs of a phase run in, and keep the guarantees of the serial phase:
well-composed, grow-only, it ends, progress and cancellation work. "paper" keeps the serial
phase (pinned by test_agreement / test_repair_fast).
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import wellcomposed as wc
from reference import CASES
from reference_descent import PAPER_PHASES, PAPER_SLAB, ref_paper_slabs, slab_stream
from wellcomposed import _repair_nb

repair_mod = importlib.import_module("wellcomposed.repair")


def _phase(mask, seed, threads=None, reverse=False, **layout):
    """(ranks after _paper_slabs, stats array, log) from the binary mask's initial queue."""
    ranks = np.where(mask, 0, 1).astype(np.uint8)
    stats = repair_mod._new_stats()
    queue = repair_mod._initial_queues(ranks, 2, 1, stats)[0]
    log = repair_mod._paper_slabs(ranks, queue, seed, stats, None, threads=threads,
                                  reverse=reverse, **layout)
    return ranks, stats, log


def _stats_dict(stats):
    return {"cases": {c: int(stats[i]) for i, c in enumerate(CASES)},
            "found": int(stats[_repair_nb.FOUND]), "created": int(stats[_repair_nb.CREATED]),
            "eliminated": int(stats[_repair_nb.ELIMINATED]),
            "pops": int(stats[_repair_nb.POPS]), "removals": int(stats[_repair_nb.REMOVALS])}


def test_constants_and_streams_match_the_reference():
    assert (repair_mod.PAPER_SLAB, repair_mod.PAPER_PHASES) == (PAPER_SLAB, PAPER_PHASES)
    assert repair_mod.PAPER_NOTCH  # ref_repair_method's greedy path breaks ties by notch
    for seed in (0, 1, 12345, 2**63 + 7, 2**64 - 1):
        assert _repair_nb.slab_stream(seed, 0, 0) == seed  # one slab: the serial stream
        for t, r in ((1, 0), (0, 1), (5, 3), (40, 9)):
            assert _repair_nb.slab_stream(seed, t, r) == slab_stream(seed, t, r)
    streams = {_repair_nb.slab_stream(3, t, r) for t in range(20) for r in range(5)}
    assert len(streams) == 100


@pytest.mark.parametrize("notch", [True, False])
@pytest.mark.parametrize("slab, phases", [(1, 2), (2, 2), (3, 3), (1, 3), (12, 2)])
@pytest.mark.parametrize("case", range(6))
def test_slab_phase_is_the_reference(case, slab, phases, notch):
    # every layout (slab=1, phases=2: too close to run together, one thread) and both tie
    # rules against the slow reference, bit for bit, stats included, on 1 and 3 threads
    rng = np.random.default_rng(100 + case)
    shape = (int(rng.integers(3, 11)), int(rng.integers(2, 6)), int(rng.integers(2, 6)))
    mask = rng.random(shape) < (0.15, 0.3, 0.45, 0.6, 0.75, 0.9)[case]
    seed = int(rng.integers(0, 2**63))
    want, want_stats = ref_paper_slabs(np.where(mask, 0, 1), seed, slab=slab, phases=phases,
                                       notch=notch)
    for threads in (1, 3):
        ranks, stats, log = _phase(mask, seed, threads=threads, slab=slab, phases=phases,
                                   notch=notch)
        assert np.array_equal(ranks, want), (case, slab, phases, threads)
        assert _stats_dict(stats) == want_stats, (case, slab, phases, threads)
        assert sorted(log.tolist()) == np.flatnonzero(ranks != np.where(mask, 0, 1)).tolist()


def _noisy(shape, density, seed):
    return np.random.default_rng(seed).random(shape) < density


@pytest.mark.parametrize("inline", [0, 10**9])
def test_small_phases_on_the_calling_thread_do_not_change_the_result(monkeypatch, inline):
    # a phase whose queues hold fewer than _PAPER_INLINE origins runs on the calling thread:
    # none so (0) or every phase so (10**9), on 1 and 2 threads, is the default's result
    mask = _noisy((61, 23, 19), 0.4, seed=3)
    want = _phase(mask, 5, threads=1)
    monkeypatch.setattr(repair_mod, "_PAPER_INLINE", inline)
    for threads in (1, 2):
        got = _phase(mask, 5, threads=threads)
        assert all(np.array_equal(a, b) for a, b in zip(got, want)), (inline, threads)


def test_slab_queues_cut_sorted_and_unsorted_queues_alike():
    # _slab_queues: the scan's increasing queue by searchsorted, any other by a stable sort
    rng = np.random.default_rng(1)
    queue = np.sort(rng.choice(5000, 700, replace=False)).astype(np.int64)
    for q in (queue, rng.permutation(queue), queue[:0], queue[:1]):
        parts = repair_mod._slab_queues(q, 7, 600)
        assert len(parts) == 7
        for t, part in enumerate(parts):
            hi = np.inf if t == 6 else (t + 1) * 600
            assert np.array_equal(part, q[(q >= t * 600) & (q < hi)])


@pytest.mark.parametrize("slab, phases", [(2, 2), (5, 2), (12, 2), (4, 3)])
def test_threads_and_slab_order_do_not_change_the_result(slab, phases):
    mask = _noisy((61, 23, 19), 0.4, seed=slab)
    first, stats, log = _phase(mask, 9, threads=1, slab=slab, phases=phases)
    for threads, reverse in ((2, False), (3, False), (8, False), (1, True), (2, True)):
        ranks, s, lg = _phase(mask, 9, threads=threads, reverse=reverse, slab=slab,
                              phases=phases)
        assert np.array_equal(ranks, first), (threads, reverse)
        assert np.array_equal(s, stats) and np.array_equal(lg, log), (threads, reverse)


def test_notch_ties_fill_notches():
    # the tie rule changes the result, and on noise it grows fewer voxels than random ties
    mask = _noisy((30, 30, 30), 0.4, seed=6)
    grown = {}
    for notch in (True, False):
        grown[notch] = [int((_phase(mask, s, notch=notch)[0] == 0).sum() - mask.sum())
                        for s in range(3)]
    assert sum(grown[True]) < sum(grown[False]), grown


def test_one_slab_is_the_serial_phase():
    # an image of one slab (at most PAPER_SLAB planes) with the paper's tie rule: the pops,
    # the stream and so the result of the serial kernel (_repair_nb.run, "paper"'s phase)
    mask = _noisy((PAPER_SLAB, 30, 27), 0.35, seed=4)
    ranks, stats, log = _phase(mask, 77, notch=False)
    serial = np.where(mask, 0, 1).astype(np.uint8)
    sstats = repair_mod._new_stats()
    queues = repair_mod._initial_queues(serial, 2, 1, sstats)
    buf, starts, caps, heads, tails = repair_mod._pack_queues(queues + [np.empty(0, np.int64)] * 2)
    done = False
    while not done:
        done, buf = _repair_nb.run(serial, 2, 1, np.zeros(2, np.uint8), buf, starts, caps, heads,
                                   tails, np.full(1, -1, np.int64), np.array([77], np.uint64),
                                   sstats, 1 << 30, np.zeros(2, np.uint8), np.zeros(1, np.uint8))
    assert np.array_equal(ranks, serial)
    assert np.array_equal(stats, sstats)
    assert np.array_equal(log, buf[starts[1]:starts[1] + tails[1]])


@pytest.mark.parametrize("threads", ["1", "2", "3", "8"])
def test_greedy_depends_on_the_seed_only(monkeypatch, threads):
    # the whole greedy path on a volume of several slabs: the same output on any thread count
    mask = _noisy((40, 21, 18), 0.35, seed=2)
    monkeypatch.setenv("WELLCOMPOSED_THREADS", "1")
    want = [wc.repair(mask, seed=s, method="greedy") for s in (0, 1)]
    assert not np.array_equal(want[0].image, want[1].image)  # the seed matters
    monkeypatch.setenv("WELLCOMPOSED_THREADS", threads)
    for s, w in zip((0, 1), want):
        got = wc.repair(mask, seed=s, method="greedy")
        assert np.array_equal(got.image, w.image)
        got.stats.seconds = w.stats.seconds
        assert got.stats == w.stats


def _adversarial():
    z, y, x = np.indices((13, 9, 10))
    yield "checkerboard3d", (x + y + z) % 2 == 0
    yield "checkerboard2d", (x + y) % 2 == 0
    yield "planes", z % 2 == 0  # a critical-free stack: nothing to do
    yield "diagonal_c2", (x == y) & (y == z % 9)
    yield "columns", (x % 2 == 0) ^ (y % 2 == 0)
    yield "c2_lattice", (x % 2 == 0) & (y % 2 == 0) & (z % 2 == 0)
    yield "noise", _noisy((13, 9, 10), 0.5, seed=1)
    yield "thin", _noisy((2, 15, 15), 0.5, seed=2)


ADVERSARIAL = list(_adversarial())


@pytest.mark.parametrize("slab, phases", [(1, 2), (2, 2), (1, 3), (12, 2)])
@pytest.mark.parametrize("name, mask", ADVERSARIAL, ids=[a[0] for a in ADVERSARIAL])
def test_slab_phase_ends_well_composed_and_grow_only(name, mask, slab, phases):
    ranks, stats, log = _phase(mask, 3, threads=2, slab=slab, phases=phases)
    image = ranks == 0
    assert wc.count_critical(image) == (0, 0), name
    assert (image >= mask).all(), name
    # §5: each configuration is created once at most: pops <= found + created, and the
    # counts balance
    assert stats[_repair_nb.FOUND] + stats[_repair_nb.CREATED] == stats[_repair_nb.ELIMINATED]
    assert stats[_repair_nb.POPS] <= stats[_repair_nb.FOUND] + stats[_repair_nb.CREATED]
    assert len(log) == len(set(log.tolist())) == int((image != mask).sum())


@pytest.mark.parametrize("name, mask", ADVERSARIAL, ids=[a[0] for a in ADVERSARIAL])
def test_greedy_on_adversarial_images_of_several_slabs(name, mask):
    big = np.concatenate([mask] * 3)  # 39 planes: 4 slabs of 12
    result = wc.repair(big, seed=11, method="greedy")
    assert wc.count_critical(result.image) == (0, 0)
    assert (result.image >= big).all()
    assert np.array_equal(result.changed, result.image != big)


def test_progress_and_cancellation(monkeypatch):
    monkeypatch.setattr(repair_mod, "_BATCH_POPS", 64)  # many small batches
    mask = _noisy((50, 24, 24), 0.35, seed=8)
    calls = []
    result = wc.repair(mask, seed=1, method="greedy",
                       progress=lambda done, total: calls.append((done, total)))
    assert len(calls) > 5
    assert all(d <= t for d, t in calls)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert calls[-1][0] == calls[-1][1] == result.stats.pops
    monkeypatch.setattr(repair_mod, "_BATCH_POPS", 1 << 18)
    # batching does not change the result
    assert np.array_equal(result.image, wc.repair(mask, seed=1, method="greedy").image)
    monkeypatch.setattr(repair_mod, "_BATCH_POPS", 64)
    seen = []
    original = mask.copy()
    with pytest.raises(wc.RepairCancelled):
        wc.repair(mask, seed=1, method="greedy",
                  progress=lambda done, total: (seen.append(done), len(seen) < 3)[1])
    assert len(seen) == 3
    assert np.array_equal(mask, original)


def test_run_slab_choice_helpers_agree_with_the_cube_counts():
    # run_slab's rule of choice looks at fewer cubes (_CUBES_OF_CENTRE, _count_cubes) and
    # answers "creates a configuration" from a 3x3x3 table (_grow_creates, GROWS18): the same
    # answers as the 27 cubes' counts (_count_touching), for random blocks and every choice
    rng = np.random.default_rng(12)
    blocks = rng.integers(0, 2**63, 3000, dtype=np.uint64) ^ rng.integers(0, 2, 3000,
                                                                          dtype=np.uint64)
    centre = _repair_nb._CENTRE_TO_BLOCK
    for m in blocks.tolist() + [0, 2**64 - 1]:
        m = np.uint64(m)
        for cm in rng.integers(1, 256, 6).tolist() + [1, 128, 255]:
            s = centre[cm]
            cubes = _repair_nb._CUBES_OF_CENTRE[cm]
            want = _repair_nb._count_touching(m | s, s)
            assert _repair_nb._grow_creates(m, s) == (want > 0)
            assert _repair_nb._count_cubes(m | s, s, cubes) == want
            assert _repair_nb._count_cubes(m, s, cubes) == _repair_nb._count_touching(m, s)


def test_cube_helpers_agree_with_the_block_bits():
    # _touching_in / _touching_at (run / run_slab, one helper _touching_code) and _cube_code
    # (_code22's shifts) against the cube's pattern read bit by bit from CUBE_BLOCK_BITS, and
    # _pattern (run, run_slab, rescan_origins) against the grid read voxel by voxel
    from wellcomposed import _tables

    rng = np.random.default_rng(9)
    blocks = rng.integers(0, 2**63, 400, dtype=np.uint64) ^ rng.integers(0, 2, 400,
                                                                         dtype=np.uint64)
    for m in blocks.tolist() + [0, 2**64 - 1]:
        sets = [int(x) for x in rng.integers(0, 2**63, 3, dtype=np.uint64)]
        sets += [1 << int(b) for b in rng.integers(0, 64, 3)]
        for o in range(27):
            bits = _tables.CUBE_BLOCK_BITS[o]
            code = sum(((m >> int(bits[t])) & 1) << t for t in range(8))
            assert _repair_nb._cube_code(np.uint64(m), o) == code
            for s in sets:
                want = 0
                if int(_tables.CUBE_BLOCK_MASKS[o]) & s:
                    want = int(_tables.C2[code]) + sum(
                        1 for d in range(3) if (int(_tables.C1_FACES[code]) >> d) & 1
                        and int(_tables.FACE_BLOCK_MASKS[o, d]) & s)
                    assert _repair_nb._touching_at(np.uint64(m), np.uint64(s), o) == want
                assert _repair_nb._touching_in(np.uint64(m), np.uint64(s), o) == want
    ranks = rng.integers(0, 3, (4, 5, 3)).astype(np.int64)
    for i in range(4):
        for j in range(5):
            for k in range(3):
                for r in range(3):
                    want = 0
                    for t in range(8):
                        a, b, c = (int(x) + y for x, y in zip(_tables.CUBE_OFFSETS[t], (i, j, k)))
                        if a < 4 and b < 5 and c < 3 and ranks[a, b, c] == r:
                            want |= 1 << t
                    assert _repair_nb._pattern(ranks, i, j, k, r) == want
