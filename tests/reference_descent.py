"""Slow, obviously-correct reference of the "greedy" and "minimal" repair methods.

Written from docs/algorithm.md ("Multi-label repair (§6)" and "Beyond the paper: the greedy and
minimal methods"), for clarity and not for speed (volumes up to about 7x7x7). Like
``tests/reference.py``, whose definitions it reuses, it does not import ``wellcomposed``: the
test-suite compares the fast numba kernels against it, so the two must stay independent.

A run of ``method`` "greedy" or "minimal" on a rank image of k ranks (rank 0 most important;
the *kept* ranks are all of them, or only rank 0 when k == 2, as in §6):

1. **Initial scan** (§6): the origins ``p`` whose ``J(p)`` holds a critical configuration of a
   kept rank (``found`` counts those configurations).
2. **Candidates**: every in-grid voxel of the 2x2x2 cubes ``N(p)`` of those origins.
3. **Descent** (skipped by "greedy" on two ranks without locks or ``preserve``, which goes
   straight to the paper phase and then polishes, step 6): a lazy max-heap of moves. A
   *move* gives a voxel ``v`` a rank ``t`` present among its in-grid 26 neighbours (neither
   ``t`` nor ``v``'s rank locked); ``destroyed`` / ``created`` are the critical
   configurations holding ``v`` before / after, summed over the two ranks involved (kept
   ranks only). "greedy": ``t`` more important, ``created == 0``, score =
   destroyed; "minimal": score = destroyed - created. Only moves of positive score count.
   The best move of a voxel has the largest score, then the largest *tie* — "minimal": 1 if it
   undoes a change (``t`` = its input rank); "greedy": the number of v's 26 neighbours of rank
   ``t`` — then the smaller ``t``. Its priority is ``(score << 32) | (tie << 31) |
   hash31(v, seed)`` ("minimal") or ``(score << 32) | (tie << 26) | (hash31(v, seed) >> 5)``
   ("greedy"). The heap is filled with the candidates
   that have a move, in increasing linear index; a popped entry is re-scored: no move -> dropped;
   priority changed -> pushed again; else the move is made and each in-grid neighbour of ``v``
   (increasing linear index) that has a move is pushed with its priority.
4. **Paper phase**: §6's algorithm (``reference.ref_repair_ranks``) on what is left, with a fresh
   splitmix64 generator from the same seed; its queues come from a full initial scan of the image
   the descent left (its ``found`` is not reported: ``found`` is that of the input). "greedy"
   on two ranks (no locks, no ``preserve``) takes §5's pops in the order of the slab-parallel
   kernel instead: ``ref_paper_slabs`` (a FIFO and a splitmix64 stream per slab of
   ``PAPER_SLAB`` planes, rounds of ``PAPER_PHASES`` phases), the rule's ties broken by the
   most face neighbours in the foreground first (``notch_choice``).
5. **Prune**: over the voxels that differ from the input, in increasing linear index, in
   repeated passes until a pass changes nothing: give a voxel back its input rank if that creates
   no critical configuration (of the kept ranks among the two involved).
6. **Polish** ("greedy" on two ranks, no locks, no ``preserve``): ``ref_polish`` over the pool
   (the input-rank-1 voxels of the input's critical configurations and every voxel the paper
   phase left changed, on the grid's border too), then the prune again; ``polished`` counts the
   voxels it saved. On this path both prunes and the polish take their voxels by slabs of
   ``POLISH_SLAB`` planes along axis 0 (``ref_prune(slab=...)``, ``ref_polish``: the order of
   the slab-parallel kernels, docs/algorithm.md "Slabs and threads").

With ``preserve`` (``preserve_topology=True``, docs/algorithm.md "Keeping the topology") a
move of ``v`` from ``a`` to ``t`` also needs: ``v`` simple for the set of every kept rank among
``a``, ``t`` (binary: the foreground, rank 0), by the definition (``is_simple``), and the
locality rule (``local_ok``); a prune undo needs the simplicity only.

With locked ranks the paper phase is ``ref_paper_phase_locked`` below (the kernel's rules for
locks: a locked rank never gains or loses a voxel; the fall-back rank ``l(v)`` skips locked
ranks; a configuration no allowed change can repair stops the run).
"""

from __future__ import annotations

import functools
import heapq
import itertools
from collections import deque

import numpy as np

from reference import (
    CASES,
    MASK64,
    SplitMix64,
    add,
    all_configs,
    as_volume,
    choices_B,
    classify,
    config_voxels as _config_voxels,
    configs_containing as _configs_containing,
    count_new,
    critical_in_J,
    default_order,
    grid_voxels,
    in_grid,
    is_critical,
    linear_index,
    ref_count_critical,
    ref_repair_ranks,
    rule_of_choice,
)

METHODS = ("greedy", "minimal")
NEIGHBOUR_OFFSETS = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                     if (a, b, c) != (0, 0, 0)]  # increasing linear index of v + offset


# memoized (the same voxels and configurations are looked up again and again)
configs_containing = functools.lru_cache(maxsize=None)(
    lambda v, shape: tuple(_configs_containing(v, shape)))
config_voxels = functools.lru_cache(maxsize=None)(lambda config: tuple(_config_voxels(config)))


@functools.lru_cache(maxsize=None)
def _critical_pattern(kind, inside):
    """is_critical of the configuration (kind, origin 0) whose voxels (in config_voxels order)
    are in the set as told by the tuple of bools ``inside``."""
    at_origin = config_voxels((kind, (0, 0, 0)))
    member = dict(zip(at_origin, inside))
    return is_critical((kind, (0, 0, 0)), member.__getitem__)


def critical(config, member):
    """is_critical(config, member), memoized on the membership pattern (it depends on nothing
    else: Definitions 4.2 and 4.3 are invariant under translation)."""
    return _critical_pattern(config[0], tuple(bool(member(v)) for v in config_voxels(config)))


class TieError(RuntimeError):
    """Two voxels of the grid have the same hash (31 bits; 26 for "greedy") for this seed:
    moves of equal score could then have equal priorities, and the order of the fast heap between them is not specified,
    so the reference refuses to predict it (with distinct hashes every priority is unique to its
    voxel, so the pop order is fully determined)."""


# --------------------------------------------------------------------------------------------
# tie-break hash and priority
# --------------------------------------------------------------------------------------------


def hash31(v_index, seed):
    """The kernel's tie-break: the top 31 bits of the multiply-xorshift finalizer
    ``z *= 0xBF58476D1CE4E5B9; z ^= z >> 27; z *= 0x94D049BB133111EB; z ^= z >> 31`` applied to
    ``linear index XOR seed`` (mod 2**64)."""
    z = ((v_index ^ seed) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    z ^= z >> 31
    return z >> 33


def tie_hash(v_index, seed, mode):
    """The hash part of the priority: 31 bits ("minimal"), 26 ("greedy")."""
    return hash31(v_index, seed) >> (5 if mode == "greedy" else 0)


def priority(score, tie, v_index, seed, mode):
    return (score << 32) | (tie << (26 if mode == "greedy" else 31)) | tie_hash(v_index, seed,
                                                                                mode)


# --------------------------------------------------------------------------------------------
# moves
# --------------------------------------------------------------------------------------------


def count_through(v, member, shape):
    """Critical configurations of the set given by ``member`` that contain voxel v."""
    return sum(1 for c in configs_containing(v, shape) if critical(c, member))


def move_counts(rank, v, t, kept, shape):
    """(destroyed, created) of giving voxel v rank t: critical configurations holding v before
    and after the move, summed over the kept ranks among {rank[v], t}."""
    a = rank[v]
    destroyed = created = 0
    for s in (a, t):
        if s not in kept:
            continue
        before = lambda u, s=s: rank[u] == s  # noqa: E731
        after = lambda u, s=s: (t == s) if u == v else (rank[u] == s)  # noqa: E731
        destroyed += count_through(v, before, shape)
        created += count_through(v, after, shape)
    return destroyed, created


def neighbours(v, shape):
    """The in-grid 26 neighbours of v, in increasing linear index."""
    return [u for u in (add(v, off) for off in NEIGHBOUR_OFFSETS) if in_grid(u, shape)]


def _components(voxels, adjacent):
    """Connected components (lists) of the voxel set under ``adjacent``."""
    left, comps = set(voxels), []
    while left:
        todo = [left.pop()]
        comp = list(todo)
        while todo:
            u = todo.pop()
            for w in [w for w in left if adjacent(u, w)]:
                left.discard(w)
                todo.append(w)
                comp.append(w)
        comps.append(comp)
    return comps


def is_simple(v, member, shape):
    """Bertrand: the set's voxels among v's 26 neighbours form one 26-component, and the
    others among its 18 neighbours (outside the grid: not in the set) have exactly one
    6-component holding a face neighbour of v."""
    offs = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
    n26 = [add(v, o) for o in offs if o != (0, 0, 0)]
    n18 = [add(v, o) for o in offs if 1 <= sum(map(abs, o)) <= 2]
    inside = [u for u in n26 if in_grid(u, shape) and member(u)]
    if len(_components(inside, lambda p, q: max(abs(x - y) for x, y in zip(p, q)) == 1)) != 1:
        return False
    outside = [u for u in n18 if not (in_grid(u, shape) and member(u))]
    comps = _components(outside, lambda p, q: sum(abs(x - y) for x, y in zip(p, q)) == 1)
    faces = {add(v, o) for o in offs if sum(map(abs, o)) == 1}
    return sum(1 for c in comps if faces & set(c)) == 1


def local_ok(rank, orig, v, a, t, shape):
    """A voxel of input rank a leaves a only next to a voxel of input rank a that still has
    it, and not next to one that has left it; it joins t only next to an input voxel of t."""
    nb = neighbours(v, shape)
    if orig[v] == a:
        same = [u for u in nb if orig[u] == a]
        if not any(rank[u] == a for u in same) or any(rank[u] != a for u in same):
            return False
    return orig[v] == t or any(orig[u] == t for u in nb)


def topology_ok(rank, v, a, t, kept, shape):
    """v is simple for every kept rank among a, t."""
    return all(is_simple(v, lambda u, r=r: rank[u] == r, shape) for r in (a, t) if r in kept)


def best_move(rank, orig, v, kept, mode, frozen, shape, preserve=False):
    """(score, tie, t, destroyed, created) of v's best move, or None if it has none."""
    a = rank[v]
    if a in frozen:
        return None
    moves = []
    for t in sorted({rank[u] for u in neighbours(v, shape)}):
        if t == a or t in frozen:
            continue
        if mode == "greedy" and t > a:
            continue
        destroyed, created = move_counts(rank, v, t, kept, shape)
        if mode == "greedy":
            if created:
                continue
            score = destroyed
        else:
            score = destroyed - created
        if score <= 0:
            continue
        if preserve and not (topology_ok(rank, v, a, t, kept, shape)
                             and local_ok(rank, orig, v, a, t, shape)):
            continue
        if mode == "greedy":
            tie = sum(1 for u in neighbours(v, shape) if rank[u] == t)
        else:
            tie = 1 if t == orig[v] else 0
        moves.append((score, tie, t, destroyed, created))
    if not moves:
        return None
    # largest score, then the tie-break, then the more important (smaller) rank
    return max(moves, key=lambda m: (m[0], m[1], -m[2]))


def ref_descent(rank, orig, candidates, kept, mode, frozen, seed, shape, trace=None,
                preserve=False):
    """Run the descent on the dict ``rank`` in place; return (moved voxels, stats)."""
    hashes = {}
    for v in grid_voxels(shape):
        h = tie_hash(linear_index(v, shape), seed, mode)
        if h in hashes:
            raise TieError(f"voxels {hashes[h]} and {v} have the same hash for seed {seed}")
        hashes[h] = v
    stats = {"moves": 0, "destroyed": 0, "created": 0}
    heap = []  # entries (-priority, linear index, voxel)

    def push(v):
        m = best_move(rank, orig, v, kept, mode, frozen, shape, preserve)
        if m is not None:
            p = priority(m[0], m[1], linear_index(v, shape), seed, mode)
            heapq.heappush(heap, (-p, linear_index(v, shape), v))

    for v in sorted(candidates, key=lambda u: linear_index(u, shape)):
        push(v)
    moved = []
    while heap:
        neg_p, idx, v = heapq.heappop(heap)
        m = best_move(rank, orig, v, kept, mode, frozen, shape, preserve)
        if m is None:
            continue
        score, tie, t, destroyed, created = m
        p = priority(score, tie, idx, seed, mode)
        if p != -neg_p:
            heapq.heappush(heap, (-p, idx, v))
            continue
        if trace is not None:
            trace.append({"v": idx, "from": rank[v], "to": t, "score": score,
                          "destroyed": destroyed, "created": created})
        rank[v] = t
        stats["moves"] += 1
        stats["destroyed"] += destroyed
        stats["created"] += created
        moved.append(v)
        for u in neighbours(v, shape):
            push(u)
    return moved, stats


# --------------------------------------------------------------------------------------------
# initial scan, candidates, prune
# --------------------------------------------------------------------------------------------


def initial_origins(rank, k, kept, shape):
    """(origins with a critical J for some kept rank, increasing; found)."""
    origins = []
    for p in grid_voxels(shape):
        if any(critical_in_J(p, lambda u, r=r: rank[u] == r, shape) for r in kept):
            origins.append(p)
    found = 0
    for r in kept:
        member = lambda u, r=r: rank[u] == r  # noqa: E731
        found += sum(1 for c in all_configs(shape) if is_critical(c, member))
    return origins, found


def cube_voxels(origins, shape):
    """Distinct in-grid voxels p + (a, b, c), a, b, c in {0, 1}, of the origins."""
    out = set()
    for p in origins:
        out.update(v for v in config_voxels((3, p)) if in_grid(v, shape))
    return out


def ref_prune(rank, orig, kept, frozen, shape, preserve=False, slab=None):
    """Give changed voxels back their input rank while that creates nothing; return how many.
    Passes in increasing linear index until one makes no revert; with ``slab`` ("greedy"'s
    prunes): in rounds until one makes no revert, the candidates of each slab of ``slab``
    planes along axis 0 by themselves that way, first the even slabs, then the odd ones."""
    candidates = sorted((v for v in rank if rank[v] != orig[v]),
                        key=lambda u: linear_index(u, shape))
    groups = [candidates]
    if slab is not None:
        slabs = range(-(-shape[0] // slab))
        groups = [[v for v in candidates if v[0] // slab == t]
                  for t in list(slabs[::2]) + list(slabs[1::2])]
    reverts = 0
    more = True
    while more:
        more = False
        for group in groups:
            again = True
            while again:
                again = False
                for v in group:
                    a, t = rank[v], orig[v]
                    if a == t or a in frozen or t in frozen:
                        continue
                    _, created = move_counts(rank, v, t, kept, shape)
                    if created == 0 and preserve and not topology_ok(rank, v, a, t, kept,
                                                                     shape):
                        continue
                    if created == 0:
                        rank[v] = t
                        reverts += 1
                        again = more = True
    return reverts


# --------------------------------------------------------------------------------------------
# paper phase with locked ranks
# --------------------------------------------------------------------------------------------


class Stuck(Exception):
    """A critical configuration that no allowed change can repair (locked ranks)."""

    def __init__(self, origin, rank):
        super().__init__(f"stuck at origin {origin}, rank {rank}")
        self.origin = origin
        self.rank = rank
        self.label = None  # set by ref_repair_labels_method


def ref_paper_phase_locked(ranks, seed, k, frozen):
    """``reference.ref_repair_ranks`` with locked ranks ``frozen`` (a set of ranks).

    The only differences: a growth choice may not take a voxel of a locked rank; in the
    fall-back removal, ``l(v)`` is taken over the ranks below r that are not locked, and only the
    choices whose every voxel has such an ``l(v)`` are allowed; with none allowed the run stops
    (raises :class:`Stuck`). With ``frozen`` empty this is exactly ``ref_repair_ranks``.
    """
    vol = as_volume(ranks)
    shape = vol.shape
    rank = {v: int(vol[v]) for v in grid_voxels(shape)}
    kept = [0] if k == 2 else list(range(k))
    rng = SplitMix64(seed)
    queues = {r: deque() for r in kept}
    stats = {"cases": {c: 0 for c in CASES}, "found": 0, "created": 0, "eliminated": 0,
             "pops": 0, "removals": 0}

    def member_of_rank(t):
        return lambda v: rank[v] == t

    for p in grid_voxels(shape):
        for r in kept:
            if critical_in_J(p, member_of_rank(r), shape):
                queues[r].append(p)
    for r in kept:
        member = member_of_rank(r)
        stats["found"] += sum(1 for c in all_configs(shape) if is_critical(c, member))

    def apply_change(new_rank_of):
        old_rank_of = {v: rank[v] for v in new_rank_of}
        touched = sorted(set(old_rank_of.values()) | set(new_rank_of.values()))
        before = {}
        for t in touched:
            if t not in kept:
                continue
            changed_t = [v for v in new_rank_of if (old_rank_of[v] == t) != (new_rank_of[v] == t)]
            configs = set()
            for v in changed_t:
                configs.update(configs_containing(v, shape))
            stats["eliminated"] += sum(1 for c in configs if is_critical(c, member_of_rank(t)))
            before[t] = configs
        for v, t in new_rank_of.items():
            rank[v] = t
        for t in touched:
            if t not in kept:
                continue
            new_critical = [c for c in before[t] if is_critical(c, member_of_rank(t))]
            stats["created"] += len(new_critical)
            queues[t].extend(sorted({c[1] for c in new_critical},
                                    key=lambda p: linear_index(p, shape)))

    def fallback_rank(v, r, crit):
        levels = [rank[u] for c in crit if v in config_voxels(c)
                  for u in config_voxels(c) if rank[u] < r and rank[u] not in frozen]
        return max(levels) if levels else None

    while any(queues[r] for r in kept):
        r = min(t for t in kept if queues[t])
        while queues[r]:
            q = queues[r].popleft()
            stats["pops"] += 1
            member = member_of_rank(r)
            crit = critical_in_J(q, member, shape)
            if not crit:
                continue
            B = choices_B(crit, member, shape)
            B_valid = [s for s in B if all(rank[v] > r and rank[v] not in frozen for v in s)]
            if B_valid:
                stats["cases"][classify(q, crit, member)] += 1
                news = [count_new(s, (lambda v, s=s: v in s or rank[v] == r), shape)
                        for s in B_valid]
                chosen, _ = rule_of_choice(B_valid, news, rng)
                new_rank_of = {v: r for v in chosen}
            else:
                def complement(v):
                    return rank[v] != r

                choices = [s for s in choices_B(crit, complement, shape)
                           if all(fallback_rank(v, r, crit) is not None for v in s)]
                if not choices:
                    raise Stuck(q, r)
                stats["cases"][classify(q, crit, complement)] += 1
                stats["removals"] += 1
                news = [count_new(s, (lambda v, s=s: v not in s and rank[v] == r), shape)
                        for s in choices]
                chosen, _ = rule_of_choice(choices, news, rng)
                new_rank_of = {v: fallback_rank(v, r, crit) for v in chosen}
            apply_change(new_rank_of)

    out = np.empty(shape, dtype=np.int64)
    for v, t in rank.items():
        out[v] = t
    return out.reshape(np.asarray(ranks).shape), stats


# --------------------------------------------------------------------------------------------
# paper phase of "greedy" on two ranks, by slabs
# --------------------------------------------------------------------------------------------

PAPER_SLAB = 12  # docs/algorithm.md "Slabs and threads"
PAPER_PHASES = 2
FACES = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def notch_choice(choices, news, rng, member, shape):
    """§5's rule of choice, its ties (two or more candidates) broken first by the most face
    neighbours in the set (``member``, before the change; summed over the choice's voxels),
    then by ``rng.below`` over those left, in the candidates' order."""
    _, candidates = rule_of_choice(choices, news, SplitMix64(0))  # the candidates only
    if len(candidates) == 1:
        return candidates[0]

    def score(s):
        return sum(1 for v in s for d in FACES
                   if in_grid(add(v, d), shape) and member(add(v, d)))

    top = max(score(s) for s in candidates)
    best = [s for s in candidates if score(s) == top]
    return best[0] if len(best) == 1 else best[rng.below(len(best))]


def slab_stream(seed, slab, rnd):
    """The splitmix64 seed of slab ``slab`` in round ``rnd``: ``seed`` xor the splitmix64
    output function of the 64-bit word ``slab << 32 | rnd``."""
    z = ((slab << 32) | rnd) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return (int(seed) & MASK64) ^ z ^ (z >> 31)


def ref_paper_slabs(ranks, seed, slab=PAPER_SLAB, phases=PAPER_PHASES, notch=True):
    """§5's algorithm on a binary rank image (rank 0 grows) in the order of the slab-parallel
    phase: slab t holds the origins p with ``p[0] // slab == t`` (the last slab the rest) and
    is in phase t % ``phases``; each slab has its own FIFO, filled with its origins of the
    initial scan in increasing linear index. Rounds r = 0, 1, ... until every FIFO is empty; in
    a round, phase 0, 1, ...; in a phase, each of its slabs in increasing t whose FIFO is not
    empty empties it with §5's loop and a fresh ``SplitMix64(slab_stream(seed, t, r))``: the
    new origins of a change (increasing linear index) that slab t holds go to its FIFO, the
    others to its outbox; when the phase ends, the outboxes of its slabs, in increasing t,
    each in order, go to the FIFOs of the slabs that hold their origins. ``notch``: the rule's
    ties are broken by ``notch_choice`` (else at random, as §5).

    Returns (ranks_out, stats) as ``ref_repair_ranks`` (``found``: of the input)."""
    vol = as_volume(ranks)
    shape = vol.shape
    rank = {v: int(vol[v]) for v in grid_voxels(shape)}
    n_slabs = max(1, -(-shape[0] // slab))

    def owner(p):
        return min(p[0] // slab, n_slabs - 1)

    def member(v):
        return rank[v] == 0

    stats = {"cases": {c: 0 for c in CASES}, "found": 0, "created": 0, "eliminated": 0,
             "pops": 0, "removals": 0}
    fifo = [deque() for _ in range(n_slabs)]
    for p in grid_voxels(shape):
        if critical_in_J(p, member, shape):
            fifo[owner(p)].append(p)
    stats["found"] = sum(1 for c in all_configs(shape) if is_critical(c, member))
    max_pops = 64 * max(1, len(rank)) + 64
    rnd = 0
    while any(fifo):
        for phase in range(phases):
            outboxes = []
            for t in range(phase, n_slabs, phases):
                if not fifo[t]:
                    continue
                rng = SplitMix64(slab_stream(seed, t, rnd))
                outbox = []
                while fifo[t]:
                    q = fifo[t].popleft()
                    stats["pops"] += 1
                    if stats["pops"] > max_pops:
                        raise RuntimeError("reference slab phase does not terminate")
                    crit = critical_in_J(q, member, shape)
                    if not crit:
                        continue
                    choices = [s for s in choices_B(crit, member, shape)
                               if all(rank[v] == 1 for v in s)]
                    assert choices, "a binary growth always has a choice"
                    stats["cases"][classify(q, crit, member)] += 1
                    news = [count_new(s, (lambda v, s=s: v in s or rank[v] == 0), shape)
                            for s in choices]
                    if notch:
                        chosen = notch_choice(choices, news, rng, member, shape)
                    else:
                        chosen, _ = rule_of_choice(choices, news, rng)
                    configs = set()
                    for v in chosen:
                        configs.update(configs_containing(v, shape))
                    stats["eliminated"] += sum(1 for c in configs if is_critical(c, member))
                    for v in chosen:
                        rank[v] = 0
                    new_critical = [c for c in configs if is_critical(c, member)]
                    stats["created"] += len(new_critical)
                    for p in sorted({c[1] for c in new_critical},
                                    key=lambda p: linear_index(p, shape)):
                        (fifo[t] if owner(p) == t else outbox).append(p)
                outboxes.append(outbox)
            for outbox in outboxes:
                for p in outbox:
                    fifo[owner(p)].append(p)
        rnd += 1
    out = np.empty(shape, dtype=np.int64)
    for v, t in rank.items():
        out[v] = t
    return out.reshape(np.asarray(ranks).shape), stats


# --------------------------------------------------------------------------------------------
# the whole run
# --------------------------------------------------------------------------------------------


def ref_repair_method_ranks(ranks, seed, method, k=None, frozen=(), trace=None,
                            preserve=False):
    """Repair a rank image with "greedy" or "minimal"; return (ranks_out, stats).

    ``stats`` has the keys of ``ref_repair_ranks`` plus ``moves`` and ``pruned``; ``found`` is
    counted on the input, ``created``/``eliminated`` sum the descent's and the paper phase's.
    Raises :class:`Stuck` when locks make a configuration irreparable.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}")
    seed = int(seed) & MASK64
    frozen = set(frozen)
    vol = as_volume(ranks)
    shape = vol.shape
    rank = {v: int(vol[v]) for v in grid_voxels(shape)}
    if k is None:
        k = (max(rank.values()) + 1) if rank else 1
    kept = [0] if k == 2 else list(range(k))
    orig = dict(rank)

    origins, found = initial_origins(rank, k, kept, shape)
    polish = method == "greedy" and k == 2 and not frozen and not preserve
    if polish:  # no descent: the paper phase, the prune and the polish (step 6)
        dstats = {"created": 0, "destroyed": 0, "moves": 0}
    else:
        candidates = cube_voxels(origins, shape)
        _, dstats = ref_descent(rank, orig, candidates, kept, method, frozen, seed, shape,
                                trace, preserve)

    middle = np.empty(shape, dtype=np.int64)
    for v, t in rank.items():
        middle[v] = t
    if frozen:
        after, pstats = ref_paper_phase_locked(middle, seed, k, frozen)
    elif polish:
        after, pstats = ref_paper_slabs(middle, seed)
    else:
        after, pstats = ref_repair_ranks(middle, seed, k=k)
    rank = {v: int(after[v]) for v in grid_voxels(shape)}
    moved = [v for v in rank if rank[v] != orig[v]]
    pruned = ref_prune(rank, orig, kept, frozen, shape, preserve,
                       slab=POLISH_SLAB if polish else None)
    polished = 0
    if polish:
        crit = {u for c in all_configs(shape) if critical(c, lambda u: orig[u] == 0)
                for u in config_voxels(c) if orig[u] == 1}
        pool = crit | set(moved)
        polished = ref_polish(rank, pool, shape)
        pruned += ref_prune(rank, orig, kept, frozen, shape, slab=POLISH_SLAB)

    stats = dict(pstats)
    stats["found"] = found
    stats["created"] = dstats["created"] + pstats["created"]
    stats["eliminated"] = dstats["destroyed"] + pstats["eliminated"]
    stats["moves"] = dstats["moves"]
    stats["pruned"] = pruned
    stats["polished"] = polished
    out = np.empty(shape, dtype=np.int64)
    for v, t in rank.items():
        out[v] = t
    return out.reshape(np.asarray(ranks).shape), stats


def ref_repair_method(mask, seed, method, trace=None, preserve=False):
    """Binary repair (foreground = rank 0): (bool image, stats)."""
    m = np.asarray(mask).astype(bool)
    out, stats = ref_repair_method_ranks(np.where(m, 0, 1), seed, method, k=2, trace=trace,
                                         preserve=preserve)
    return out == 0, stats


def ref_repair_labels_method(labels, seed, method, order=None, locked=(), trace=None,
                             preserve=False):
    """Multi-label repair with "greedy"/"minimal"; (image, stats). ``order``: most important
    first, absent labels dropped (as ``reference.ref_repair_labels``); ``locked``: label values
    that may not change (absent ones ignored)."""
    lab = np.asarray(labels)
    present = default_order(lab)
    if order is None:
        order = present
    order = [v.item() if hasattr(v, "item") else v for v in order]
    order = [v for v in order if v in set(present)]
    rank_of = {value: i for i, value in enumerate(order)}
    ranks = np.empty(lab.shape, dtype=np.int64)
    for idx in np.ndindex(lab.shape):
        ranks[idx] = rank_of[lab[idx].item()]
    for v in locked:
        if v in rank_of and sum(ref_count_critical(lab == v)):
            raise ValueError(f"locked label {v} has critical configurations of its own")
    frozen = {rank_of[v] for v in locked if v in rank_of}
    try:
        out_ranks, stats = ref_repair_method_ranks(ranks, seed, method, k=len(order),
                                                   frozen=frozen, trace=trace,
                                                   preserve=preserve)
    except Stuck as stuck:
        stuck.label = order[stuck.rank]
        raise
    out = np.empty(lab.shape, dtype=lab.dtype)
    for idx in np.ndindex(lab.shape):
        out[idx] = order[out_ranks[idx]]
    return out, stats


# --------------------------------------------------------------------------------------------
# polish ("greedy" on two ranks): exact re-solve of small windows
# --------------------------------------------------------------------------------------------

POLISH_WINDOW = 15
POLISH_PASSES = 3
POLISH_SLAB = 15  # the seeds' order: see ref_polish
POLISH_PHASES = 3
OFFSETS27 = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]


def ref_polish(rank, pool, shape, window=POLISH_WINDOW, passes=POLISH_PASSES,
               slab=POLISH_SLAB, phases=POLISH_PHASES):
    """docs/algorithm.md, "polish": windows of at most ``window`` pool voxels (breadth-first from
    a changed seed over 26-neighbours), each replaced by the first assignment, in
    lexicographic order (window voxels by increasing linear index; per voxel bit 0 = rank 1
    before bit 1 = rank 0), of the fewest rank-0 voxels that leaves no square or cube through
    the window critical, when that is fewer than now (the squares and cubes in the grid: a
    ``pool`` voxel may lie on the grid's border).
    Seeds in each pass: by slab (``slab`` planes along axis 0; slab t in phase t % ``phases``)
    phase by phase, slab by slab, then by increasing linear index. Returns the voxels saved."""
    lin = lambda u: linear_index(u, shape)  # noqa: E731
    pool = sorted(pool, key=lambda u: (u[0] // slab % phases, u[0] // slab, lin(u)))
    in_pool = set(pool)
    dirty = {v for v in pool if rank[v] == 0}
    saved = 0
    for _ in range(passes):
        covered = set()  # voxels of windows solved without gain (since they last changed)
        gain = 0
        for s in pool:
            if rank[s] != 0 or s not in dirty:
                continue
            dirty.discard(s)
            if s in covered:
                continue
            W = [s]
            head = 0
            while head < len(W) and len(W) < window:
                v = W[head]
                head += 1
                for off in OFFSETS27:
                    u = add(v, off)
                    if u in in_pool and u not in W and len(W) < window:
                        W.append(u)
            c0 = sum(1 for w in W if rank[w] == 0)
            if c0 <= 1:
                continue
            W.sort(key=lin)
            elements = {c for w in W for c in configs_containing(w, shape)}
            if any(sum(1 for u in config_voxels(c) if u in W) > 6 for c in elements):
                continue  # the kernel's masks hold 2^6 assignments per element
            old = {w: rank[w] for w in W}
            found = None
            for cost in range(c0):
                for bits in itertools.product((0, 1), repeat=len(W)):  # lexicographic
                    if sum(bits) != cost:
                        continue
                    for w, bit in zip(W, bits):
                        rank[w] = 0 if bit else 1
                    if not any(critical(c, lambda u: rank[u] == 0) for c in elements):
                        found = bits
                        break
                if found is not None:
                    break
            if found is None:
                for w in W:
                    rank[w] = old[w]
                covered.update(W)
                continue
            gain += c0 - sum(found)
            for w in W:
                if rank[w] != old[w]:
                    dirty.add(w)
                    covered.discard(w)
        saved += gain
        if gain == 0:
            break
    return saved
