"""numba kernels of the queue-based repair (paper §5/§6, as specified in docs/algorithm.md).

The state of a run lives in plain arrays owned by the caller, so the work can be cut into
bounded batches (progress, cancellation) and resumed:

* ``ranks`` — C-contiguous 3D array of ranks 0..n_ranks-1 (0 = most important), edited in place;
* ``buf``, ``starts``, ``caps``, ``heads``, ``tails`` — one FIFO per kept rank, each a segment
  ``buf[starts[r] : starts[r] + caps[r]]`` holding items ``heads[r] .. tails[r]``; one more
  segment at index ``keep`` logs the linear index of every voxel changed. A push may move
  everything to a bigger buffer, so every function that pushes returns ``buf``. (A numba typed
  List of arrays would be simpler but costs ~0.4 s on first use in each process);
* ``rng`` — uint64[1] splitmix64 state; ``current`` — int64[1], the rank whose queue the paper's
  inner loop is emptying (-1 between inner loops);
* ``stats`` — int64 counters, indices below.

Nothing here validates its input.
"""

import numpy as np
from numba import njit

from ._detect_nb import gather_cube
from ._tables import (
    C1_FACES,
    C2,
    CASE,
    CENTRE_TO_BLOCK,
    CHOICES,
    CRITICAL,
    CUBE_BLOCK_BITS,
    CUBE_BLOCK_MASKS,
    CUBE_OFFSETS,
    FACE_BLOCK_MASKS,
    FACE_MASKS,
    N_CHOICES,
    PACKED_COUNTS,
)

# stats layout
N_CASES = 6
FOUND, CREATED, ELIMINATED, POPS, REMOVALS = 6, 7, 8, 9, 10
STUCK_ORIGIN, STUCK_RANK = 11, 12  # a configuration no allowed change can repair (locks)
MOVES = 13  # descent moves of the "greedy" / "minimal" methods
PRUNED = 14  # changes they undo at the end
N_STATS = 15

_C1_FACES = C1_FACES.astype(np.int64)
_C2 = C2
_CASE = CASE
_CRITICAL = CRITICAL
_CHOICES = CHOICES
_N_CHOICES = N_CHOICES
_PACKED = PACKED_COUNTS
_OFF = CUBE_OFFSETS
_FACE_MASKS = FACE_MASKS
_CUBE_BITS = CUBE_BLOCK_BITS.astype(np.uint64)
_CUBE_MASKS = CUBE_BLOCK_MASKS
_FACE_BLOCK = FACE_BLOCK_MASKS
_CENTRE_TO_BLOCK = CENTRE_TO_BLOCK
_LOW32 = (1 << 32) - 1
_U1 = np.uint64(1)
_U0 = np.uint64(0)


# --- random numbers: splitmix64 -------------------------------------------------------------


@njit(cache=True, nogil=True)
def _next(rng):
    s = rng[0] + np.uint64(0x9E3779B97F4A7C15)
    rng[0] = s
    z = (s ^ (s >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True)
def below(rng, n):
    """Uniform integer in [0, n) (Lemire's multiply-shift on the high 32 bits)."""
    return np.int64(((_next(rng) >> np.uint64(32)) * np.uint64(n)) >> np.uint64(32))


# --- FIFO segments -----------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _push(buf, starts, caps, heads, tails, r, value):
    t = tails[r]
    if t == caps[r]:
        h = heads[r]
        live = t - h
        if h > 0 and h >= caps[r] // 2:
            s = starts[r]
            buf[s:s + live] = buf[s + h:s + t]  # no overlap: live <= cap/2 <= h
            heads[r] = 0
            tails[r] = live
        else:
            # double segment r; lay every segment out afresh in a new buffer
            new_caps = caps.copy()
            new_caps[r] = max(2 * caps[r], 16)
            grown = np.empty(new_caps.sum(), np.int64)
            pos = 0
            for u in range(caps.shape[0]):
                n = tails[u] - heads[u]
                grown[pos:pos + n] = buf[starts[u] + heads[u]:starts[u] + tails[u]]
                starts[u] = pos
                heads[u] = 0
                tails[u] = n
                caps[u] = new_caps[u]
                pos += new_caps[u]
            buf = grown
        t = tails[r]
    buf[starts[r] + t] = value
    tails[r] = t + 1
    return buf


# --- initial scan -----------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def scan_slab(ranks, n_ranks, keep, i0, i1, out, n, stats):
    """Initial scan of slices [i0, i1): for every origin p (increasing linear index) and rank
    r < keep with J(p) critical for X_r, write ``p * keep + r`` to ``out[n]``, n += 1; add the
    configurations found to stats[FOUND].

    Stops before a slice that might not fit in ``out``; returns (n, first slice not scanned).
    The output is an array, not the queues themselves, because growing a buffer inside this hot
    loop costs more than the scan (numba reference counting on the reassigned array).
    """
    n0, n1, n2 = ranks.shape
    outside = n_ranks
    zrow = np.full(n2, outside, ranks.dtype)
    vals = np.empty(8, np.int64)
    per_slice = min(keep, 8) * n1 * n2
    for i in range(i0, i1):
        if out.shape[0] - n < per_slice:
            return n, i
        for j in range(n1):
            r00 = ranks[i, j]
            r01 = ranks[i, j + 1] if j + 1 < n1 else zrow
            r10 = ranks[i + 1, j] if i + 1 < n0 else zrow
            r11 = ranks[i + 1, j + 1] if (i + 1 < n0 and j + 1 < n1) else zrow
            base = (i * n1 + j) * n2
            for k in range(n2):
                if gather_cube(r00, r01, r10, r11, k, n2, outside, vals):
                    continue
                for r in range(keep):
                    code = 0
                    for u in range(8):
                        if vals[u] == r:
                            code |= 1 << u
                    if _CRITICAL[code]:
                        packed = _PACKED[code]
                        stats[FOUND] += (packed & _LOW32) + (packed >> 32)
                        out[n] = (base + k) * keep + r
                        n += 1
    return n, i1


@njit(cache=True, nogil=True, inline="always")
def _column0(r00, r01, r10, r11, k):
    # membership in X_0 (rank 0) of the 4-voxel column, bit a*2+b
    return (
        np.int64(r00[k] == 0)
        | (np.int64(r01[k] == 0) << 1)
        | (np.int64(r10[k] == 0) << 2)
        | (np.int64(r11[k] == 0) << 3)
    )


@njit(cache=True, nogil=True)
def scan_binary_slab(ranks, i0, i1, out, n, stats):
    """scan_slab for a binary image (ranks 0/1, keep = 1, so ``out`` holds origins), with the
    incremental cube code of the detection kernel: same output, about four times faster."""
    n0, n1, n2 = ranks.shape
    orow = np.ones(n2, ranks.dtype)  # outside: not rank 0
    found = 0
    for i in range(i0, i1):
        if out.shape[0] - n < n1 * n2:
            stats[FOUND] += found
            return n, i
        for j in range(n1):
            r00 = ranks[i, j]
            r01 = ranks[i, j + 1] if j + 1 < n1 else orow
            r10 = ranks[i + 1, j] if i + 1 < n0 else orow
            r11 = ranks[i + 1, j + 1] if (i + 1 < n0 and j + 1 < n1) else orow
            base = (i * n1 + j) * n2
            col = _column0(r00, r01, r10, r11, 0)
            for k in range(n2):
                nxt = _column0(r00, r01, r10, r11, k + 1) if k + 1 < n2 else 0
                code = col | (nxt << 4)
                if _CRITICAL[code]:
                    packed = _PACKED[code]
                    found += (packed & _LOW32) + (packed >> 32)
                    out[n] = base + k
                    n += 1
                col = nxt
    stats[FOUND] += found
    return n, i1


@njit(cache=True, nogil=True)
def rescan_origins(ranks, keep, origins, out):
    """scan_slab restricted to ``origins`` (sorted, distinct): the same output as a full scan
    when they include every origin whose J is critical. Returns the count written."""
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    n = 0
    for p in origins:
        i = p // plane
        j = (p // n2) % n1
        k = p % n2
        for r in range(keep):
            code = 0
            for t in range(8):
                ii = i + _OFF[t, 0]
                jj = j + _OFF[t, 1]
                kk = k + _OFF[t, 2]
                if ii < n0 and jj < n1 and kk < n2 and ranks[ii, jj, kk] == r:
                    code |= 1 << t
            if _CRITICAL[code]:
                out[n] = p * keep + r
                n += 1
    return n


# --- helpers on the 4x4x4 block around q ------------------------------------------------------


@njit(cache=True, nogil=True)
def _cube_code(m, o):
    code = 0
    for t in range(8):
        code |= np.int64((m >> _CUBE_BITS[o, t]) & _U1) << t
    return code


@njit(cache=True, nogil=True)
def _count_touching(m, s):
    """Critical configurations of the block set ``m`` that contain a voxel of ``s``."""
    n = 0
    for o in range(27):
        if (_CUBE_MASKS[o] & s) == _U0:
            continue
        code = _cube_code(m, o)
        n += _C2[code]
        f = _C1_FACES[code]
        if f:
            for d in range(3):
                if (f >> d) & 1 and (_FACE_BLOCK[o, d] & s) != _U0:
                    n += 1
    return n


@njit(cache=True, nogil=True)
def _enqueue_new(m, s, r, i, j, k, dims, buf, starts, caps, heads, tails):
    """Push (once, increasing linear index) the origin of every configuration critical for the
    block set ``m`` that contains a voxel of ``s``; return how many configurations."""
    n0, n1, n2 = dims
    created = 0
    for o in range(27):
        if (_CUBE_MASKS[o] & s) == _U0:
            continue
        code = _cube_code(m, o)
        n = _C2[code]
        f = _C1_FACES[code]
        if f:
            for d in range(3):
                if (f >> d) & 1 and (_FACE_BLOCK[o, d] & s) != _U0:
                    n += 1
        if n:
            created += n
            gi = i - 1 + o // 9
            gj = j - 1 + (o // 3) % 3
            gk = k - 1 + o % 3
            buf = _push(buf, starts, caps, heads, tails, r, (gi * n1 + gj) * n2 + gk)
    return created, buf


@njit(cache=True, nogil=True)
def _block_mask(vals, r):
    m = _U0
    for b in range(64):
        if vals[b] == r:
            m |= _U1 << np.uint64(b)
    return m


@njit(cache=True, nogil=True)
def _update(vals_before, vals_after, t, s_all, i, j, k, dims, buf, starts, caps, heads, tails,
            stats):
    """Book-keeping for rank t after a change: eliminated, created, enqueue."""
    before = _block_mask(vals_before, t)
    after = _block_mask(vals_after, t)
    s = (before ^ after) & s_all
    stats[ELIMINATED] += _count_touching(before, s)
    created, buf = _enqueue_new(after, s, t, i, j, k, dims, buf, starts, caps, heads, tails)
    stats[CREATED] += created
    return buf


@njit(cache=True, nogil=True)
def _choose(m, choice_masks, n, removing, rng):
    """Rule of choice over the block masks choice_masks[:n]; return the chosen index."""
    cands = np.empty(6, np.int64)
    n_c = 0
    best = 99
    for c in range(n):
        s = choice_masks[c]
        after = (m & ~s) if removing else (m | s)
        if _count_touching(after, s) == 0:
            size = 0
            x = s
            while x:
                x &= x - _U1
                size += 1
            if size < best:
                best = size
                n_c = 0
            if size == best:
                cands[n_c] = c
                n_c += 1
    if n_c == 0:
        for c in range(n):
            cands[c] = c
        n_c = n
    if n_c == 1:
        return cands[0]
    return cands[below(rng, n_c)]


@njit(cache=True, nogil=True)
def _fallback_rank(code, t, before, r, frozen):
    """l(v) of §6 for the voxel of cube bit t: over the critical configurations A of J(q) for
    the pattern ``code`` that hold it, the largest rank below r present in A (locked ranks
    excluded); -1 if there is none."""
    faces = _C1_FACES[code]
    best = -1
    for a_idx in range(4):
        if a_idx < 3:
            if not (faces >> a_idx) & 1:
                continue
            a_mask = _FACE_MASKS[a_idx]
        else:
            if not _C2[code]:
                continue
            a_mask = 0xFF
        if not (a_mask >> t) & 1:
            continue
        for u in range(8):
            if (a_mask >> u) & 1:
                ru = before[(_OFF[u, 0] + 1) * 16 + (_OFF[u, 1] + 1) * 4 + (_OFF[u, 2] + 1)]
                if ru < r and ru > best and not frozen[ru]:
                    best = ru
    return best


@njit(cache=True, nogil=True)
def _note(changed_ranks, n, rank):
    """Add rank to the first n entries of changed_ranks unless there; return the new n."""
    for u in range(n):
        if changed_ranks[u] == rank:
            return n
    changed_ranks[n] = rank
    return n + 1


@njit(cache=True, nogil=True)
def _set_voxel(ranks, vals, b, rank, i, j, k, buf, starts, caps, heads, tails, log):
    """Give block voxel b (around origin (i, j, k)) ``rank`` and log its linear index."""
    n0, n1, n2 = ranks.shape
    vals[b] = rank
    ii, jj, kk = i - 1 + b // 16, j - 1 + (b // 4) % 4, k - 1 + b % 4
    ranks[ii, jj, kk] = rank
    return _push(buf, starts, caps, heads, tails, log, (ii * n1 + jj) * n2 + kk)


# --- the main loop ----------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def run(ranks, n_ranks, keep, frozen, buf, starts, caps, heads, tails, current, rng, stats,
        max_pops):
    """Process up to ``max_pops`` pops; return (True when every queue is empty, buf).

    ``frozen[r]`` marks locked ranks: their voxels never change and they never gain one. If a
    configuration cannot be repaired under that constraint, its origin and rank are written to
    stats[STUCK_ORIGIN], stats[STUCK_RANK] and the run stops (returns True).
    """
    n0, n1, n2 = ranks.shape
    dims = (n0, n1, n2)
    plane = n1 * n2
    vals = np.empty(64, np.int64)
    before = np.empty(64, np.int64)
    choice_masks = np.empty(6, np.uint64)
    changed_ranks = np.empty(4, np.int64)
    budget = max_pops
    while budget > 0:
        r = current[0]
        if r < 0 or heads[r] >= tails[r]:
            r = -1
            for t in range(keep):
                if heads[t] < tails[t]:
                    r = t
                    break
            current[0] = r
            if r < 0:
                return True, buf
        q = buf[starts[r] + heads[r]]
        heads[r] += 1
        budget -= 1
        stats[POPS] += 1
        i = q // plane
        rem = q - i * plane
        j = rem // n2
        k = rem - j * n2
        code = 0
        for t in range(8):
            ii = i + _OFF[t, 0]
            jj = j + _OFF[t, 1]
            kk = k + _OFF[t, 2]
            if ii < n0 and jj < n1 and kk < n2 and ranks[ii, jj, kk] == r:
                code |= 1 << t
        if not _CRITICAL[code]:
            continue
        # ranks of the 4x4x4 block, -1 outside the grid
        for x in range(4):
            ii = i - 1 + x
            for y in range(4):
                jj = j - 1 + y
                for z in range(4):
                    kk = k - 1 + z
                    b = x * 16 + y * 4 + z
                    if 0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2:
                        vals[b] = ranks[ii, jj, kk]
                    else:
                        vals[b] = -1
        m = _block_mask(vals, r)
        # growth: B'(q) = choices whose voxels all have a less important rank than r
        n_allowed = 0
        for c in range(_N_CHOICES[code]):
            s = _CENTRE_TO_BLOCK[_CHOICES[code, c]]
            ok = True
            for b in range(64):
                if (s >> np.uint64(b)) & _U1 and (vals[b] <= r or frozen[vals[b]]):
                    ok = False
                    break
            if ok:
                choice_masks[n_allowed] = s
                n_allowed += 1
        for b in range(64):
            before[b] = vals[b]
        if n_allowed > 0:
            stats[_CASE[code]] += 1
            s = choice_masks[_choose(m, choice_masks, n_allowed, False, rng)]
            n_changed = 1
            changed_ranks[0] = r
            for b in range(64):
                if (s >> np.uint64(b)) & _U1:
                    n_changed = _note(changed_ranks, n_changed, vals[b])
                    buf = _set_voxel(ranks, vals, b, r, i, j, k, buf, starts, caps, heads, tails,
                                     keep)
        else:
            # fall-back removal: choices on the complement of X_r whose voxels all have a rank
            # to go to (always true without locks: every critical A holds a rank below r)
            comp = (~code) & 0xFF
            n_ch = 0
            for c in range(_N_CHOICES[comp]):
                cm = _CHOICES[comp, c]
                ok = True
                for t in range(8):
                    if (cm >> t) & 1 and _fallback_rank(code, t, before, r, frozen) < 0:
                        ok = False
                if ok:
                    choice_masks[n_ch] = _CENTRE_TO_BLOCK[cm]
                    n_ch += 1
            if n_ch == 0:
                stats[STUCK_ORIGIN] = q
                stats[STUCK_RANK] = r
                return True, buf
            stats[_CASE[comp]] += 1
            stats[REMOVALS] += 1
            s = choice_masks[_choose(m, choice_masks, n_ch, True, rng)]
            n_changed = 1
            changed_ranks[0] = r
            for t in range(8):
                b = (_OFF[t, 0] + 1) * 16 + (_OFF[t, 1] + 1) * 4 + (_OFF[t, 2] + 1)
                if not (s >> np.uint64(b)) & _U1:
                    continue
                best = _fallback_rank(code, t, before, r, frozen)
                n_changed = _note(changed_ranks, n_changed, best)
                buf = _set_voxel(ranks, vals, b, best, i, j, k, buf, starts, caps, heads, tails,
                                 keep)
        # ranks whose sets changed, in increasing order
        for u in range(1, n_changed):
            x = changed_ranks[u]
            w = u - 1
            while w >= 0 and changed_ranks[w] > x:
                changed_ranks[w + 1] = changed_ranks[w]
                w -= 1
            changed_ranks[w + 1] = x
        for u in range(n_changed):
            t = changed_ranks[u]
            if t < keep:
                buf = _update(before, vals, t, s, i, j, k, dims, buf, starts, caps, heads, tails,
                              stats)
    return False, buf


@njit(cache=True, nogil=True)
def foreground_fill(flat):
    """Value for new foreground voxels: the mask's only nonzero value, else 1."""
    fill = flat.dtype.type(0)
    for x in flat:
        if x != 0:
            if fill == 0:
                fill = x
            elif x != fill:
                return flat.dtype.type(1)
    return fill if fill != 0 else flat.dtype.type(1)


@njit(cache=True, nogil=True)
def finish_binary(ranks_flat, mask_flat, fill, out_flat):
    """Output of a binary repair: the input where it is foreground, ``fill`` where the repair
    added foreground, 0 elsewhere. ``out_flat`` may share memory with ``ranks_flat``.
    ``fill`` is a 1-element array of mask_flat's dtype (no mixed-type arithmetic)."""
    f = fill[0]
    for n in range(ranks_flat.shape[0]):
        if ranks_flat[n] == 0:
            x = mask_flat[n]
            out_flat[n] = x if x != 0 else f
        else:
            out_flat[n] = 0
