"""Repair binary and multi-label images so that they become well-composed (paper §5, §6)."""

import functools
import heapq
import mmap
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from . import _descent_nb, _labels_nb, _repair_nb, _scratch
from ._labels import from_ranks, label_values, to_ranks
from ._tables import CASE_NAMES
from ._validation import as_volume, native_c_contiguous
from .detection import _map_slabs, _n_threads, _workers, count_critical_labels

__all__ = [
    "METHODS",
    "RepairCancelled",
    "RepairImpossible",
    "RepairResult",
    "RepairStats",
    "repair",
    "repair_labels",
]

#: methods accepted by ``method=``
METHODS = ("paper", "greedy", "minimal", "exact")

# pops per kernel call: ~0.1-0.5 s of work, then control returns to Python (progress, cancel)
_BATCH_POPS = 1 << 18
_SLAB_VOXELS = 1 << 23


class RepairCancelled(Exception):
    """Raised when a progress callback asks to stop; the input is untouched."""


class RepairImpossible(ValueError):
    """Raised when locked labels leave a critical configuration no allowed change can repair."""


@dataclass
class RepairStats:
    """What a repair did.

    Attributes
    ----------
    method, seed : the method used and the seed that reproduces the run.
    order : label values, most important first (None for a binary repair).
    cases : dict, how often each case of Table 1 occurred (A1, A2, A3(1), A3(2), B(1), B(2)).
    found : critical configurations of the input (summed over the labels).
    created : configurations created by the repair and then eliminated.
    eliminated : configurations eliminated (``found + created`` when the run finished).
    pops : queue pops.
    removals : pops that used §6's fall-back removal (multi-label only).
    moves : voxel changes of the descent phase ("greedy" and "minimal" only; 0 for "greedy" on
        a binary image or two labels without locks or topology options, which has none).
    pruned : changes undone at the end because they were not needed ("greedy", "minimal").
    polished : voxels saved by "greedy"'s exact re-solve of small windows (binary images; see
        docs/algorithm.md).
    solver : for "exact", the solver's report: status, optimal, objective, bound, gap, seconds.
    topology : with ``topology=True``, :func:`wellcomposed.topology` before and after.
    topology_breaks : with ``keep_topology=True``, ``{label: [voxel, ...]}``: where a change was
        made although no allowed choice kept the label's components and cavities, and the
        fix-up pass did not mend it (each voxel an index tuple; labels checked whole and
        found intact are left out, see :func:`repair_labels`). Empty: every label keeps its
        components and cavities (tunnels may differ).
    topology_unchecked : ``keep_topology`` only: the labels of ``topology_breaks`` that are
        listed without a check (too big to check whole, see :func:`repair_labels`): they *may*
        be split. The others of ``topology_breaks`` were checked and found split, or with a new
        component or cavity.
    unsafe : the number of such changes (pops), 0 without ``keep_topology``.
    demotions : ``keep_topology`` only: removals that gave voxels to a less important label
        because that kept both labels' topology (see :func:`repair_labels`).
    reconnected, dissolved : ``keep_topology`` only (:func:`repair_labels`): pieces of a label
        cut off by an unsafe change that the fix-up pass joined back to the label by one voxel,
        or dissolved into their neighbours (at most 128 voxels each), staying well-composed.
    undone_components, restored_voxels : what the ``min_component`` post-pass gave back.
    changed : voxels changed.
    seconds : wall time.
    """

    method: str
    seed: int
    order: Optional[tuple] = None
    cases: dict = field(default_factory=dict)
    found: int = 0
    created: int = 0
    eliminated: int = 0
    pops: int = 0
    removals: int = 0
    moves: int = 0
    pruned: int = 0
    polished: int = 0
    solver: Optional[dict] = None
    topology: Optional[dict] = None
    topology_breaks: dict = field(default_factory=dict)
    topology_unchecked: tuple = ()
    unsafe: int = 0
    demotions: int = 0
    reconnected: int = 0
    dissolved: int = 0
    undone_components: int = 0
    restored_voxels: int = 0
    changed: int = 0
    seconds: float = 0.0


@dataclass
class RepairResult:
    """Result of :func:`repair` / :func:`repair_labels`.

    Attributes
    ----------
    image : ndarray, same shape and dtype as the input, well-composed.
    changed : ndarray of bool, same shape, True where ``image`` differs from the input.
    stats : RepairStats
    """

    image: np.ndarray
    changed: np.ndarray
    stats: RepairStats


def _check_method(method):
    if method not in METHODS:
        raise ValueError(
            f"method must be one of {', '.join(repr(m) for m in METHODS)}; received {method!r}."
        )


def _resolve_seed(seed):
    if seed is None:
        return secrets.randbits(63)
    if isinstance(seed, np.random.Generator):
        return int(seed.integers(0, 2**63))
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(
            f"seed must be None, a non-negative int or a numpy.random.Generator; received "
            f"{type(seed).__name__}."
        )
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"seed must be in [0, 2**64); received {seed}.")
    return seed


def _topology_pair(before, after):
    """{"before": {label: dict}, "after": {label: dict}} of wc.topology, JSON-friendly."""
    from dataclasses import asdict

    from .topology import topology

    def table(volume):
        return {(1 if k is True else k): asdict(v) for k, v in topology(volume).items()}

    return {"before": table(before), "after": table(after)}


def _new_stats():
    stats = np.zeros(_repair_nb.N_STATS, np.int64)
    stats[_repair_nb.STUCK_ORIGIN] = -1
    return stats


def _run(ranks, n_ranks, keep, seed, progress, frozen=None, method="paper", simple=0,
         topo=None, unsafe=None, lazy=False, monotone=False, initial=None):
    """Repair ``ranks`` in place with ``method``; return the stats array and the changed mask.

    ``lazy``: return ``(stats, None, log)`` instead, ``log`` the linear indices of every voxel
    the run changed ("paper": repeats allowed, a superset of the changed mask; "greedy",
    "minimal": exactly the changed voxels, increasing), for the caller to build the output and
    the mask in one pass over those voxels only.

    ``frozen`` (uint8 per rank) marks locked ranks. "greedy" and "minimal" first run the descent
    phase of _descent_nb, then the paper's algorithm on what is left, then a prune pass;
    ``simple`` (see _descent_nb.descent) keeps the topology in the descent and the prune.
    ``topo`` (uint8 per rank): keep_topology in the paper's phase (_repair_nb._repair_topo) for
    the ranks set; its unsafe steps (``linear index * n_ranks + rank``) are appended to the
    list ``unsafe``. ``initial``: (queues, configurations found) of the initial scan, when the
    caller already made it (see _repair_paper).
    """
    if frozen is None:
        frozen = np.zeros(max(n_ranks, 1), np.uint8)
    if topo is None:
        topo = np.zeros(max(n_ranks, 1), np.uint8)
    stats = _new_stats()
    if ranks.size == 0:
        if lazy:
            return stats, None, np.empty(0, np.int64)
        return stats, np.zeros(ranks.shape, np.bool_)
    if initial is None:
        queues = _initial_queues(ranks, n_ranks, keep, stats)
    else:
        queues = initial[0]
        stats[_repair_nb.FOUND] += initial[1]
    orig = None
    # keep_topology, "paper": the input ranks of the voxels that change (see the end)
    first = (ranks.reshape(-1).copy() if (topo.any() and method == "paper" and not lazy)
             else None)
    origins = descended = mark = None
    # "greedy" on two ranks (no locks, no topology options): no descent; the paper's phase
    # (grow-only already), the prune and the polish's exact windows do better, and faster
    polish = (method == "greedy" and n_ranks == 2
              and not (simple or topo.any() or frozen.any()))
    crit = None
    if polish:
        # the polish pool's input part, read before the paper's phase changes anything: one
        # bit per voxel, and how many are set; then the paper's phase by slabs, on the scan
        # threads (_paper_slabs)
        crit = _scratch.take((ranks.size + 63) // 64, np.uint64, True)
        crit = (crit, _critical_voxels(ranks, queues[0], bits=crit))
        log = _paper_slabs(ranks, queues[0], seed, stats, progress)
        return _polish(ranks, crit, log, stats, lazy)
    if method != "paper":
        orig = ranks.copy()
        queues, origins, descended, mark = _descent_stage(ranks, orig, keep, frozen, queues,
                                                          method, seed, stats, simple)
    # + the log of changed voxels + the log of keep_topology's unsafe steps
    buf, starts, caps, heads, tails = _pack_queues(queues + [np.empty(0, np.int64)] * 2)
    current = np.full(1, -1, np.int64)
    rng = np.array([seed], np.uint64)
    # keep_topology: one flag per voxel, set once it was demoted (all set: ``monotone``, no
    # demotion at all, every change moves a voxel to a more important rank)
    demoted = _demoted_flags(ranks.size if topo.any() else 1, monotone)
    done = False
    while not done:
        done, buf = _repair_nb.run(ranks, n_ranks, keep, frozen, buf, starts, caps, heads,
                                   tails, current, rng, stats, _BATCH_POPS, topo, demoted)
        if progress is not None:
            pops = int(stats[_repair_nb.POPS])
            remaining = int((tails[:keep] - heads[:keep]).sum())
            if progress(pops, pops + remaining) is False:
                raise RepairCancelled("repair cancelled by the progress callback")
    if unsafe is not None:
        seg = starts[keep + 1]
        unsafe.extend(buf[seg + heads[keep + 1]:seg + tails[keep + 1]].tolist())
    if orig is not None:
        # undo every change that is not needed any more (see _descent_nb.prune); the voxels
        # that differ from the input, in increasing linear index, from the two logs (the
        # descent's and the paper phase's) rather than from a pass over the whole volume
        seg = starts[keep]
        moved = _union(descended, buf[seg + heads[keep]:seg + tails[keep]])
        flat, oflat = ranks.reshape(-1), orig.reshape(-1)
        moved = moved[flat[moved] != oflat[moved]]
        stats[_repair_nb.PRUNED] = _descent_nb.prune(ranks, orig, keep, frozen, simple, moved)
        stats = np.append(stats, 0)  # + POLISHED (see _make_stats)
        moved = moved[flat[moved] != oflat[moved]]
        if lazy:
            return stats, None, moved
        return stats, _changed_mask(ranks.shape, moved)
    log = starts[keep]
    if lazy:
        return stats, None, buf[log + heads[keep]:log + tails[keep]]
    changed = _changed_mask(ranks.shape, buf[log + heads[keep]:log + tails[keep]])
    if first is not None:
        # keep_topology's demotions can take a voxel back to its input rank: drop those
        where = np.flatnonzero(changed)
        changed.reshape(-1)[where] = ranks.reshape(-1)[where] != first[where]
    return stats, changed


# binary "greedy"'s paper phase by slabs (_paper_slabs): PAPER_SLAB planes along axis 0, slab t
# in phase t % PAPER_PHASES. The pops of the origins of planes [lo, hi) read planes
# [lo - 1, hi + 1] and write [lo, hi], so slabs of one phase (PAPER_SLAB planes apart) never
# read what another writes.
PAPER_SLAB = 12
PAPER_PHASES = 2
PAPER_NOTCH = True  # the rule's ties: most face neighbours in the set first (_choose_notch)
_PAPER_INLINE = 1024  # a phase's queues hold fewer: its slabs on the calling thread


def _paper_slabs(ranks, queue, seed, stats, progress, *, slab=None, phases=None, notch=None,
                 threads=None, reverse=False):
    """The paper's phase of binary "greedy" (rank 0 grows; one queue, nothing locked) by slabs
    of ``slab`` planes along axis 0 (default PAPER_SLAB): slab t owns the origins of its
    planes and is in phase t % ``phases``. Rounds until no queue holds anything; in a round
    every phase in turn, and in a phase every slab of it whose queue is not empty runs
    _repair_nb.run_slab (the paper's loop on its own FIFO) until its FIFO is empty, with the
    splitmix64 stream _repair_nb.slab_stream(seed, t, round); with ``notch`` (default
    PAPER_NOTCH) the rule's ties go first to the choice with the most face neighbours in the
    foreground (_repair_nb._choose_notch), then at random. The configurations a slab
    creates at an origin of another slab are handed to that slab's queue when the phase ends,
    slab by slab in increasing t, each slab's in the order it pushed them.

    When (phases - 1) * slab >= 2, the slabs of one phase are far enough apart that none reads
    a voxel another writes: they run on ``threads`` threads (_map_slabs; the kernel releases
    the GIL; a phase whose queues hold fewer than _PAPER_INLINE origins on the calling thread,
    a hand-off to another costs more) and the result is that of one thread in that order,
    whatever the threads or the order the slabs of a phase run in (``reverse``: the last
    first, for tests). The layout depends on the shape only; without ``notch``, an image of
    one slab is the serial phase exactly (slab 0, round 0 has the seed's own stream). It
    ends: every push is a configuration created, at most four per origin (§5), and a round
    with a queue not empty pops something.

    ``queue``: the initial queue (origins of rank 0), ``stats`` gains the phase's counts;
    ``progress(pops, pops + remaining)`` is asked after every batch of about _BATCH_POPS pops
    (False cancels: RepairCancelled). Returns the voxels changed (each once, in no order).
    """
    slab = PAPER_SLAB if slab is None else int(slab)
    phases = PAPER_PHASES if phases is None else int(phases)
    notch = PAPER_NOTCH if notch is None else bool(notch)
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    n_slabs = max(1, -(-n0 // slab))
    if (phases - 1) * slab < 2:
        threads = 1
    # per slab: its FIFO q[t][head:tail] (the hand-offs of other slabs appended at its tail
    # between its runs, in the order they come), the origins it hands to others out[t][:n_out]
    # and its log log[t][:n_log] (both kept from run to run), in ht[t] = (head, tail, n_out,
    # n_log); its counters st[t] (summed into ``stats`` after every batch) and stream rng[t]
    # (views of one buffer each: run_slab never writes past an array's end, it moves to a
    # bigger one of its own when one is full)
    parts = _slab_queues(queue, n_slabs, plane * slab)
    ht = np.zeros((n_slabs, 4), np.int64)
    ht[:, 1] = [len(part) for part in parts]
    caps = 2 * ht[:, 1] + 64
    ends = np.cumsum(caps).tolist()
    buf = np.empty(ends[-1], np.int64)
    q = [buf[e - c:e] for e, c in zip(ends, caps.tolist())]
    for qt, part in zip(q, parts):
        qt[:len(part)] = part
    scratch = np.empty((2 * n_slabs, 256), np.int64)
    out = list(scratch[:n_slabs])
    log = list(scratch[n_slabs:])
    st = np.zeros((n_slabs, _repair_nb.N_STATS), np.int64)
    st[:, _repair_nb.STUCK_ORIGIN] = -1
    rng = np.zeros(n_slabs, np.uint64)
    counted = _repair_nb.STUCK_ORIGIN  # the counters the kernel adds to: stats[:counted]
    rnd = 0
    while (ht[:, 1] > ht[:, 0]).any():
        for ph in range(phases):
            sizes = (ht[ph::phases, 1] - ht[ph::phases, 0]).tolist()
            members = [t for t, n in zip(range(ph, n_slabs, phases), sizes) if n]
            if not members:
                continue
            for t in members:
                rng[t] = _repair_nb.slab_stream(seed, t, rnd)
            # the biggest queues first (the order within a phase does not change the result)
            active = (members[::-1] if reverse
                      else sorted(members, key=lambda t: -sizes[(t - ph) // phases]))

            def work(_, t, __):
                lo = t * slab
                done, q[t], out[t], log[t] = _repair_nb.run_slab(
                    ranks, lo, lo + slab, q[t], ht[t], out[t], log[t], rng[t:t + 1], st[t],
                    budget, notch)
                return done

            # a phase of few pops: on the calling thread (a hand-off costs more)
            few = sum(sizes) < _PAPER_INLINE
            while active:
                budget = max(1, _BATCH_POPS // len(active))
                finished = _map_slabs(work, [(t, t) for t in active],
                                      threads=1 if few else threads, progress=None)
                if (st[:, _repair_nb.STUCK_ORIGIN] >= 0).any():  # pragma: no cover - locks
                    raise RuntimeError("the binary paper phase met a configuration it cannot "
                                       "repair")
                stats[:counted] += st[:, :counted].sum(axis=0)
                st[:, :counted] = 0
                active = [t for t, done in zip(active, finished) if not done]
                if progress is not None:
                    pops = int(stats[_repair_nb.POPS])
                    remaining = int((ht[:, 1] - ht[:, 0] + ht[:, 2]).sum())
                    if progress(pops, pops + remaining) is False:
                        raise RepairCancelled("repair cancelled by the progress callback")
            # hand the configurations created outside each slab to their owners, in slab order
            for t in members:
                n_out = int(ht[t, 2])
                if n_out:
                    ht[t, 2] = 0
                    _hand_off(q, ht, t, out[t][:n_out], t * slab * plane)
        rnd += 1
    return np.concatenate([lg[:n] for lg, n in zip(log, ht[:, 3].tolist())])


def _hand_off(q, ht, t, part, first):
    """Append the origins ``part`` that slab t created outside its planes (``first``: the
    first origin of slab t) to the FIFOs of the slabs that own them, in push order: those
    below to slab t - 1, the others to slab t + 1 (clamped to the slabs there are; see
    _paper_slabs for q and ht)."""
    below = part < first
    for u, items in ((t - 1, part[below]), (t + 1, part[~below])):
        if len(items):
            _fifo_append(q, ht, min(max(u, 0), len(q) - 1), items)


def _fifo_append(q, ht, u, items):
    """Append ``items`` at the tail of slab u's FIFO q[u][ht[u, 0]:ht[u, 1]]; when q[u] has no
    room, a new array of 2 * (live + len(items)) holds them from its start."""
    head, tail = int(ht[u, 0]), int(ht[u, 1])
    if tail + len(items) > len(q[u]):
        q[u] = np.concatenate([q[u][head:tail], items,
                               np.empty(tail - head + len(items), np.int64)])
        ht[u, 0], ht[u, 1] = 0, tail - head + len(items)
    else:
        q[u][tail:tail + len(items)] = items
        ht[u, 1] = tail + len(items)


def _slab_queues(queue, n_slabs, size):
    """``queue`` (linear indices) cut by slab (slab t: the indices in [t * size, (t + 1) *
    size), the last one also those above), each part in queue order."""
    queue = np.asarray(queue, np.int64)
    if len(queue) < 2 or (queue[1:] >= queue[:-1]).all():  # the scan's queue: no sort needed
        cuts = np.searchsorted(queue, np.arange(n_slabs + 1, dtype=np.int64) * size)
        cuts[-1] = len(queue)
        return [queue[cuts[t]:cuts[t + 1]] for t in range(n_slabs)]
    owner = np.minimum(queue // size, n_slabs - 1)
    order = np.argsort(owner, kind="stable")
    cuts = np.searchsorted(owner[order], np.arange(n_slabs + 1))
    return [queue[order[cuts[t]:cuts[t + 1]]] for t in range(n_slabs)]


def _union(a, b):
    """np.union1d(a, b) of int64 indices (sorted, distinct) by one sort: numpy's union1d
    hashes first, several times slower on the descent's long logs of noisy images."""
    c = np.concatenate((a, b)).astype(np.int64, copy=False)
    c.sort()
    if len(c) == 0:
        return c
    keep = np.empty(len(c), bool)
    keep[0] = True
    np.not_equal(c[1:], c[:-1], out=keep[1:])
    return c[keep]


_CRIT_CHUNK = 1 << 17  # origins per task of _critical_voxels


def _critical_voxels(ranks, origins, *, threads=None, bits=None):
    """_descent_nb.critical_voxels_raw(ranks, origins) in chunks of the origins on the scan
    threads (nogil): the chunks' outputs concatenated in order are the one call's output.

    With ``bits`` (see _descent_nb.bits_union): those voxels set there instead
    (critical_voxels_bits); returns how many bits it set. Many origins (increasing): by slabs
    of _descent_nb.POLISH_SLAB planes on the threads, first the even slabs, then the odd
    ones; a slab's origins write the words of its planes and the next one only, so slabs of
    one parity write different words."""
    n = len(origins)
    if bits is not None:
        slab = _descent_nb.POLISH_SLAB
        n0, n1, n2 = ranks.shape
        if (n <= _CRIT_CHUNK or n0 <= slab or (slab - 1) * n1 * n2 < 64
                or not (origins[1:] > origins[:-1]).all()):
            return _descent_nb.critical_voxels_bits(ranks, origins, bits)
        groups = _slab_groups(origins, ranks.shape, slab, 2, True)
        return sum(sum(_map_slabs(lambda t, a, b: _descent_nb.critical_voxels_bits(
            ranks, origins[a:b], bits), g, threads=threads, progress=None)) for g in groups)
    if n <= _CRIT_CHUNK:
        return _descent_nb.critical_voxels_raw(ranks, origins)
    chunks = [(a, min(n, a + _CRIT_CHUNK)) for a in range(0, n, _CRIT_CHUNK)]
    parts = _map_slabs(lambda t, a, b: _descent_nb.critical_voxels_raw(ranks, origins[a:b]),
                       chunks, threads=threads, progress=None)
    return np.concatenate(parts)


def _slab_groups(indices, shape, slab, phases, apart):
    """The (lo, hi) ranges of ``indices`` (increasing linear indices) in slabs of ``slab``
    planes along axis 0, grouped by phase (slab t in phase t % ``phases``), empty slabs and
    phases left out. With ``apart`` (no slab of a phase reads what another writes) each
    group's slabs go the most indices first (the big ones started first: the order within a
    phase does not change the result), else in order (they then run on one thread)."""
    n0, n1, n2 = shape
    cuts = np.searchsorted(indices, np.arange(0, n0 + slab, slab, dtype=np.int64) * (n1 * n2))
    bounds = [(int(cuts[t]), int(cuts[t + 1])) for t in range(len(cuts) - 1)]
    groups = [[b for b in bounds[c::phases] if b[1] > b[0]] for c in range(phases)]
    return [sorted(g, key=lambda b: b[0] - b[1]) if apart else g for g in groups if g]


_PRUNE_INLINE = 1 << 15  # fewer candidates: _prune_grown's slabs on the calling thread


def _prune_grown(ranks, candidates, mark, *, slab=None, threads=None, near=None):
    """_descent_nb.prune_grown in parts on the scan threads: the candidates (increasing linear
    indices) in slabs of ``slab`` planes along axis 0 (default _descent_nb.POLISH_SLAB); in
    rounds, first every even slab, then every odd one, each until a pass of its own makes no
    revert (prune_grown_part), until a round makes none. Slabs of one parity are a slab apart,
    so none reads what another writes: the result is that of one thread in that order,
    whatever the threads. One slab: prune_grown's passes. Fewer than _PRUNE_INLINE
    candidates: the slabs in order on the calling thread (one kernel call: a hand-off to a
    thread costs more than their work). ``mark``: two bits per voxel, see
    _descent_nb.prune_marks. Returns the reverts.

    ``near`` (linear indices): the first pass tests only the candidates whose 3x3x3 block
    holds one of them (_descent_nb.prune_marks_near). The same reverts in the same order as a
    full prune, if every other candidate of rank 0 failed its test with its block as it is
    now (the test reads the block only): the second prune of _polish, after a first one over
    the same candidates, ``near`` the voxels the windows changed since."""
    slab = _descent_nb.POLISH_SLAB if slab is None else int(slab)
    if len(candidates) == 0:
        return 0
    n0, n1, n2 = ranks.shape
    if near is None:
        _descent_nb.prune_marks(mark, candidates, 3)
    else:
        _descent_nb.prune_marks(mark, candidates, 2)
        _descent_nb.prune_marks_near(mark, near, ranks.shape)
    try:
        if n0 <= slab:
            return _descent_nb.prune_grown_part(ranks, candidates, 0, len(candidates), mark)
        # parts of one parity touch planes a slab apart; their marks' bytes too (4 voxels
        # a byte) if a plane holds 4 voxels
        apart = slab >= 3 and n1 * n2 >= 4
        groups = _slab_groups(candidates, ranks.shape, slab, 2, apart)
        if not apart or len(candidates) < _PRUNE_INLINE or _n_threads(threads) == 1:
            bounds = np.array([b for g in groups for b in g], np.int64).reshape(-1, 2)
            return _descent_nb.prune_grown_slabs(ranks, candidates, bounds, mark)

        def work(t, lo, hi):
            return _descent_nb.prune_grown_part(ranks, candidates, lo, hi, mark)

        reverts = 0
        while True:
            done = sum(sum(_map_slabs(work, g, threads=threads, progress=None)) for g in groups)
            reverts += done
            if done == 0:
                return reverts
    finally:
        _descent_nb.prune_marks(mark, candidates, 0)


_TASKS_LATEST_FIRST = False  # tests: _run_tasks takes the latest ready task first


def _followers(preds):
    """The inverse of ``preds`` (``preds[i]``: the tasks task i waits for): per task, the tasks
    that wait for it, in increasing order."""
    after = [[] for _ in preds]
    for i, p in enumerate(preds):
        for j in p:
            after[j].append(i)
    return tuple(map(tuple, after))


def _run_tasks(run, preds, threads, after=None):
    """``run(i)`` for every task i < len(preds), each once every task of ``preds[i]`` (indices
    below i) has returned, on ``threads`` threads (the calling one and pool workers; the tasks
    release the GIL), the earliest ready task first. Returns the results in task order. Tasks
    that read what another writes must be ordered by ``preds`` (directly or through others):
    the results are then those of one thread running them in order, whatever the threads.
    One thread: in order (``_TASKS_LATEST_FIRST``: the latest ready task first, another order
    ``preds`` allows). ``after``: the tasks waiting for each (from ``preds`` if not given)."""
    n = len(preds)
    out = [None] * n
    n_threads = min(_n_threads(threads), n)
    if n_threads <= 1 and not _TASKS_LATEST_FIRST:
        for i in range(n):
            out[i] = run(i)
        return out
    sign = -1 if _TASKS_LATEST_FIRST else 1
    waiting = [len(p) for p in preds]
    if after is None:
        after = _followers(preds)
    ready = [sign * i for i in range(n) if waiting[i] == 0]
    heapq.heapify(ready)
    cond = threading.Condition()
    left = [n]
    errors = []

    def drain():
        while True:
            with cond:
                while not ready and left[0] and not errors:
                    cond.wait()
                if errors or not ready:
                    return
                i = sign * heapq.heappop(ready)
            try:
                r = run(i)
            except BaseException as exc:  # re-raised in the calling thread
                with cond:
                    errors.append(exc)
                    cond.notify_all()
                return
            with cond:
                out[i] = r
                left[0] -= 1
                for j in after[i]:
                    waiting[j] -= 1
                    if waiting[j] == 0:
                        heapq.heappush(ready, sign * j)
                cond.notify_all()

    futures = [_workers(n_threads - 1).submit(drain) for _ in range(n_threads - 1)]
    try:
        drain()
    finally:
        with cond:
            if left[0] and not errors:  # (an exception out of the calling thread's drain)
                errors.append(None)
            cond.notify_all()
        for f in futures:  # one not started has nothing left to take; a running one returns
            if not f.cancel():
                f.result()
    if errors and errors[0] is not None:
        raise errors[0]
    return out


@functools.lru_cache(maxsize=64)
def _polish_plan(slabs, reach, phases, passes, apart):
    """The tasks of _polish_windows over the slabs ``slabs`` (those holding pool voxels, the
    most first when ``apart``, else in order): ``(task, preds, after, near)``, ``task[i]`` =
    (p, t) for the windows of pass p over slab t (pass by pass, phase by phase); ``near[i]``:
    the tasks of the pass before over the slabs within ``reach`` of t (their gains decide
    whether slab t has seeds). Not ``apart``: every task after the one before."""
    task, preds, near = [], [], []
    index = {}
    for p in range(passes):
        for phase in range(phases):
            for t in slabs:
                if t % phases != phase:
                    continue
                around = range(t - reach, t + reach + 1)
                before = tuple(index[p - 1, u] for u in around if (p - 1, u) in index)
                near.append(before)
                before += tuple(index[p, u] for u in around if (p, u) in index)
                index[p, t] = len(task)
                preds.append(before)
                task.append((p, t))
    if not apart:
        preds = [(i - 1,) if i else () for i in range(len(task))]
    return tuple(task), tuple(preds), _followers(preds), tuple(near)


def _polish_windows(ranks, pool, window, passes, stats, *, slab=None, phases=None,
                    threads=None):
    """_descent_nb.polish's exact windows over ``pool`` (increasing linear indices): at most
    ``passes`` passes, stopping after one without gain. ``stats``: windows solved, passes,
    voxels saved (+ search nodes with a 4th entry). Returns the voxels saved.

    Each pass takes the seeds in slabs of ``slab`` planes along axis 0 (default
    _descent_nb.POLISH_SLAB): first every slab of phase 0 (slab t is in phase t % ``phases``),
    then phase 1, ..., each slab's seeds in pool order. The slabs of one phase are at least
    (phases - 1) * slab >= 2 * window - 1 planes apart, so none reads a voxel another writes
    (see _descent_nb.polish), and a slab's windows touch only the slabs within ``reach``
    (below) of it. So the work is tasks, one per slab and pass, each waiting only for the
    earlier tasks it touches (_polish_plan, _run_tasks): they run on ``threads`` threads (the
    kernels release the GIL), the phases and passes overlapping where the slabs are far
    enough apart, and the result is that of one thread, in that order, whatever the threads.
    A slab's task in a pass after one where the slabs within ``reach`` gained nothing has no
    seed (only windows with gain leave voxels to revisit): it is skipped, and a pass without
    gain ends the polish as it would one pass after another. The layout depends on the shape
    only; an image thinner than a slab has one. With a thinner spacing (tests of the order)
    the tasks run in order on one thread."""
    slab = _descent_nb.POLISH_SLAB if slab is None else int(slab)
    phases = _descent_nb.POLISH_PHASES if phases is None else int(phases)
    n0, n1, n2 = ranks.shape
    apart = (phases - 1) * slab >= 2 * window - 1
    if not apart:
        threads = 1
    reach = -(-(2 * window - 2) // slab)  # slabs whose seeds are < 2 window - 1 planes apart
    cuts = np.searchsorted(pool, np.arange(0, n0 + slab, slab, dtype=np.int64) * (n1 * n2))
    cuts = cuts.tolist()
    slabs = [t for t in range(len(cuts) - 1) if cuts[t + 1] > cuts[t]]
    if apart:  # a phase's slabs: the most seeds first (their order does not matter)
        slabs.sort(key=lambda t: cuts[t] - cuts[t + 1])
    task, preds, after, near = _polish_plan(tuple(slabs), reach, phases, passes, apart)
    part = np.zeros((len(task), len(stats)), np.int64)
    gains = [0] * len(task)

    def run(i):
        p, t = task[i]
        if p == 0 or any(gains[k] for k in near[i]):  # else no seed: nothing near gained
            gains[i] = _descent_nb.polish(ranks, pool, cuts[t], cuts[t + 1], window, part[i],
                                          slab, phases)

    _descent_nb.polish_flags(ranks, pool, 0, len(pool), 0)
    try:
        _run_tasks(run, preds, threads, after)
    finally:
        _descent_nb.polish_flags(ranks, pool, 0, len(pool), 2)
    saved = 0
    for p in range(passes):
        gain = sum(g for g, (q, _) in zip(gains, task) if q == p)
        saved += gain
        stats[1] += 1
        if gain == 0:
            break
    total = part.sum(axis=0)
    stats[0] += total[0]
    stats[3:] += total[3:]
    stats[2] += saved
    return saved


def _polish(ranks, crit, log, stats, lazy):
    """The end of "greedy" on two ranks (no locks, no topology options), after the paper's
    phase: the prune (_prune_grown: every voxel the phase logged was of rank 1 and
    is of rank 0 now, so no copy of the input is needed), the exact windows (_polish_windows)
    over the pool (the input-rank-1 voxels of the input's critical configurations and the
    voxels the phase changed; those on the grid's border flagged EDGE by polish_flags), then
    the prune again, testing first only the candidates next to a voxel the windows changed
    (the others failed the first prune's test with the block they have). ``crit``: (the first
    set, one bit per voxel, see _descent_nb.bits_union; how many). Returns what _run returns; the stats gain POLISHED
    (see _make_stats). The sorted index sets come from the bits. The bits and the prunes'
    marks are zero again at the end: they go back to _scratch for the next call."""
    bits, n_crit = crit
    # every voxel that may differ from the input at the end (the pool; polish_flags flags those
    # on the grid's border EDGE) and, from the same pass over the bits, the voxels the phase
    # changed, each once, in order: those of ``every`` of rank 0 now (every voxel there was of
    # rank 1 in the input, and the phase only grows rank 0)
    every, moved = _descent_nb.bits_sets(bits, log, n_crit, ranks)
    _scratch.give(bits, True)  # (zero again)
    mark = _scratch.take((ranks.size + 3) // 4, np.uint8, True)  # the prunes' (2 bits a voxel)
    stats[_repair_nb.PRUNED] = _prune_grown(ranks, moved, mark)
    stats = np.append(stats, 0)
    before = ranks.reshape(-1)[every]
    pstats = np.zeros(3, np.int64)
    stats[-1] = _polish_windows(ranks, every, _descent_nb.WINDOW, _descent_nb.POLISH_PASSES,
                                pstats)
    still = _descent_nb.rank0_at(every, ranks)
    stats[_repair_nb.PRUNED] += _prune_grown(ranks, still, mark,
                                             near=_descent_nb.changed_at(every, before, ranks))
    _scratch.give(mark, True)  # (zero again)
    still = _descent_nb.rank0_at(still, ranks)
    if lazy:
        return stats, None, still
    return stats, _changed_mask(ranks.shape, still)


def _descent_stage(ranks, orig, keep, frozen, queues, method, seed, stats, simple):
    """The descent of "greedy"/"minimal" on ``ranks``; returns the queues for the paper phase,
    the origins of the initial scan, the voxels the descent moved (repeats allowed) and a
    zero scratch byte per voxel."""
    origins = np.concatenate(queues)
    # candidates: the voxels of the cubes whose J is critical
    cand = np.empty(8 * len(origins), np.int64)
    none = np.empty(0, np.int64)
    mark = np.zeros(ranks.size, np.uint8)  # scratch of around / critical_voxels
    cand = cand[:_descent_nb.around(origins, ranks.shape, np.arange(2), none, cand, mark)]
    mode = _descent_nb.GREEDY if method == "greedy" else _descent_nb.MINIMAL
    dstats = np.zeros(3, np.int64)
    moved, n_moved = _descent_nb.descent(ranks, orig, keep, mode, frozen, simple, cand,
                                         np.uint64(seed),
                                         np.empty(1024, np.int64), dstats)
    stats[_repair_nb.CREATED] += dstats[_descent_nb.CREATED]
    stats[_repair_nb.ELIMINATED] += dstats[_descent_nb.DESTROYED]
    stats[_repair_nb.MOVES] = dstats[_descent_nb.MOVES]
    # what is left can only sit at an old origin or in a cube through a moved voxel: checking
    # those gives the queues of a full rescan without scanning the whole volume again
    todo = np.empty(8 * n_moved + len(origins), np.int64)
    todo = todo[:_descent_nb.around(moved[:n_moved], ranks.shape, np.arange(-1, 1), origins,
                                    todo, mark)]
    out = np.empty(len(todo) * keep, np.int64)
    return (_split_by_rank(out[:_repair_nb.rescan_origins(ranks, keep, todo, out)], keep),
            origins, moved[:n_moved], mark)


def _pack_queues(queues):
    """The kernel's FIFO segments (buf, starts, caps, heads, tails) holding ``queues``."""
    caps = np.array([max(1024, 2 * len(q)) for q in queues], np.int64)
    starts = np.concatenate([[0], np.cumsum(caps)[:-1]]).astype(np.int64)
    heads = np.zeros(len(queues), np.int64)
    tails = np.array([len(q) for q in queues], np.int64)
    buf = np.empty(int(caps.sum()), np.int64)
    for q, start in zip(queues, starts):
        buf[start:start + len(q)] = q
    return buf, starts, caps, heads, tails


def _demoted_flags(n_voxels, monotone):
    """keep_topology's ``demoted`` flags for _repair_nb.run: one bit per voxel (_flag_at), all
    set when ``monotone`` (no demotion at all), else none."""
    return np.full((n_voxels + 7) >> 3, 255 if monotone else 0, np.uint8)


def _split_by_rank(found, keep):
    """Scan output ``origin * keep + rank`` -> one array of origins per rank, order kept."""
    if keep == 1:
        return [found.copy()]
    rank_of = found % keep
    return [found[rank_of == r] // keep for r in range(keep)]


def _initial_queues(ranks, n_ranks, keep, stats):
    """The paper's initial scan, in bounded slabs (on threads): one array of origins per kept
    rank. The scans live in detection (bit-packed for a binary image); same output as
    _repair_nb.rescan_origins on every origin."""
    from .detection import _repair_queue_binary, _repair_queue_ranks

    if n_ranks == 2:
        found_origins, found = _repair_queue_binary(ranks)
        stats[_repair_nb.FOUND] += found
        return [found_origins]
    out, found = _repair_queue_ranks(ranks, n_ranks, keep)
    stats[_repair_nb.FOUND] += found
    return _split_by_rank(out, keep)


def _py_list(values):
    return [v.item() if hasattr(v, "item") else v for v in values]


def _is_label_value(v):
    if isinstance(v, (bool, np.bool_, int, np.integer)):
        return True
    return isinstance(v, (float, np.floating)) and np.isfinite(v) and float(v).is_integer()


def check_locked(locked):
    """``locked`` as a list of Python label values; one clear error for anything else."""
    if locked is None:
        return []
    if isinstance(locked, (str, bytes)) or not hasattr(locked, "__iter__"):
        raise TypeError(
            f"locked must be a sequence of label values, e.g. locked=[3]; received "
            f"{type(locked).__name__} {locked!r}."
            + (" Give the label as a number, not a string." if isinstance(locked, (str, bytes))
               else "")
        )
    out = []
    items = locked.reshape(-1).tolist() if isinstance(locked, np.ndarray) else list(locked)
    for v in _py_list(items):
        if not _is_label_value(v):
            raise TypeError(
                f"locked must hold label values (integers); received {v!r} "
                f"({type(v).__name__}) in locked={locked!r}. Give labels as numbers, e.g. "
                f"locked=[3].")
        out.append(int(v) if isinstance(v, float) else v)
    return out


def _frozen_ranks(vol, values, locked):
    """uint8 flag per rank for the locked labels; refuse locks that cannot hold."""
    frozen = np.zeros(max(len(values), 1), np.uint8)
    locked = check_locked(locked)
    if not locked:
        return frozen
    index = {v: r for r, v in enumerate(_py_list(values))}
    from .detection import count_critical

    for label in locked:
        if label not in index:
            continue  # absent: nothing to lock
        own = count_critical(vol == label)
        if own.total:
            raise RepairImpossible(
                f"label {label} is locked but has {own.c1} C1 and {own.c2} C2 critical "
                f"configurations of its own, which only changing it can remove; unlock it."
            )
        frozen[index[label]] = 1
    return frozen


def _changed_mask(shape, log):
    changed = np.zeros(shape, np.bool_)
    changed.reshape(-1)[log] = True
    return changed


def _check_direction(direction, method):
    one_sided = method in ("paper", "greedy")
    if direction is None:
        return "grow" if one_sided else "both"
    allowed = ("grow", "shrink") if one_sided else (("both",) if method == "minimal" else
                                                    ("grow", "shrink", "both"))
    if direction not in allowed:
        raise ValueError(
            f"direction for method {method!r} must be one of "
            f"{', '.join(repr(d) for d in allowed)}; received {direction!r}."
            + (" Use method='minimal' or 'exact' to change voxels both ways."
               if direction == "both" and one_sided else "")
        )
    return direction


def _check_preserve_topology(preserve_topology, method):
    if not isinstance(preserve_topology, (bool, np.bool_)):
        raise TypeError(f"preserve_topology must be True or False; received "
                        f"{preserve_topology!r}.")
    if preserve_topology and method not in ("greedy", "minimal"):
        raise ValueError(
            f"preserve_topology applies to method='greedy' or 'minimal' (their voxel-by-voxel "
            f"phase); received method={method!r}. Use method='minimal', preserve_topology=True "
            f"for few changes that keep the topology.")
    return bool(preserve_topology)


def _check_keep_topology(keep_topology, method):
    if not isinstance(keep_topology, (bool, np.bool_)):
        raise TypeError(f"keep_topology must be True or False; received {keep_topology!r}.")
    if keep_topology and method == "exact":
        raise ValueError(
            "keep_topology applies to method='paper', 'greedy' or 'minimal'; the integer "
            "program of method='exact' has no topology constraints. Use method='paper', "
            "keep_topology=True.")
    return bool(keep_topology)


def _topology_breaks(unsafe, n_ranks, shape, ndim, label_of):
    """{label: [voxel index tuple, ...]} from the kernel's ``linear * n_ranks + rank`` log."""
    out = {}
    if not unsafe:
        return out
    codes = np.asarray(unsafe, np.int64)
    lin, rank = np.divmod(codes, n_ranks)
    where = np.stack(np.unravel_index(lin, shape), axis=1)
    if ndim == 2:
        where = where[:, 1:]
    for r, w in zip(rank.tolist(), where.tolist()):
        out.setdefault(label_of(r), []).append(tuple(w))
    return out


#: keep_topology's fix-up pass: the largest piece cut off it reconnects (voxels), and the
#: largest it dissolves into its neighbours instead when no bridge joins it
_FIX_BUDGET = 4096
_DISSOLVE_MAX = 128
#: a reported label is checked against the input as a whole (and dropped from the report when
#: its components and cavities are the input's) when the box around its changes
#: (_repair_nb.change_box) is at most this big; a bigger one stays listed, unchecked
_VERIFY_MAX = 1 << 21


#: keep_topology's fix-up: bridges tried per piece with a repair run after them, and the pops
#: such a run may take
_RERUN_TRIES = 12
_RERUN_POPS = 20000
#: the largest piece (voxels) these bridges are tried for
_RERUN_MAX = _FIX_BUDGET


def _lazy_zeros(n):
    """n uint8 zeros whose pages the system maps on first touch (an anonymous private mapping)
    instead of setting them all up front: the fix-up's volume-sized flags, of which its floods
    touch a few pages (np.zeros of a 197x233x189 volume took about 0.9 ms inside a repair)."""
    if n >= 1 << 20 and hasattr(mmap, "MAP_PRIVATE"):
        try:
            buf = mmap.mmap(-1, n, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        except (OSError, ValueError):
            pass
        else:
            return np.frombuffer(buf, np.uint8)
    return np.zeros(n, np.uint8)


def _copy_soon(a):
    """A copy of the 1-D array ``a`` started on a worker of the scan pool; returns a function
    that gives it (waiting for it, or making it in the calling thread if no worker has taken
    it yet, or with one thread). ``a`` must not be written before that function is called.
    The same copy either way, whatever the threads."""
    out = np.empty_like(a)
    job = None
    if _n_threads(None) > 1:
        from .detection import _workers

        job = _workers(_n_threads(None)).submit(_repair_nb.copy_flat, a, out)
    done = []

    def get():
        if not done:
            if job is None or job.cancel():
                _repair_nb.copy_flat(a, out)
            else:
                job.result()
            done.append(True)
        return out
    return get


def _fix_splits(ranks, n, frozen, topo, unsafe, flat, values, monotone=False):
    """keep_topology's fix-up pass on ``ranks`` in place, after the run: returns (linear
    indices of the voxels it moved, pieces reconnected, pieces dissolved).

    First _repair_nb.fix_splits (one-voxel bridges and dissolutions that stay well-composed);
    then, for each piece still cut off, a bridge voxel that keeps both labels' topology but
    creates critical configurations, followed by a keep_topology run of the paper's loop from
    those configurations: kept when that run makes no unsafe step and the piece is joined,
    undone otherwise (_RERUN_TRIES bridges per piece). ``monotone``: every move gives a voxel
    to a more important rank (the chunked repair needs that to terminate)."""
    codes = np.asarray(unsafe, np.int64)
    vals = (values.view(np.uint8) if values.dtype == np.bool_ else values).astype(flat.dtype)
    moved = np.empty(2 * _FIX_BUDGET * (len(codes) + 1), np.int64)
    visited = _lazy_zeros(ranks.size)
    left = np.empty(len(codes) * 4 + 4, np.int64)
    n_moved, bridged, dissolved, n_left = _repair_nb.fix_splits(
        ranks, n, frozen, topo, codes, flat, vals, _FIX_BUDGET, moved, visited, left, monotone,
        _DISSOLVE_MAX)
    moved = [moved[:n_moved]]
    # a flat copy of ranks, what a failed try is undone from, kept up to date with the tries
    # kept: made on a worker thread while the first pieces are looked at (nothing writes
    # ranks before the first try asks for it)
    snapshot = _copy_soon(ranks.reshape(-1)) if n_left else None
    snap = None
    work = {}
    paths_tried = 0
    keep = 1 if n <= 2 else n
    shape = ranks.shape
    comp = np.empty(_FIX_BUDGET + 2, np.int64)
    cands = np.empty(26 * _FIX_BUDGET, np.int64)
    flat_ranks = ranks.reshape(-1)
    for code in left[:n_left].tolist():
        seed, L = divmod(code, n)
        if flat_ranks[seed] != L:
            continue
        # (the piece's flood, as piece_size(..., _RERUN_MAX, ...) would make it, in comp)
        nc, size = _repair_nb.bridge_candidates(ranks, n, frozen, topo, seed, L, _FIX_BUDGET,
                                                visited, cands, monotone, comp)
        if size > _RERUN_MAX:
            continue  # joined by an earlier bridge, or too big for these tries
        joined = False
        for w in cands[:min(nc, _RERUN_TRIES)].tolist():
            snap = snapshot()
            flat_ranks[w] = L
            ok, log = _rerun_from(ranks, n, keep, frozen, topo, [w], monotone, work)
            where = np.concatenate([[w], log]).astype(np.int64)
            if ok and _repair_nb.piece_size(ranks, L, seed, size, visited, comp) > size:
                snap[where] = flat_ranks[where]
                moved.append(where)
                bridged += 1
                joined = True
                break
            flat_ranks[where] = snap[where]
        if joined:
            continue
        # no one-voxel bridge: a path of voxels through other labels (never rank 0, a locked
        # rank or, ``monotone``, a more important one) to the rest of L, then a local run
        if paths_tried >= _PATH_PIECES:
            continue  # (a noisy image: thousands of pieces, almost none joined this way)
        paths_tried += 1
        where = _path_bridge(ranks, n, keep, frozen, topo, seed, L, comp[:size].copy(), flat,
                             vals[L], monotone, visited, comp, snapshot, work)
        if where is not None:
            snap = snapshot()
            snap[where] = flat_ranks[where]
            moved.append(where)
            bridged += 1
    return np.concatenate(moved), int(bridged), int(dissolved)


#: keep_topology's fix-up, path bridges: the longest path (voxels) tried, and the paths tried
#: per piece with 6-adjacent steps (first), then with 26-adjacent ones
_PATH_MAX = 12
_PATH_TRIES = 6
_PATH_TRIES_26 = 3
#: the half-width of the box around the cut in which they are looked for
_PATH_BOX = _PATH_MAX
#: the pieces per repair for which paths are looked for (the first ones left, in the order of
#: the run's log): on the data sets of results.md at most 5 are, on a noisy 96^3 six-label image
#: over 1500 (of which 1-3 joined, for a third of the repair's time)
_PATH_PIECES = 64


def _path_bridge(ranks, n, keep, frozen, topo, seed, L, piece, flat, value, monotone, visited,
                 comp, snap, work=None):
    """Join the piece of rank L (``piece``: its linear indices; ``seed`` one of them) cut off
    from the rest of its input component by a shortest path of voxels given to L, each step
    keeping its old label's topology (the local tests of the run), followed by a keep_topology
    run of the paper's loop from the cubes around the path (_rerun_from). Kept when that run
    makes no unsafe step and the piece is joined; undone otherwise. Returns the linear indices
    of the voxels changed, or None. ``flat``: the input labels, ``value`` L's value there;
    ``snap``: a flat copy of ``ranks`` (what a failed try is undone from), or a function
    giving it (_copy_soon: asked for before the first write); ``work``: as for
    _rerun_from."""
    shape = ranks.shape
    flat_ranks = ranks.reshape(-1)
    # the box around the seed (next to the cut, see fix_splits) in which paths are looked for
    pos = np.stack(np.unravel_index(piece, shape), axis=1)
    at = np.array(np.unravel_index(seed, shape))
    lo = np.maximum(at - _PATH_BOX, 0)
    hi = np.minimum(at + _PATH_BOX + 1, shape)
    box = tuple(slice(a, b) for a, b in zip(lo.tolist(), hi.tolist()))
    R = ranks[box]
    A = flat.reshape(shape)[box]
    F = np.zeros(R.shape, bool)
    pos = pos[((pos >= lo) & (pos < hi)).all(axis=1)]
    F[tuple((pos - lo).T)] = True
    rest = (R == L) & ~F
    if not rest.any():
        return None  # nothing of L to join in the box (or the piece was joined already)
    # the rest of L that the piece belonged with in the input (within the box): the input
    # components of L in the box that hold a voxel of the piece
    reach = np.empty(R.shape, np.uint8)
    _repair_nb.box_reach((A == value).view(np.uint8), F.view(np.uint8), reach)
    target = rest & reach.view(bool)
    if not target.any():
        return None
    free = (R != L) & (R != 0) & ~np.asarray(frozen, bool)[R]
    if monotone:
        free &= R > L
    vals = np.empty(64, np.int64)
    mark = np.zeros(_repair_nb._WMAX + 1, np.int64)
    stack = np.empty(_repair_nb._WMAX, np.int64)
    dist = np.empty(R.size, np.int32)
    queue = np.empty(R.size, np.int64)
    out = np.empty(_PATH_MAX, np.int64)
    F8, T8 = F.view(np.uint8), target.view(np.uint8)
    inside = np.flatnonzero(F)
    size = len(piece)
    for six in (True, False):
        allowed = free.copy()
        for _ in range(_PATH_TRIES if six else _PATH_TRIES_26):
            d = _repair_nb.box_path(F8, inside, T8, allowed.view(np.uint8), six, _PATH_MAX,
                                    dist, queue, out)
            if d == 0:
                break
            path = np.stack(np.unravel_index(out[:d], R.shape), axis=1)
            # the voxels of the path, from the piece outwards, as grid linear indices
            lin = np.ravel_multi_index(tuple((path + lo).T), shape)
            if callable(snap):
                snap = snap()  # (the snapshot, before the first write)
            old = flat_ranks[lin].copy()
            ban = d // 2  # the next path avoids the middle of this one, or the voxel that fails
            ok = True
            for u, w in enumerate(lin.tolist()):
                if not _repair_nb._fix_move(ranks, w, L, frozen, topo, n, False, vals, mark,
                                            stack, False, monotone):
                    flat_ranks[lin[:u]] = old[:u]
                    ok = False
                    ban = u
                    break
                flat_ranks[w] = L
            if ok:
                done, log = _rerun_from(ranks, n, keep, frozen, topo, lin.tolist(), monotone,
                                        work)
                where = np.concatenate([lin, log]).astype(np.int64)
                if done and _repair_nb.piece_size(ranks, L, seed, size, visited, comp) > size:
                    return where
                flat_ranks[where] = snap[where]  # undo the path and the run
            allowed.reshape(-1)[out[ban]] = False
    return None


def _pack_few(found, keep):
    """_pack_queues(_split_by_rank(found, keep) + two empty segments, the logs) for the few
    configurations of a local run: the same items in the same order, in small segments (16
    at least; the kernel grows a segment when it needs to), without one array per rank."""
    rank = found % keep
    order = np.argsort(rank, kind="stable")
    counts = np.bincount(rank, minlength=keep + 2).astype(np.int64)
    caps = np.maximum(16, 2 * counts)
    starts = np.concatenate([[0], np.cumsum(caps)[:-1]]).astype(np.int64)
    buf = np.empty(int(caps.sum()), np.int64)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    r = rank[order]
    buf[starts[r] + np.arange(len(order)) - first[r]] = found[order] // keep
    return buf, starts, caps, np.zeros(keep + 2, np.int64), counts


def _rerun_from(ranks, n, keep, frozen, topo, voxels, monotone=False, work=None):
    """The paper's loop with keep_topology from the critical configurations of the cubes
    around the ``voxels`` (linear indices): (True when it finished without an unsafe step
    within _RERUN_POPS pops, the linear indices of the voxels it changed). ``work``: a dict
    kept between calls, for the run's one flag per voxel (allocated once, cleared after)."""
    n0, n1, n2 = ranks.shape
    origins = set()
    for w in voxels:
        i, j, k = np.unravel_index(w, ranks.shape)
        origins.update((a * n1 + b) * n2 + c for a in (i - 1, i) for b in (j - 1, j)
                       for c in (k - 1, k) if a >= 0 and b >= 0 and c >= 0)
    origins = sorted(origins)
    w = voxels[0]
    out = np.empty(len(origins) * keep, np.int64)
    found = out[:_repair_nb.rescan_origins(ranks, keep, np.array(origins, np.int64), out)]
    buf, starts, caps, heads, tails = _pack_few(found, keep)
    stats = _new_stats()
    current = np.full(1, -1, np.int64)
    rng = np.array([w], np.uint64)
    if work is None:
        work = {}
    demoted = work.get("demoted")
    if demoted is None:  # every voxel flagged: no demotion (``monotone``), else none yet
        demoted = work["demoted"] = _demoted_flags(ranks.size, monotone)
    done = False
    while not done and stats[_repair_nb.POPS] < _RERUN_POPS:
        done, buf = _repair_nb.run(ranks, n, keep, frozen, buf, starts, caps, heads, tails,
                                   current, rng, stats, _RERUN_POPS - stats[_repair_nb.POPS],
                                   topo, demoted)
    seg = starts[keep]
    log = buf[seg + heads[keep]:seg + tails[keep]].copy()
    if not monotone:
        # (a demoted voxel is a changed one: clearing the bytes of the changed voxels' bits
        # clears every flag set, the flags are zeros again)
        demoted[log >> 3] = 0
    ok = done and not stats[_repair_nb.UNSAFE] and stats[_repair_nb.STUCK_ORIGIN] < 0
    return bool(ok), log


def _verify_breaks(breaks, image, ranks, flat, values, used, where):
    """Drop from ``breaks`` the labels whose components and cavities are, as a whole, the
    input's (an unsafe step need not break its label, and the fix-up may have mended it);
    return (breaks, labels left in it unchecked). Each label is checked whole
    (_repair_nb.label_intact) in the box of _repair_nb.change_box around its changed voxels
    (grown until no face holds it), not by a pass over the volume; a label whose box grows
    past _VERIFY_MAX voxels stays, unchecked. ``image`` the output, ``ranks`` the run's (for
    the shape), ``flat`` the input, flat, ``where`` every voxel that differs from the input
    (repeats and unchanged voxels allowed)."""
    if not breaks:
        return breaks, ()
    rank_of = {v: r for r, v in enumerate(used)}
    vals = (values.view(np.uint8) if values.dtype == np.bool_ else values).astype(flat.dtype)
    out_flat = np.ascontiguousarray(image).reshape(-1)
    if out_flat.dtype == np.bool_:
        out_flat = out_flat.view(np.uint8)
    where = np.asarray(where, np.int64)
    labels = list(breaks)
    # (found, lo, hi) per label (_repair_nb.change_box), one pass over ``where`` for all
    a_keys = np.array([vals[rank_of[label]] for label in labels], flat.dtype)
    los = np.empty((len(labels), 3), np.int64)
    his = np.empty((len(labels), 3), np.int64)
    found = np.empty(len(labels), np.int64)
    _repair_nb.change_boxes(flat, a_keys, out_flat, a_keys.astype(out_flat.dtype), ranks.shape,
                            where, _VERIFY_MAX, los, his, found)
    boxes = [(int(f), lo, hi) for f, lo, hi in zip(found, los, his)]
    # the boxes to check, biggest first, one per task on the scan's threads (the kernel is
    # nogil; each label's answer is its own, whatever the threads and the order they finish)
    todo = sorted((i for i, b in enumerate(boxes) if b[0] == 1),
                  key=lambda i: (-int(np.prod(boxes[i][2] - boxes[i][1])), i))

    def check(s, i0, i1):
        i = todo[s]
        value = vals[rank_of[labels[i]]]
        return _repair_nb.label_intact(flat, value, out_flat, out_flat.dtype.type(value),
                                       ranks.shape, boxes[i][1], boxes[i][2])

    intact = [False] * len(labels)
    for i, ok in zip(todo, _map_slabs(check, [(0, 0)] * len(todo), threads=None,
                                      progress=None)):
        intact[i] = ok
    out = dict(breaks)
    unchecked = []
    for label, (found, _, _), ok in zip(labels, boxes, intact):
        if found == 0 or ok:
            del out[label]
        elif found < 0:
            unchecked.append(label)
    return out, tuple(unchecked)


def _check_time_limit(time_limit, method):
    if time_limit is None:
        return
    if method != "exact":
        raise ValueError(f"time_limit applies to method='exact'; received method={method!r}.")
    if not isinstance(time_limit, (int, float)) or not time_limit > 0:
        raise ValueError(f"time_limit must be a positive number of seconds; received "
                         f"{time_limit!r}.")


def _run_exact_binary(ranks, grow_only, time_limit):
    """method="exact" on a binary rank image (rank 0 = the set that may grow)."""
    from ._exact import exact_binary
    from .detection import count_critical

    growing = ranks == 0
    found = count_critical(growing).total
    solution, info = exact_binary(growing, grow_only=grow_only, time_limit=time_limit)
    changed = solution != growing
    np.logical_not(solution, out=ranks.view(np.bool_))
    stats = _new_stats()
    stats[_repair_nb.FOUND] = stats[_repair_nb.ELIMINATED] = found
    return stats, changed, info


def _check_min_component(value):
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) \
            or value < 1:
        raise ValueError(f"min_component must be a positive number of voxels or None; "
                         f"received {value!r}.")
    return int(value)


def _post_pass(image, original, changed, min_component):
    if min_component is None:
        return (0, 0)
    from ._postpass import undo_small_components

    return undo_small_components(image, original, changed, min_component)


def _make_stats(stats, method, seed, order, changed, t0, post=(0, 0), n_changed=None):
    return RepairStats(
        method=method,
        seed=seed,
        order=order,
        cases={name: int(stats[i]) for i, name in enumerate(CASE_NAMES)},
        found=int(stats[_repair_nb.FOUND]),
        created=int(stats[_repair_nb.CREATED]),
        eliminated=int(stats[_repair_nb.ELIMINATED]),
        pops=int(stats[_repair_nb.POPS]),
        removals=int(stats[_repair_nb.REMOVALS]),
        moves=int(stats[_repair_nb.MOVES]),
        pruned=int(stats[_repair_nb.PRUNED]),
        polished=int(stats[_repair_nb.N_STATS]) if len(stats) > _repair_nb.N_STATS else 0,
        unsafe=int(stats[_repair_nb.UNSAFE]),
        demotions=int(stats[_repair_nb.DEMOTIONS]),
        undone_components=int(post[0]),
        restored_voxels=int(post[1]),
        changed=int(changed.sum()) if n_changed is None else int(n_changed),
        seconds=time.perf_counter() - t0,
    )


def repair(mask, *, seed=None, method="paper", direction=None, min_component=None,
           time_limit=None, topology=False, preserve_topology=False, keep_topology=False,
           progress: Optional[Callable] = None):
    """Make a binary image well-composed by turning background voxels into foreground (§5).

    Parameters
    ----------
    mask : array_like, 2D or 3D
        Binary image, nonzero = foreground; bool, any integer dtype, or integral floats. Never
        modified.
    seed : int, numpy.random.Generator or None, keyword-only
        Seed of the random tie-breaks. The same seed gives the same output on every run and
        platform; None draws a fresh seed (recorded in ``result.stats.seed``).
    method : {"paper", "greedy", "minimal"}, keyword-only
        ``"paper"``: the randomized queue algorithm of §5 (grow-only). ``"greedy"``:
        grow-only and deterministic for a seed; on a binary image §5's algorithm by slabs of
        the volume on the scan threads (ties of its rule to the choice with the most face
        neighbours in the foreground first; the output depends on the seed only, not on the
        threads), then undo what is not needed, then re-solve windows of 15 candidate voxels
        exactly (``stats.polished``); with ``preserve_topology`` or ``keep_topology`` §8's descent
        instead: first flip, best first, the background voxels that remove the most
        configurations while creating none, then ``"paper"`` on the rest, then the undo.
        ``"minimal"``: voxels may flip either way; first take, best first, every flip that
        lowers the number of configurations, then ``"paper"`` on the rest (so the output is
        not a superset of the input).
        ``"exact"``: the true minimum, an integer program solved by HiGHS (volumes up to 48³).
    direction : {"grow", "shrink", "both"}, keyword-only
        ``"grow"`` only adds foreground (the default of "paper" and "greedy"); ``"shrink"`` runs
        the same algorithm on the complement (§5's remark), so foreground is only removed;
        ``"both"`` lets voxels change either way (the default, and only choice, of "minimal";
        the default of "exact", which accepts all three).
    time_limit : float, optional, keyword-only
        Seconds for ``method="exact"``; on expiry the best solution found is returned and
        ``stats.solver`` gives its bound and gap.
    preserve_topology : bool, keyword-only
        ``"greedy"`` and ``"minimal"`` only: every flip of their descent (and of the final undo
        pass) must be a *simple* voxel, one whose flip changes no component, tunnel or cavity
        of the foreground as :func:`wellcomposed.topology` counts it (26-connected foreground,
        6-connected background; with ``direction="shrink"`` too), and stays next to the input:
        a voxel leaves the foreground only beside an input foreground voxel that stays, and
        joins it only beside an input foreground voxel, so thin strands are neither cut nor
        peeled away. Configurations left without such a flip go to the paper's algorithm, as
        without the option. Costs some of "minimal"'s savings (docs/results.md).
    keep_topology : bool, keyword-only
        Split no foreground component, add none and open no cavity (26-connected foreground,
        6-connected background; tunnels may change) wherever a local choice can: at each
        configuration the paper's phase prefers, among the choices §5 allows, one whose every
        voxel step keeps that (a local test, widened to a 7^3 then 17^3 window), then applies
        §5's rule; "greedy" and "minimal" also get ``preserve_topology``. Where no choice
        can, the paper's choice is made and recorded in ``stats.topology_breaks`` (``{1:
        [voxel, ...]}``) and ``stats.unsafe``; both empty: no component split or added, no
        cavity added. See :func:`repair_labels`. Not for "exact".
    topology : bool, keyword-only
        Also compute :func:`wellcomposed.topology` of the input and the output into
        ``stats.topology`` (``{"before": ..., "after": ...}``; seconds per label on big volumes).
    min_component : int, optional, keyword-only
        Post-pass (§7): undo every foreground component made only of changed voxels, smaller than
        this many voxels and touching no input foreground, when undoing it keeps the image
        well-composed (checked exactly; see ``_postpass``).
    progress : callable ``progress(done, total) -> bool | None``, optional, keyword-only
        Called between bounded batches of work with pops done and an estimate of the total.
        Return False (or raise) to cancel: :class:`RepairCancelled` is raised.

    Returns
    -------
    RepairResult
        ``image`` has the input's shape and dtype: the input's foreground values are kept and new
        foreground voxels take the input's single nonzero value if it has exactly one (e.g.
        255), else 1.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> mask = np.array([[1, 0], [0, 1]], np.uint8)
    >>> result = wc.repair(mask, seed=0)
    >>> wc.count_critical(result.image)
    CriticalCounts(c1=0, c2=0)
    >>> int(result.changed.sum()), bool((result.image >= mask).all())
    (1, True)
    """
    t0 = time.perf_counter()
    _check_method(method)
    seed = _resolve_seed(seed)
    direction = _check_direction(direction, method)
    _check_time_limit(time_limit, method)
    preserve_topology = _check_preserve_topology(preserve_topology, method)
    keep_topology = _check_keep_topology(keep_topology, method)
    min_component = _check_min_component(min_component)
    vol, ndim, in_dtype = as_volume(mask)
    if method != "exact":
        return _repair_paper(vol, ndim, in_dtype, mask, seed, direction, keep_topology,
                             topology, min_component, progress, t0, method, preserve_topology)
    # method "exact": ranks, the set that grows is rank 0 (foreground, or background when
    # shrinking); the heuristics took _repair_paper above
    ranks = np.empty(vol.shape, np.bool_)
    (np.not_equal if direction == "shrink" else np.equal)(vol, 0, out=ranks)
    ranks = ranks.view(np.uint8)
    stats, changed, solver = _run_exact_binary(ranks, direction != "both", time_limit)
    if direction == "shrink":
        np.bitwise_xor(ranks, 1, out=ranks)  # back to foreground = rank 0
    flat = native_c_contiguous(vol).reshape(-1)
    if flat.dtype == np.bool_:
        flat = flat.view(np.uint8)
    if flat.dtype.itemsize == 1:
        # the output overwrites the rank buffer: no extra volume allocated
        out = ranks.view(flat.dtype)
    else:
        out = np.empty(vol.shape, flat.dtype)
    if flat.size:
        fill = np.uint8(1) if vol.dtype == np.bool_ else _repair_nb.foreground_fill(flat)
        # fill as a 1-element array of flat's dtype: never typed (or converted) by an earlier call
        fill = np.full(1, fill, flat.dtype)
        _repair_nb.finish_binary(ranks.reshape(-1), flat, fill, out.reshape(-1))
    image = out.view(vol.dtype) if vol.dtype.itemsize == 1 else out
    image = image.astype(in_dtype, copy=False)
    post = _post_pass(image, vol, changed, min_component)
    if ndim == 2:
        image, changed = image[0], changed[0]
    result_stats = _make_stats(stats, method, seed, None, changed, t0, post)
    result_stats.solver = solver
    if topology:
        result_stats.topology = _topology_pair(np.asarray(mask) != 0, image != 0)
    return RepairResult(image, changed, result_stats)


def _repair_paper(vol, ndim, in_dtype, mask, seed, direction, keep_topology, topology,
                  min_component, progress, t0, method="paper", preserve_topology=False):
    """repair() with a heuristic method ("paper", "greedy", "minimal") in few passes: the
    ranks, the fill value (only if the run changed something), the changed mask and its count
    at the voxels the run logged only, and the output: for a one-byte mask of one foreground
    value, the rank buffer turned into it in place; else a copy of the input rewritten at the
    logged voxels."""
    shrink = direction == "shrink"
    flat = native_c_contiguous(vol).reshape(-1)
    if flat.dtype == np.bool_:
        flat = flat.view(np.uint8)
    # ranks: the set that grows is rank 0 (foreground, or background when shrinking); numpy's
    # comparison is the fastest pass that writes them
    ranks = np.empty(vol.shape, np.uint8)
    fill = np.ones(1, flat.dtype)
    single = vol.dtype == np.bool_
    initial = None
    if flat.dtype.itemsize == 1 and flat.size:
        # one pass over the mask: the ranks, the initial queue and the fill value
        from .detection import _repair_queue_mask

        origins, found, fill8, single = _repair_queue_mask(flat.view(np.uint8).reshape(
            vol.shape), ranks, 0 if shrink else 1)
        fill.view(np.uint8)[0] = fill8
        initial = ([origins], found)
    else:
        (np.not_equal if shrink else np.equal)(flat, 0, out=ranks.reshape(-1).view(np.bool_))
    fg = 1 if shrink else 0
    topo = np.zeros(2, np.uint8)
    topo[fg] = keep_topology
    unsafe = []
    stats, _, log = _run(ranks, 2, 1, seed, progress, method=method,
                         simple=fg + 1 if (keep_topology or preserve_topology) else 0,
                         topo=topo, unsafe=unsafe, lazy=True, initial=initial)
    if len(log) and not single and initial is None:
        fill[0], single = _repair_nb.foreground_value(flat)
    changed = np.zeros(vol.shape, np.bool_)
    ranks_flat = ranks.reshape(-1)
    if len(log) and single and flat.dtype.itemsize == 1:
        # every input foreground voxel holds ``fill``: the output is ``fill`` on the foreground
        # ranks, made in place in the rank buffer (no new volume, no copy of the input)
        out = ranks_flat
        # (write=False: the output argument is not written; it only has to be writable)
        n_changed = _repair_nb.finish_binary_at(ranks_flat, flat, fill, shrink, log,
                                                out.view(flat.dtype), changed.reshape(-1), False)
        if not shrink:  # the foreground is rank 0
            np.equal(out, 0, out=out.view(np.bool_))
        if fill.view(np.uint8)[0] != 1:
            np.multiply(out, fill.view(np.uint8)[0], out=out)
        out = out.view(flat.dtype)
    else:
        out = flat.copy()
        n_changed = _repair_nb.finish_binary_at(ranks_flat, flat, fill, shrink, log, out,
                                                changed.reshape(-1), True)
    del ranks, ranks_flat
    image = out.reshape(vol.shape)
    if vol.dtype == np.bool_:
        image = image.view(np.bool_)
    image = image.astype(in_dtype, copy=False)
    post = _post_pass(image, vol, changed, min_component)
    if post != (0, 0):
        n_changed = None
    if ndim == 2:
        image, changed = image[0], changed[0]
    result_stats = _make_stats(stats, method, seed, None, changed, t0, post, n_changed)
    result_stats.topology_breaks = _topology_breaks(unsafe, 2, vol.shape, ndim, lambda r: 1)
    if topology:
        result_stats.topology = _topology_pair(np.asarray(mask) != 0, image != 0)
    return RepairResult(image, changed, result_stats)


def repair_labels(labels, *, order=None, seed=None, method="paper", locked=(),
                  min_component=None, time_limit=None, topology=False,
                  preserve_topology=False, keep_topology=False,
                  progress: Optional[Callable] = None):
    """Make every label of a label image well-composed (§6).

    Parameters
    ----------
    labels : array_like, 2D or 3D
        Label image of any integer dtype (negative, sparse or huge values are fine), bool, or
        integral floats. Never modified.
    order : sequence of label values, optional, keyword-only
        Importance, most important first: the first label only grows, the last only shrinks.
        May be partial: the listed labels come first, in that order, then the others in the
        default order (non-zero labels ascending, then 0). Listing a label the image does not
        hold is a ValueError naming it. Default: non-zero labels ascending, then 0.
    locked : sequence of label values, optional, keyword-only
        Labels that must not change at all: their voxels keep their label and no other voxel
        takes it. Raises :class:`RepairImpossible` (a ``ValueError``) if a locked label has
        critical configurations of its own, or if a configuration of another label cannot be
        repaired without touching a locked one.
    min_component : int, optional, keyword-only
        Post-pass (§7): undo every component of a label made only of voxels changed to that
        label, smaller than this and touching none of the label's input voxels, when that keeps
        the image well-composed.
    preserve_topology : bool, keyword-only
        As in :func:`repair`, for every label: a descent move from label ``a`` to ``b`` must
        keep the topology of both (each label 26-connected, its complement 6-connected).
    keep_topology : bool, keyword-only
        Split no label's 26-connected components, add no component and open no new cavity in
        any label (0 included; tunnels may change) wherever a local choice can. At each
        configuration the paper's phase weighs every change that fixes it: §6's growth
        choices B'(q); removals of the label's voxels to a more important label of the
        configuration (§6's fall-back; for each voxel the least important such label whose
        step keeps both labels); and, only when they keep every label, growth into a more
        important label or a removal to a less important one (a *demotion*: never of the most
        important label, never into the least important, each voxel at most once, so the run
        still ends). It takes first a change whose every voxel step keeps both labels involved
        (a local test on the 26-neighbourhood, widened to a 7^3 and then a 17^3 window when the
        neighbours connect only farther away), then §5's rule (nothing new, then the smallest,
        growth before removal before demotion, then at random). The order's guarantees hold
        (the first label only grows, the last only shrinks, locks). "greedy" and "minimal"
        also get ``preserve_topology`` for their descent and undo pass. Where no change keeps
        the topology, the paper's choice is made (``stats.unsafe`` counts those pops); a
        fix-up pass then joins back (one voxel, possibly followed by a local keep_topology
        run) each piece of at most 4096 voxels cut off there, or dissolves one of at most 128
        into its neighbours, staying well-composed (``stats.reconnected``,
        ``stats.dissolved``).
        ``stats.topology_breaks`` maps each label still possibly split (or with a new component
        or cavity) to the voxel positions of its unsafe steps; a label is listed only if a check
        of every component its changes touch (in a box of at most 2**21 voxels around them,
        else it stays listed, unchecked, and is also named in ``stats.topology_unchecked``)
        finds it broken.
        Empty: no label was split, gained a component or a cavity. Not for "exact".
    seed, method, time_limit, topology, progress
        As in :func:`repair` (``topology`` reports every non-zero label). ``"exact"`` minimizes
        the number of voxels whose label changes (a one-hot integer program; the order plays no
        part and locks are not supported).

    Returns
    -------
    RepairResult
        ``image`` has the input's shape and dtype; ``stats.order`` is the order used.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> labels = np.array([[1, 2], [2, 1]], np.int16)
    >>> result = wc.repair_labels(labels, order=[2, 1], seed=0)
    >>> result.image
    array([[1, 2],
           [2, 2]], dtype=int16)
    >>> wc.is_well_composed(result.image)
    True
    """
    t0 = time.perf_counter()
    _check_method(method)
    _check_time_limit(time_limit, method)
    preserve_topology = _check_preserve_topology(preserve_topology, method)
    keep_topology = _check_keep_topology(keep_topology, method)
    min_component = _check_min_component(min_component)
    locked = check_locked(locked)
    seed = _resolve_seed(seed)
    vol, ndim, in_dtype = as_volume(labels, name="labels")
    present = label_values(vol)
    if order is None:
        order = [v.item() for v in present[0]]
        order = [v for v in order if v != 0] + [v for v in order if v == 0]
    # labels of ``order`` absent from the image: an error, except for a _BlockOrder
    ranks, values = to_ranks(vol, order, absent="drop" if isinstance(order, _BlockOrder)
                             else "error", present=present)
    flat = present[1]
    del present
    n = len(values)
    if method == "exact" and locked:
        raise ValueError("method='exact' does not support locked labels; use 'paper', "
                         "'greedy' or 'minimal'.")
    frozen = _frozen_ranks(vol, values, locked)
    solver = None
    if method == "exact":
        from ._exact import exact_labels

        stats = _new_stats()
        stats[_repair_nb.FOUND] = stats[_repair_nb.ELIMINATED] = sum(
            c.total for c in count_critical_labels(vol).values())
        solution, solver = exact_labels(vol, time_limit=time_limit)
        ranks, _ = to_ranks(solution.reshape(vol.shape), list(values))
        changed = np.not_equal(solution.reshape(vol.shape), vol)
    else:
        # two labels: rank 0's topology is rank 1's too (keep == 1 counts rank 0 only)
        topo = np.full(max(n, 1), 1 if keep_topology else 0, np.uint8)
        unsafe = []
        # "paper": the output is a copy of the input rewritten at the logged voxels only
        lazy = method == "paper" and vol.dtype.isnative
        # the chunked repair's blocks (_BlockOrder) need monotone changes: no demotion
        monotone = isinstance(order, _BlockOrder)
        stats, changed, *log = _run(ranks, n, 1 if n <= 2 else n, seed, progress, frozen,
                                    method, 1 if (preserve_topology or keep_topology) else 0,
                                    topo, unsafe, lazy=lazy, monotone=monotone)
    if stats[_repair_nb.STUCK_ORIGIN] >= 0:
        where = np.unravel_index(int(stats[_repair_nb.STUCK_ORIGIN]), vol.shape)
        where = tuple(int(x) for x in (where if ndim == 3 else where[1:]))
        label = values[int(stats[_repair_nb.STUCK_RANK])].item()
        raise RepairImpossible(
            f"cannot repair the critical configuration of label {label} at voxel {where} "
            f"without changing a locked label (locked: {sorted(_py_list(locked))}); unlock a "
            f"label that touches it, or change the order."
        )
    fixes = (0, 0)
    if method != "exact" and keep_topology and unsafe and n > 2:
        moved, *fixes = _fix_splits(ranks, n, frozen, topo, unsafe, flat, values, monotone)
        if lazy:
            log[0] = np.concatenate([log[0], moved])
        elif moved.size:
            vals = (values.view(np.uint8) if values.dtype == np.bool_ else values)
            changed.reshape(-1)[moved] = (vals.astype(flat.dtype)[ranks.reshape(-1)[moved]]
                                          != flat[moved])
    n_changed = None
    if method != "exact" and lazy:
        changed = np.zeros(vol.shape, np.bool_)
        vals = (values.view(np.uint8) if values.dtype == np.bool_ else values).astype(flat.dtype)
        ranks_flat = ranks.reshape(-1)
        if n <= _labels_nb._FEW and ranks.dtype.itemsize == flat.dtype.itemsize and n:
            # few labels, one byte: the rank buffer becomes the output in place (a vectorized
            # pass over memory already in use, instead of a new copy of the input)
            n_changed = _repair_nb.mark_labels_at(ranks_flat, vals, flat, log[0],
                                                  changed.reshape(-1))
            few = np.concatenate([vals, vals[:1].repeat(_labels_nb._FEW - n)])
            buf = ranks_flat.view(np.uint8)
            _labels_nb.ranks_to_values_few(buf, few.view(np.uint8))
            out = buf.view(flat.dtype)
        else:
            out = flat.copy()
            n_changed = _repair_nb.finish_labels_at(ranks_flat, vals, flat, log[0], out,
                                                    changed.reshape(-1))
        image = out.reshape(vol.shape)
        if vol.dtype == np.bool_:
            image = image.view(np.bool_)
        image = image.astype(in_dtype, copy=False)
    else:
        image = from_ranks(ranks, values, vol.dtype).astype(in_dtype, copy=False)
    post = _post_pass(image, vol, changed, min_component)
    if post != (0, 0):
        n_changed = None
    used = tuple(_py_list(values))
    if method != "exact":
        breaks = _topology_breaks(unsafe, n, vol.shape, ndim, lambda r: used[r])
        unchecked = ()
        if keep_topology and breaks:
            # the post pass (min_component) may undo voxels the log does not hold
            where = log[0] if lazy and post == (0, 0) else np.flatnonzero(changed)
            breaks, unchecked = _verify_breaks(breaks, image, ranks, flat, values, used,
                                               where)
    del ranks, flat
    if ndim == 2:
        image, changed = image[0], changed[0]
    result_stats = _make_stats(stats, method, seed, used, changed, t0, post, n_changed)
    result_stats.solver = solver
    if method != "exact":
        result_stats.topology_breaks = breaks
        result_stats.topology_unchecked = unchecked
        result_stats.reconnected, result_stats.dissolved = fixes
    if topology:
        result_stats.topology = _topology_pair(np.asarray(labels), image)
    return RepairResult(image, changed, result_stats)


class _BlockOrder(tuple):
    """An order whose labels need not all be in the image: the chunked repair gives every block
    the whole file's order (``repair_labels(block, order=_BlockOrder(order))``), and a label
    absent from a block is dropped there instead of being an error."""
