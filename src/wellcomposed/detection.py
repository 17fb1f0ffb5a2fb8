"""Find and count critical configurations (paper §4, Definitions 4.2 and 4.3)."""

import itertools
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np

from . import _detect_nb, _labels_nb
from ._labels import _LUT_RANGE, to_ranks
from ._validation import as_volume, native_c_contiguous

__all__ = [
    "CriticalCounts",
    "CriticalLabelSites",
    "CriticalSites",
    "LabelCounts",
    "count_critical",
    "count_critical_labels",
    "find_critical",
    "find_critical_labels",
    "is_well_composed",
]

# voxels per kernel call: bounded batches keep numba calls short (responsive callers) and
# give every thread of a scan several slabs
_SLAB_VOXELS = 1 << 21


class CriticalCounts(NamedTuple):
    """Numbers of critical configurations: ``c1`` squares and ``c2`` cubes."""

    c1: int
    c2: int

    @property
    def total(self):
        return self.c1 + self.c2


class CriticalSites(NamedTuple):
    """Where the critical configurations of a binary image are, in voxel index coordinates.

    Attributes
    ----------
    c1 : ndarray of float64, shape (N, 3)
        Midpoint of the grid edge shared by the four voxels of each C1.
    c1_axis : ndarray of int, shape (N,)
        Normal axis of each C1 square (the axis that shared edge is parallel to).
    c2 : ndarray of float64, shape (M, 3)
        Grid vertex shared by the eight voxels of each C2.
    """

    c1: np.ndarray
    c1_axis: np.ndarray
    c2: np.ndarray


def _binary_volume(mask):
    """3D array whose nonzero voxels are the set (no copy), and whether it is transposed.

    Counting is invariant under reversing the axes, so a Fortran-ordered input is scanned as its
    (C-ordered) transpose. Any integer or bool dtype, byte order or strides: the scan reads it
    slab by slab through ``numpy.packbits``.
    """
    vol, ndim, _ = as_volume(mask)
    transposed = False
    if not vol.flags.c_contiguous and vol.flags.f_contiguous:
        vol = vol.T
        transposed = True
    return vol, ndim, transposed


def _slabs(shape):
    n0, n1, n2 = shape
    step = max(1, _SLAB_VOXELS // max(1, n1 * n2))
    for i0 in range(0, n0, step):
        yield i0, min(n0, i0 + step)


def _packed_planes(vol, i0, i1):
    """Planes [i0, i1) of the nonzero set and the next plane (zeros past the volume), 64 voxels
    per uint64 word along the last axis, with one zero row and one zero word appended."""
    n0, n1, n2 = vol.shape
    nw = (n2 + 63) // 64
    hi = min(n0, i1 + 1)
    bits = np.packbits(vol[i0:hi], axis=-1, bitorder="little")
    padded = np.zeros((i1 - i0 + 1, n1 + 1, (nw + 1) * 8), np.uint8)
    padded[: hi - i0, :n1, : bits.shape[-1]] = bits
    return padded.view("<u8").astype(np.uint64, copy=False)


def _scan_binary(vol, *, sites=False, stop=False, progress=None, threads=None, once=False):
    """Counts (c1, c2) of the nonzero set of a 3D array and, with ``sites``, the per-slab
    (origins, kinds) in scan order; with ``once`` too (the repair's queue), the per-slab origins
    only, each origin with a configuration once. Each slab is bit-packed (with one plane of
    overlap) and scanned 64 voxels per word."""
    n0, n1, n2 = vol.shape
    slabs = list(_slabs(vol.shape)) if vol.size else []
    nw = (n2 + 63) // 64

    # one byte per voxel, C order: packed by _detect_nb.pack_slab (no GIL, no padded copy)
    vol8 = (vol.view(np.uint8) if vol.dtype.itemsize == 1 and vol.flags.c_contiguous
            and vol.dtype.kind in "biu" else None)

    def work(s, i0, i1):
        if vol8 is None:
            packed = _packed_planes(vol, i0, i1)
        else:
            packed = np.empty((i1 - i0 + 1, n1 + 1, nw + 1), np.uint64)
            _detect_nb.pack_slab(vol8, i0, i1, packed, _NO_RANKS, -1, _NO_FIND)
        counts = np.zeros(2, np.int64)
        pos = np.array([0, 0], np.int64)
        parts = []
        cap = max(1024, 8 * 64 * nw, (i1 - i0) * n1 * n2 // 256) if sites else 0
        while pos[0] < i1 - i0:
            origin = np.empty(cap, np.int64)
            kind = _NO_KIND if once else np.empty(cap, np.int8)
            m = _detect_nb.scan_packed_slab(packed, i1 - i0, i0, n2, pos, counts, stop, sites,
                                            origin, kind, once)
            if sites:
                parts.append(origin[:m] if once else (origin[:m], kind[:m]))
            cap *= 2
        return counts, parts

    results = _map_slabs(work, slabs, threads=threads, progress=progress,
                         stop=(lambda r: r[0].sum() > 0) if stop else None)
    counts = sum((r[0] for r in results), np.zeros(2, np.int64))
    parts = [p for r in results for p in r[1]]
    return CriticalCounts(int(counts[0]), int(counts[1])), parts


def _repair_queue_binary(mask, threads=None):
    """The repair's initial queue of a binary image (the nonzero set, or its complement: the
    same configurations): every origin whose J holds a critical configuration, in increasing
    linear index, and the number of configurations."""
    counts, parts = _scan_binary(mask, sites=True, threads=threads, once=True)
    origins = np.concatenate(parts) if parts else np.empty(0, np.int64)
    return origins, counts.total


def _repair_queue_mask(vol8, ranks, zero_rank, threads=None):
    """The binary repair's first pass: the ranks, the initial queue and the fill value in one
    pass over the mask. ``vol8``: the mask, C-contiguous 3D, one byte per voxel (read as
    uint8); each slab is bit-packed by _detect_nb.pack_slab, which also writes the slab's
    ``ranks`` (``(vol8 != 0) ^ zero_rank``) and finds its first nonzero value, then scanned.

    Returns (origins, number of configurations, fill, single): the queue as
    :func:`_repair_queue_binary`'s, and as _repair_nb.foreground_value of the mask, ``fill``
    the value of new foreground voxels (the only nonzero value, else 1, as uint8) and
    ``single`` whether the mask holds no other nonzero value."""
    n0, n1, n2 = vol8.shape
    slabs = list(_slabs(vol8.shape)) if vol8.size else []
    nw = (n2 + 63) // 64

    def work(s, i0, i1):
        packed = np.empty((i1 - i0 + 1, n1 + 1, nw + 1), np.uint64)
        find = np.array([1, 0, 0], np.int64)
        _detect_nb.pack_slab(vol8, i0, i1, packed, ranks, zero_rank, find)
        counts = np.zeros(2, np.int64)
        pos = np.array([0, 0], np.int64)
        parts = []
        cap = max(1024, 8 * 64 * nw, (i1 - i0) * n1 * n2 // 256)
        while pos[0] < i1 - i0:
            origin = np.empty(cap, np.int64)
            m = _detect_nb.scan_packed_slab(packed, i1 - i0, i0, n2, pos, counts, False, True,
                                            origin, _NO_KIND, True)
            parts.append(origin[:m])
            cap *= 2
        return int(counts.sum()), parts, int(find[1]), bool(find[2])

    results = _map_slabs(work, slabs, threads=threads, progress=None)
    parts = [p for r in results for p in r[1]]
    origins = np.concatenate(parts) if parts else np.empty(0, np.int64)
    firsts = {r[2] for r in results if r[2] != 0}
    single = len(firsts) <= 1 and not any(r[3] for r in results)
    fill = firsts.pop() if single and firsts else 1
    return origins, sum(r[0] for r in results), np.uint8(fill), single


def _repair_queue_ranks(ranks, n_ranks, keep, threads=None):
    """The repair's initial scan of a rank image (``_repair_nb.rescan_origins`` on every origin):
    ``origin * keep + rank`` for every rank < keep whose configurations J(origin) has, in
    increasing origin then rank, and the number of configurations."""
    n0, n1, n2 = ranks.shape
    slabs = list(_slabs(ranks.shape)) if ranks.size else []

    def work(s, i0, i1):
        found = np.zeros(1, np.int64)
        out = np.empty(max(1024, 4 * min(keep, 8) * n1 * n2), np.int64)
        n = 0
        i = i0
        while i < i1:
            n, i = _detect_nb.repair_scan_ranks_slab(ranks, n_ranks, keep, i, i1, out, n, found)
            if i < i1:  # out is full: grow it and go on where the scan stopped
                out = np.concatenate([out[:n], np.empty(n + len(out), np.int64)])
        return int(found[0]), out[:n]

    results = _map_slabs(work, slabs, threads=threads, progress=None)
    parts = [r[1] for r in results]
    out = np.concatenate(parts) if parts else np.empty(0, np.int64)
    return out, sum(r[0] for r in results)


_NO_KIND = np.empty(0, np.int8)
_NO_RANKS = np.empty((1, 1, 1), np.uint8)
_NO_FIND = np.zeros(3, np.int64)  # find[0] == 0: not written


def _sorted_sites(origins, kinds, shape, reverse, ndim):
    """Sites (origin, kind 0-3) -> (points (N, ndim) float64, kinds), C1 first then C2, each
    lexicographic by position in the input's axis order (``reverse``: the scan ran on the
    transpose)."""
    n = len(origins)
    x = np.empty((n, 3), np.int64)
    key = np.empty(n, np.int64)
    spans = np.array([2 * s + 1 for s in (shape[::-1] if reverse else shape)], np.int64)
    kinds64 = kinds.astype(np.int64)
    _detect_nb.site_keys(origins, kinds64, shape[1], shape[2], reverse, spans, x, key)
    order = np.empty(n, np.int64)
    # a scan in index order (not transposed) emits each kind's sites in increasing key: merge
    if reverse or not n or not _detect_nb.merge_order(kinds64, key, order):
        order = np.argsort(key)
    points = np.empty((n, ndim), np.float64)
    _detect_nb.gather_points(x, order, 3 - ndim, points)
    kinds = kinds[order].astype(np.int64)
    if reverse:
        kinds = np.where(kinds < 3, 2 - kinds, 3)
    return points, kinds, order


def count_critical(mask, *, threads=None):
    """Count the critical configurations of a binary image.

    Parameters
    ----------
    mask : array_like, 2D or 3D
        Binary image; nonzero voxels are foreground. Outside the grid is background.
    threads : int, optional
        Threads scanning slabs in parallel (default: $WELLCOMPOSED_THREADS, else every CPU
        available). The result does not depend on it.

    Returns
    -------
    CriticalCounts
        Named tuple ``(c1, c2)``.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> wc.count_critical(np.array([[1, 0], [0, 1]]))
    CriticalCounts(c1=1, c2=0)
    >>> cube = np.zeros((2, 2, 2), bool); cube[0, 0, 0] = cube[1, 1, 1] = True
    >>> wc.count_critical(cube)
    CriticalCounts(c1=0, c2=1)
    """
    vol, _, _ = _binary_volume(mask)
    if vol.size == 0:
        return CriticalCounts(0, 0)
    return _scan_binary(vol, threads=threads)[0]


def find_critical(mask, *, threads=None):
    """Locate the critical configurations of a binary image.

    Parameters
    ----------
    mask : array_like, 2D or 3D
        Binary image; nonzero voxels are foreground.
    threads : int, optional
        As in :func:`count_critical`; the result does not depend on it.

    Returns
    -------
    CriticalSites
        ``.c1`` (N, 3) shared-edge midpoints, ``.c1_axis`` (N,) normal axis of each square,
        ``.c2`` (M, 3) shared corners, in index coordinates of the input (for 2D input, 2
        columns). Each array sorted lexicographically by coordinates.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> sites = wc.find_critical(np.array([[0, 1], [1, 0]]))
    >>> sites.c1
    array([[0.5, 0.5]])
    >>> sites.c1_axis
    array([0])
    """
    vol, ndim, transposed = _binary_volume(mask)
    if vol.size:
        _, parts = _scan_binary(vol, sites=True, threads=threads)
    else:
        parts = []
    origins = np.concatenate([p[0] for p in parts]) if parts else np.empty(0, np.int64)
    kinds = np.concatenate([p[1] for p in parts]) if parts else np.empty(0, np.int8)
    points, kinds, _ = _sorted_sites(origins, kinds, vol.shape, transposed, ndim)
    n1 = int(np.count_nonzero(kinds < 3))  # C1 rows come first
    p1, axes, p2 = points[:n1], kinds[:n1], points[n1:]
    return CriticalSites(np.ascontiguousarray(p1), axes, np.ascontiguousarray(p2))


class LabelCounts(dict):
    """Critical configurations of a label image: the per-label table and the distinct total.

    A ``dict`` ``{label: CriticalCounts}`` (each label's own binary image, every value present,
    increasing), plus the numbers of *distinct* configurations, the one count used everywhere
    (docs/algorithm.md): squares and cubes critical for at least one label, each counted once.

    Attributes
    ----------
    distinct : CriticalCounts
        ``(c1, c2)`` of the distinct configurations.
    c1, c2, total : int
        Those of ``distinct``.
    """

    def __init__(self, per_label=(), distinct=None):
        super().__init__(per_label)
        self.distinct = CriticalCounts(0, 0) if distinct is None else CriticalCounts(*distinct)

    @property
    def c1(self):
        return self.distinct.c1

    @property
    def c2(self):
        return self.distinct.c2

    @property
    def total(self):
        return self.distinct.total

    def __reduce__(self):
        return (type(self), (dict(self), tuple(self.distinct)))


class CriticalLabelSites(NamedTuple):
    """The distinct critical configurations of a label image, one row each.

    Attributes
    ----------
    points : ndarray of float64, shape (N, ndim)
        Index coordinates: a C1 at the midpoint of the edge its four voxels share, a C2 at the
        grid vertex its eight voxels share. C1 rows first, then C2, each in lexicographic order
        of position.
    kind : ndarray of uint8, shape (N,)
        1 for a C1 square, 2 for a C2 cube.
    axis : ndarray of int8, shape (N,)
        Normal axis of a C1 square in the 3D volume (a 2D image is the one-slice volume
        ``(1, n1, n2)``, so its squares have axis 0); -1 for a C2.
    label_index : ndarray of int32, shape (N, 4)
        Indices into ``values`` of the labels each configuration is critical for, ascending,
        padded with -1 (a square is critical for at most 2 labels, a cube for at most 4).
    values : ndarray, shape (K,)
        The label values present, ascending, in the input dtype.
    """

    points: np.ndarray
    kind: np.ndarray
    axis: np.ndarray
    label_index: np.ndarray
    values: np.ndarray


def _cancelled(progress, done, total):
    if progress is not None and progress(done, total) is False:
        from .repair import RepairCancelled

        raise RepairCancelled("cancelled by the progress callback")


def _n_threads(threads):
    """Threads for a slab-parallel scan: ``threads``, else $WELLCOMPOSED_THREADS, else the CPUs
    this process may use. Results never depend on it."""
    if threads is None:
        env = os.environ.get("WELLCOMPOSED_THREADS", "")
        if env.strip():
            threads = env
        else:
            try:
                threads = len(os.sched_getaffinity(0))
            except (AttributeError, OSError):  # pragma: no cover - not Linux
                threads = os.cpu_count() or 1
    try:
        n = int(threads)
    except (TypeError, ValueError):
        raise TypeError(
            f"threads must be a positive integer (or None for all CPUs); received {threads!r}."
        ) from None
    if n < 1:
        raise ValueError(
            f"threads must be a positive integer (or None for all CPUs); received {threads!r}."
        )
    return n


_POOL = None  # worker threads shared by every scan (created on first use, grown as needed)
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


def _workers(n):
    """A thread pool of at least ``n`` workers, kept for later calls: a scan then costs no
    thread start-up."""
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < n:
            _POOL = ThreadPoolExecutor(n, thread_name_prefix="wellcomposed-scan")
            _POOL_SIZE = n
        return _POOL


def _forget_pool():
    global _POOL, _POOL_SIZE
    _POOL, _POOL_SIZE = None, 0


if hasattr(os, "register_at_fork"):  # a forked child has none of the parent's threads
    os.register_at_fork(after_in_child=_forget_pool)


def _map_slabs(work, slabs, *, threads, progress, offset=0, total=None, stop=None):
    """``work(s, i0, i1)`` for every slab, on ``threads`` threads (the kernels release the GIL).

    Results come back in slab order, so whatever is built from them does not depend on the
    number of threads. ``progress(offset + done, total)`` is asked in the calling thread as
    slabs finish; ``False`` cancels (pending slabs are skipped) with RepairCancelled. With
    ``stop(result)`` true, later slabs are skipped and the results so far are returned.

    With several threads the calling thread scans too: every thread takes the next slab not
    taken yet, so the caller never sleeps on a slab another thread has not started (on a
    loaded machine a thread woken up can wait for a CPU for milliseconds), and the results
    are reordered by slab at the end.
    """
    total = offset + len(slabs) if total is None else total
    n = min(_n_threads(threads), len(slabs))
    results = []
    if n <= 1:
        for s, (i0, i1) in enumerate(slabs):
            r = work(s, i0, i1)
            results.append(r)
            if stop is not None and stop(r):
                break
            _cancelled(progress, offset + s + 1, total)
        return results
    halt = threading.Event()
    claim = itertools.count()  # next() is atomic under the GIL
    out = [None] * len(slabs)
    finished = [False] * len(slabs)
    errors = []

    def drain(main):
        while not halt.is_set():
            s = next(claim)
            if s >= len(slabs):
                return
            try:
                r = work(s, *slabs[s])
            except BaseException as exc:  # re-raised in the calling thread
                errors.append(exc)
                halt.set()
                return
            out[s] = r
            finished[s] = True
            if stop is not None and stop(r):
                halt.set()
            if main:
                report()

    reported = [0]

    def report():  # progress of the finished prefix, in the calling thread only
        while reported[0] < len(slabs) and finished[reported[0]]:
            s = reported[0]
            if stop is not None and stop(out[s]):
                return
            reported[0] += 1
            _cancelled(progress, offset + s + 1, total)

    pool = _workers(n - 1)
    futures = [pool.submit(drain, False) for _ in range(n - 1)]
    try:
        drain(True)
    except BaseException:
        halt.set()
        raise
    finally:
        # a task still queued (the pool busy with another caller's scan) has no slab left to
        # take: cancel it rather than wait for it; a running one finishes its slab
        for f in futures:
            if not f.cancel():
                f.result()
    if errors:
        raise errors[0]
    for s in range(len(slabs)):
        if not finished[s]:
            break
        results.append(out[s])
        if stop is not None and stop(out[s]):
            break
        if s >= reported[0]:
            reported[0] = s + 1
            _cancelled(progress, offset + s + 1, total)
    return results


def _scan_labels(labels, *, sites=False, stop=False, progress=None, threads=None):
    """One pass over a label image for every label.

    Returns ``(shape, ndim, values, c1, c2, dist, found)``: the label values present
    (ascending, input dtype), each one's C1 / C2 counts, the distinct counts, and when ``sites``
    the per-slab ``(origins, kinds, label indices)``. With ``stop``, the scan ends at the first
    configuration (the counts are then partial). The volume is read as it is (no rank copy)
    when its value range is small, else through ranks.
    """
    vol, ndim, _ = as_volume(labels, name="labels")
    slabs = list(_slabs(vol.shape)) if vol.size else []
    total = len(slabs) + 1
    _cancelled(progress, 0, total)
    if not vol.size:
        return (vol.shape, ndim, np.empty(0, vol.dtype), np.zeros(0, np.int64),
                np.zeros(0, np.int64), np.zeros(2, np.int64), [])
    flat = native_c_contiguous(vol)
    if flat.dtype == np.bool_:
        flat = flat.view(np.uint8)
    lo, hi = _labels_nb.min_max(flat.reshape(-1))
    span = int(hi) - int(lo) + 1
    direct = span <= _LUT_RANGE
    if direct:
        lo_arr = np.full(1, lo, flat.dtype)
        n_slots = span
        scan_vol = flat
    else:  # values too spread for a table indexed by value: read ranks instead
        scan_vol, values = to_ranks(vol)
        n_slots = len(values)
    _cancelled(progress, 1, total)

    owners = {}  # thread id -> that thread's accumulators, for this call only

    def accumulators():
        acc = owners.get(threading.get_ident())
        if acc is None:
            acc = {"seen": np.zeros(n_slots, np.uint8),
                   "c1": np.zeros(n_slots + 1, np.int64), "c2": np.zeros(n_slots + 1, np.int64),
                   "dist": np.zeros(2, np.int64), "scratch": None}
            owners[threading.get_ident()] = acc
        return acc

    n2 = vol.shape[2]

    def work(s, i0, i1):
        acc = accumulators()
        if direct:
            pos = np.array([i0, 0], np.int64)
            parts = []
            cap = max(1024, 8 * n2, (i1 - i0) * vol.shape[1] * n2 // 256) if sites else 0
            while pos[0] < i1:
                origin = np.empty(cap, np.int64)
                kind = np.empty(cap, np.int8)
                labs = np.empty((cap, 4), np.int32)
                m = _detect_nb.scan_values_slab(scan_vol, lo_arr, i0, i1, pos, acc["seen"],
                                                acc["c1"], acc["c2"], acc["dist"], stop, sites,
                                                origin, kind, labs)
                parts.append((origin[:m], kind[:m], labs[:m]))
                cap *= 2
            m = sum(len(p[0]) for p in parts) if sites else int(m)
            if not sites:
                return m, None
            if len(parts) == 1:
                return m, parts[0]
            return m, tuple(np.concatenate([p[q] for p in parts]) for q in range(3))
        # ranks: count, and when the sites do not fit, scan again for them (counts to scratch)
        c1, c2, dist = acc["c1"], acc["c2"], acc["dist"]
        cap = 1024 if sites else 0
        while True:
            origin = np.empty(cap, np.int64)
            kind = np.empty(cap, np.int8)
            labs = np.empty((cap, 4), np.int32)
            m = int(_detect_nb.scan_labels_slab(scan_vol, n_slots, i0, i1, c1, c2, dist, stop,
                                                origin, kind, labs))
            if not sites or m <= cap:
                break
            if acc["scratch"] is None:
                acc["scratch"] = (np.zeros(n_slots + 1, np.int64),
                                  np.zeros(n_slots + 1, np.int64), np.zeros(2, np.int64))
            c1, c2, dist = acc["scratch"]
            cap = m
        return m, ((origin[:m], kind[:m], labs[:m]) if sites else None)

    results = _map_slabs(work, slabs, threads=threads, progress=progress, offset=1,
                         total=total, stop=(lambda r: r[0] > 0) if stop else None)
    c1 = np.zeros(n_slots + 1, np.int64)
    c2 = np.zeros(n_slots + 1, np.int64)
    dist = np.zeros(2, np.int64)
    seen = np.zeros(n_slots, np.uint8)
    for acc in owners.values():
        c1 += acc["c1"]
        c2 += acc["c2"]
        dist += acc["dist"]
        seen |= acc["seen"]
    found = [r[1] for r in results if r is not None and r[1] is not None]
    if direct:
        slots = np.flatnonzero(seen)
        if not stop:
            values = slots.astype(flat.dtype) + lo_arr
            if vol.dtype == np.bool_:
                values = values.astype(np.bool_)
            else:
                values = values.astype(vol.dtype)
        else:
            values = None  # not every slab was read
        c1, c2 = c1[slots], c2[slots]
        if sites:  # slots -> indices into values
            index = np.full(n_slots + 1, -1, np.int32)
            index[slots] = np.arange(len(slots), dtype=np.int32)
            found = [(o, k, index[lab]) for o, k, lab in found]
    else:
        c1, c2 = c1[:n_slots], c2[:n_slots]
    return vol.shape, ndim, values, c1, c2, dist, found


def count_critical_labels(labels, *, progress=None, threads=None):
    """Count the critical configurations of a label image: distinct, and per label.

    Parameters
    ----------
    labels : array_like, 2D or 3D, integer
        Label image. Each value present (0 included) defines the binary image ``labels == v``.
    progress : callable, optional
        ``progress(done, total)`` between slabs of the scan; returning ``False`` cancels it
        (``wellcomposed.RepairCancelled``).
    threads : int, optional
        Threads scanning slabs in parallel (default: $WELLCOMPOSED_THREADS, else every CPU
        available). The result does not depend on it.

    Returns
    -------
    LabelCounts
        ``{label: CriticalCounts}`` for every label value present, in increasing value (each
        label's own binary image), with ``.distinct`` (and ``.c1``, ``.c2``, ``.total``): the
        squares and cubes critical for at least one label, each counted once.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> counts = wc.count_critical_labels(np.array([[1, 2], [2, 1]]))
    >>> counts
    {1: CriticalCounts(c1=1, c2=0), 2: CriticalCounts(c1=1, c2=0)}
    >>> counts.distinct
    CriticalCounts(c1=1, c2=0)
    """
    _, _, values, c1, c2, dist, _ = _scan_labels(labels, progress=progress, threads=threads)
    per_label = {_py(v): CriticalCounts(int(c1[r]), int(c2[r])) for r, v in enumerate(values)}
    return LabelCounts(per_label, (int(dist[0]), int(dist[1])))


def find_critical_labels(labels, *, progress=None, threads=None):
    """Locate the critical configurations of a label image, with the labels of each, in one pass.

    Parameters
    ----------
    labels : array_like, 2D or 3D, integer or bool
        Label image. Each value present (0 included) is a label.
    progress : callable, optional
        ``progress(done, total)`` between slabs of the scan; returning ``False`` cancels it
        (``wellcomposed.RepairCancelled``).
    threads : int, optional
        As in :func:`count_critical_labels`; the result does not depend on it.

    Returns
    -------
    CriticalLabelSites
        One row per distinct configuration (critical for at least one label), so
        ``len(sites.points) == count_critical_labels(labels).total``.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> sites = wc.find_critical_labels(np.array([[1, 2], [2, 1]]))
    >>> sites.points
    array([[0.5, 0.5]])
    >>> sites.kind, sites.axis
    (array([1], dtype=uint8), array([0], dtype=int8))
    >>> sites.values[sites.label_index[0, :2]]
    array([1, 2])
    """
    return _find_labels(labels, progress=progress, threads=threads)[0]


def _find_labels(labels, *, progress=None, threads=None):
    """:func:`find_critical_labels` and, from the same scan, each label's C1 / C2 counts
    (``(sites, c1, c2)``, ``c1[r]`` / ``c2[r]`` those of ``sites.values[r]``, as in
    :func:`count_critical_labels`)."""
    shape, ndim, values, c1, c2, _, found = _scan_labels(labels, sites=True, progress=progress,
                                                          threads=threads)
    if found:
        origin = np.concatenate([f[0] for f in found])
        kind = np.concatenate([f[1] for f in found])
        labs = np.concatenate([f[2] for f in found])
    else:
        origin = np.empty(0, np.int64)
        kind = np.empty(0, np.int8)
        labs = np.empty((0, 4), np.int32)
    points, kind, order = _sorted_sites(origin, kind, shape, False, ndim)
    axis = np.where(kind < 3, kind, -1).astype(np.int8)
    kinds = np.where(kind < 3, 1, 2).astype(np.uint8)
    return CriticalLabelSites(points, kinds, axis, labs[order], values), c1, c2


def is_well_composed(volume, *, threads=None):
    """True if the image has no critical configuration.

    A bool array is a binary image; any other array is a label image and is well-composed when
    every label's binary image is (for a 0/1 image both readings agree). A label image's scan
    stops at the first configuration.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> wc.is_well_composed(np.array([[1, 1], [0, 1]], bool))
    True
    >>> wc.is_well_composed(np.array([[1, 2], [2, 1]]))
    False
    """
    vol, _, _ = as_volume(volume, name="volume")
    if vol.dtype == np.bool_:
        vol, _, _ = _binary_volume(vol)
        return vol.size == 0 or _scan_binary(vol, stop=True, threads=threads)[0].total == 0
    dist = _scan_labels(vol, stop=True, threads=threads)[5]
    return int(dist.sum()) == 0


def _py(value):
    """numpy scalar -> Python scalar, for dict keys that print and compare naturally."""
    return value.item() if hasattr(value, "item") else value

