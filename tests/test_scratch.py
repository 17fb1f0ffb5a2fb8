"""The scratch-array store of binary "greedy" (_scratch): hand-outs, bounds, threads."""

import threading

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed import _scratch


@pytest.fixture(autouse=True)
def _empty_store():
    _scratch.clear()
    yield
    _scratch.clear()


def test_take_gives_back_the_kept_array_once():
    a = _scratch.take(1000, np.uint8, True)
    assert a.shape == (1000,) and a.dtype == np.uint8 and not a.any()
    _scratch.give(a, True)
    b = _scratch.take(1000, np.uint8, True)
    assert b is a
    assert _scratch.take(1000, np.uint8, True) is not a  # taken: never handed out twice


def test_kinds_sizes_and_dirty_arrays_are_kept_apart():
    a = _scratch.take(64, np.uint64, False)
    a.fill(7)
    _scratch.give(a, False)  # not zero: only for a take that does not need zeros
    z = _scratch.take(64, np.uint64, True)
    assert z is not a and not z.any()
    assert _scratch.take(64, np.uint8, False) is not a  # another dtype
    assert _scratch.take(65, np.uint64, False) is not a  # another size
    assert _scratch.take(64, np.uint64, False) is a


def test_views_and_big_arrays_are_not_kept(monkeypatch):
    base = np.zeros(100, np.uint8)
    _scratch.give(base[:50], True)  # a view: someone else may hold the base
    assert _scratch.take(50, np.uint8, True).base is None
    monkeypatch.setattr(_scratch, "MAX_ARRAY_BYTES", 1000)
    big = np.zeros(1001, np.uint8)
    _scratch.give(big, True)
    assert _scratch.take(1001, np.uint8, True) is not big


def test_the_store_is_bounded_oldest_dropped_first(monkeypatch):
    monkeypatch.setattr(_scratch, "MAX_BYTES", 3000)
    arrays = [np.zeros(1000, np.uint8) for _ in range(4)]
    for a in arrays:
        _scratch.give(a, True)
    assert _scratch._BYTES[0] == 3000 and len(_scratch._STORE) == 3
    got = [_scratch.take(1000, np.uint8, True) for _ in range(4)]
    assert {id(a) for a in got[:3]} == {id(a) for a in arrays[1:]}  # the oldest was dropped
    assert all(got[3] is not a for a in arrays)
    assert _scratch._BYTES[0] == 0


def test_threads_never_share_an_array():
    for _ in range(8):
        _scratch.give(np.zeros(4096, np.uint8), True)
    seen, lock = [], threading.Lock()

    def work():
        for _ in range(200):
            a = _scratch.take(4096, np.uint8, True)
            with lock:
                seen.append(id(a))
                assert a[0] == 0
            a[0] = 1  # in use: another thread holding it would see this
            a[0] = 0
            with lock:
                seen.remove(id(a))
            _scratch.give(a, True)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert seen == [] and len(_scratch._STORE) <= 12


def test_greedy_results_hold_no_kept_array_and_concurrent_repairs_agree():
    rng = np.random.default_rng(3)
    masks = [rng.random((20, 21, 22)) < p for p in (0.3, 0.5, 0.6)]
    want = [wc.repair(m, seed=1, method="greedy") for m in masks]
    kept = {id(a) for _, a in _scratch._STORE}
    assert kept  # the store holds greedy's scratch now
    for r in want:
        for a in (r.image, r.changed):
            assert id(a) not in kept and (a.base is None or id(a.base) not in kept)
    got = [None] * 6

    def work(u):
        got[u] = wc.repair(masks[u % 3], seed=1, method="greedy")

    threads = [threading.Thread(target=work, args=(u,)) for u in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for u, r in enumerate(got):
        w = want[u % 3]
        assert np.array_equal(r.image, w.image) and np.array_equal(r.changed, w.changed)
        assert r.stats.pruned == w.stats.pruned and r.stats.polished == w.stats.polished


def test_greedy_gives_back_only_zero_arrays():
    # a "zero" array in the store must be all zero, or the next greedy run starts from stale
    # bits / marks: after greedy on clean, noisy and thin masks every kept zero array is zero
    _scratch.clear()
    rng = np.random.default_rng(7)
    masks = [rng.random((23, 17, 30)) < p for p in (0.1, 0.45, 0.8)]
    ball = np.add.outer(np.add.outer(np.arange(-12, 13) ** 2, np.arange(-10, 11) ** 2),
                        np.arange(-14, 15) ** 2) < 100
    masks.append(ball ^ (rng.random(ball.shape) < 0.05))
    for m in masks:
        for seed in (0, 1):
            wc.repair(m, seed=seed, method="greedy")
            zero = [a for (_, _, z), a in _scratch._STORE if z]
            assert zero  # greedy handed its bits and marks back
            assert not any(a.any() for a in zero)
    _scratch.clear()
