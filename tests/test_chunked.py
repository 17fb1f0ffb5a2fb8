"""Chunked counting and repair on dask / zarr (wellcomposed.chunked, docs/chunked.md)."""

import concurrent.futures
import multiprocessing

import numpy as np
import pytest

import wellcomposed as wc

da = pytest.importorskip("dask.array")
dask = pytest.importorskip("dask")
zarr = pytest.importorskip("zarr")

from wellcomposed import chunked  # noqa: E402

# many small numba calls per test: far too slow under NUMBA_DISABLE_JIT=1 (make coverage)
pytestmark = pytest.mark.slow


def noise(shape, p, seed):
    return np.random.default_rng(seed).random(shape) < p


# ------------------------------------------------------------------------------- counting


@pytest.mark.parametrize("chunks", [(5, 7, 3), (5, 5, 5), (2, 3, 2), (4, 1, 6), (40, 40, 40)])
@pytest.mark.parametrize("p", [0.1, 0.5, 0.8])
def test_count_equals_in_memory(chunks, p):
    a = noise((17, 13, 11), p, seed=int(p * 10))
    x = da.from_array(a, chunks=chunks)
    assert chunked.count_critical(x) == wc.count_critical(a)


def test_count_2d_uint8_and_zarr(tmp_path):
    a = (noise((31, 29), 0.5, 1) * 255).astype(np.uint8)
    assert chunked.count_critical(da.from_array(a, chunks=(4, 7))) == wc.count_critical(a)
    b = noise((12, 10, 9), 0.4, 2).astype(np.uint8)
    z = zarr.open_array(store=str(tmp_path / "b.zarr"), mode="w", shape=b.shape, chunks=(5, 3, 4),
                        dtype="uint8")
    z[:] = b
    assert chunked.count_critical(z) == wc.count_critical(b)


def test_count_labels_total():
    lab = np.random.default_rng(3).integers(0, 3, (11, 12, 13)).astype(np.uint8)
    x = da.from_array(lab, chunks=(4, 5, 3))
    want = sum(c.total for c in wc.count_critical_labels(lab).values())
    assert chunked.count_critical_labels_total(x).total == want


@pytest.mark.parametrize("chunks", [(4, 5, 3), (1, 6, 2), (2, 2, 2), (7, 13, 13), (40, 40, 40)])
@pytest.mark.parametrize("seed", range(4))
def test_count_labels_distinct_and_per_label_equal_in_memory(chunks, seed):
    """The one count (distinct configurations) and the per-label table, whatever the blocks."""
    rng = np.random.default_rng(seed)
    shape = tuple(int(n) for n in rng.integers(5, 14, 3))
    k = int(rng.integers(2, 6))
    lab = (rng.integers(0, k, shape) * 7 - 3).astype(np.int16)
    want = wc.count_critical_labels(lab)
    got = chunked.count_critical_labels(da.from_array(lab, chunks=chunks))
    assert got.distinct == want.distinct and (got.c1, got.c2, got.total) == (
        want.c1, want.c2, want.total)
    assert dict(got) == dict(want) and list(got) == list(want)
    # the same via ``chunks=`` on a numpy input, and the per-label sum stays what it says
    again = chunked.count_critical_labels(lab, chunks=chunks)
    assert again.distinct == want.distinct and dict(again) == dict(want)
    total = chunked.count_critical_labels_total(da.from_array(lab, chunks=chunks))
    assert total.total == sum(c.total for c in want.values())
    if want.total:
        assert want.total < total.total  # shared configurations: the sum counts them twice


def test_count_labels_2d_bool_zarr_and_empty(tmp_path):
    rng = np.random.default_rng(5)
    b = rng.random((13, 11)) < 0.5
    got = chunked.count_critical_labels(da.from_array(b, chunks=(4, 3)))
    assert got.distinct == wc.count_critical_labels(b).distinct == wc.count_critical(b)
    lab = rng.integers(0, 4, (9, 10, 11)).astype(np.uint8)
    z = zarr.open_array(store=str(tmp_path / "l.zarr"), mode="w", shape=lab.shape,
                        chunks=(4, 3, 5), dtype="uint8")
    z[:] = lab
    want = wc.count_critical_labels(lab)
    got = chunked.count_critical_labels(z)
    assert got.distinct == want.distinct and dict(got) == dict(want)
    empty = chunked.count_critical_labels(np.zeros((0, 3, 3), np.uint8))
    assert empty.total == 0 and dict(empty) == {}


# --------------------------------------------------------------------------------- repair


@pytest.mark.parametrize("p", [0.05, 0.3, 0.6, 0.9])
@pytest.mark.parametrize("chunks", [(5, 5, 5), (5, 7, 3), (3, 4, 2)])
def test_repair_well_composed_and_grow_only(p, chunks):
    a = noise((16, 15, 14), p, seed=int(p * 100))
    x = da.from_array(a, chunks=chunks)
    y, info = chunked.repair_chunked(x, seed=7, return_info=True)
    r = y.compute()
    assert r.dtype == a.dtype and r.shape == a.shape
    assert wc.is_well_composed(r)
    assert (r >= a).all()
    assert chunked.count_critical(y).total == 0
    if 0.1 < p < 0.8:  # boundaries cut through many configurations
        assert info.found_seams > 20 and info.windows
    assert info.changed_phase1 + info.changed_seams == int((r != a).sum())


def test_repair_uint8_values_2d_and_store(tmp_path):
    a = (noise((13, 12, 11), 0.4, 5) * 255).astype(np.uint8)
    z = zarr.open_array(store=str(tmp_path / "in.zarr"), mode="w", shape=a.shape, chunks=(4, 4, 4),
                        dtype="uint8")
    z[:] = a
    out = chunked.repair_chunked(z, seed=1, store=str(tmp_path / "out.zarr"))
    assert isinstance(out, zarr.Array) and out.chunks == (4, 4, 4)
    r = out[:]
    assert set(np.unique(r)) <= {0, 255}
    assert wc.is_well_composed(r) and ((r != 0) >= (a != 0)).all()
    # 2D
    b = noise((23, 21), 0.5, 6)
    y = chunked.repair_chunked(da.from_array(b, chunks=(5, 4)), seed=2).compute()
    assert y.shape == b.shape and wc.is_well_composed(y) and (y >= b).all()


def test_same_seed_same_output_different_seed_differs():
    a = noise((15, 15, 15), 0.4, 8)
    x = da.from_array(a, chunks=5)
    r1 = chunked.repair_chunked(x, seed=11).compute()
    r2 = chunked.repair_chunked(x, seed=11, scheduler="sync").compute()
    r3 = chunked.repair_chunked(x, seed=12).compute()
    assert np.array_equal(r1, r2)
    assert not np.array_equal(r1, r3)


def test_one_block_is_the_in_memory_repair():
    a = noise((9, 8, 7), 0.4, 9)
    y, info = chunked.repair_chunked(da.from_array(a, chunks=a.shape), seed=3, return_info=True)
    seed0 = chunked._derive_seed(3, 0, 0, 0, 0)
    assert np.array_equal(y.compute(), wc.repair(a, seed=seed0).image)
    assert info.rounds == 0


def test_greedy_and_bad_method():
    a = noise((12, 12, 12), 0.5, 10)
    r = chunked.repair_chunked(da.from_array(a, chunks=4), seed=1, method="greedy").compute()
    assert wc.is_well_composed(r) and (r >= a).all()
    with pytest.raises(ValueError, match="monotone"):
        chunked.repair_chunked(da.from_array(a, chunks=4), method="minimal")


def test_labels_chunked():
    lab = np.random.default_rng(4).integers(0, 3, (12, 11, 10)).astype(np.uint8)
    x = da.from_array(lab, chunks=(5, 4, 3))
    r = chunked.repair_labels_chunked(x, order=(1, 2, 0), seed=2).compute()
    assert wc.is_well_composed(r)
    rank = {1: 0, 2: 1, 0: 2}
    before = np.vectorize(rank.get)(lab)
    after = np.vectorize(rank.get)(r)
    assert (after <= before).all()  # every change moves a voxel to a more important label
    assert chunked.count_critical_labels_total(r).total == 0


# ------------------------------------------------------------------- schedulers, determinism


def test_identical_on_threaded_processes_and_distributed():
    distributed = pytest.importorskip("distributed")
    a = noise((15, 14, 13), 0.4, 12)
    x = da.from_array(a, chunks=(5, 4, 6))
    ref = chunked.repair_chunked(x, seed=5, scheduler="threads").compute(scheduler="threads")
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=ctx) as pool:
        out = chunked.repair_chunked(x, seed=5, scheduler="processes", pool=pool)
        got = out.compute(scheduler="sync")
    assert np.array_equal(ref, got)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            out = chunked.repair_chunked(x, seed=5)  # the active client is the scheduler
            got = out.compute()
            assert client.scheduler_info()["workers"]
    assert np.array_equal(ref, got)
    assert wc.is_well_composed(ref)


# ------------------------------------------------------------------------------- memory


def test_no_task_produces_a_full_size_array():
    from dask.callbacks import Callback

    sizes = []

    class Sizes(Callback):
        def _posttask(self, key, result, dsk, state, id):
            sizes.append(getattr(result, "nbytes", 0))

    a = noise((40, 40, 40), 0.3, 13).astype(np.uint8)  # 64 000 bytes, 64 blocks of 1000
    x = da.from_array(a, chunks=10)
    with Sizes():
        y, info = chunked.repair_chunked(x, seed=1, return_info=True, scheduler="threads")
        assert chunked.count_critical(y, scheduler="threads").total == 0
    block = 10 ** 3
    assert sizes and max(sizes) <= 2 * block
    # regions read inside tasks: a block, a block + halo (census), a seam window of at most
    # 2 * halo (<= 2 chunks) along each straddled axis
    assert info.max_window_voxels <= 8 * block
    assert info.max_window_voxels < a.size // 10
    assert len(sizes) > 64


def test_default_value_when_blocks_disagree():
    # 3 in the low blocks, 6 in the high ones: new voxels get 1 everywhere (as wc.repair),
    # although each block on its own would have used its own value
    a = (noise((16, 15, 14), 0.4, 14) * 3).astype(np.uint8)
    a[8:] *= 2
    r = chunked.repair_chunked(da.from_array(a, chunks=5), seed=3).compute()
    new = r[(a == 0) & (r != 0)]
    assert new.size and set(np.unique(new)) == {1}
    assert wc.is_well_composed(r != 0) and ((r != 0) >= (a != 0)).all()
    b = (noise((12, 12, 12), 0.4, 15) * 9).astype(np.int16)
    r = chunked.repair_chunked(da.from_array(b, chunks=5), seed=3).compute()
    assert set(np.unique(r)) == {0, 9}


def test_existing_store_with_content_is_overwritten(tmp_path):
    # an all-zero block must be written (erasing what the store held) when the store was not
    # created by the run; in a store the run created it is simply not written
    a = noise((12, 12, 12), 0.4, 16).astype(np.uint8)
    a[:6] = 0  # the low blocks are empty, and stay empty after the repair
    z = zarr.open_array(store=str(tmp_path / "out.zarr"), mode="w", shape=a.shape,
                        chunks=(6, 6, 6), dtype="uint8", fill_value=0)
    z[:] = 7
    out = chunked.repair_chunked(da.from_array(a, chunks=6), seed=1, store=z)
    fresh = chunked.repair_chunked(da.from_array(a, chunks=6), seed=1,
                                   store=str(tmp_path / "fresh.zarr"))
    assert np.array_equal(out[:], fresh[:])
    assert not (out[:] == 7).any() and wc.is_well_composed(out[:])


@pytest.mark.parametrize("dtype", [np.uint8, np.int8, np.int16, np.uint32, np.int64, np.uint64])
def test_nonzero_range(dtype):
    info = np.iinfo(dtype)
    a = np.zeros((5, 6, 7), dtype)
    assert chunked._nonzero_range(a) is None
    a[1, 2, 3] = info.max
    a[4, 5, 6] = info.min if info.min < 0 else 3
    a[0, 0, 1] = 5
    nz = a[a != 0]
    assert chunked._nonzero_range(a) == (nz.min().item(), nz.max().item())
    assert chunked._nonzero_range(a[:, ::2]) == (lambda v: (v.min().item(), v.max().item()))(
        a[:, ::2][a[:, ::2] != 0])


@pytest.mark.parametrize("chunks", [(5, 5, 5), (3, 4, 2)])
def test_incremental_census_is_exact(monkeypatch, chunks):
    # the windows count class-0 deltas on the origins near their changes only, and the driver
    # recounts only the seam classes of the origins below a changed face voxel; counting
    # everything (whole regions, every class of every block) must run the same windows
    a = noise((16, 15, 14), 0.3, 17)  # two rounds with either chunking
    x = da.from_array(a, chunks=chunks)
    fast, info_fast = chunked.repair_chunked(x, seed=4, return_info=True)
    fast = fast.compute()
    nb = chunked._nblocks(a.shape, chunks)
    every = {b: set(range(1, 8)) for b in np.ndindex(*nb)}
    monkeypatch.setattr(chunked, "_seam_blocks", lambda coords, shape, chunks: every)
    monkeypatch.setattr(chunked, "_delta_box", lambda region, clo, chi: region)
    slow, info_slow = chunked.repair_chunked(x, seed=4, return_info=True)
    assert info_fast.changed_seams > 0 and info_fast.windows == info_slow.windows
    assert np.array_equal(fast, slow.compute())


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("kind", ["binary", "labels"])
def test_non_finite_rejected_like_in_memory(bad, kind):
    # issue 12.6: one validation for wc.repair and the chunked repair
    a = np.zeros((6, 6, 6))
    a[1, 1, 1] = bad
    a[3, 3, 3] = 2
    in_memory = wc.repair if kind == "binary" else wc.repair_labels
    with pytest.raises(ValueError) as expected:
        in_memory(a, seed=0)
    assert "non-finite" in str(expected.value)
    run = chunked.repair_chunked if kind == "binary" else chunked.repair_labels_chunked
    with pytest.raises(ValueError) as got:
        np.asarray(run(a, chunks=3, seed=0))
    assert str(got.value) == str(expected.value)


def test_labels_chunked_rejects_string_locks():
    with pytest.raises(TypeError, match="locked must"):
        chunked.repair_labels_chunked(np.zeros((4, 4, 4), np.uint8), chunks=2, locked="3")


# ------------------------------------------------------------------------ keep_topology


def test_keep_topology_one_block_is_the_in_memory_repair():
    from test_keep_topology import _blocky

    a = _blocky(np.random.default_rng(3), (12, 11, 10), 4).astype(np.uint8)
    order = (2, 1, 3, 0)
    y, info = chunked.repair_labels_chunked(da.from_array(a, chunks=a.shape), order=order,
                                            seed=3, keep_topology=True, return_info=True)
    from wellcomposed.repair import _BlockOrder  # how the blocks are repaired: monotone

    mem = wc.repair_labels(a, order=_BlockOrder(order), seed=chunked._derive_seed(3, 0, 0, 0, 0),
                           keep_topology=True)
    np.testing.assert_array_equal(y.compute(), mem.image)
    assert info.keep_topology and info.inner_face_changes == {}  # one block: no inner face
    assert info.topology_breaks == mem.stats.topology_breaks
    assert info.unsafe == mem.stats.unsafe


@pytest.mark.parametrize("case", range(8))
def test_keep_topology_chunked_reports_every_label_it_may_break(case):
    """Blocks and windows are repaired as images of their own: every label whose components
    or cavities changed is in topology_breaks or inner_face_changes (the changes on inner
    faces), with voxels inside the array; the other guarantees of the chunked repair hold."""
    from test_keep_topology import _blocky, split_or_new

    rng = np.random.default_rng(50 + case)
    shape = (14, 13, 12) if case % 2 else (1, 17, 19)
    a = _blocky(rng, shape, int(rng.integers(3, 6))).astype(np.uint8)
    if case % 2 == 0:
        a = a[0]  # 2D
    order = tuple(int(v) for v in rng.permutation(np.unique(a)))
    chunks = (5, 4, 6) if a.ndim == 3 else (6, 7)
    y, info = chunked.repair_labels_chunked(da.from_array(a, chunks=chunks), order=order,
                                            seed=case, keep_topology=True, halo=3,
                                            return_info=True)
    r = y.compute()
    assert wc.is_well_composed(r)
    rank = {v: i for i, v in enumerate(order)}
    assert (np.vectorize(rank.get)(r) <= np.vectorize(rank.get)(a)).all()
    reported = set(info.topology_breaks) | set(info.inner_face_changes)
    for label in order:
        if label not in reported:
            assert split_or_new(a, r, label) is None, (label, info.inner_face_changes)
    for where in list(info.topology_breaks.values()) + list(info.inner_face_changes.values()):
        for v in where:
            assert len(v) == a.ndim and all(0 <= c < n for c, n in zip(v, a.shape))
            assert r[v] != a[v] or where is info.topology_breaks.get(r[v])
    if case == 1:  # the old name still reads it, with a warning (it meant another thing)
        with pytest.warns(DeprecationWarning, match="inner_face_changes"):
            assert info.topology_unchecked is info.inner_face_changes
        assert info.inner_face_changes  # (the case has changes on inner faces)


def test_keep_topology_chunked_binary_and_errors():
    a = noise((12, 12, 12), 0.45, 11)
    y, info = chunked.repair_chunked(da.from_array(a, chunks=6), seed=1, keep_topology=True,
                                     return_info=True)
    r = y.compute()
    assert wc.is_well_composed(r) and (r >= a).all() and info.keep_topology
    assert set(info.topology_breaks) | set(info.inner_face_changes) <= {1}
    with pytest.raises(TypeError, match="keep_topology must be True or False"):
        chunked.repair_labels_chunked(da.from_array(a.astype(np.uint8), chunks=6),
                                      keep_topology="yes")
