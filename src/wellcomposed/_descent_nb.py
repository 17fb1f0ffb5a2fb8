"""numba kernels of the descent phase of the "greedy" and "minimal" methods (§8's max-heap).

A *move* gives one voxel ``v`` another rank ``t`` taken from its 26 neighbours. Its *score* is
the number of critical configurations it destroys minus the number it creates, over the two
ranks involved (only rank 0 for a binary image: the background has the same configurations).
Every critical configuration holding ``v`` is destroyed by the move and every one holding ``v``
afterwards is new, so both counts only look at the 8 cubes and 12 squares through ``v``.

* "greedy" (grow-only, §8): moves to a more important rank that create nothing; score =
  configurations destroyed.
* "minimal" (two-sided): any move with a positive score; ties prefer undoing an earlier change.
* ties of "greedy" prefer the voxel with the most neighbours already in the target set (_tie).

Moves are taken best score first from a max-heap with lazy updates (a popped entry is
re-scored; if its priority changed it is pushed again). Every accepted move lowers the number of
critical configurations, so the phase ends after at most that many moves; the paper's algorithm
then repairs what is left, and ``prune`` finally undoes the changes no longer needed. With
``preserve_topology`` (``simple``) a move must also flip a simple voxel (_is_simple) and stay
next to the input (_local_ok). Binary images take a fast path: rank-0 bit masks read straight
from the array, and after a move one 5x5x5 read serves the re-scoring of all 26 neighbours. No
validation here.
"""

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.extending import intrinsic

from ._detect_nb import _cttz
from ._tables import (ADJ6_IN18, ADJ26, FACES6_MASK, NEIGHBOURS18_MASK, NEIGHBOURS26_MASK, SUB9,
                      THROUGH_CENTRE)

_SUB9 = SUB9
_THROUGH = THROUGH_CENTRE
_CENTRE_BIT = 1 << 13
_ADJ26 = ADJ26
_ADJ6_IN18 = ADJ6_IN18
_N26 = NEIGHBOURS26_MASK
_N18 = NEIGHBOURS18_MASK
_FACES6 = FACES6_MASK

GREEDY, MINIMAL = 0, 1
_U1 = np.uint64(1)
# stats written by descent(): moves, configurations destroyed, created
MOVES, DESTROYED, CREATED = 0, 1, 2


@njit(cache=True, nogil=True)
def _block(ranks, i, j, k, vals):
    n0, n1, n2 = ranks.shape
    if 0 < i < n0 - 1 and 0 < j < n1 - 1 and 0 < k < n2 - 1:  # interior: no bounds checks
        for x in range(3):
            for y in range(3):
                for z in range(3):
                    vals[x * 9 + y * 3 + z] = ranks[i - 1 + x, j - 1 + y, k - 1 + z]
        return
    for x in range(3):
        ii = i - 1 + x
        for y in range(3):
            jj = j - 1 + y
            for z in range(3):
                kk = k - 1 + z
                if 0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2:
                    vals[x * 9 + y * 3 + z] = ranks[ii, jj, kk]
                else:
                    vals[x * 9 + y * 3 + z] = -1


@njit(cache=True, nogil=True)
def _mask27(vals, r):
    m = 0
    for b in range(27):
        if vals[b] == r:
            m |= 1 << b
    return m


@njit(cache=True, nogil=True)
def _through_centre(mask, centre_in):
    """Critical configurations of the 27-bit block set ``mask`` holding the centre voxel, with
    the centre in the set or not."""
    mask = (mask | _CENTRE_BIT) if centre_in else (mask & ~_CENTRE_BIT)
    n = 0
    for ox in range(2):
        lo = (mask >> (9 * ox)) & 511
        hi = (mask >> (9 * ox + 9)) & 511
        for sq in range(4):  # (oy, oz)
            code = _SUB9[lo, sq] | (_SUB9[hi, sq] << 2)
            n += _THROUGH[code, ox * 4 + sq]
    return n


@njit(cache=True, nogil=True)
def _flood(seed, within, adj):
    """The component of ``seed`` (a bit mask) in the block set ``within``, adjacency ``adj``."""
    comp = seed
    while True:
        grown = comp
        for b in range(27):
            if (comp >> b) & 1:
                grown |= adj[b]
        grown &= within
        if grown == comp:
            return comp
        comp = grown


@njit(cache=True, nogil=True)
def _is_simple(mask):
    """Whether giving the centre voxel of the 27-bit block set ``mask`` to the set, or taking it
    away, keeps the set's topology with 26-adjacency (its complement: 6-adjacency); the
    centre's own bit is ignored. See _tables, "simple points"."""
    x = mask & _N26
    if x == 0:  # an isolated voxel: its removal deletes a component
        return False
    if _flood(x & -x, x, _ADJ26) != x:
        return False
    y = ~mask & _N18
    faces = y & _FACES6
    if faces == 0:  # an interior voxel: its removal opens a cavity
        return False
    return (faces & ~_flood(faces & -faces, y, _ADJ6_IN18)) == 0


@njit(cache=True, nogil=True)
def _loss_keeps(mask):
    """Whether taking the centre voxel away from the 27-bit block set ``mask`` splits none of
    its components and opens no cavity (the two halves of _is_simple that matter for that):
    the set's 26 neighbours are one 26-component, and a face neighbour lies outside the set.
    Tunnels may open or close (a merge of complement components is never a split)."""
    x = mask & _N26
    if x == 0 or _flood(x & -x, x, _ADJ26) != x:
        return False
    return (~mask & _FACES6) != 0


@njit(cache=True, nogil=True)
def _gain_keeps(mask):
    """Whether giving the centre voxel to the 27-bit block set ``mask`` adds no component and
    no cavity: the set has a 26-neighbour, and the complement's face neighbours stay one
    6-component within the 18-neighbourhood (none at all: a cavity is filled, which is fine).
    Components may merge."""
    if (mask & _N26) == 0:
        return False
    y = ~mask & _N18
    faces = y & _FACES6
    if faces == 0:
        return True
    return (faces & ~_flood(faces & -faces, y, _ADJ6_IN18)) == 0


@njit(cache=True, nogil=True)
def _local_ok(vals, ovals, a, t):
    """Whether moving the centre voxel from rank ``a`` to ``t`` keeps it within one voxel
    (26-adjacency, distance <= sqrt(3)) of both inputs: a voxel of input rank ``a`` leaves it
    only next to a voxel of input rank ``a`` that still has it, and never next to one that
    already left it (which therefore stays); a voxel joins ``t`` only next to an input voxel of
    ``t``. Simple moves alone could peel a thin strand voxel by voxel down to one point.
    ``vals``/``ovals``: the current and the input 3x3x3 blocks (outside the grid: -1)."""
    leaving = ovals[13] == a
    joining = ovals[13] != t
    kept = False
    source = False
    for b in range(27):
        o = ovals[b]
        if b == 13 or o < 0:
            continue
        if leaving and o == a:
            if vals[b] != a:
                return False
            kept = True
        if o == t:
            source = True
    return (kept or not leaving) and (source or not joining)


@njit(cache=True, nogil=True)
def _tie(mode, reverts, target_mask):
    """What breaks a tie of score. "minimal": undoing an earlier change (1) first. "greedy":
    the voxel with the most neighbours already in the target set (``target_mask``: its
    27-bit block mask; the centre is not in it), i.e. fill a notch before growing a bump —
    on the tissue masks 0.6-1% fewer changes than a random tie-break."""
    if mode != GREEDY:
        return 1 if reverts else 0
    m = target_mask & ~_CENTRE_BIT
    n = 0
    while m:
        m &= m - 1
        n += 1
    return n


@njit(cache=True, nogil=True)
def _best_move(vals, ovals, orig_rank, keep, mode, frozen, simple):
    """(score, tie, target, destroyed, created) of the best move of the centre voxel; target
    -1 if it has none; ``tie`` breaks ties of score (see _tie). Locked (frozen) ranks neither
    lose nor gain voxels; with ``simple``, only moves keeping the topology of both ranks
    involved and passing _local_ok (``ovals``: the input block) count."""
    a = vals[13]
    if frozen[a]:
        return 0, 0, -1, 0, 0
    best_score = 0
    best_tie = 0
    best_t = -1
    best_destroyed = 0
    best_created = 0
    ma = _mask27(vals, a)
    for nb in range(27):
        t = vals[nb]
        if nb == 13 or t < 0 or t == a or frozen[t]:
            continue
        seen = False
        for u in range(nb):
            if vals[u] == t and u != 13:
                seen = True
                break
        if seen:
            continue
        if mode == GREEDY and t > a:
            continue
        destroyed = 0
        created = 0
        if a < keep:
            destroyed += _through_centre(ma, True)
            created += _through_centre(ma, False)
        mt = _mask27(vals, t)
        if t < keep:
            destroyed += _through_centre(mt, False)
            created += _through_centre(mt, True)
        if mode == GREEDY:
            if created:
                continue
            score = destroyed
        else:
            score = destroyed - created
        if score <= 0:
            continue
        if simple and not (_is_simple(ma) and _is_simple(mt) and _local_ok(vals, ovals, a, t)):
            continue
        tie = _tie(mode, t == orig_rank, mt)
        # best score; then the tie-break; then the more important rank
        if (score > best_score or (score == best_score and tie > best_tie)
                or (score == best_score and tie == best_tie and t < best_t)):
            best_score = score
            best_tie = tie
            best_t = t
            best_destroyed = destroyed
            best_created = created
    return best_score, best_tie, best_t, best_destroyed, best_created


@njit(cache=True, nogil=True)
def _rank0_mask27(ranks, i, j, k):
    """27-bit mask of the block voxels of rank 0 (outside the grid: not set)."""
    n0, n1, n2 = ranks.shape
    m = 0
    if 0 < i < n0 - 1 and 0 < j < n1 - 1 and 0 < k < n2 - 1:  # interior: no bounds checks
        for x in range(3):
            for y in range(3):
                for z in range(3):
                    if ranks[i - 1 + x, j - 1 + y, k - 1 + z] == 0:
                        m |= 1 << (x * 9 + y * 3 + z)
        return m
    for x in range(3):
        ii = i - 1 + x
        for y in range(3):
            jj = j - 1 + y
            for z in range(3):
                kk = k - 1 + z
                if 0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2 and ranks[ii, jj, kk] == 0:
                    m |= 1 << (x * 9 + y * 3 + z)
    return m


@njit(cache=True, nogil=True)
def _rank0_rows5(ranks, i, j, k, rows):
    """rows[x * 5 + y], bit z: voxel (i - 2 + x, j - 2 + y, k - 2 + z) is in the grid and has
    rank 0. The 5x5x5 block holds the 3x3x3 blocks of v's 26 neighbours (see _neighbour_mask)."""
    n0, n1, n2 = ranks.shape
    inside = 2 <= i < n0 - 2 and 2 <= j < n1 - 2 and 2 <= k < n2 - 2
    for x in range(5):
        ii = i - 2 + x
        for y in range(5):
            jj = j - 2 + y
            r = 0
            if inside:
                for z in range(5):
                    if ranks[ii, jj, k - 2 + z] == 0:
                        r |= 1 << z
            elif 0 <= ii < n0 and 0 <= jj < n1:
                for z in range(5):
                    kk = k - 2 + z
                    if 0 <= kk < n2 and ranks[ii, jj, kk] == 0:
                        r |= 1 << z
            rows[x * 5 + y] = r


@njit(cache=True, nogil=True)
def _inside27(shape, i, j, k):
    """27-bit mask of the in-grid voxels of the block around (i, j, k)."""
    n0, n1, n2 = shape
    if 0 < i < n0 - 1 and 0 < j < n1 - 1 and 0 < k < n2 - 1:
        return (1 << 27) - 1
    m = 0
    for x in range(3):
        for y in range(3):
            for z in range(3):
                if 0 <= i - 1 + x < n0 and 0 <= j - 1 + y < n1 and 0 <= k - 1 + z < n2:
                    m |= 1 << (x * 9 + y * 3 + z)
    return m


@njit(cache=True, nogil=True)
def _neighbour_mask(rows, x, y, z):
    """_rank0_mask27 of the neighbour v + (x - 1, y - 1, z - 1), from _rank0_rows5's rows."""
    m = 0
    for xx in range(3):
        for yy in range(3):
            m |= ((rows[(x + xx) * 5 + y + yy] >> z) & 7) << (xx * 9 + yy * 3)
    return m


@njit(cache=True, nogil=True)
def _binary_move(a, m, orig_rank, mode, frozen):
    """_best_move for two ranks (keep == 1) from the centre's rank ``a`` and the 27-bit rank-0
    mask ``m`` of its block: the only target is the other rank, and only rank 0's
    configurations are counted (rank 1 has the same ones). The hot path: keep it small."""
    t = 1 - a
    if frozen[a] or frozen[t] or (mode == GREEDY and t > a):
        return 0, 0, -1, 0, 0
    destroyed = _through_centre(m, a == 0)
    if destroyed == 0:  # nothing through v: no move can score (saves the second count)
        return 0, 0, -1, 0, 0
    created = _through_centre(m, a != 0)
    if mode == GREEDY:
        if created:
            return 0, 0, -1, 0, 0
        score = destroyed
    else:
        score = destroyed - created
    if score <= 0:
        return 0, 0, -1, 0, 0
    return score, _tie(mode, t == orig_rank, m), t, destroyed, created


@njit(cache=True, nogil=True)
def _binary_topology_ok(ranks, orig, i, j, k, vals, ovals, a, m, simple):
    """preserve_topology's test of a binary move of voxel (i, j, k) (rank ``a``, rank-0 block
    mask ``m``): simple for rank ``simple - 1`` (outside the grid belongs to neither rank), and
    _local_ok. Called only for moves that score, apart from the hot path."""
    kept = m if simple == 1 else ~m & _inside27(ranks.shape, i, j, k)
    if not _is_simple(kept):
        return False
    _block(ranks, i, j, k, vals)
    _block(orig, i, j, k, ovals)
    return _local_ok(vals, ovals, a, 1 - a)


@njit(cache=True, nogil=True)
def _score(ranks, orig, i, j, k, vals, ovals, keep, mode, frozen, simple):
    """The best move of voxel (i, j, k): see _best_move."""
    if keep == 1:  # preserve_topology's test comes at the pop (see descent)
        return _binary_move(np.int64(ranks[i, j, k]), _rank0_mask27(ranks, i, j, k),
                            orig[i, j, k], mode, frozen)
    _block(ranks, i, j, k, vals)
    if simple:
        _block(orig, i, j, k, ovals)
    return _best_move(vals, ovals, orig[i, j, k], keep, mode, frozen, simple)


@njit(cache=True, nogil=True)
def _mix(x):
    # splitmix64 finalizer: a seeded, platform-independent tie-break per voxel
    z = x * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True)
def _priority(score, tie, v, seed, mode):
    """Heap key: the score, then the tie-break (_tie), then a seeded hash of the voxel."""
    if mode == GREEDY:  # tie: 0..26, 5 bits above a 26-bit hash
        h = np.int64(_mix(np.uint64(v) ^ seed) >> np.uint64(38))
        return (np.int64(score) << 32) | (np.int64(tie) << 26) | h
    h = np.int64(_mix(np.uint64(v) ^ seed) >> np.uint64(33))  # 31 bits
    return (np.int64(score) << 32) | (np.int64(tie) << 31) | h


# --- a max-heap of (priority, voxel) pairs ----------------------------------------------------


@njit(cache=True, nogil=True)
def _heap_push(pri, vox, size, p, v):
    if size == pri.shape[0]:
        grown_p = np.empty(2 * size + 16, np.int64)
        grown_v = np.empty(2 * size + 16, np.int64)
        grown_p[:size] = pri[:size]
        grown_v[:size] = vox[:size]
        pri, vox = grown_p, grown_v
    c = size
    while c > 0:
        parent = (c - 1) // 2
        if pri[parent] >= p:
            break
        pri[c] = pri[parent]
        vox[c] = vox[parent]
        c = parent
    pri[c] = p
    vox[c] = v
    return pri, vox, size + 1


@njit(cache=True, nogil=True)
def _heap_pop(pri, vox, size):
    p, v = pri[0], vox[0]
    size -= 1
    last_p, last_v = pri[size], vox[size]
    c = 0
    while True:
        child = 2 * c + 1
        if child >= size:
            break
        if child + 1 < size and pri[child + 1] > pri[child]:
            child += 1
        if pri[child] <= last_p:
            break
        pri[c] = pri[child]
        vox[c] = vox[child]
        c = child
    if size > 0:
        pri[c] = last_p
        vox[c] = last_v
    return p, v, size


# --- the phase --------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def descent(ranks, orig, keep, mode, frozen, simple, candidates, seed, log, stats):
    """Run the descent on ``ranks`` in place from the candidate voxels (linear indices).

    ``orig`` holds the input ranks (to prefer undoing changes); ``log`` receives the linear
    index of every voxel moved and is returned (it may grow) with the number of entries.
    ``simple`` non-zero: every move keeps the topology (_is_simple) — of rank ``simple - 1``
    for two ranks (keep == 1), of both ranks involved otherwise — and passes _local_ok.
    """
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    vals = np.empty(27, np.int64)
    ovals = np.empty(27, np.int64)
    rows = np.empty(25, np.int64)
    pri = np.empty(max(16, 2 * candidates.shape[0]), np.int64)
    vox = np.empty(pri.shape[0], np.int64)
    size = 0
    useed = np.uint64(seed)
    for v in candidates:
        i = v // plane
        j = (v // n2) % n1
        k = v % n2
        score, tie, t, _, _ = _score(ranks, orig, i, j, k, vals, ovals, keep, mode, frozen,
                                        simple)
        if t >= 0:
            pri, vox, size = _heap_push(pri, vox, size, _priority(score, tie, v, useed, mode),
                                        v)
    n_log = 0
    while size > 0:
        p, v, size = _heap_pop(pri, vox, size)
        i = v // plane
        j = (v // n2) % n1
        k = v % n2
        score, tie, t, destroyed, created = _score(ranks, orig, i, j, k, vals, ovals, keep,
                                                      mode, frozen, simple)
        if t < 0:
            continue
        q = _priority(score, tie, v, useed, mode)
        if q != p:
            pri, vox, size = _heap_push(pri, vox, size, q, v)
            continue
        # binary preserve_topology: tested here rather than at every scoring, which keeps the
        # hot scoring small. The same moves result: the test reads only v's 26 neighbours, and
        # any change there re-scores v and pushes it again.
        if simple and keep == 1 and not _binary_topology_ok(
                ranks, orig, i, j, k, vals, ovals, np.int64(ranks[i, j, k]),
                _rank0_mask27(ranks, i, j, k), simple):
            continue
        ranks[i, j, k] = t
        stats[MOVES] += 1
        stats[DESTROYED] += destroyed
        stats[CREATED] += created
        if n_log == log.shape[0]:
            grown = np.empty(2 * n_log + 16, np.int64)
            grown[:n_log] = log[:n_log]
            log = grown
        log[n_log] = v
        n_log += 1
        # the moves of the 26 neighbours may have changed
        if keep == 1:
            _rank0_rows5(ranks, i, j, k, rows)
        for x in range(3):
            ii = i - 1 + x
            for y in range(3):
                jj = j - 1 + y
                for z in range(3):
                    kk = k - 1 + z
                    if (x == 1 and y == 1 and z == 1) or not (
                            0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2):
                        continue
                    if keep == 1:
                        a2 = 0 if (rows[(x + 1) * 5 + y + 1] >> (z + 1)) & 1 else 1
                        s2, r2, t2, _, _ = _binary_move(a2, _neighbour_mask(rows, x, y, z),
                                                        orig[ii, jj, kk], mode, frozen)
                    else:
                        s2, r2, t2, _, _ = _score(ranks, orig, ii, jj, kk, vals, ovals, keep,
                                                  mode, frozen, simple)
                    if t2 >= 0:
                        u = (ii * n1 + jj) * n2 + kk
                        pri, vox, size = _heap_push(pri, vox, size,
                                                    _priority(s2, r2, u, useed, mode), u)
    return log, n_log


@njit(cache=True, nogil=True)
def _marked_in_order(mark, out, n):
    """``out[:n]`` (the voxels set in ``mark``, each once) put in increasing order, and ``mark``
    cleared; returns ``n``. Sorted when few, else read back from the marks in order."""
    if 16 * n < mark.shape[0]:
        out[:n] = np.sort(out[:n])
        for t in range(n):
            mark[out[t]] = 0
        return n
    n = 0
    for v in range(mark.shape[0]):
        if mark[v]:
            mark[v] = 0
            out[n] = v
            n += 1
    return n


@njit(cache=True, nogil=True)
def around(points, shape, reach, extra, out, mark):
    """Distinct linear indices of the in-grid voxels p + (a, b, c), a, b, c in ``reach``, for
    the points (linear indices), together with the ``extra`` indices, in increasing order.
    Returns the count written to ``out`` (which must hold ``len(extra) + len(points) *
    len(reach) ** 3`` entries). ``mark``: one zero byte per voxel, a scratch array zero again
    on return (np.union1d's hashing took seconds on millions of indices); the indices found
    are sorted, or, when they are many, read back from the marks in order."""
    n0, n1, n2 = shape
    n = 0
    for p in extra:
        if not mark[p]:
            mark[p] = 1
            out[n] = p
            n += 1
    for p in points:
        i = p // (n1 * n2)
        j = (p // n2) % n1
        k = p % n2
        for a in reach:
            for b in reach:
                for c in reach:
                    ii, jj, kk = i + a, j + b, k + c
                    if 0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2:
                        v = (ii * n1 + jj) * n2 + kk
                        if not mark[v]:
                            mark[v] = 1
                            out[n] = v
                            n += 1
    return _marked_in_order(mark, out, n)


@njit(cache=True, nogil=True)
def prune(ranks, orig, keep, frozen, simple, candidates):
    """Give changed voxels back their input rank while that creates no configuration.

    Run on a well-composed image: each revert keeps it well-composed (nothing is created, and a
    well-composed image has nothing to destroy) and lowers the number of changed voxels, so the
    passes end. Reverting moves a voxel back to the input, so "the input's foreground is kept"
    and "the most important label only grows" hold before and after. ``candidates``: linear
    indices (increasing) of the voxels that may differ from the input. With ``simple`` only
    topology-preserving reverts are made. Returns the reverts.
    """
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    vals = np.empty(27, np.int64)
    reverts = 0
    again = True
    while again:
        again = False
        for v in candidates:
            i = v // plane
            j = (v // n2) % n1
            k = v % n2
            a = np.int64(ranks[i, j, k])
            t = np.int64(orig[i, j, k])
            if a == t or frozen[a] or frozen[t]:
                continue
            _block(ranks, i, j, k, vals)
            created = 0
            if a < keep:
                created += _through_centre(_mask27(vals, a), False)
            if t < keep and created == 0:
                created += _through_centre(_mask27(vals, t), True)
            if created == 0 and simple:
                if keep == 1:
                    created = 0 if _is_simple(_mask27(vals, simple - 1)) else 1
                elif not (_is_simple(_mask27(vals, a)) and _is_simple(_mask27(vals, t))):
                    created = 1
            if created == 0:
                ranks[i, j, k] = t
                reverts += 1
                again = True
    return reverts


# --- polish: exact re-optimisation of small windows ("greedy", two ranks) ----------------------
#
# After the repair, every window W of at most WINDOW pool voxels around a changed voxel is solved
# exactly with the rest of the image fixed: the fewest voxels of W in rank 0 such that no square
# or cube holding a voxel of W is critical (those are the only elements W touches; pool voxels
# are off the grid's border, so the 3x3x3 block of each is in the grid). The current
# assignment is feasible, so the image stays well-composed; only pool voxels change, all of
# input rank 1, so rank 0 still only grows. While the window is solved the flag bits of
# ``ranks`` (above the rank bit) mark the pool, the voxels to revisit and the window itself.

def _elements20():
    """The 8 cubes and 12 squares through the centre of a 3x3x3 block (bit x*9+y*3+z for the
    offset (x-1, y-1, z-1)): ELEMENTS20[e] the 27-bit mask of element e's voxels,
    CRITICAL20[e] the patterns (subsets of it) that make it critical, -1 padded: a cube with
    two opposite corners in the set, or all but two opposite corners (C2); a square with one
    diagonal in and the other out (C1)."""
    def bit(x, y, z):
        return (x + 1) * 9 + (y + 1) * 3 + (z + 1)

    masks, crit = [], []
    for oa in (-1, 0):
        for ob in (-1, 0):
            for oc in (-1, 0):
                corners = [bit(oa + a, ob + b, oc + c) for a in (0, 1) for b in (0, 1)
                           for c in (0, 1)]
                full = sum(1 << c for c in corners)
                pats = []
                for t in range(4):  # corner t and its opposite 7 - t
                    two = (1 << corners[t]) | (1 << corners[7 - t])
                    pats += [two, full & ~two]
                masks.append(full)
                crit.append(pats)
    for d in range(3):
        ax = [e for e in range(3) if e != d]
        for p in (-1, 0):
            for q in (-1, 0):
                corners = []
                for a in (0, 1):
                    for b in (0, 1):
                        off = [0, 0, 0]
                        off[ax[0]], off[ax[1]] = p + a, q + b
                        corners.append(bit(*off))
                masks.append(sum(1 << c for c in corners))
                crit.append([(1 << corners[0]) | (1 << corners[3]),
                             (1 << corners[1]) | (1 << corners[2])] + [-1] * 6)
    corners20 = [[b for b in range(27) if (m >> b) & 1] for m in masks]
    corners20 = [c + [-1] * (8 - len(c)) for c in corners20]
    return np.array(masks, np.int64), np.array(crit, np.int64), np.array(corners20, np.int64)


ELEMENTS20, CRITICAL20, CORNERS20 = _elements20()


def _critical_table():
    """CRIT20[e, code]: 1 if element e is critical with the corners c (CORNERS20[e, c]) of bit c
    of ``code`` in the set (the patterns of CRITICAL20, in local corner bits)."""
    tab = np.zeros((20, 256), np.uint8)
    for e in range(20):
        corners = [b for b in CORNERS20[e] if b >= 0]
        for code in range(1 << len(corners)):
            pat = sum(1 << b for c, b in enumerate(corners) if (code >> c) & 1)
            tab[e, code] = pat in set(CRITICAL20[e].tolist())
    return tab


CRIT20 = _critical_table()
N_CORNERS20 = np.array([8] * 8 + [4] * 12, np.int64)
# CODES20[e]: the codes of CRIT20[e] that are critical, -1 padded (8 for a cube, 2 for a square)
CODES20 = np.array([[c for c in range(256) if CRIT20[e, c]] + [-1] * (8 - int(CRIT20[e].sum()))
                    for e in range(20)], np.int64)
OFFSETS27 = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)],
                     np.int64)


# --- the tables of polish's window build (element codes and forbidden assignments) ----------

def _q9():
    """Q9[s, oy * 2 + oz]: the 2x2 square at (oy, oz) of a 3x3 slab mask s (bit y * 3 + z), as
    the code bits 2 * b + c of its voxels (oy + b, oz + c); a cube of ELEMENTS20 (cube c = its
    offsets (ox, oy, oz) = (c >> 2, (c >> 1) & 1, c & 1) + (-1, -1, -1)) has the local code
    Q9[slab ox, sq] | Q9[slab ox + 1, sq] << 4, its corners in CORNERS20 order."""
    q = np.zeros((512, 4), np.int64)
    for s in range(512):
        for oy in range(2):
            for oz in range(2):
                q[s, oy * 2 + oz] = sum(((s >> ((oy + b) * 3 + oz + c)) & 1) << (2 * b + c)
                                        for b in range(2) for c in range(2))
    return q


def _square_of_cube():
    """SQC[s]: a cube holding square 8 + s of ELEMENTS20; EXT[s, code]: the square's local code
    (corners in CORNERS20 order) from that cube's local code."""
    sqc = np.zeros(12, np.int64)
    ext = np.zeros((12, 256), np.int64)
    for s in range(12):
        bits = [int(b) for b in CORNERS20[8 + s] if b >= 0]
        for c in range(8):
            corners = [int(b) for b in CORNERS20[c]]
            if all(b in corners for b in bits):
                sqc[s] = c
                loc = [corners.index(b) for b in bits]
                break
        for code in range(256):
            ext[s, code] = sum(((code >> t) & 1) << i for i, t in enumerate(loc))
    return sqc, ext


def _forbid_table(nc, codes):
    """FORBID[inw << nc | base] for an element of ``nc`` corners (local codes): ``inw`` the
    window corners, ``base`` the fixed corners of rank 0: bit a set if the assignment a of the
    window corners (bit r of a: the r-th window corner in local order) completes one of the
    critical ``codes``. 0 where ``base`` meets ``inw`` or more than 6 corners are in the window
    (polish leaves those windows)."""
    n = 1 << nc
    inw = np.arange(n * n, dtype=np.int64) >> nc
    base = np.arange(n * n, dtype=np.int64) & (n - 1)
    pop = sum((inw >> i) & 1 for i in range(nc))
    tab = np.zeros(n * n, np.int64)
    for code in codes[codes >= 0]:
        a = np.zeros(n * n, np.int64)
        for i in range(nc):
            rank = sum((inw >> j) & 1 for j in range(i)) if i else 0
            a |= (((int(code) & inw) >> i) & 1) << rank
        ok = ((int(code) & ~inw) == base) & (pop <= 6)
        tab |= np.where(ok, np.left_shift(np.int64(1), a), 0)
    tab[(base & inw) != 0] = 0
    return tab


Q9 = _q9().astype(np.uint8)  # small tables: the window build reads them for every voxel
SQC, EXT = _square_of_cube()
EXT = EXT.astype(np.uint8)
POPCOUNT8 = np.array([bin(i).count("1") for i in range(256)], np.uint8)
# TERNARY8[m] = sum of 3^i over the bits i of m: a cube's (window corners w, fixed rank-0 corners
# z) pair, disjoint, is the index TERNARY8[w] + 2 * TERNARY8[z] < 3^8 of FORBID_CUBE
TERNARY8 = np.array([sum(3 ** i for i in range(8) if (m >> i) & 1) for m in range(256)],
                    np.int64)
_FULL = _forbid_table(8, CODES20[0])  # every cube has the same local codes
FORBID_CUBE = np.zeros(3 ** 8, np.int64)
for _w in range(256):
    _z = np.flatnonzero((np.arange(256) & _w) == 0)
    FORBID_CUBE[TERNARY8[_w] + 2 * TERNARY8[_z]] = _FULL[(_w << 8) | _z]
del _w, _z
FORBID_SQUARE = _forbid_table(4, CODES20[8])  # every square has the same local codes

WINDOW = 15  # pool voxels per window (at most 15: the window index lives in 4 bits)
# rules per depth of _solve_window at most: those of the constraints whose last voxel but one
# is that voxel, elements through it (8 cubes, 8 forbidden assignments at most; 12 squares, 2)
_RULES = 8 * 8 + 12 * 2
POLISH_PASSES = 3
# the polish's seeds by slabs of POLISH_SLAB planes (axis 0), slab t in phase t % POLISH_PHASES:
# the slabs of one phase are (POLISH_PHASES - 1) * POLISH_SLAB >= 2 * WINDOW - 1 planes apart,
# so they may run at the same time (see polish); the result does not depend on the threads
POLISH_SLAB = 15
POLISH_PHASES = 3
_POOL, _DIRTY, _LOC = 2, 4, 4  # flag bits of ranks; window index << _LOC
# bit 3 (EDGE): a pool voxel on the grid's border (polish_flags); its block (_edge_block27) holds
# OUTSIDE for the voxels past the border: not in the pool, and no square or cube through one
# exists, so none constrains a window
EDGE = 8
OUTSIDE = EDGE | 1


# --- which elements can ever constrain a window ---------------------------------------------
#
# Only pool voxels change during the polish, so an element (cube or square) whose pool corners
# can take no assignment that makes it critical, given its other corners, never constrains a
# window: its forbidden assignments are always none. The window build finds the others
# ("live") from each window voxel's own block (_live20_block); until session 8 a per-polish
# pass (polish_live) wrote them into a volume-wide array of words first.

# _HITS[a, m]: the elements of ELEMENTS20 with a voxel among the bits 9 a + (bits of m)
_HITS = np.array([[sum(1 << e for e in range(20) if (int(ELEMENTS20[e]) >> (9 * a)) & m)
                   for m in range(512)] for a in range(3)], np.int64)


@njit(cache=True, nogil=True, inline="always")
def _lowbit(t):
    """Index of the lowest set bit of a nonzero int64 below 2^63."""
    return _cttz(np.uint64(t))


# --- the 3x3x3 block of a window voxel in one go (polish's window build) ---------------------
#
# _gather27 copies the nine rows of 3 (+1) bytes of a 3x3x3 block to the bytes 4 j .. 4 j + 3 of
# a 64-byte scratch array (j = 3 a + b: row (a, b)); _masks27 turns them into bit masks (bit 4 j
# + c, one vector compare each), _compact27 into the 27-bit masks of OFFSETS27 (bit 3 j + c).

_V64 = ir.VectorType(ir.IntType(8), 64)
_I32P = ir.IntType(32).as_pointer()


@intrinsic
def _gather27(typingctx, arr, start, n2, plane, out):
    """out[4 (3 a + b) + c] = arr.flat[start + a * plane + b * n2 + c] for a, b < 3, c < 4
    (C-contiguous one-byte arrays; nine unaligned 4-byte copies; every byte read must be in
    the array)."""
    sig = types.void(arr, types.intp, types.intp, types.intp, out)

    def codegen(context, builder, signature, args):
        src = context.make_array(signature.args[0])(context, builder, args[0]).data
        dst = context.make_array(signature.args[4])(context, builder, args[4]).data
        intp = ir.IntType(64)
        for a in range(3):
            for b in range(3):
                off = builder.add(args[1], builder.add(
                    builder.mul(args[3], ir.Constant(intp, a)),
                    builder.mul(args[2], ir.Constant(intp, b))))
                val = builder.load(builder.bitcast(builder.gep(src, [off]), _I32P), align=1)
                slot = builder.gep(dst, [ir.Constant(intp, 4 * (3 * a + b))])
                builder.store(val, builder.bitcast(slot, _I32P), align=1)
        return context.get_dummy_value()

    return sig, codegen


def _masks_codegen(extra):
    """The codegen of a 64-byte block-mask intrinsic (_masks27, _masks27_live): the bit masks
    (bit i for the byte g = out[i], i < 64) g >= 16 (in the window), window index g >> 4 in
    1..p (before window voxel p), then those of ``extra(cmp)`` (``cmp(op, mask, value)``: the
    vector compare op of g & mask with value, every lane)."""

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        v = builder.load(builder.bitcast(data, _V64.as_pointer()), align=1)

        def splat(x):
            return ir.Constant(_V64, [x] * 64)

        def cmp(op, mask, value):
            return builder.icmp_unsigned(op, builder.and_(v, splat(mask)), splat(value))

        pv = builder.insert_element(ir.Constant(_V64, ir.Undefined),
                                    builder.trunc(args[1], ir.IntType(8)),
                                    ir.Constant(ir.IntType(32), 0))
        pv = builder.shuffle_vector(pv, ir.Constant(_V64, ir.Undefined),
                                    ir.Constant(ir.VectorType(ir.IntType(32), 64), None))
        win = builder.icmp_unsigned(">=", v, splat(16))
        early = builder.icmp_unsigned("<", builder.sub(builder.lshr(v, splat(4)), splat(1)), pv)
        i64 = ir.IntType(64)
        vals = [builder.bitcast(m, i64) for m in (win, early) + tuple(extra(cmp))]
        return context.make_tuple(builder, signature.return_type, vals)

    return codegen


@intrinsic
def _masks27(typingctx, out, p):
    """Bit masks (bit i for the byte g = out[i], i < 64) of a window build: g >= 16 (in the
    window), its window index g >> 4 in 1..p (before window voxel p), (g & 0xF1) == 0 (of
    rank 0, not in the window), (g & 0xF2) == 2 (in the pool, not in the window)."""
    sig = types.UniTuple(types.int64, 4)(out, types.intp)
    return sig, _masks_codegen(lambda cmp: (cmp("==", 0xF1, 0), cmp("==", 0xF2, 2)))


@intrinsic
def _masks27_live(typingctx, out, p):
    """_masks27(out, p)'s first two masks (in the window, before p in it), then those of
    rank 1 (g & 1), in the pool (g & 2: off the pool g is 0 / 1 / OUTSIDE) and past the
    grid's border ((g & (EDGE | 2)) == EDGE: OUTSIDE; an EDGE voxel is in the pool)."""
    sig = types.UniTuple(types.int64, 5)(out, types.intp)
    return sig, _masks_codegen(lambda cmp: (cmp("!=", 1, 0), cmp("!=", 2, 0),
                                            cmp("==", EDGE | 2, EDGE)))


@intrinsic
def _popcount64(typingctx, x):
    """The set bits of an int64 (all 64, the sign bit too)."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])

    return sig, codegen


@intrinsic
def _highbit64(typingctx, x):
    """Index of the highest set bit of a nonzero int64."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        lz = builder.ctlz(args[0], ir.Constant(ir.IntType(1), 1))
        return builder.sub(ir.Constant(ir.IntType(64), 63), lz)

    return sig, codegen


if config.DISABLE_JIT:  # pure Python (coverage runs): the same results, from numpy

    def _highbit64(x):  # noqa: F811
        return int(x).bit_length() - 1

    def _popcount64(x):  # noqa: F811
        return bin(int(x) & 0xFFFFFFFFFFFFFFFF).count("1")

    def _gather27(arr, start, n2, plane, out):  # noqa: F811
        f = arr.reshape(-1)
        for a in range(3):
            for b in range(3):
                o = start + a * plane + b * n2
                out[4 * (3 * a + b):4 * (3 * a + b) + 4] = f[o:o + 4]

    def _masks27_live(out, p):  # noqa: F811
        g = out.astype(np.int64)
        w = 1 << np.arange(64, dtype=object)
        return tuple(int(w[m].sum()) for m in (g >= 16, ((g >> 4) >= 1) & ((g >> 4) <= p),
                                               (g & 1) != 0, (g & 2) != 0,
                                               (g & (EDGE | 2)) == EDGE))

    def _masks27(out, p):  # noqa: F811
        g = out.astype(np.int64)
        w = 1 << np.arange(64, dtype=object)
        return tuple(int(w[m].sum()) for m in (g >= 16, ((g >> 4) >= 1) & ((g >> 4) <= p),
                                               (g & 0xF1) == 0, (g & 0xF2) == 2))


@njit(cache=True, nogil=True, inline="always")
def _compact27(x):
    """The bits 4 j + c (j < 9, c < 3) of x as the bits 3 j + c."""
    x &= 0x777777777
    x = (x & 0x0707070707) | ((x >> 1) & 0x3838383838)
    x = (x & 0x003F003F003F003F) | ((x >> 2) & 0x0FC00FC00FC00FC0)
    x = (x & 0x00000FFF00000FFF) | ((x >> 4) & 0x00FFF00000FFF000)
    return (x & 0xFFFFFF) | ((x >> 8) & 0xFFFFFF000000)


@njit(cache=True, nogil=True)
def _edge_block27(flat, v, n2, plane, out):
    """_block27 of a voxel on the grid's border: OUTSIDE for the voxels past it."""
    i, j, k = _ijk(v, plane, n2)
    n0 = flat.size // plane
    n1 = plane // n2
    for a in range(3):
        for b in range(3):
            for c in range(3):
                x, y, z = i + a - 1, j + b - 1, k + c - 1
                inside = 0 <= x < n0 and 0 <= y < n1 and 0 <= z < n2
                out[4 * (3 * a + b) + c] = (flat[x * plane + y * n2 + z] if inside
                                            else OUTSIDE)
            out[4 * (3 * a + b) + 3] = 0


@njit(cache=True, nogil=True)
def _block27(flat, v, n2, plane, out):
    """_gather27 of the 3x3x3 block around v (out[36:] stays as it was); the last block of the
    array, whose fourth bytes would be past its end, byte by byte; a voxel flagged EDGE (on
    the grid's border) by _edge_block27."""
    if flat[v] & EDGE:
        _edge_block27(flat, v, n2, plane, out)
        return
    start = v - plane - n2 - 1
    if v + plane + n2 + 2 < flat.size:
        _gather27(flat, start, n2, plane, out)
    else:
        for j in range(9):
            for c in range(3):
                out[4 * j + c] = flat[start + (j // 3) * plane + (j % 3) * n2 + c]
            out[4 * j + 3] = 0


# Q9B[s]: the four codes Q9[s, sq] of a 3x3 slab mask s, in bytes sq (their low 4 bits)
Q9B = np.array([sum(int(Q9[m, q]) << (8 * q) for q in range(4)) for m in range(512)], np.int64)


@njit(cache=True, nogil=True, inline="always")
def _cube_codes(m):
    """The local codes of the 8 cubes of ELEMENTS20 in the voxels of the 27-bit mask m, cube c
    in byte c (Q9: the low 4 bits from its first slab, the high 4 from the next)."""
    a = Q9B[m & 511]
    b = Q9B[(m >> 9) & 511]
    return a | (b << 32) | ((b | (Q9B[m >> 18] << 32)) << 4)


# --- which elements through a window voxel can ever be critical, from its block -------------
#
# An element whose pool corners can take no assignment that makes it critical (its other
# corners as they are) never constrains a window (only pool voxels change). _live20_block finds
# the others among the 20 elements through a voxel from the local codes (_cube_codes) of its
# corners that may be rank 0 / rank 1, 8 cubes at a time (one byte each): cube c is live if
# some pattern of it (two opposite corners of one rank, the other six of the other) is
# allowed; the square of normal d through the centre that is a face of cube c, at the cube's
# corners _SQ_DIAG1 / _SQ_DIAG2 (its diagonals), if one diagonal may be rank 0 and the other
# rank 1. The squares of normal d are the faces of the cubes _SQ_CUBES[d] (in square order).

_B7 = np.uint64(0x7F7F7F7F7F7F7F7F)
_B8 = np.uint64(0x8080808080808080)
_BYTE_BITS = np.uint64(0x0102040810204080)  # bit 7 of byte i -> bit 56 + i (see _byte_flags)
_CUBE_OPP = np.array([sum(((1 << t) | (1 << (7 - t))) << (8 * c) for c in range(8))
                      for t in range(4)], np.uint64)


def _square_diagonals():
    d1 = np.zeros(3, np.uint64)
    d2 = np.zeros(3, np.uint64)
    for d in range(3):
        ea, eb = [4 >> a for a in range(3) if a != d]
        m1 = m2 = 0
        for c in range(8):
            centre = 7 - c  # the centre voxel's corner in cube c
            m1 |= ((1 << centre) | (1 << (centre ^ ea ^ eb))) << (8 * c)
            m2 |= ((1 << (centre ^ ea)) | (1 << (centre ^ eb))) << (8 * c)
        d1[d], d2[d] = m1, m2
    return d1, d2


_SQ_DIAG1, _SQ_DIAG2 = _square_diagonals()
# _SQ_CUBES[d, s]: the cube (its offset + 1 along d is 1) whose face is square 8 + 4 d + s
_SQ_CUBES = np.array([[4 + s for s in range(4)], [(s >> 1) * 4 + 2 + (s & 1) for s in range(4)],
                      [(s >> 1) * 4 + (s & 1) * 2 + 1 for s in range(4)]], np.int64)


_OPP0, _OPP1, _OPP2, _OPP3 = (np.uint64(x) for x in _CUBE_OPP)
_SQA0, _SQA1, _SQA2 = (np.uint64(x) for x in _SQ_DIAG1)
_SQB0, _SQB1, _SQB2 = (np.uint64(x) for x in _SQ_DIAG2)
_U7 = np.uint64(7)
_U56 = np.uint64(56)


@njit(cache=True, nogil=True, inline="always")
def _zero_bytes(y):
    """Bit 7 of each byte of the uint64 y that is 0 (exact: no carry between bytes)."""
    return ~(((y & _B7) + _B7) | y) & _B8


@njit(cache=True, nogil=True, inline="always")
def _both_ways(n0, n1, a, b):
    """_zero_bytes of the patterns "a may be rank 0 and b rank 1" or the other way round
    (``n0`` / ``n1``: the corners that may not be rank 0 / rank 1)."""
    return _zero_bytes((n0 & a) | (n1 & b)) | _zero_bytes((n1 & a) | (n0 & b))


@njit(cache=True, nogil=True, inline="always")
def _gather8(f):
    """Bit i set if bit 8 i + 7 of f is (the other bits of f 0)."""
    return np.int64(((f >> _U7) * _BYTE_BITS) >> _U56)


@njit(cache=True, nogil=True, inline="always")
def _live20_block(may0, may1):
    """Bit e set if element e of ELEMENTS20 can be made critical by some assignment of its
    pool corners: ``may0`` / ``may1`` the cube codes (_cube_codes) of the block's voxels that
    may be rank 0 (pool, or of rank 0) / rank 1 (pool, or of rank 1)."""
    n0 = ~np.uint64(may0)  # (the corners that may not be rank 0)
    n1 = ~np.uint64(may1)
    m = _gather8(_both_ways(n0, n1, _OPP0, ~_OPP0) | _both_ways(n0, n1, _OPP1, ~_OPP1)
                 | _both_ways(n0, n1, _OPP2, ~_OPP2) | _both_ways(n0, n1, _OPP3, ~_OPP3))
    # the squares of normal d: faces of the cubes _SQ_CUBES[d] (4-7; 2, 3, 6, 7; 1, 3, 5, 7)
    f = _gather8(_both_ways(n0, n1, _SQA0, _SQB0))
    m |= ((f >> 4) & 15) << 8
    f = _gather8(_both_ways(n0, n1, _SQA1, _SQB1))
    m |= (((f >> 2) & 3) | ((f >> 4) & 12)) << 12
    f = _gather8(_both_ways(n0, n1, _SQA2, _SQB2))
    m |= (((f >> 1) & 1) | ((f >> 2) & 2) | ((f >> 3) & 4) | ((f >> 4) & 8)) << 16
    return m


if config.DISABLE_JIT:  # pure Python (coverage runs): from the definition

    def _live20_block(may0, may1):  # noqa: F811
        m = 0
        for e in range(20):
            c = e if e < 8 else int(SQC[e - 8])
            c0, c1 = (int(may0) >> (8 * c)) & 255, (int(may1) >> (8 * c)) & 255
            if e >= 8:
                c0, c1 = int(EXT[e - 8, c0]), int(EXT[e - 8, c1])
            k = 8 if e < 8 else 4
            for code in CODES20[e]:
                code = int(code)
                if code >= 0 and (code & ~c0) == 0 and (~code & ((1 << k) - 1) & ~c1) == 0:
                    m |= 1 << e
        return m


# byte of _gather27's scratch of each bit b of OFFSETS27
NIBBLE27 = np.array([4 * (b // 3) + b % 3 for b in range(27)], np.int64)
# CORNERS20 as those bytes (-1 padded)
CORNERS20_NIB = np.where(CORNERS20 >= 0, NIBBLE27[np.maximum(CORNERS20, 0)], -1)


@njit(cache=True, nogil=True)
def _critical20(e, pat):
    """Whether the pattern ``pat`` (27-bit, within ELEMENTS20[e]) makes element e critical."""
    for c in range(8):
        if CRITICAL20[e, c] == pat:
            return True
    return False


@njit(cache=True, nogil=True, inline="always")
def _solve_window(n, best, no0, no1, nz, zm, zlo, inany, rmask, rval, rset, rn, forced, cover,
                  ms):
    """Depth-first branch and bound over x[0..n-1] (1 = rank 0), 0 tried first: the first
    assignment, in that order, of the fewest ones, if fewer than ``best``, allowed by every
    constraint. Bit d of ``no0`` / ``no1`` set if x[d] may not be 0 / 1 (the elements with one
    window voxel). The constraints (elements with several window voxels, each forbidding some
    assignments of them) come from polish's window build as rules, by the depth they are
    looked at: each forbidden assignment a of a constraint with last window voxel u is looked
    at once the voxels before u are set, at the depth d of the constraint's last voxel but one
    (``rmask/rval/rset[d * _RULES + i]``, i < ``rn[d]``): if the ones of x[0..d] & ``rmask`` ==
    ``rval`` (a's ones among the constraint's other voxels), u may not take a's value: ``rset``
    joins the voxels that may only be 1 (bits 0-15) / 0 (bits 16-31) (``ms``, one word per
    depth); a voxel that may be neither, or one set against them, prunes. ``inany``: the
    voxels in some constraint; the ``nz`` constraints that forbid all their voxels 0, as voxel
    masks ``zm[:nz]`` ordered by ``zlo[:nz]`` = first voxel << 3 | 7 - voxels (increasing;
    equal keys in listing order). Returns the cost found, or ``best`` if none, the nodes
    visited (values tried) and the assignment found (bit d: x[d]; 0 if none); the other
    arguments are scratch.

    The search visits the assignments in the order of plain enumeration and leaves out only
    subtrees that hold no assignment allowed by every constraint with fewer ones than the best
    found so far, so what it finds does not depend on the bounds (the first of the fewest
    ones, as tests/reference_descent.py's ref_polish enumerates):
    * ``forced[d]``: a lower bound on the ones among x[d..n-1] of any assignment allowed by
      the constraints within x[d..n-1]: the voxels that may only be 1 and a packing of
      disjoint constraints that forbid all their voxels 0 (``cover[d]``: their voxels, with
      every voxel before d); the voxels that may only be 1 outside ``cover[d + 1]`` add one
      each; a window whose forced[0] reaches ``best`` is not searched;
    * a voxel in no constraint is 0: every assignment of the fewest ones has it 0;
    * a voxel the rules leave one value is tried with that one only.
    The window voxels come in increasing linear index, as the enumeration's order."""
    # fix1 / fix0: the voxels that may only be 1 / 0
    fix1 = no0 & ~no1
    fix0 = no1 & ~no0
    # a voxel in no constraint is 0 in every assignment of the fewest ones (if it may be 0)
    fix0 |= ((1 << n) - 1) & ~inany & ~fix1
    # forced[d]: the voxels of x[d..n-1] that may only be 1, plus a packing of disjoint
    # constraints within x[d..n-1] that forbid all their voxels 0 and hold none of those (each
    # needs a one of its own), grown from d = n - 1 down: at d, those whose first voxel is d,
    # smaller first, if disjoint from the packing of d + 1
    forced[n] = 0
    cover[n] = (1 << n) - 1
    used = 0
    lb = 0
    q = nz - 1
    for d in range(n - 1, -1, -1):
        if (fix1 >> d) & 1:
            used |= 1 << d
            lb += 1
        while q >= 0 and zlo[q] >= d << 3:
            if (zm[q] & used) == 0:
                used |= zm[q]
                lb += 1
            q -= 1
        forced[d] = lb
        cover[d] = used | ((1 << d) - 1)
    if forced[0] >= best:  # no assignment has fewer ones
        return best, 0, 0
    # the assignment as a bit mask X (bit d: x[d]; those past the depth d tried are 0);
    # ms[d]: the voxels that may only be 1 (bits 0-15) / 0 (bits 16-31) after depth d - 1;
    # a depth whose voxel may take one value only tries that one (``one``: the depths up to d
    # with no other value left)
    m = fix1 | (fix0 << 16)
    ms[0] = m
    d = 0
    X = m & 1
    one = (m | (m >> 16)) & 1
    found = best
    found_x = 0
    nodes = 0
    while True:
        nodes += 1
        xm = X & ((2 << d) - 1)  # the ones of x[0..d] (x[d]: a value it may take)
        c = _popcount64(xm)
        if c + forced[d + 1] < found:
            ms_ = ms[d]
            for q in range(d * _RULES, d * _RULES + rn[d]):
                if (xm & rmask[q]) == rval[q]:
                    ms_ |= rset[q]
            t = ms_ & ~cover[d + 1]  # (bits 0-14: the voxels that may only be 1)
            if ((ms_ & (ms_ >> 16) & 0xFFFF) == 0
                    and c + forced[d + 1] + _popcount64(t & 0x7FFF) < found):
                if d == n - 1:
                    found = c
                    found_x = xm
                else:
                    ms[d + 1] = ms_
                    d += 1
                    m1 = (ms_ >> d) & 1
                    X |= m1 << d
                    one |= (m1 | ((ms_ >> (d + 16)) & 1)) << d
                    continue
        # the next value: 1 at the last depth up to d still at 0 with 1 left, the depths past
        # it cleared
        z = ~(X | one) & ((2 << d) - 1)
        if z == 0:
            return found, nodes, found_x
        d = _highbit64(z)
        X = (X & ((1 << d) - 1)) | (1 << d)
        one &= (1 << d) - 1


@njit(cache=True, nogil=True)
def polish(ranks, pool, lo, hi, window, stats, slab, phases):
    """One pass of the exact re-solve of windows of the well-composed two-rank image ``ranks``
    (uint8 0/1, its flag bits set by :func:`polish_flags`) over the seeds ``pool[lo:hi]``.

    ``pool``: increasing linear indices of the voxels that may take either rank, all of input
    rank 1, those on the grid's border flagged EDGE (:func:`polish_flags`; their blocks are
    read by _edge_block27, the voxels past the border as OUTSIDE: no square or cube through
    one exists, so none constrains a window); the changed voxels among them. In pool order,
    every seed that changed and is not in a window solved without gain since it last changed
    seeds a window: itself, then pool voxels
    by breadth-first search over 26-neighbours (in increasing offset order), up to ``window``
    voxels (which may lie outside ``pool[lo:hi]``). Windows holding one changed voxel are
    skipped (``prune`` covers them), and so are windows with an element holding more than 6
    window voxels. The voxels an improvement changed seed again (later in this pass when they
    come later among the seeds). A window reads the voxels within ``window`` planes (along
    axis 0) of its seed and writes those within ``window - 1``: calls whose seeds are
    ``2 * window - 1`` planes apart or more may run at the same time (nogil; see
    repair._polish_windows). ``stats``: windows solved (+= ), and with a 4th entry the search
    nodes.

    The seeds' order of a pass (repair._polish_windows): by slabs of ``slab`` planes along
    axis 0, slab t in phase t % ``phases``, phase by phase, then slab by slab, then in pool
    order; ``pool[lo:hi]``: whole slabs. A seed in a window solved without gain since it last
    changed is skipped (its turn is then taken: the window clears its "to revisit" flag if
    its turn in that order is still to come this pass; one whose turn is past seeds in the
    next pass), so nothing is left to clear between passes. The window build reads each
    window voxel's 3x3x3 block in one go (_block27) and looks only at the elements through it
    that some assignment of their pool corners makes critical (_live20_block, from that
    block: only pool voxels change). Returns the voxels saved.
    """
    n0, n1, n2 = ranks.shape
    flat = ranks.reshape(-1)
    plane = n1 * n2
    offs = np.empty(27, np.int64)
    for b in range(27):
        offs[b] = OFFSETS27[b, 0] * plane + OFFSETS27[b, 1] * n2 + OFFSETS27[b, 2]
    W = np.empty(window, np.int64)
    me = 20 * window
    zm = np.empty(me, np.int64)
    zlo = np.empty(me, np.int64)
    loc = np.empty(8, np.int64)  # a constraint's window voxels
    rmask = np.empty(_RULES * window, np.int64)  # _solve_window's rules, _RULES per depth
    rval = np.empty(_RULES * window, np.int64)
    rset = np.empty(_RULES * window, np.int64)
    rn = np.zeros(window, np.int64)
    cover = np.zeros(window + 1, np.int64)
    ms = np.zeros(window + 1, np.int64)
    forced = np.zeros(window + 1, np.int64)
    locb = np.zeros(64, np.uint8)  # the bytes of a window voxel's 3x3x3 block (_block27)
    gain = 0
    span = slab * plane  # voxels per slab of the seeds' order
    if lo < hi:  # (the window body keeps the indentation it had inside the pass loop)
        for s in pool[lo:hi]:
            f = np.int64(flat[s])  # int64: pure Python (NUMBA_DISABLE_JIT) must not wrap
            if (f & 1) != 0 or (f & _DIRTY) == 0:
                continue
            flat[s] = f & (255 ^ _DIRTY)
            ts = s // span  # the seed's slab: its voxels are ts * span .. t1 - 1
            t0 = ts * span
            t1 = t0 + span
            ks = (ts % phases) * n0 + ts  # the slab's rank in the order
            # the window: breadth-first over pool voxels
            flat[s] |= 1 << _LOC
            W[0] = s
            n = 1
            head = 0
            c0 = 1
            while head < n and n < window:
                v = W[head]
                head += 1
                _block27(flat, v, n2, plane, locb)
                _, _, _, todo = _masks27(locb, 0)
                todo = _compact27(todo)  # its pool neighbours not in the window yet
                while todo and n < window:
                    b = _lowbit(todo)
                    todo &= todo - 1
                    u = v + offs[b]
                    g = np.int64(flat[u])
                    n += 1
                    flat[u] = g | (n << _LOC)
                    W[n - 1] = u
                    c0 += 1 - (g & 1)
            if c0 <= 1:
                for p in range(n):
                    flat[W[p]] &= 15
                continue
            # window voxels in increasing linear index
            for p in range(1, n):
                key = W[p]
                q = p - 1
                while q >= 0 and W[q] > key:
                    W[q + 1] = W[q]
                    q -= 1
                W[q + 1] = key
            for p in range(n):
                flat[W[p]] = (flat[W[p]] & 15) | ((p + 1) << _LOC)
            # the elements through window voxels, each listed by its first window voxel, as
            # the assignments of its window voxels that make it critical
            rn[:n] = 0
            nz = 0
            inany = 0
            no0 = 0  # the window voxels that may not be 0 / 1 (elements of one window voxel)
            no1 = 0
            wide = False
            for p in range(n):
                v = W[p]
                # its 3x3x3 block: in the window (window index - 1 of bit b: locb[NIBBLE27[b]]
                # >> 4, minus 1), before p in it, or of rank 0 outside it
                _block27(flat, v, n2, plane, locb)
                wm, earlier, one, inpool, out = _masks27_live(locb, p)
                earlier = _compact27(earlier)
                lv = 0xFFFFF & ~(_HITS[0, earlier & 511] | _HITS[1, (earlier >> 9) & 511]
                                 | _HITS[2, earlier >> 18])  # with an earlier window voxel: done
                if out:  # on the grid's border: no element through a voxel past it
                    out = _compact27(out)
                    lv &= ~(_HITS[0, out & 511] | _HITS[1, (out >> 9) & 511]
                            | _HITS[2, out >> 18])
                if lv == 0:
                    continue
                # the elements that may constrain (some assignment of their pool corners makes
                # them critical)
                # (cube codes pick bits of the mask: those of a & ~b are codes(a) & ~codes(b))
                c1 = _cube_codes(_compact27(one))
                cp = _cube_codes(_compact27(inpool))
                lv &= _live20_block(cp | ~c1, cp | c1)
                if lv == 0:
                    continue
                # the local codes of the cubes (those of the squares: from a cube's, EXT) in the
                # window and of rank 0 outside it, then the forbidden assignments of each element
                # by one table look-up
                cw = _cube_codes(_compact27(wm))
                cz = ~c1 & ~cw
                while lv:
                    e = _lowbit(lv)
                    lv &= lv - 1
                    c = e if e < 8 else SQC[e - 8]
                    if e < 8:
                        inw = (cw >> (8 * c)) & 255
                        forbid = FORBID_CUBE[TERNARY8[inw] + 2 * TERNARY8[(cz >> (8 * c)) & 255]]
                    else:
                        inw = np.int64(EXT[e - 8, (cw >> (8 * c)) & 255])
                        forbid = FORBID_SQUARE[(inw << 4)
                                               | np.int64(EXT[e - 8, (cz >> (8 * c)) & 255])]
                    k = _popcount64(inw)
                    if k > 6:  # 2^k assignments do not fit the mask: leave the window
                        wide = True
                        break
                    if forbid == 0:
                        continue
                    if k == 1:
                        no0 |= (forbid & 1) << p
                        no1 |= (forbid >> 1) << p
                        continue
                    # its window voxels (window indices, increasing)
                    r = 0
                    t = inw
                    vm = 0
                    sec = 0
                    u = 0
                    while t:
                        i = _lowbit(t)
                        t &= t - 1
                        sec = u
                        u = (np.int64(locb[CORNERS20_NIB[e, i]]) >> _LOC) - 1
                        loc[r] = u
                        vm |= 1 << u
                        r += 1
                    inany |= vm
                    # its rules (see _solve_window): forbidden assignment a (bit r: x of
                    # loc[r]), looked at depth sec, on the last voxel u
                    m = vm & ~(1 << u)
                    top = 1 << (k - 1)
                    for h in range(0, 1 << k, 8):  # (bytes: no overflow in pure Python)
                        t = (forbid >> h) & 255
                        while t:
                            a = h + _popcount64((t & -t) - 1)
                            t &= t - 1
                            v = 0
                            for r in range(k - 1):
                                v |= ((a >> r) & 1) << loc[r]
                            q = sec * _RULES + rn[sec]
                            rn[sec] += 1
                            rmask[q] = m
                            rval[q] = v
                            rset[q] = (1 << (u + 16)) if a & top else (1 << u)
                    # those that forbid all their voxels 0, by first voxel, then size
                    # descending (insertion: they come in order of first voxel)
                    if forbid & 1:
                        key = (loc[0] << 3) | (7 - k)
                        q = nz
                        while q > 0 and zlo[q - 1] > key:
                            zm[q] = zm[q - 1]
                            zlo[q] = zlo[q - 1]
                            q -= 1
                        zm[q] = vm
                        zlo[q] = key
                        nz += 1
                if wide:
                    break
            if wide:
                for p in range(n):
                    flat[W[p]] &= 15
                continue
            best, nodes, best_x = _solve_window(n, c0, no0, no1, nz, zm, zlo, inany, rmask,
                                                rval, rset, rn, forced, cover, ms)
            stats[0] += 1
            if stats.shape[0] > 3:
                stats[3] += nodes
            for p in range(n):
                flat[W[p]] &= 15
            if best < c0:
                for p in range(n):
                    g = np.int64(flat[W[p]])
                    b = (best_x >> p) & 1
                    if (g & 1) == b:  # changed: seeds again
                        flat[W[p]] = (g & (_POOL | EDGE)) | (1 - b) | _DIRTY
                gain += c0 - best
            else:  # solved without gain: its voxels whose turn is still to come are done
                for p in range(n):
                    u = W[p]
                    g = np.int64(flat[u])
                    if (g & _DIRTY) == 0:
                        continue
                    if t0 <= u < t1:
                        ahead = u > s
                    else:
                        tu = u // span
                        ahead = (tu % phases) * n0 + tu > ks
                    if ahead:
                        flat[u] = g & (255 ^ _DIRTY)
    return gain


@njit(cache=True, nogil=True)
def polish_flags(ranks, pool, lo, hi, mode):
    """The flag bits of :func:`polish` on the voxels ``pool[lo:hi]`` (increasing linear
    indices): ``mode`` 0 sets them up (in the pool; to revisit if of rank 0; EDGE if on the
    grid's border, one division per grid row met), 2 clears every flag (the end)."""
    n2 = ranks.shape[2]
    flat = ranks.reshape(-1)
    row_lo = 0
    row_end = -1
    inner = False
    for s in pool[lo:hi]:
        if mode == 0:
            if s >= row_end:  # a new grid row (s increases)
                row_lo, row_end, inner = _row_of(s, ranks.shape)
            edge = not (inner and 0 < s - row_lo < n2 - 1)
            flat[s] |= _POOL | (_DIRTY if flat[s] == 0 else 0) | (EDGE if edge else 0)
        else:
            flat[s] &= 1


# the corners (bit a*4+b*2+c) of the square of N(p) with normal axis d, in increasing bit: the
# diagonals are (0, 3) and (1, 2)
FACE_CORNERS = np.array([[0, 1, 2, 3], [0, 1, 4, 5], [0, 2, 4, 6]], np.int64)


@njit(cache=True, nogil=True)
def critical_voxels(ranks, origins):
    """The rank-1 voxels of the critical squares and cubes of J(p) for the origins ``p``
    (linear indices) of a two-rank image, each once, in increasing linear index (sorted, no
    scratch volume)."""
    out = critical_voxels_raw(ranks, origins)
    return _sorted_distinct(out)


def _corner_table():
    """CORNERS[t, code]: the corners (bit a*4+b*2+c) of rank 1 in the critical squares and
    cubes of J(p), ``code`` the corners of rank 0 (bit a*4+b*2+c: voxel p + (a, b, c)), ``t``
    the axes along which J(p) is inside the grid (bit 2: axis 0, 1: axis 1, 0: axis 2; the
    corners outside are never of rank 0)."""
    code = np.arange(256)
    corner = np.arange(8)
    table = np.zeros((8, 256), np.uint8)
    for t in range(8):
        out = (((corner >> 2) & 1) & ~(t >> 2)) | (((corner >> 1) & 1) & ~(t >> 1)) \
            | ((corner & 1) & ~t)
        inside = int(((out & 1) == 0) @ (1 << corner))
        hit = np.zeros(256, np.int64)
        if inside == 255:
            for c in range(4):  # the cube: two opposite corners of one rank, six of the other
                two = (1 << c) | (1 << (7 - c))
                hit[(code == two) | (code == 255 - two)] = 255
        for d in range(3):  # the square of J(p) with normal axis d
            c0, c1, c2, c3 = FACE_CORNERS[d]
            face = (1 << c0) | (1 << c1) | (1 << c2) | (1 << c3)
            if inside & face == face:
                sq = code & face
                hit[(sq == (1 << c0) | (1 << c3)) | (sq == (1 << c1) | (1 << c2))] |= face
        table[t] = hit & ~code & inside
    return table


CORNERS = _corner_table()


@njit(cache=True, nogil=True)
def _critical_corners(flat, p, i, j, k, shape):
    """The corners (bit a*4+b*2+c: voxel p + (a, b, c)) of rank 1 in the critical squares and
    cubes of J(p), p = (i, j, k) (linear index p), of a two-rank image (CORNERS)."""
    n0, n1, n2 = shape
    plane = n1 * n2
    if i + 1 < n0 and j + 1 < n1 and k + 1 < n2:
        q = p + plane
        code = (np.int64(flat[p] == 0) | (np.int64(flat[p + 1] == 0) << 1)
                | (np.int64(flat[p + n2] == 0) << 2) | (np.int64(flat[p + n2 + 1] == 0) << 3)
                | (np.int64(flat[q] == 0) << 4) | (np.int64(flat[q + 1] == 0) << 5)
                | (np.int64(flat[q + n2] == 0) << 6) | (np.int64(flat[q + n2 + 1] == 0) << 7))
        return np.int64(CORNERS[7, code])
    t = (np.int64(i + 1 < n0) << 2) | (np.int64(j + 1 < n1) << 1) | np.int64(k + 1 < n2)
    code = 0
    for c in range(8):
        a, b, d = (c >> 2) & 1, (c >> 1) & 1, c & 1
        if i + a < n0 and j + b < n1 and k + d < n2 and flat[p + a * plane + b * n2 + d] == 0:
            code |= 1 << c
    return np.int64(CORNERS[t, code])


@njit(cache=True, nogil=True, inline="always")
def _ijk(p, plane, n2):
    """(i, j, k) of linear index p in a grid of ``plane`` = n1 * n2 voxels a plane (scalars
    only: an array passed to an inline helper costs reference counting on every call)."""
    i = p // plane
    r = p - i * plane
    j = r // n2
    return i, j, r - j * n2


@njit(cache=True, nogil=True)
def critical_voxels_raw(ranks, origins):
    """:func:`critical_voxels` unsorted, repeats allowed."""
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    out = np.empty(8 * origins.shape[0], np.int64)
    n = 0
    flat = ranks.reshape(-1)
    for p in origins:
        i, j, k = _ijk(p, plane, n2)
        hit = _critical_corners(flat, p, i, j, k, ranks.shape)
        for t in range(8):
            if (hit >> t) & 1:
                out[n] = p + ((t >> 2) & 1) * plane + ((t >> 1) & 1) * n2 + (t & 1)
                n += 1
    return out[:n]


@njit(cache=True, nogil=True)
def critical_voxels_bits(ranks, origins, bits):
    """The voxels of :func:`critical_voxels` set in ``bits`` (uint64, one bit per voxel, see
    :func:`bits_union`; read back by :func:`bits_take`): the polish pool starts from them.
    Writes only the words of the voxels of the origins' planes and the next plane. Returns
    the bits it set that were not set yet."""
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    offsets = np.array([0, 1, n2, n2 + 1, plane, plane + 1, plane + n2, plane + n2 + 1],
                       np.int64)  # of corner a*4+b*2+c
    n = 0
    flat = ranks.reshape(-1)
    for p in origins:
        i, j, k = _ijk(p, plane, n2)
        hit = np.uint64(_critical_corners(flat, p, i, j, k, ranks.shape))
        while hit != 0:
            v = p + offsets[_cttz(hit)]
            hit &= hit - _U1
            w = v >> 6
            x = bits[w]
            y = x | (_U1 << np.uint64(v & 63))
            bits[w] = y
            n += x != y
    return n


@njit(cache=True, nogil=True)
def bits_take(bits, lo, hi, n):
    """The voxels set in the words ``lo`` to ``hi`` of ``bits``, at most ``n``, in increasing
    linear index; those words are zero again on return."""
    out = np.empty(n, np.int64)
    n = 0
    for w in range(lo, hi + 1):
        x = bits[w]
        if x != 0:
            bits[w] = 0
            while x != 0:
                out[n] = 64 * w + _cttz(x)
                n += 1
                x &= x - _U1
    return out[:n]


@njit(cache=True, nogil=True)
def bits_union(a, b, bits):
    """The distinct values of ``a`` and ``b`` (linear indices, any order, repeats allowed) in
    increasing order, from one scratch bit per voxel: ``bits`` (uint64, zero, one bit per
    voxel) is set at every value, then read back word by word between the lowest and the
    highest word set, and is zero again on return. An eighth of the memory of a byte per voxel
    (it stays in cache) and no sort: several times faster than a byte per voxel and a sort
    (session 6)."""
    lo = bits.shape[0]
    hi = -1
    for t in range(a.shape[0] + b.shape[0]):
        v = a[t] if t < a.shape[0] else b[t - a.shape[0]]
        w = v >> 6
        bits[w] |= _U1 << np.uint64(v & 63)
        lo = min(lo, w)
        hi = max(hi, w)
    return bits_take(bits, lo, hi, a.shape[0] + b.shape[0])


@njit(cache=True, nogil=True)
def bits_with(bits, a, n):
    """The voxels set in ``bits`` (``n`` of them) and those of ``a`` (linear indices, any
    order, repeats allowed), each once, in increasing linear index; ``bits`` is zero again
    on return."""
    for v in a:
        bits[v >> 6] |= _U1 << np.uint64(v & 63)
    return bits_take(bits, 0, bits.shape[0] - 1, n + a.shape[0])


@njit(cache=True, nogil=True, inline="always")
def _row_of(v, shape):
    """(row_lo, row_end, ok) of the grid row holding voxel v (linear index): its first voxel,
    the one after its last, and whether the row is off the grid's border (its voxels off the
    border are then those with 0 < v - row_lo < n2 - 1)."""
    n0, n1, n2 = shape
    r = v // n2
    row_lo = r * n2
    row_end = row_lo + n2
    i = r // n1
    j = r - i * n1
    ok = 0 < i < n0 - 1 and 0 < j < n1 - 1
    return row_lo, row_end, ok


@njit(cache=True, nogil=True)
def bits_sets(bits, a, n, ranks):
    """(every, moved): ``every`` = :func:`bits_with` (bits, a, n), and from the same pass over
    the bits ``moved`` = :func:`rank0_at` (every, ranks); ``bits`` is zero again on return."""
    for v in a:
        bits[v >> 6] |= _U1 << np.uint64(v & 63)
    flat = ranks.reshape(-1)
    m = n + a.shape[0]
    every = np.empty(m, np.int64)
    moved = np.empty(m, np.int64)
    n_every = n_moved = 0
    for w in range(bits.shape[0]):
        x = bits[w]
        if x == 0:
            continue
        bits[w] = 0
        while x != 0:
            v = 64 * w + _cttz(x)
            x &= x - _U1
            every[n_every] = v
            n_every += 1
            moved[n_moved] = v
            n_moved += flat[v] == 0
    return every[:n_every], moved[:n_moved]


@njit(cache=True, nogil=True)
def rank0_at(indices, ranks):
    """The ``indices`` (linear) of the voxels of rank 0, in order (one pass, no branch)."""
    flat = ranks.reshape(-1)
    out = np.empty(indices.shape[0], np.int64)
    n = 0
    for v in indices:
        out[n] = v
        n += flat[v] == 0
    return out[:n]


@njit(cache=True, nogil=True)
def changed_at(indices, before, ranks):
    """The ``indices`` (linear) whose rank is not ``before`` (one per index), in order."""
    flat = ranks.reshape(-1)
    out = np.empty(indices.shape[0], np.int64)
    n = 0
    for t in range(indices.shape[0]):
        out[n] = indices[t]
        n += flat[indices[t]] != before[t]
    return out[:n]


@njit(cache=True, nogil=True)
def _sorted_distinct(a):
    """The distinct values of ``a`` in increasing order (sorts ``a`` in place)."""
    a.sort()
    m = 0
    for t in range(a.shape[0]):
        if t == 0 or a[t] != a[m - 1]:
            a[m] = a[t]
            m += 1
    return a[:m].copy()


@njit(cache=True, nogil=True)
def prune_grown(ranks, candidates, mark):
    """:func:`prune` of a two-rank image that only grew rank 0: ``candidates`` (increasing
    linear indices) hold every voxel of rank 0 that was of rank 1 in the input, so the input
    rank of each is 1 and no copy of the input is needed. Gives them rank 1 back, in repeated
    passes, while that creates no configuration of rank 0. Returns the reverts.

    The test reads only the voxel's 3x3x3 block, so a later pass re-tests only the candidates
    next to a revert made since their last test (the others would fail again): the same
    reverts as full passes, in the same order. ``mark``: at least (voxels + 3) // 4 zero
    bytes, two bits per voxel (:func:`prune_marks`), zero again on return."""
    prune_marks(mark, candidates, 3)
    reverts = prune_grown_part(ranks, candidates, 0, candidates.shape[0], mark)
    prune_marks(mark, candidates, 0)
    return reverts


@njit(cache=True, nogil=True)
def _mark_of(mark, v):
    return (np.int64(mark[v >> 2]) >> ((v & 3) << 1)) & 3


@njit(cache=True, nogil=True)
def _set_mark(mark, v, state):
    s = (v & 3) << 1
    mark[v >> 2] = (np.int64(mark[v >> 2]) & (255 ^ (3 << s))) | (state << s)


@njit(cache=True, nogil=True)
def prune_marks(mark, candidates, state):
    """The prune's marks, two bits per voxel in ``mark`` (voxel v: bits 2 * (v % 4) and up of
    byte v // 4): 3 a candidate to test, 2 a candidate tested (the test would fail again
    until a voxel of its block changes), 0 not a candidate. Sets ``state`` on every
    candidate."""
    for v in candidates:
        _set_mark(mark, v, state)


@njit(cache=True, nogil=True)
def prune_marks_near(mark, near, shape):
    """The candidates whose 3x3x3 block holds a voxel of ``near`` (linear indices) and that
    were tested (mark 2, :func:`prune_marks`) are to test again (3); so are a few others
    (the linear neighbours across the grid's border, as in :func:`prune_grown_part`: one more
    test that fails again)."""
    n0, n1, n2 = shape
    plane = n1 * n2
    size = n0 * plane
    for v in near:
        for a in range(-1, 2):
            for b in range(-1, 2):
                w = v + a * plane + b * n2
                for c in range(-1, 2):
                    u = w + c
                    if 0 <= u < size and _mark_of(mark, u) == 2:
                        _set_mark(mark, u, 3)


def centre_table(centre_in):
    """The 64 KB table T of the block planes ox, ox + 1 (bits 9 ox .. 9 ox + 17 of a 27-bit
    block mask): bit x of T[ox] (word x // 64, bit x % 64) set when the 18-bit mask x, with the
    centre bit 13 taken as set if ``centre_in`` (else as clear), holds a critical
    configuration of its four cubes around the centre that holds the centre (the same SUB9 /
    THROUGH_CENTRE lookups as _through_centre, made once for every mask): bit m & 0x3FFFF of
    T[0] or bit m >> 9 of T[1] is set exactly when _through_centre(m, centre_in) != 0.
    KEEPS18 (the prune's test) and _repair_nb.GROWS18 (the paper phase's choices)."""
    nz = (THROUGH_CENTRE != 0).astype(np.uint8)
    sub = SUB9.astype(np.uint8)
    every = np.arange(512)
    centre = every | 16 if centre_in else every & ~16
    out = np.zeros((2, 512, 512), np.uint8)  # [ox, plane ox + 1 (hi), plane ox (lo)]
    for ox in range(2):
        lo = centre if ox == 1 else every
        hi = centre if ox == 0 else every
        for sq in range(4):
            code = sub[lo, sq][None, :] | (sub[hi, sq][:, None] << 2)
            out[ox] |= np.take(nz[:, ox * 4 + sq], code)
    return np.packbits(out.reshape(2, -1), axis=-1, bitorder="little").view(np.uint64)


# KEEPS18: the centre out of the set; _through_centre(m, False) == 0 exactly when bit
# m & 0x3FFFF of KEEPS18[0] and bit m >> 9 of KEEPS18[1] are both clear
KEEPS18 = centre_table(False)


@njit(cache=True, nogil=True, inline="always")
def _revert_ok(m):
    """_through_centre(m, False) == 0 for a 27-bit block mask m (KEEPS18: two lookups)."""
    a = m & 0x3FFFF
    b = (m >> 9) & 0x3FFFF
    return ((KEEPS18[0, a >> 6] >> np.uint64(a & 63)) | (KEEPS18[1, b >> 6] >> np.uint64(b & 63))
            ) & _U1 == 0


@njit(cache=True, nogil=True)
def prune_grown_part(ranks, candidates, lo, hi, mark):
    """:func:`prune_grown`'s passes over ``candidates[lo:hi]`` only, until one makes no revert,
    the marks set beforehand (:func:`prune_marks`) and left as they are: a revert marks its
    neighbours (other parts' candidates too) to test again. Reads and writes the planes within
    2 of the part's (along axis 0; the marks: their bytes): parts 3 planes apart may run at
    the same time (nogil; see repair._prune_grown). Returns the reverts.

    The test: the voxel's 3x3x3 block read in one go (_block27, off the grid's border) and
    _through_centre's count looked up at once (_revert_ok); ``ranks`` holds 0 and 1 only."""
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    size = ranks.size
    flat = ranks.reshape(-1)
    vals = np.empty(27, np.int64)
    locb = np.zeros(64, np.uint8)
    reverts = 0
    again = True
    while again:
        again = False
        for q in range(lo, hi):
            v = candidates[q]
            if _mark_of(mark, v) != 3:
                continue
            _set_mark(mark, v, 2)
            if flat[v] != 0:
                continue
            i = v // plane
            r = v - i * plane
            j = r // n2
            k = r - j * n2
            if 0 < i < n0 - 1 and 0 < j < n1 - 1 and 0 < k < n2 - 1:
                _block27(flat, v, n2, plane, locb)
                m = _compact27(_masks27(locb, 0)[2])  # rank 0 (no flag bits here)
            else:
                _block(ranks, i, j, k, vals)
                m = _mask27(vals, 0)
            if _revert_ok(m):
                flat[v] = 1
                reverts += 1
                again = True
                for a in range(-1, 2):
                    for b in range(-1, 2):
                        w = v + a * plane + b * n2
                        for c in range(-1, 2):
                            u = w + c
                            if 0 <= u < size and _mark_of(mark, u) == 2:
                                _set_mark(mark, u, 3)
    return reverts


@njit(cache=True, nogil=True)
def prune_grown_slabs(ranks, candidates, bounds, mark):
    """:func:`prune_grown_part` on the parts ``bounds[s]`` (lo, hi) in order, in rounds until
    a round makes no revert (repair._prune_grown on one thread). Returns the reverts."""
    reverts = 0
    while True:
        done = 0
        for s in range(bounds.shape[0]):
            done += prune_grown_part(ranks, candidates, bounds[s, 0], bounds[s, 1], mark)
        reverts += done
        if done == 0:
            return reverts
