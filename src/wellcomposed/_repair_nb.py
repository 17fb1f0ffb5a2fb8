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

from ._descent_nb import _N26, centre_table
from ._detect_nb import _cttz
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
UNSAFE = 15  # keep_topology: changes made although no allowed choice kept every label simple
DEMOTIONS = 16  # keep_topology: removals to a less important rank (see _removal_targets)
N_STATS = 17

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
# block bit (x * 16 + y * 4 + z) of cube bit u of the centre cube N(q)
_CENTRE_BITS = np.array([(o[0] + 1) * 16 + (o[1] + 1) * 4 + (o[2] + 1) for o in CUBE_OFFSETS],
                        np.int64)
# the same block bits in increasing order: every change of a pop is inside the centre cube, so
# the keep_topology helpers (and run's growth) walk these 8 instead of all 64 block voxels
_CENTRE_SORTED = np.sort(_CENTRE_BITS)
_LOW32 = (1 << 32) - 1
_MASK64 = (1 << 64) - 1
_U1 = np.uint64(1)
_U0 = np.uint64(0)


# --- random numbers: splitmix64 -------------------------------------------------------------


@njit(cache=True, nogil=True, inline="always")
def _next(rng):
    s = rng[0] + np.uint64(0x9E3779B97F4A7C15)
    rng[0] = s
    z = (s ^ (s >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True, inline="always")
def below(rng, n):
    """Uniform integer in [0, n) (Lemire's multiply-shift on the high 32 bits)."""
    return np.int64(((_next(rng) >> np.uint64(32)) * np.uint64(n)) >> np.uint64(32))


# --- FIFO segments -----------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _reserve(buf, starts, caps, heads, tails, r, need):
    """Room for ``need`` more items in segment r: move its items to the segment's start when
    that frees enough (the popped half), else double it (until they fit) and lay every segment
    out afresh in a new buffer, which is returned. Only the layout changes, never an item."""
    t = tails[r]
    if t + need <= caps[r]:
        return buf
    h = heads[r]
    live = t - h
    if h > 0 and h >= caps[r] // 2 and live + need <= caps[r]:
        s = starts[r]
        for u in range(live):  # forward: the destination is below the source
            buf[s + u] = buf[s + h + u]
        heads[r] = 0
        tails[r] = live
        return buf
    new_caps = caps.copy()
    new_caps[r] = max(2 * caps[r], 16)
    while new_caps[r] < live + need:
        new_caps[r] *= 2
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
    return grown


@njit(cache=True, nogil=True)
def _push(buf, starts, caps, heads, tails, r, value):
    if tails[r] == caps[r]:
        buf = _reserve(buf, starts, caps, heads, tails, r, 1)
    buf[starts[r] + tails[r]] = value
    tails[r] += 1
    return buf


@njit(cache=True, nogil=True, inline="always")
def _push_room(buf, starts, tails, r, value):
    """_push into a segment known to have room (see _reserve): no growth, nothing returned."""
    buf[starts[r] + tails[r]] = value
    tails[r] += 1


# --- initial scan -----------------------------------------------------------------------------


@njit(cache=True, nogil=True, inline="always")
def _pattern(ranks, i, j, k, r):
    """The 8-bit pattern of rank r in J(i, j, k) (bit t: voxel (i, j, k) + _OFF[t] has rank r;
    the voxels outside the grid never do)."""
    n0, n1, n2 = ranks.shape
    code = 0
    for t in range(8):
        ii = i + _OFF[t, 0]
        jj = j + _OFF[t, 1]
        kk = k + _OFF[t, 2]
        if ii < n0 and jj < n1 and kk < n2 and ranks[ii, jj, kk] == r:
            code |= 1 << t
    return code


@njit(cache=True, nogil=True)
def rescan_origins(ranks, keep, origins, out):
    """The initial scan (``origin * keep + rank`` for every rank < keep whose configurations
    J(origin) holds, see detection._repair_queue_ranks) restricted to ``origins`` (sorted,
    distinct): the same output as a full scan when they include every origin whose J is
    critical. Returns the count written."""
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    n = 0
    for p in origins:
        i = p // plane
        j = (p // n2) % n1
        k = p % n2
        for r in range(keep):
            code = _pattern(ranks, i, j, k, r)
            if _CRITICAL[code]:
                out[n] = p * keep + r
                n += 1
    return n


# --- helpers on the 4x4x4 block around q ------------------------------------------------------


@njit(cache=True, nogil=True, inline="always")
def _code22(w):
    """8-bit code (see _tables) of the cube whose first voxel is bit 0 of ``w`` (int64, the 22
    block bits from there): its voxels are bits {0, 4, 16, 20} (low nibble) and
    {1, 5, 17, 21} (high nibble)."""
    return ((w & 33) | ((w >> 3) & 2) | ((w << 3) & 16) | ((w >> 14) & 132) | ((w >> 17) & 8)
            | ((w >> 11) & 64))


@njit(cache=True, nogil=True, inline="always")
def _cube_code(m, o):
    """8-bit code (see _tables) of cube o of the block set ``m`` (_code22 of its bits)."""
    return _code22(np.int64((m >> np.uint64((o // 9) * 16 + ((o // 3) % 3) * 4 + o % 3))
                            & np.uint64(0x3FFFFF)))


@njit(cache=True, nogil=True, inline="always")
def _touching_code(code, s, o):
    """Critical configurations of cube o with pattern ``code`` (its C2, its low faces' C1)
    that contain a voxel of ``s``, for a cube that holds one."""
    n = np.int64(_C2[code])
    f = _C1_FACES[code]
    if f:
        for d in range(3):
            if (f >> d) & 1 and (_FACE_BLOCK[o, d] & s) != _U0:
                n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _touching_in(m, s, o):
    """Critical configurations of the block set ``m`` in cube o (its C2, its low faces' C1)
    that contain a voxel of ``s``."""
    if (_CUBE_MASKS[o] & s) == _U0:
        return 0
    return _touching_code(_cube_code(m, o), s, o)


@njit(cache=True, nogil=True)
def _count_touching(m, s):
    """Critical configurations of the block set ``m`` that contain a voxel of ``s``."""
    n = 0
    for o in range(27):
        n += _touching_in(m, s, o)
    return n


@njit(cache=True, nogil=True, inline="always")
def _block64(ranks, i, j, k, vals):
    """vals[x * 16 + y * 4 + z] = the rank at (i - 1 + x, j - 1 + y, k - 1 + z), x, y, z in
    0..3: the 4x4x4 block around the cube of origin (i, j, k), -1 outside the grid (the pops
    of ``run`` and ``run_slab``, the fix-up's _fix_move)."""
    n0, n1, n2 = ranks.shape
    if 0 < i and i + 2 < n0 and 0 < j and j + 2 < n1 and 0 < k and k + 2 < n2:
        for x in range(4):
            for y in range(4):
                for z in range(4):
                    vals[x * 16 + y * 4 + z] = ranks[i - 1 + x, j - 1 + y, k - 1 + z]
    else:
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


@njit(cache=True, nogil=True, inline="always")
def _block_mask(vals, r):
    m = _U0
    for b in range(64):
        if vals[b] == r:
            m |= _U1 << np.uint64(b)
    return m


@njit(cache=True, nogil=True, inline="always")
def _update_room(vals_before, vals_after, t, s_all, i, j, k, n1, n2, buf, starts, tails, stats):
    """Book-keeping for rank t after a change: eliminated, created, and the origin of every
    configuration created pushed (once, increasing linear index) to queue t, which has room
    for 27 (see _reserve)."""
    _update_masks(_block_mask(vals_before, t), _block_mask(vals_after, t), t, s_all, i, j, k,
                  n1, n2, buf, starts, tails, stats)


@njit(cache=True, nogil=True, inline="always")
def _update_masks(before, after, t, s_all, i, j, k, n1, n2, buf, starts, tails, stats):
    """_update_room from the block sets of rank t before and after the change."""
    s = (before ^ after) & s_all
    stats[ELIMINATED] += _count_touching(before, s)
    created = 0
    for o in range(27):
        n = _touching_in(after, s, o)
        if n:
            created += n
            _push_room(buf, starts, tails, t,
                       ((i - 1 + o // 9) * n1 + (j - 1 + (o // 3) % 3)) * n2 + k - 1 + o % 3)
    stats[CREATED] += created


@njit(cache=True, nogil=True)
def _update(vals_before, vals_after, t, s_all, i, j, k, dims, buf, starts, caps, heads, tails,
            stats):
    """_update_room after making the room; returns ``buf``."""
    buf = _reserve(buf, starts, caps, heads, tails, t, 27)
    _update_room(vals_before, vals_after, t, s_all, i, j, k, dims[1], dims[2], buf, starts,
                 tails, stats)
    return buf


@njit(cache=True, nogil=True, inline="always")
def _popcount64(x):
    """The set bits of x (a uint64 block mask)."""
    n = 0
    while x:
        x &= x - _U1
        n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _choose(m, choice_masks, n, removing, rng, cands):
    """Rule of choice over the block masks choice_masks[:n]; return the chosen index
    (``cands``: scratch for 6)."""
    n_c = 0
    best = 99
    for c in range(n):
        s = choice_masks[c]
        after = (m & ~s) if removing else (m | s)
        if _count_touching(after, s) == 0:
            size = _popcount64(s)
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


@njit(cache=True, nogil=True, inline="always")
def _holding(code, t):
    """8-bit set of the voxels of the critical configurations of J(q) (pattern ``code``) that
    hold cube bit t: the C1 faces through t, or the whole cube if it is a C2."""
    if _C2[code]:
        return 0xFF
    faces = _C1_FACES[code]
    held = 0
    for d in range(3):
        if (faces >> d) & 1 and (_FACE_MASKS[d] >> t) & 1:
            held |= _FACE_MASKS[d]
    return held


@njit(cache=True, nogil=True)
def _fallback_rank(code, t, before, r, frozen):
    """l(v) of §6 for the voxel of cube bit t: over the critical configurations A of J(q) for
    the pattern ``code`` that hold it, the largest rank below r present in A (locked ranks
    excluded); -1 if there is none."""
    held = _holding(code, t)
    best = -1
    for u in range(8):
        if (held >> u) & 1:
            ru = before[_CENTRE_BITS[u]]
            if ru < r and ru > best and not frozen[ru]:
                best = ru
    return best


@njit(cache=True, nogil=True, inline="always")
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


@njit(cache=True, nogil=True, inline="always")
def _set_voxel_room(ranks, vals, b, rank, i, j, k, buf, starts, tails, log):
    """_set_voxel into a log with room (see _reserve)."""
    n0, n1, n2 = ranks.shape
    vals[b] = rank
    ii, jj, kk = i - 1 + b // 16, j - 1 + (b // 4) % 4, k - 1 + b % 4
    ranks[ii, jj, kk] = rank
    _push_room(buf, starts, tails, log, (ii * n1 + jj) * n2 + kk)


# --- keep_topology: simple-point tests inside the 4x4x4 block ---------------------------------
#
# A voxel of the cube N(q) sits at block coordinates in {1, 2}^3, so its 26 neighbours are all
# in the block: the simple-point test of _descent_nb (_is_simple, 26-adjacency for the label,
# 6 for its complement; outside the grid belongs to no label) needs no extra read. A change of
# several voxels keeps every label's topology when each of its single-voxel steps, in turn, is
# simple for both labels involved (a sequence of simple deformations).


# The tests of _descent_nb (_is_simple, _loss_keeps, _gain_keeps) done on all 27 bits at once,
# on the 3x3x3 neighbourhood of block voxel b read straight off the block's 64-bit set (no
# 27-voxel gather): the neighbourhood keeps the block's layout, bit dx * 16 + dy * 4 + dz
# (dx, dy, dz in 0..2, the centre bit 21), so a dilation is six shifts (by 1, 4, 16) and
# nothing wraps into the neighbourhood: a shift out of it lands on a bit of the layout that
# the neighbourhood does not hold (z or y = 3, or above bit 42), and every flood step is
# masked by a subset of it. Same answers as _descent_nb's bit-by-bit floods
# (tests/test_simple_points.py checks them against a component count with scipy).
def _bits43(f):
    return sum(1 << (x * 16 + y * 4 + z) for x in range(3) for y in range(3) for z in range(3)
               if f(x, y, z))


def _dist(x, y, z):
    return abs(x - 1) + abs(y - 1) + abs(z - 1)


_W43 = _bits43(lambda x, y, z: True)  # the 27 voxels
_N26_4 = _bits43(lambda x, y, z: _dist(x, y, z) > 0)
_N18_4 = _bits43(lambda x, y, z: 0 < _dist(x, y, z) <= 2)
_F6_4 = _bits43(lambda x, y, z: _dist(x, y, z) == 1)


@njit(cache=True, nogil=True, inline="always")
def _flood(seed, within, six):
    """The component of ``seed`` in ``within`` (neighbourhood sets, layout above): 26-adjacency,
    or 6-adjacency with ``six``."""
    comp = seed
    while True:
        if six:
            grown = (comp | (comp << 1) | (comp >> 1) | (comp << 4) | (comp >> 4)
                     | (comp << 16) | (comp >> 16))
        else:
            a = comp | (comp << 1) | (comp >> 1)
            a = a | (a << 4) | (a >> 4)
            grown = a | (a << 16) | (a >> 16)
        grown &= within
        if grown == comp:
            return comp
        comp = grown


@njit(cache=True, nogil=True, inline="always")
def _nbhd(vals, b, rank):
    """The set of ``rank`` around block voxel b (b in the centre cube), layout above."""
    return np.int64((_block_mask(vals, rank) >> np.uint64(b - 21)) & np.uint64(_W43))


@njit(cache=True, nogil=True, inline="always")
def _object_one(mask):
    """The set's 26 neighbours of the centre are one 26-component (and there is one)."""
    x = mask & _N26_4
    return x != 0 and _flood(x & -x, x, False) == x


@njit(cache=True, nogil=True, inline="always")
def _background_count(mask):
    """The 6-components of the complement within the 18-neighbourhood that hold a face
    neighbour of the centre: 0, 1, or 2 for more than one."""
    y = ~mask & _N18_4
    faces = y & _F6_4
    if faces == 0:
        return 0
    return 1 if (faces & ~_flood(faces & -faces, y, True)) == 0 else 2


@njit(cache=True, nogil=True, inline="always")
def _is_simple(mask):
    """_descent_nb._is_simple on a neighbourhood set (layout above)."""
    return _object_one(mask) and _background_count(mask) == 1


@njit(cache=True, nogil=True, inline="always")
def _loss_keeps(mask):
    """_descent_nb._loss_keeps on a neighbourhood set (layout above)."""
    return _object_one(mask) and (~mask & _F6_4) != 0


@njit(cache=True, nogil=True, inline="always")
def _gain_keeps(mask):
    """_descent_nb._gain_keeps on a neighbourhood set (layout above)."""
    return (mask & _N26_4) != 0 and _background_count(mask) <= 1


# the 8 cubes (index ox * 9 + oy * 3 + oz of _cube_code) holding centre-cube voxel
# _CENTRE_SORTED[u]
_CUBES_OF = np.array([[(x - 1 + a) * 9 + (y - 1 + c) * 3 + (z - 1 + e)
                       for a in range(2) for c in range(2) for e in range(2)]
                      for x, y, z in ((b // 16, (b // 4) % 4, b % 4) for b in _CENTRE_SORTED)],
                     np.int64)


@njit(cache=True, nogil=True)
def _any_touching(m, s):
    """_count_touching(m, s) > 0 for a set ``s`` inside the centre cube: only the cubes that
    hold a voxel of s are looked at, and the first configuration found ends the search."""
    for u in range(8):
        if not (s >> np.uint64(_CENTRE_SORTED[u])) & _U1:
            continue
        for w in range(8):
            o = _CUBES_OF[u, w]
            code = _cube_code(m, o)
            if _C2[code]:
                return True
            f = _C1_FACES[code]
            if f:
                for d in range(3):
                    if (f >> d) & 1 and (_FACE_BLOCK[o, d] & s) != _U0:
                        return True
    return False


@njit(cache=True, nogil=True)
def _mask27_at(vals, b, rank):
    """27-bit set (bit dx*9 + dy*3 + dz) of the voxels of ``rank`` around block voxel b."""
    x, y, z = b // 16, (b // 4) % 4, b % 4
    m = 0
    for dx in range(3):
        for dy in range(3):
            for dz in range(3):
                if vals[(x - 1 + dx) * 16 + (y - 1 + dy) * 4 + (z - 1 + dz)] == rank:
                    m |= 1 << (dx * 9 + dy * 3 + dz)
    return m


# radii of the windows in which a locally failed test is looked at again: first the small one,
# then, only if that fails, the large one
_WR1 = 3
_WR2 = 8
_WMAX = (2 * _WR2 + 1) ** 3


@njit(cache=True, nogil=True)
def _wide_value(ranks, tmp, i, j, k, g0, g1, g2):
    """Rank of grid voxel g: from the block ``tmp`` (origin (i-1, j-1, k-1)) inside it, from
    ``ranks`` elsewhere, -1 outside the grid."""
    n0, n1, n2 = ranks.shape
    x, y, z = g0 - i + 1, g1 - j + 1, g2 - k + 1
    if 0 <= x < 4 and 0 <= y < 4 and 0 <= z < 4:
        return tmp[x * 16 + y * 4 + z]
    if 0 <= g0 < n0 and 0 <= g1 < n1 and 0 <= g2 < n2:
        return np.int64(ranks[g0, g1, g2])
    return -1


@njit(cache=True, nogil=True)
def _wide_connected(ranks, tmp, i, j, k, b, rank, inside, six, mark, stack, big):
    """_window_connected in the small window, then (``big``) in the large one (both
    bit-parallel: _window7_connected, _window17_connected)."""
    if _window7_connected(ranks, tmp, i, j, k, b, rank, inside, six, stack):
        return True
    if not big:
        return False
    return _window17_connected(ranks, tmp, i, j, k, b, rank, inside, six, stack)


_W17 = 2 * _WR2 + 1
_ROW17 = (1 << _W17) - 1


@njit(cache=True, nogil=True, inline="always")
def _row17(ranks, tmp, i, j, k, v0, v1, v2, rank, inside, x, y):
    """Row (x, y) of _window17_connected's set S: bit z for window voxel (x, y, z) of the 17^3
    window around grid voxel v = (v0, v1, v2); the 4x4x4 block ``tmp`` (origin (i-1, j-1,
    k-1)) over the grid, -1 outside the grid, v itself left out."""
    n0, n1, n2 = ranks.shape
    R = _WR2
    g0, g1 = v0 - R + x, v1 - R + y
    row = 0
    if 0 <= g0 < n0 and 0 <= g1 < n1:
        z0 = v2 - R
        if z0 >= 0 and z0 + _W17 <= n2:
            for z in range(_W17):
                if (ranks[g0, g1, z0 + z] == rank) == inside:
                    row |= np.int64(1) << z
        else:
            for z in range(_W17):
                g2 = z0 + z
                if 0 <= g2 < n2:
                    val = np.int64(ranks[g0, g1, g2])
                else:
                    val = -1
                if (val == rank) == inside:
                    row |= np.int64(1) << z
    elif not inside:  # outside the grid: in the complement
        row = _ROW17
    bx, by = g0 - i + 1, g1 - j + 1
    if 0 <= bx < 4 and 0 <= by < 4:
        oz = k - 1 - v2 + R
        for bz in range(4):
            bit = np.int64(1) << (bz + oz)
            if (tmp[bx * 16 + by * 4 + bz] == rank) == inside:
                row |= bit
            else:
                row &= ~bit
    if x == R and y == R:
        row &= ~(np.int64(1) << R)
    return row


@njit(cache=True, nogil=True)
def _window17_connected(ranks, tmp, i, j, k, b, rank, inside, six, rows):
    """_window_connected(..., _WR2) with the 17^3 window held as 17 x 17 rows of 17 bits (bit z
    of row x * 17 + y) and flooded a row at a time, in place, in sweeps that alternate their
    direction (a sweep carries the flood along its direction to the end of the window), until
    every seed is reached or a sweep adds nothing. A row of the set is read from the grid
    only when the flood may enter it (_row17). ``rows``: int64 work space of at least
    2 * 17^2 (the set S in the window, -1 for a row not read yet, then the flood)."""
    W = _W17
    R = _WR2
    NR = W * W
    v0, v1, v2 = i - 1 + b // 16, j - 1 + (b // 4) % 4, k - 1 + b % 4
    for u in range(NR):
        rows[u] = -1
        rows[NR + u] = 0
    centre = R * W + R
    # the seeds: v's neighbours in S, the flood started from the first
    n_seeds = 0
    x_lo = x_hi = y_lo = y_hi = R
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            u = centre + dx * W + dy
            rows[u] = _row17(ranks, tmp, i, j, k, v0, v1, v2, rank, inside, R + dx, R + dy)
            for dz in range(-1, 2):
                if (dx == 0 and dy == 0 and dz == 0) or (
                        six and abs(dx) + abs(dy) + abs(dz) != 1):
                    continue
                bit = np.int64(1) << (R + dz)
                if rows[u] & bit:
                    if n_seeds == 0:
                        rows[NR + u] = bit
                        x_lo = x_hi = R + dx
                        y_lo = y_hi = R + dy
                    n_seeds += 1
    if n_seeds <= 1:
        return True
    forward = True
    # the rows the flood holds lie in [x_lo, x_hi] x [y_lo, y_hi]: a sweep looks at those and
    # their neighbours only
    while True:
        grew = False
        a0, a1 = max(x_lo - 1, 0), min(x_hi + 1, W - 1)
        c0, c1 = max(y_lo - 1, 0), min(y_hi + 1, W - 1)
        nx, ny = a1 - a0 + 1, c1 - c0 + 1
        for t in range(nx * ny):
            tt = t if forward else nx * ny - 1 - t
            x = a0 + tt // ny
            y = c0 + tt % ny
            u = x * W + y
            c = rows[NR + u]
            if six:
                a = c | (c << 1) | (c >> 1)
                if x > 0:
                    a |= rows[NR + u - W]
                if x < W - 1:
                    a |= rows[NR + u + W]
                if y > 0:
                    a |= rows[NR + u - 1]
                if y < W - 1:
                    a |= rows[NR + u + 1]
            else:
                a = 0
                for xx in range(max(x - 1, 0), min(x + 2, W)):
                    for yy in range(max(y - 1, 0), min(y + 2, W)):
                        a |= rows[NR + xx * W + yy]
                a = a | (a << 1) | (a >> 1)
            if (a & ~c & _ROW17) == 0:
                continue  # nothing new can enter the row
            s = rows[u]
            if s < 0:
                s = _row17(ranks, tmp, i, j, k, v0, v1, v2, rank, inside, x, y)
                rows[u] = s
            d = a & s
            if d != c:
                rows[NR + u] = d
                grew = True
                x_lo, x_hi = min(x_lo, x), max(x_hi, x)
                y_lo, y_hi = min(y_lo, y), max(y_hi, y)
        reached = True
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                u = centre + dx * W + dy
                for dz in range(-1, 2):
                    if (dx == 0 and dy == 0 and dz == 0) or (
                            six and abs(dx) + abs(dy) + abs(dz) != 1):
                        continue
                    bit = np.int64(1) << (R + dz)
                    if (rows[u] & bit) and not (rows[NR + u] & bit):
                        reached = False
        if reached:
            return True
        if not grew:
            return False
        forward = not forward


_ALL49 = (1 << 49) - 1
_W7_NZ6 = _ALL49 & ~sum(1 << (y * 7 + 6) for y in range(7))
_W7_NZ0 = _ALL49 & ~sum(1 << (y * 7) for y in range(7))


@njit(cache=True, nogil=True)
def _window7_connected(ranks, tmp, i, j, k, b, rank, inside, six, planes):
    """_window_connected(..., _WR1 = 3) with the 7^3 window held as 7 planes of 49 bits
    (bit y * 7 + z of plane x) and flooded all at once: a dilation is a few shifts per plane.
    ``planes``: int64 work space of at least 21."""
    n0, n1, n2 = ranks.shape
    v0, v1, v2 = i - 1 + b // 16, j - 1 + (b // 4) % 4, k - 1 + b % 4
    # planes[0:7] the set S in the window (v left out), planes[7:14] the flood, [14:21] seeds
    if 3 <= v0 < n0 - 3 and 3 <= v1 < n1 - 3 and 3 <= v2 < n2 - 3:
        # inside the grid: the grid's rows as they are, then the block's 64 voxels over them
        for x in range(7):
            row = 0
            for y in range(7):
                for z in range(7):
                    if (ranks[v0 - 3 + x, v1 - 3 + y, v2 - 3 + z] == rank) == inside:
                        row |= np.int64(1) << (y * 7 + z)
            planes[x] = row
        # block voxel (bx, by, bz) is window voxel (bx + ox, by + oy, bz + oz)
        ox, oy, oz = i - 1 - v0 + 3, j - 1 - v1 + 3, k - 1 - v2 + 3
        for bx in range(4):
            for by in range(4):
                for bz in range(4):
                    bit = np.int64(1) << ((by + oy) * 7 + bz + oz)
                    if (tmp[bx * 16 + by * 4 + bz] == rank) == inside:
                        planes[bx + ox] |= bit
                    else:
                        planes[bx + ox] &= ~bit
    else:
        for x in range(7):
            g0 = v0 - 3 + x
            row = 0
            for y in range(7):
                g1 = v1 - 3 + y
                for z in range(7):
                    g2 = v2 - 3 + z
                    bx, by, bz = g0 - i + 1, g1 - j + 1, g2 - k + 1
                    if 0 <= bx < 4 and 0 <= by < 4 and 0 <= bz < 4:
                        val = tmp[bx * 16 + by * 4 + bz]
                    elif 0 <= g0 < n0 and 0 <= g1 < n1 and 0 <= g2 < n2:
                        val = np.int64(ranks[g0, g1, g2])
                    else:
                        val = -1
                    if (val == rank) == inside:
                        row |= np.int64(1) << (y * 7 + z)
            planes[x] = row
    for x in range(7):
        planes[7 + x] = 0
        planes[14 + x] = 0
    planes[3] &= ~(np.int64(1) << 24)  # v itself
    n_seeds = 0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                if (dx == 0 and dy == 0 and dz == 0) or (
                        six and abs(dx) + abs(dy) + abs(dz) != 1):
                    continue
                bit = np.int64(1) << ((3 + dy) * 7 + 3 + dz)
                if planes[3 + dx] & bit:
                    if n_seeds == 0:
                        planes[10 + dx] = bit
                    planes[17 + dx] |= bit
                    n_seeds += 1
    if n_seeds <= 1:
        return True
    while True:
        grew = False
        for x in range(7):
            c = planes[7 + x]
            lo = planes[6 + x] if x > 0 else 0
            hi = planes[8 + x] if x < 6 else 0
            if six:
                d = (c | ((c & _W7_NZ6) << 1) | ((c & _W7_NZ0) >> 1) | ((c << 7) & _ALL49)
                     | (c >> 7) | lo | hi)
            else:
                a = c | lo | hi
                a = a | ((a & _W7_NZ6) << 1) | ((a & _W7_NZ0) >> 1)
                d = a | ((a << 7) & _ALL49) | (a >> 7)
            d &= planes[x]
            if d != c:
                planes[7 + x] = d
                grew = True
        if (planes[9] & planes[16]) == planes[16] and (planes[10] & planes[17]) == planes[17] \
                and (planes[11] & planes[18]) == planes[18]:
            return True
        if not grew:
            return False


@njit(cache=True, nogil=True)
def _window_connected(ranks, tmp, i, j, k, b, rank, inside, six, mark, stack, _WR):
    """Whether the neighbours of block voxel b (its 26 neighbours, or with ``six`` its 6 face
    neighbours) in the set S = {voxels whose rank is ``rank``} (``inside``) or its complement,
    v itself left out, are connected to each other within the (2 _WR + 1)^3 window around v
    (26- or 6-adjacency). True means: the step cannot split S there, it only changes a tunnel.
    A depth-first flood that reads voxels only when it reaches them and stops as soon as every
    seed is reached. ``mark`` (int64): ``base + state`` with state 1 in S and reached, 2 not in
    S (or v), 3 a seed not reached yet; anything below ``base`` is not seen yet, so nothing
    is cleared between calls (``mark[-1]`` holds the call count)."""
    _WW = 2 * _WR + 1
    plane = _WW * _WW
    v0, v1, v2 = i - 1 + b // 16, j - 1 + (b // 4) % 4, k - 1 + b % 4
    mark[mark.shape[0] - 1] += 1
    base = mark[mark.shape[0] - 1] * 4
    centre = _WR * plane + _WR * _WW + _WR
    mark[centre] = base + 2
    n_seeds = 0
    first = -1
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                if dx == 0 and dy == 0 and dz == 0:
                    continue
                if six and abs(dx) + abs(dy) + abs(dz) != 1:
                    continue
                u = centre + dx * plane + dy * _WW + dz
                if (_wide_value(ranks, tmp, i, j, k, v0 + dx, v1 + dy, v2 + dz) == rank) \
                        == inside:
                    mark[u] = base + 3
                    n_seeds += 1
                    if first < 0:
                        first = u
                else:
                    mark[u] = base + 2
    if n_seeds <= 1:
        return True
    top = 0
    stack[top] = first
    top += 1
    reached = 1
    mark[first] = base + 1
    while top > 0:
        top -= 1
        u = stack[top]
        x, y, z = u // plane, (u // _WW) % _WW, u % _WW
        for dx in range(-1, 2):
            xx = x + dx
            if not 0 <= xx < _WW:
                continue
            for dy in range(-1, 2):
                yy = y + dy
                if not 0 <= yy < _WW:
                    continue
                for dz in range(-1, 2):
                    if six and abs(dx) + abs(dy) + abs(dz) != 1:
                        continue
                    zz = z + dz
                    if not 0 <= zz < _WW:
                        continue
                    w = xx * plane + yy * _WW + zz
                    mw = mark[w] - base
                    if mw == 1 or mw == 2:
                        continue
                    if mw < 0:
                        if (_wide_value(ranks, tmp, i, j, k, v0 + xx - _WR, v1 + yy - _WR,
                                        v2 + zz - _WR) == rank) != inside:
                            mark[w] = base + 2
                            continue
                    else:  # a seed
                        reached += 1
                        if reached == n_seeds:
                            return True
                    mark[w] = base + 1
                    stack[top] = w
                    top += 1
    return False


@njit(cache=True, nogil=True)
def _step_breaks(vals, b, new, topo, ranks, i, j, k, mark, stack, big):
    """Bits of the labels whose components or cavities giving block voxel b the rank ``new``
    may change: 1 its current rank, 2 ``new`` (only ranks with topo[rank] set are checked).

    The local tests of _descent_nb (_loss_keeps, _gain_keeps: no split, no new component, no
    new cavity; tunnels may change); when one fails only because the neighbours are not
    connected within the 3x3x3 block, they are looked for in a 7^3, then a 17^3 window
    (_wide_connected): connected there, the step only changes a tunnel. ``vals``: the 4x4x4
    block around origin (i, j, k) as it would be, ``ranks`` the grid."""
    old = vals[b]
    bad = 0
    if topo[old]:
        m = _nbhd(vals, b, old)
        if not _loss_keeps(m):
            if (m & _N26_4) == 0 or (~m & _F6_4) == 0 or not _wide_connected(
                    ranks, vals, i, j, k, b, old, True, False, mark, stack, big):
                bad |= 1
    if topo[new]:
        m = _nbhd(vals, b, new)
        if not _gain_keeps(m):
            if (m & _N26_4) == 0 or not _wide_connected(ranks, vals, i, j, k, b, new, False, True,
                                                      mark, stack, big):
                bad |= 2
    return bad


@njit(cache=True, nogil=True, inline="always")
def _step_eval(vals, b, new, topo, ranks, i, j, k, mark, stack, big):
    """_step_breaks and the strict test at once: 2 when the step is a simple point for both
    labels (nothing changes, tunnels included), 1 when it only keeps components and cavities,
    0 when it may break them. Each flood of the 3x3x3 tests is done once: _is_simple is
    _object_one and _background_count == 1, _loss_keeps and _gain_keeps one of them each."""
    old = vals[b]
    strict = True
    if topo[old]:
        m = _nbhd(vals, b, old)
        obj = _object_one(m)
        if not (obj and _background_count(m) == 1):  # not simple
            strict = False
            face_out = (~m & _F6_4) != 0
            if not (obj and face_out) and ((m & _N26_4) == 0 or not face_out or not
                                           _wide_connected(ranks, vals, i, j, k, b, old, True,
                                                           False, mark, stack, big)):
                return 0
    if topo[new]:
        m = _nbhd(vals, b, new)
        bg = _background_count(m)
        near = (m & _N26_4) != 0
        if not (bg == 1 and _object_one(m)):  # not simple
            strict = False
            if not (near and bg <= 1) and (not near or not _wide_connected(
                    ranks, vals, i, j, k, b, new, False, True, mark, stack, big)):
                return 0
    return 2 if strict else 1


@njit(cache=True, nogil=True, inline="always")
def _change_eval(vals, tmp, s, targets, topo, ranks, i, j, k, mark, stack, big):
    """_step_eval over the steps of a change, one at a time in increasing b: 0 if a step may
    break a label, 1 if all keep components and cavities, 2 if all are simple points.
    ``tmp`` must equal ``vals`` outside the centre cube (as every helper here leaves it)."""
    for u in range(8):
        b = _CENTRE_SORTED[u]
        tmp[b] = vals[b]
    worst = 2
    for u in range(8):
        b = _CENTRE_SORTED[u]
        if (s >> np.uint64(b)) & _U1:
            e = _step_eval(tmp, b, targets[b], topo, ranks, i, j, k, mark, stack, big)
            if e == 0:
                return 0
            if e < worst:
                worst = e
            tmp[b] = targets[b]
    return worst


@njit(cache=True, nogil=True, inline="always")
def _change_simple(vals, tmp, s, targets, topo):
    """Whether every voxel step of the change is a simple point for both labels involved
    (_is_simple: their tunnels do not change either); local, no window. ``tmp`` as in
    _change_eval."""
    for u in range(8):
        b = _CENTRE_SORTED[u]
        tmp[b] = vals[b]
    for u in range(8):
        b = _CENTRE_SORTED[u]
        if (s >> np.uint64(b)) & _U1:
            t = targets[b]
            old = tmp[b]
            if topo[old] and not _is_simple(_nbhd(tmp, b, old)):
                return False
            if topo[t] and not _is_simple(_nbhd(tmp, b, t)):
                return False
            tmp[b] = t
    return True


@njit(cache=True, nogil=True)
def _log_breaks(vals, tmp, s, targets, topo, n_ranks, i, j, k, dims, buf, starts, caps, heads,
                tails, seg, ranks, mark, stack):
    """Log ``linear index * n_ranks + rank`` for every step of the change that is not simple for
    a label (see _change_ok) to segment ``seg``, which has room for 16 (see _reserve); return
    the steps logged."""
    n0, n1, n2 = dims
    for u in range(8):
        b = _CENTRE_SORTED[u]
        tmp[b] = vals[b]
    n = 0
    for u in range(8):
        b = _CENTRE_SORTED[u]
        if (s >> np.uint64(b)) & _U1:
            bad = _step_breaks(tmp, b, targets[b], topo, ranks, i, j, k, mark, stack, True)
            if bad:
                lin = ((i - 1 + b // 16) * n1 + (j - 1 + (b // 4) % 4)) * n2 + (k - 1 + b % 4)
                if bad & 1:
                    _push_room(buf, starts, tails, seg, lin * n_ranks + tmp[b])
                if bad & 2:
                    _push_room(buf, starts, tails, seg, lin * n_ranks + targets[b])
                n += 1
            tmp[b] = targets[b]
    return n


@njit(cache=True, nogil=True, inline="always")
def _config_ranks(code, t, before, out):
    """The distinct ranks of the voxels of the critical configurations of J(q) (pattern
    ``code``) that contain cube bit t, ascending, in out[:n]; returns n (at most 8)."""
    held = _holding(code, t)
    n = 0
    for u in range(8):
        if (held >> u) & 1:
            ru = before[_CENTRE_BITS[u]]
            if ru < 0:
                continue
            seen = False
            for w in range(n):
                if out[w] == ru:
                    seen = True
            if not seen:
                out[n] = ru
                n += 1
    _sort_small(out, n)
    return n


@njit(cache=True, nogil=True, inline="always")
def _flag_at(flags, lin):
    """keep_topology's ``demoted`` flags: one bit per voxel (voxel lin is bit lin % 8 of byte
    lin // 8; a volume-sized uint8 array of one flag per voxel cost a memset of the volume)."""
    return (flags[lin >> 3] >> (lin & 7)) & 1 != 0


@njit(cache=True, nogil=True, inline="always")
def _flag_set(flags, lin):
    flags[lin >> 3] |= np.uint8(1 << (lin & 7))


@njit(cache=True, nogil=True, inline="always")
def _removal_targets(code, cm, before, vals, r, n_ranks, frozen, topo, demoted, i, j, k, dims,
                     tmp, targets, ranks, mark, stack, big, cands):
    """keep_topology's removal of the voxels of ``cm`` (cube bits) from rank r: the rank each
    goes to. Candidates are the other ranks of the critical configurations holding it
    (unlocked). First the ranks below r, largest first (§6's l(v) is the first of them):
    the first whose step keeps both labels' topology. Failing that, a *demotion* to a less
    important rank (nearest first) when r is not rank 0, the target is not the last rank and
    the voxel was never demoted (``demoted``, one bit per voxel: so each voxel moves up at
    most once and the run still ends). Failing all, §6's l(v) (an unsafe step) if it exists.
    Writes targets[b]; targets[64] = 1 if every step keeps the topology, targets[65] = 1 if a
    demotion is used, targets[66] = 1 if every step is a simple point for both labels, in the
    order taken here (cube bits; that of _change_simple, increasing b, only for one voxel).
    Returns False if some voxel has no rank below r and no safe demotion.
    ``cands``: work space of 8."""
    n0, n1, n2 = dims
    for u in range(8):
        b = _CENTRE_SORTED[u]
        tmp[b] = vals[b]
    all_ok = True
    up = False
    strict = True
    for t in range(8):
        if not (cm >> t) & 1:
            continue
        b = (_OFF[t, 0] + 1) * 16 + (_OFF[t, 1] + 1) * 4 + (_OFF[t, 2] + 1)
        # the ranks of the critical configurations holding t, sorted (at most 8)
        n_c = _config_ranks(code, t, before, cands)
        best = -1
        chosen = -1
        for u in range(n_c - 1, -1, -1):  # below r, largest first
            cand = cands[u]
            if cand >= r or frozen[cand]:
                continue
            if best < 0:
                best = cand
            e = _step_eval(tmp, b, cand, topo, ranks, i, j, k, mark, stack, big)
            if e > 0:
                chosen = cand
                strict = strict and e == 2
                break
        if chosen < 0 and r > 0:
            lin = ((i + _OFF[t, 0]) * n1 + (j + _OFF[t, 1])) * n2 + (k + _OFF[t, 2])
            if not _flag_at(demoted, lin):
                for u in range(n_c):  # above r, nearest first
                    cand = cands[u]
                    if cand <= r or cand >= n_ranks - 1 or frozen[cand]:
                        continue
                    e = _step_eval(tmp, b, cand, topo, ranks, i, j, k, mark, stack, big)
                    if e > 0:
                        chosen = cand
                        strict = strict and e == 2
                        up = True
                        break
        if chosen < 0:
            if best < 0:
                return False
            chosen = best
            all_ok = False
        targets[b] = chosen
        tmp[b] = chosen
    targets[64] = 1 if all_ok else 0
    targets[65] = 1 if up else 0
    targets[66] = 1 if (all_ok and strict) else 0
    return True


@njit(cache=True, nogil=True, inline="always")
def _repair_topo(ranks, n_ranks, keep, frozen, topo, demoted, r, code, i, j, k, dims, vals,
                 before, buf, starts, caps, heads, tails, rng, stats, tmp, targets, rcands,
                 scratch, cand_s, cand_t, out, mark, stack):
    """keep_topology's version of one pop of the paper's loop at a critical J(q) of rank r.

    Candidates: the growth choices B'(q) (§5's table, voxels of less important unlocked
    ranks) and, when each voxel has a rank to go to, the fall-back removal choices of §6
    (every change still moves a voxel to a more important rank, so the run terminates as the
    paper's does). Rule: first the candidates after which every label stays simple-point
    consistent (_change_ok), then §5's rule (no new configuration of rank r, then the smallest),
    growth before removal, then at random. Nothing is changed here: returns (status, s)
    and the new rank of each block voxel of ``s`` in ``out``; status 0 no candidate at all
    (stuck on locks), 1 keeps the topology, 2 a change logged as unsafe (segment keep + 1).
    ``tmp``, ``targets``, ``rcands`` (67 each), ``scratch`` (3, 67: the candidates' keys, ties
    and kinds), ``cand_s`` (24,), ``cand_t`` (18, 64): work space (``cand_s[12:]`` and
    ``scratch[1]`` also sort B'(q) first); made once per run, indexed in place (a view made
    per pop costs a reference count taken and dropped).
    """
    for b in range(64):  # the helpers below then only restore the centre cube
        tmp[b] = vals[b]
    # first with the small windows only; the large one (slower) only if nothing is good then
    for big in (False, True):
        n = 0
        m = _block_mask(vals, r)
        # B'(q) with the cheap part of the key (new, size), in increasing order: a candidate
        # whose best possible key (good, strict) is above the best key found is skipped
        n_allowed = 0
        for c in range(_N_CHOICES[code]):
            s = _CENTRE_TO_BLOCK[_CHOICES[code, c]]
            ok = True
            for w in range(8):
                b = _CENTRE_SORTED[w]
                if (s >> np.uint64(b)) & _U1 and (vals[b] <= r or frozen[vals[b]]):
                    ok = False
                    break
            if not ok:
                continue
            new = _any_touching(m | s, s)
            cheap = ((1 if new else 0) << 12) | _popcount64(s)
            w = n_allowed
            while w > 0 and scratch[1, w - 1] > cheap:  # insertion sort of (cheap, s)
                scratch[1, w] = scratch[1, w - 1]
                cand_s[12 + w] = cand_s[12 + w - 1]
                w -= 1
            scratch[1, w] = cheap
            cand_s[12 + w] = s
            n_allowed += 1
        best_good = 1 << 20
        for u in range(n_allowed):
            cheap = scratch[1, u]
            if cheap > best_good:
                break
            s = cand_s[12 + u]
            for w in range(8):
                targets[_CENTRE_SORTED[w]] = r
            ev = _change_eval(vals, tmp, s, targets, topo, ranks, i, j, k, mark, stack, big)
            key = ((0 if ev > 0 else 1) << 13) | cheap | ((0 if ev == 2 else 1) << 11)
            if ev > 0 and key < best_good:
                best_good = key
            cand_s[n] = s
            scratch[0, n] = key
            scratch[2, n] = 0
            for w in range(8):
                cand_t[n, _CENTRE_SORTED[w]] = r
            n += 1
        n_grow = n
        # a growth keeping the topology and creating nothing beats every removal and demotion
        # (the key orders good, new, family, size): skip computing them
        settled = False
        # the best key so far: a candidate whose best possible key is above it cannot be
        # chosen and is not evaluated (the choice is the same as with every key computed)
        best_key = 1 << 20
        for c in range(n_grow):
            if scratch[0, c] < (1 << 11):
                settled = True
            if scratch[0, c] < best_key:
                best_key = scratch[0, c]
        if not settled and 0 < r < n_ranks - 1:
            # growth into more important ranks (a demotion of their voxels), only when it keeps
            # every label's topology: a thin strand of r squeezed between more important labels
            # can only stay in one piece this way. Never from rank 0, never for the last rank,
            # each voxel at most once (``demoted``), so the run still ends.
            n0, n1, n2 = dims
            for c in range(_N_CHOICES[code]):
                s = _CENTRE_TO_BLOCK[_CHOICES[code, c]]
                ok = True
                up = False
                for w in range(8):
                    b = _CENTRE_SORTED[w]
                    if (s >> np.uint64(b)) & _U1:
                        v = vals[b]
                        if v == r or frozen[v]:
                            ok = False
                            break
                        if v < r:
                            lin = ((i - 1 + b // 16) * n1 + (j - 1 + (b // 4) % 4)) * n2 + (
                                k - 1 + b % 4)
                            if v == 0 or _flag_at(demoted, lin):
                                ok = False
                                break
                            up = True
                if not ok or not up:
                    continue
                new = _any_touching(m | s, s)
                low = ((1 if new else 0) << 12) | (2 << 9) | _popcount64(s)
                if low > best_key:
                    continue
                for w in range(8):
                    targets[_CENTRE_SORTED[w]] = r
                ev = _change_eval(vals, tmp, s, targets, topo, ranks, i, j, k, mark, stack,
                                  big)
                if ev == 0:
                    continue
                cand_s[n] = s
                scratch[0, n] = low | ((0 if ev == 2 else 1) << 11)
                if scratch[0, n] < best_key:
                    best_key = scratch[0, n]
                scratch[2, n] = 1  # growth with a demotion
                for w in range(8):
                    cand_t[n, _CENTRE_SORTED[w]] = r
                n += 1
        comp = (~code) & 0xFF
        for c in range(0 if settled else _N_CHOICES[comp]):
            cm = _CHOICES[comp, c]
            s = _CENTRE_TO_BLOCK[cm]
            new = _any_touching(m & ~s, s)
            low = ((1 if new else 0) << 12) | (1 << 9) | _popcount64(s)
            if low > best_key:
                continue
            if not _removal_targets(code, cm, before, vals, r, n_ranks, frozen, topo, demoted, i, j,
                                    k, dims, tmp, targets, ranks, mark, stack, big, rcands):
                continue
            good = targets[64] == 1
            if n_grow > 0 and not good:
                continue  # §6 removes only when no growth is allowed, or when it keeps topology
            key = (((0 if good else 1) << 13) | ((1 if new else 0) << 12) | (1 << 11)
                   | ((2 if targets[65] else 1) << 9) | _popcount64(s))
            # strict (a simple point for both labels, bit 11 clear) only matters if it can win
            # (one voxel: _removal_targets' own steps were _change_simple's)
            if good and key - (1 << 11) <= best_key and (
                    targets[66] == 1 if _popcount64(s) == 1 else
                    _change_simple(vals, tmp, s, targets, topo)):
                key -= 1 << 11
            cand_s[n] = s
            scratch[0, n] = key
            if key < best_key:
                best_key = key
            scratch[2, n] = 2 + targets[65]  # 2 removal, 3 removal with a demotion
            for w in range(8):
                b = _CENTRE_SORTED[w]
                cand_t[n, b] = targets[b]
            n += 1
        any_good = False
        for c in range(n):
            if scratch[0, c] < (1 << 13):
                any_good = True
        if any_good:
            break
    if n == 0:
        return 0, _U0
    best = scratch[0, 0]
    for c in range(1, n):
        if scratch[0, c] < best:
            best = scratch[0, c]
    n_t = 0
    for c in range(n):
        if scratch[0, c] == best:
            scratch[1, n_t] = c
            n_t += 1
    c = scratch[1, 0] if n_t == 1 else scratch[1, below(rng, n_t)]
    s = cand_s[c]
    removing = scratch[2, c] >= 2
    status = 1
    if scratch[2, c] == 1 or scratch[2, c] == 3:  # a demotion: flag its voxels (at most once each)
        n0, n1, n2 = dims
        for w in range(8):
            b = _CENTRE_SORTED[w]
            if (s >> np.uint64(b)) & _U1 and cand_t[c, b] > vals[b]:
                _flag_set(demoted, ((i - 1 + b // 16) * n1 + (j - 1 + (b // 4) % 4)) * n2
                          + (k - 1 + b % 4))
        stats[DEMOTIONS] += 1
    if (best >> 13) & 1:
        _log_breaks(vals, tmp, s, cand_t[c], topo, n_ranks, i, j, k, dims, buf, starts, caps,
                    heads, tails, keep + 1, ranks, mark, stack)
        stats[UNSAFE] += 1
        status = 2
    if removing:
        stats[_CASE[comp]] += 1
        stats[REMOVALS] += 1
    else:
        stats[_CASE[code]] += 1
    for w in range(8):
        b = _CENTRE_SORTED[w]
        out[b] = cand_t[c, b]
    return status, s


@njit(cache=True, nogil=True, inline="always")
def _sort_small(a, n):
    """Insertion sort of a[:n] in place."""
    for u in range(1, n):
        x = a[u]
        w = u - 1
        while w >= 0 and a[w] > x:
            a[w + 1] = a[w]
            w -= 1
        a[w + 1] = x


# --- keep_topology: the fix-up pass after the run ----------------------------------------------
#
# Where the run had to make an unsafe step (a label L loses voxel v and its neighbours fall
# apart), the piece cut off is often a few voxels hanging on by one edge. fix_splits looks at
# each such step in the repaired image: a closed component F of L next to v of at most
# ``budget`` voxels that was, in the input, connected to another voxel of L next to v (so F is
# a piece cut off, not a component of its own) is reconnected by giving one voxel next to F and
# to the rest of L to L, or else dissolved: its voxels given, one at a time, to neighbouring
# labels. Every move keeps the image well-composed (no critical configuration in the 8 cubes
# around the voxel, for any label) and the topology of the other label involved (the local
# tests and windows of the run), never shrinks rank 0, never grows the last rank, never touches
# a locked rank; a piece that cannot be fixed whole is put back as it was.


@njit(cache=True, nogil=True)
def _fix_move(ranks, lin, t, frozen, topo, n_ranks, dissolve, vals, mark, stack, wc=True,
              monotone=False):
    """Whether giving voxel ``lin`` rank t is allowed (see above): no new critical
    configuration (not checked unless ``wc``), t keeps its topology, and its old rank too unless
    ``dissolve`` (then the old rank may only lose a voxel without splitting, or its last voxel
    there). ``monotone``: only to a more important rank. Does not move."""
    n0, n1, n2 = ranks.shape
    v0 = lin // (n1 * n2)
    v1 = (lin // n2) % n1
    v2 = lin % n2
    old = np.int64(ranks[v0, v1, v2])
    if t == old or t < 0 or frozen[t] or frozen[old] or old == 0 or t == n_ranks - 1 or (
            monotone and t > old):
        return False
    _block64(ranks, v0, v1, v2, vals)  # the run's block around v (v at block voxel 21)
    bad = _step_breaks(vals, 21, t, topo, ranks, v0, v1, v2, mark, stack, True)
    if bad & 2:
        return False
    if bad & 1:
        if not dissolve or (_mask27_at(vals, 21, old) & _N26) != 0:
            return False
    if not wc:
        return True
    vals[21] = t
    seen = np.empty(27, np.int64)
    n_seen = 0
    for x in range(3):
        for y in range(3):
            for z in range(3):
                u = vals[x * 16 + y * 4 + z]
                if u < 0:
                    continue
                dup = False
                for w in range(n_seen):
                    if seen[w] == u:
                        dup = True
                if dup:
                    continue
                seen[n_seen] = u
                n_seen += 1
                if _count_touching(_block_mask(vals, u), _U1 << np.uint64(21)) > 0:
                    return False
    return True


@njit(cache=True, nogil=True)
def _around26(p, dims, nb):
    """The linear indices of the 26 neighbours of voxel ``p`` inside the grid, in nb[:n];
    returns n. The one neighbour walk of the fix-up's floods."""
    n0, n1, n2 = dims
    plane = n1 * n2
    i = p // plane
    j = (p // n2) % n1
    k = p % n2
    n = 0
    for dx in range(-1, 2):
        ii = i + dx
        if not 0 <= ii < n0:
            continue
        for dy in range(-1, 2):
            jj = j + dy
            if not 0 <= jj < n1:
                continue
            for dz in range(-1, 2):
                kk = k + dz
                if (dx == 0 and dy == 0 and dz == 0) or not 0 <= kk < n2:
                    continue
                nb[n] = (ii * n1 + jj) * n2 + kk
                n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _offsets26(dims, offs):
    """offs[:26]: the linear offsets of the 26 neighbours, in _around26's order."""
    n0, n1, n2 = dims
    t = 0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                if dx != 0 or dy != 0 or dz != 0:
                    offs[t] = (dx * n1 + dy) * n2 + dz
                    t += 1


@njit(cache=True, nogil=True, inline="always")
def _around26_fast(p, dims, offs, nb):
    """_around26: the same neighbours in the same order; off the grid's faces read off the
    offsets of _offsets26 (two divisions, no bounds test per neighbour)."""
    n0, n1, n2 = dims
    plane = n1 * n2
    i = p // plane
    rem = p - i * plane
    j = rem // n2
    k = rem - j * n2
    if 0 < i < n0 - 1 and 0 < j < n1 - 1 and 0 < k < n2 - 1:
        for t in range(26):
            nb[t] = p + offs[t]
        return 26
    return _around26(p, dims, nb)


@njit(cache=True, nogil=True)
def _fix_flood(arr, value, dims, seed, budget, visited, out):
    """The 26-component of ``seed`` in {arr == value} (``arr`` flat): its voxels in out[:n],
    flagged in ``visited``; stops past ``budget`` voxels (returns budget + 1). The caller
    clears ``visited`` at out[:n]."""
    nb = np.empty(26, np.int64)
    offs = np.empty(26, np.int64)
    _offsets26(dims, offs)
    n = 0
    out[n] = seed
    n += 1
    visited[seed] = 1
    head = 0
    while head < n:
        p = out[head]
        head += 1
        for t in range(_around26_fast(p, dims, offs, nb)):
            q = nb[t]
            if visited[q] or arr[q] != value:
                continue
            if n > budget:
                return budget + 1
            visited[q] = 1
            out[n] = q
            n += 1
    return n


@njit(cache=True, nogil=True)
def _neighbours_of(arr, value, dims, lin, radius, out):
    """The voxels with arr == value within ``radius`` (Chebyshev) of ``lin``, itself left out,
    in out[:n]; returns n."""
    n0, n1, n2 = dims
    plane = n1 * n2
    i = lin // plane
    j = (lin // n2) % n1
    k = lin % n2
    n = 0
    for dx in range(-radius, radius + 1):
        for dy in range(-radius, radius + 1):
            for dz in range(-radius, radius + 1):
                if dx == 0 and dy == 0 and dz == 0:
                    continue
                ii, jj, kk = i + dx, j + dy, k + dz
                if 0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2:
                    q = (ii * n1 + jj) * n2 + kk
                    if arr[q] == value:
                        out[n] = q
                        n += 1
    return n


@njit(cache=True, nogil=True)
def _input_partner(vol_flat, value, flat, rank, dims, seed, budget, visited, out):
    """Breadth-first over the input's {vol_flat == value} from ``seed``, at most ``budget``
    voxels: whether it reaches a voxel of ``rank`` in ``flat`` not flagged (bit 1) in
    ``visited`` (the piece). Uses and clears bit 2 of ``visited``."""
    nb = np.empty(26, np.int64)
    offs = np.empty(26, np.int64)
    _offsets26(dims, offs)
    n = 1
    out[0] = seed
    visited[seed] |= 2
    head = 0
    found = False
    while head < n and not found:
        p = out[head]
        head += 1
        for t in range(_around26_fast(p, dims, offs, nb)):
            q = nb[t]
            if visited[q] & 2 or vol_flat[q] != value:
                continue
            if flat[q] == rank and not visited[q] & 1:
                found = True
            if n < budget:
                visited[q] |= 2
                out[n] = q
                n += 1
    for u in range(n):
        visited[out[u]] &= 1
    return found


@njit(cache=True, nogil=True)
def _sort_pieces(size, seed, n, off):
    """Sort size[:n] (and seed[:n] and off[:n] with it) in increasing order (stable)."""
    for u in range(1, n):
        x, y, z = size[u], seed[u], off[u]
        w = u - 1
        while w >= 0 and size[w] > x:
            size[w + 1] = size[w]
            seed[w + 1] = seed[w]
            off[w + 1] = off[w]
            w -= 1
        size[w + 1] = x
        seed[w + 1] = y
        off[w + 1] = z


#: the pieces of L that fix_splits looks at around an unsafe step: those within this many
#: voxels (Chebyshev) of it. 2 missed a piece 4 voxels away on load_parcellation(200), seed 4,
#: cut there by later demotions along the same boundary
_FIX_NEAR = 4


@njit(cache=True, nogil=True)
def fix_splits(ranks, n_ranks, frozen, topo, codes, vol_flat, values, budget, moved, visited,
               left_out, monotone, dissolve_max):
    """The fix-up pass (see above) for the unsafe steps ``codes`` (``linear index * n_ranks +
    rank``, the run's log): pieces of at most ``budget`` voxels are bridged, those of at most
    ``dissolve_max`` dissolved. ``vol_flat``: the input labels, ``values[rank]`` their value;
    ``visited``: uint8 zeros, one per voxel (left zero). Writes the linear index of every voxel
    moved to ``moved`` (at most len(moved)) and ``voxel * n_ranks + rank`` of a voxel of each
    piece it could not fix to ``left`` (at most len(left)); returns (voxels moved, pieces
    reconnected, pieces dissolved, pieces left)."""
    n0, n1, n2 = ranks.shape
    dims = (n0, n1, n2)
    flat = ranks.reshape(-1)
    vals = np.empty(64, np.int64)
    mark = np.zeros(_WMAX + 1, np.int64)
    stack = np.empty(_WMAX, np.int64)
    comp = np.empty(budget + 2, np.int64)
    other = np.empty(8 * budget + 8, np.int64)
    n_near = (2 * _FIX_NEAR + 1) ** 3 - 1
    seeds = np.empty(n_near, np.int64)
    g_seed = np.empty(n_near, np.int64)
    g_size = np.empty(n_near, np.int64)
    g_off = np.empty(n_near, np.int64)
    flagged = np.empty(n_near * (budget + 2), np.int64)
    around = np.empty(26, np.int64)
    undo_at = np.empty(budget + 1, np.int64)
    undo_rank = np.empty(budget + 1, np.int64)
    refused = np.empty(26 * (budget + 1), np.int64)
    n_moved = 0
    n_bridged = 0
    n_dissolved = 0
    n_left = 0
    for code in codes:
        lin = code // n_ranks
        L = code % n_ranks
        if flat[lin] == L or L == 0:
            continue
        n_s = _neighbours_of(flat, L, dims, lin, _FIX_NEAR, seeds)
        # the pieces of L around lin: one seed and the size (up to budget + 1) of each
        n_g = 0
        n_f = 0
        clean = True
        for a in range(n_s):
            s = seeds[a]
            if visited[s]:
                continue
            size = _fix_flood(flat, L, dims, s, budget, visited, comp)
            g_seed[n_g] = s
            g_size[n_g] = size
            # the flood is the one from s alone unless a flood before it stopped early (its
            # flags, left on part of a big piece, may have cut this one short): then -1
            g_off[n_g] = n_f if clean else -1
            if size > budget:
                clean = False
            n_g += 1
            # left flagged (so that the other seeds of this piece are skipped) until all are seen
            for u in range(min(size, budget + 1)):
                flagged[n_f] = comp[u]
                n_f += 1
        for u in range(n_f):
            visited[flagged[u]] = 0
        # smallest first: a piece is cut off while some voxel of L outside it was connected to
        # it in the input (so the last of two pieces, once the other is dissolved, stays)
        _sort_pieces(g_size, g_seed, n_g, g_off)
        grouped = n_moved  # the moves when the pieces were flooded (see below)
        for a in range(n_g):
            s = g_seed[a]
            if flat[s] != L:
                continue  # dissolved already
            if g_size[a] > budget:
                # too big (and still so: since the grouping, L only gained voxels, by bridges,
                # or lost whole pieces of at most ``budget`` voxels): no second flood
                continue
            if n_moved == grouped and g_off[a] >= 0:
                # nothing moved since the grouping's flood from s (a dissolution that fails is
                # undone) and no flood before it stopped early: the same flood, the same voxels
                # in the same order (it met no other piece), so no second flood
                size = g_size[a]
                for u in range(size):
                    comp[u] = flagged[g_off[a] + u]
                    visited[comp[u]] = 1
            else:
                size = _fix_flood(flat, L, dims, s, budget, visited, comp)
            if size > budget:
                for u in range(budget + 1):
                    visited[comp[u]] = 0
                continue
            # F = comp[:size] (flagged in visited) is a piece cut off when, in the input, it
            # was connected to voxels that are still of L and not in F
            if not _input_partner(vol_flat, values[L], flat, L, dims, s, 8 * budget, visited,
                                  other):
                for u in range(size):
                    visited[comp[u]] = 0
                continue
            # reconnect it: a voxel next to F and to L outside F (the first in this order that
            # may move; one refused is flagged 8 and not tested again: its test reads nothing
            # that changes during the search, so the answer is the same)
            bridge = -1
            n_ref = 0
            for u in range(size):
                if bridge >= 0:
                    break
                i = comp[u] // (n1 * n2)
                j = (comp[u] // n2) % n1
                k = comp[u] % n2
                for dx in range(-1, 2):
                    for dy in range(-1, 2):
                        for dz in range(-1, 2):
                            ii, jj, kk = i + dx, j + dy, k + dz
                            if bridge >= 0 or not (0 <= ii < n0 and 0 <= jj < n1
                                                   and 0 <= kk < n2):
                                continue
                            w = (ii * n1 + jj) * n2 + kk
                            if flat[w] == L or visited[w] & 8:
                                continue
                            # w must touch L outside F
                            n_w = _neighbours_of(flat, L, dims, w, 1, around)
                            touches = False
                            for c in range(n_w):
                                if not visited[around[c]]:
                                    touches = True
                            if touches and moved.shape[0] - n_moved > 0 and _fix_move(
                                    ranks, w, L, frozen, topo, n_ranks, False, vals, mark,
                                    stack, True, monotone):
                                bridge = w
                            else:
                                visited[w] |= 8
                                refused[n_ref] = w
                                n_ref += 1
            for u in range(n_ref):
                visited[refused[u]] = visited[refused[u]] & 247
            if bridge >= 0:
                flat[bridge] = L
                moved[n_moved] = bridge
                n_moved += 1
                n_bridged += 1
                for u in range(size):
                    visited[comp[u]] = 0
                continue
            if size > dissolve_max:  # too big to dissolve: left to the bridges of repair.py
                for u in range(size):
                    visited[comp[u]] = 0
                if n_left < left_out.shape[0]:
                    left_out[n_left] = s * n_ranks + L
                    n_left += 1
                continue
            # dissolve F: peel a voxel that can go, until none is left
            left = size
            n_undo = 0
            progress = True
            while left > 0 and progress:
                progress = False
                for u in range(size):
                    p = comp[u]
                    if flat[p] != L:
                        continue
                    # targets: the labels around p, most important first
                    best = -1
                    i = p // (n1 * n2)
                    j = (p // n2) % n1
                    k = p % n2
                    cand_n = 0
                    for dx in range(-1, 2):
                        for dy in range(-1, 2):
                            for dz in range(-1, 2):
                                ii, jj, kk = i + dx, j + dy, k + dz
                                if 0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2:
                                    t = np.int64(ranks[ii, jj, kk])
                                    if t != L:
                                        dup = False
                                        for c in range(cand_n):
                                            if around[c] == t:
                                                dup = True
                                        if not dup:
                                            around[cand_n] = t
                                            cand_n += 1
                    _sort_small(around, cand_n)
                    for c in range(cand_n):
                        if _fix_move(ranks, p, around[c], frozen, topo, n_ranks, True, vals,
                                     mark, stack, True, monotone):
                            best = around[c]
                            break
                    if best < 0:
                        continue
                    undo_at[n_undo] = p
                    undo_rank[n_undo] = L
                    n_undo += 1
                    flat[p] = best
                    left -= 1
                    progress = True
            for u in range(size):
                visited[comp[u]] = 0
            if left > 0 or moved.shape[0] - n_moved < n_undo:
                for u in range(n_undo - 1, -1, -1):
                    flat[undo_at[u]] = undo_rank[u]
                if n_left < left_out.shape[0]:
                    left_out[n_left] = s * n_ranks + L
                    n_left += 1
                continue
            for u in range(n_undo):
                moved[n_moved] = undo_at[u]
                n_moved += 1
            n_dissolved += 1
    return n_moved, n_bridged, n_dissolved, n_left


@njit(cache=True, nogil=True)
def bridge_candidates(ranks, n_ranks, frozen, topo, seed, L, budget, visited, out, monotone,
                      comp):
    """For the piece of rank L holding voxel ``seed`` (at most ``budget`` voxels): the voxels
    next to it and to L outside it whose move to L keeps the topology of both labels (critical
    configurations not checked), in out[:n]; returns (n, the piece's size as piece_size gives
    it, up to budget + 1), n = 0 if the piece is not small. ``comp`` (budget + 2): the piece's
    voxels afterwards, as piece_size leaves them."""
    n0, n1, n2 = ranks.shape
    dims = (n0, n1, n2)
    flat = ranks.reshape(-1)
    vals = np.empty(64, np.int64)
    mark = np.zeros(_WMAX + 1, np.int64)
    stack = np.empty(_WMAX, np.int64)
    around = np.empty(26, np.int64)
    size = _fix_flood(flat, L, dims, seed, budget, visited, comp)
    n = 0
    # a voxel tried and refused is flagged (8) and not tried again from the next piece voxel
    # (nothing its test reads changes during the loop: the same answer)
    refused = np.empty(26 * min(size, budget) + 1, np.int64)
    n_ref = 0
    if size <= budget:
        for u in range(size):
            i = comp[u] // (n1 * n2)
            j = (comp[u] // n2) % n1
            k = comp[u] % n2
            for dx in range(-1, 2):
                for dy in range(-1, 2):
                    for dz in range(-1, 2):
                        ii, jj, kk = i + dx, j + dy, k + dz
                        if not (0 <= ii < n0 and 0 <= jj < n1 and 0 <= kk < n2):
                            continue
                        w = (ii * n1 + jj) * n2 + kk
                        if flat[w] == L or visited[w] & 12 or n >= out.shape[0]:
                            continue
                        n_w = _neighbours_of(flat, L, dims, w, 1, around)
                        touches = False
                        for c in range(n_w):
                            if not visited[around[c]] & 1:
                                touches = True
                        if touches and _fix_move(ranks, w, L, frozen, topo, n_ranks, False,
                                                 vals, mark, stack, False, monotone):
                            visited[w] |= 4
                            out[n] = w
                            n += 1
                        else:
                            visited[w] |= 8
                            refused[n_ref] = w
                            n_ref += 1
    for u in range(n):
        visited[out[u]] = 0
    for u in range(n_ref):
        visited[refused[u]] = 0
    for u in range(min(size, budget + 1)):
        visited[comp[u]] = 0
    return n, size


@njit(cache=True, nogil=True)
def copy_flat(a, out):
    """out[:] = a (1-D), without the GIL (repair._copy_soon's copy on a worker thread)."""
    for p in range(a.shape[0]):
        out[p] = a[p]


@njit(cache=True, nogil=True)
def box_reach(within, seeds, out):
    """out (3D uint8, the box's shape) = the voxels of ``within`` 26-connected inside the box
    to a voxel of ``seeds`` & ``within``: the union of the components of ``within`` (in the
    box) that hold a seed (the path bridges' input components of a piece). Returns how many."""
    b0, b1, b2 = within.shape
    w = within.reshape(-1)
    sd = seeds.reshape(-1)
    o = out.reshape(-1)
    o[:] = 0
    queue = np.empty(w.size, np.int64)
    tail = 0
    for p in range(w.size):
        if sd[p] and w[p]:
            o[p] = 1
            queue[tail] = p
            tail += 1
    head = 0
    while head < tail:
        p = queue[head]
        head += 1
        i, j, k = p // (b1 * b2), (p // b2) % b1, p % b2
        for dx in range(-1, 2):
            ii = i + dx
            if not 0 <= ii < b0:
                continue
            for dy in range(-1, 2):
                jj = j + dy
                if not 0 <= jj < b1:
                    continue
                for dz in range(-1, 2):
                    kk = k + dz
                    if not 0 <= kk < b2:
                        continue
                    q = (ii * b1 + jj) * b2 + kk
                    if w[q] and not o[q]:
                        o[q] = 1
                        queue[tail] = q
                        tail += 1
    return tail


@njit(cache=True, nogil=True)
def box_path(piece, seeds, target, free, six, max_len, dist, queue, out):
    """A shortest path for the fix-up's path bridges (repair._path_bridge): through ``free``
    voxels of a box (3D uint8 arrays, flat indices of the box), from a voxel next to ``piece``
    to one next to ``target`` (6-adjacent steps when ``six``, else 26), at most ``max_len``
    voxels. ``seeds``: the piece's voxels in the box (flat indices, increasing). Writes the
    path, from the piece outwards, to out[:n]; returns n (0: none). ``dist``: int32 work
    space of the box's size, ``queue`` int64."""
    b0, b1, b2 = piece.shape
    tf = target.reshape(-1)
    ff = free.reshape(-1)
    dist[:] = 0
    offs = np.empty(26, np.int64)
    o0 = np.empty(26, np.int64)
    o1 = np.empty(26, np.int64)
    o2 = np.empty(26, np.int64)
    n_off = 0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                d = abs(dx) + abs(dy) + abs(dz)
                if d == 0 or (six and d != 1):
                    continue
                offs[n_off] = (dx * b1 + dy) * b2 + dz
                o0[n_off], o1[n_off], o2[n_off] = dx, dy, dz
                n_off += 1
    tail = 0
    for s in seeds:
        i, j, k = s // (b1 * b2), (s // b2) % b1, s % b2
        for t in range(n_off):
            ii, jj, kk = i + o0[t], j + o1[t], k + o2[t]
            if 0 <= ii < b0 and 0 <= jj < b1 and 0 <= kk < b2:
                p = s + offs[t]
                if ff[p] and not dist[p]:
                    dist[p] = 1
                    queue[tail] = p
                    tail += 1
    head = 0
    while head < tail:
        p = queue[head]
        head += 1
        i, j, k = p // (b1 * b2), (p // b2) % b1, p % b2
        end = False
        for t in range(n_off):
            ii, jj, kk = i + o0[t], j + o1[t], k + o2[t]
            if 0 <= ii < b0 and 0 <= jj < b1 and 0 <= kk < b2 and tf[p + offs[t]]:
                end = True
                break
        if end:
            n = dist[p]
            for e in range(n - 1, -1, -1):
                out[e] = p
                if e == 0:
                    break
                i, j, k = p // (b1 * b2), (p // b2) % b1, p % b2
                for t in range(n_off):
                    ii, jj, kk = i + o0[t], j + o1[t], k + o2[t]
                    if 0 <= ii < b0 and 0 <= jj < b1 and 0 <= kk < b2 and dist[
                            p + offs[t]] == e:
                        p = p + offs[t]
                        break
            return n
        if dist[p] >= max_len:
            continue
        for t in range(n_off):
            ii, jj, kk = i + o0[t], j + o1[t], k + o2[t]
            if 0 <= ii < b0 and 0 <= jj < b1 and 0 <= kk < b2:
                q = p + offs[t]
                if ff[q] and not dist[q]:
                    dist[q] = dist[p] + 1
                    queue[tail] = q
                    tail += 1
    return 0


@njit(cache=True, nogil=True)
def piece_size(ranks, L, seed, budget, visited, comp):
    """Voxels of the 26-component of rank L holding ``seed``, up to budget + 1."""
    n0, n1, n2 = ranks.shape
    size = _fix_flood(ranks.reshape(-1), L, (n0, n1, n2), seed, budget, visited, comp)
    for u in range(min(size, budget + 1)):
        visited[comp[u]] = 0
    return size


@njit(cache=True, nogil=True)
def _box_runs(arr, value, dims, lo, hi, rs, re, row0):
    """The runs along axis 2 of {arr == value} in the box [lo, hi) of the flat grid ``arr``:
    row x * b1 + y of the box (b = hi - lo) holds runs row0[row] .. row0[row + 1] - 1, run u
    the box z range rs[u] .. re[u] (inclusive), in increasing z. Returns the number of runs."""
    n0, n1, n2 = dims
    b0, b1, b2 = hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]
    n = 0
    for x in range(b0):
        for y in range(b1):
            row0[x * b1 + y] = n
            g = ((lo[0] + x) * n1 + lo[1] + y) * n2 + lo[2]
            z = 0
            while z < b2:
                if arr[g + z] == value:
                    rs[n] = z
                    z += 1
                    while z < b2 and arr[g + z] == value:
                        z += 1
                    re[n] = z - 1
                    n += 1
                else:
                    z += 1
    row0[b0 * b1] = n
    return n


@njit(cache=True, nogil=True)
def _gap_runs(rs, re, row0, n_rows, b2, cs, ce, crow0):
    """The runs of the complement (in the box rows of _box_runs) of the runs rs/re/row0."""
    n = 0
    for r in range(n_rows):
        crow0[r] = n
        z = 0
        for u in range(row0[r], row0[r + 1]):
            if rs[u] > z:
                cs[n] = z
                ce[n] = rs[u] - 1
                n += 1
            z = re[u] + 1
        if z < b2:
            cs[n] = z
            ce[n] = b2 - 1
            n += 1
    crow0[n_rows] = n
    return n


@njit(cache=True, nogil=True, inline="always")
def _find(parent, u):
    while parent[u] != u:
        parent[u] = parent[parent[u]]
        u = parent[u]
    return u


@njit(cache=True, nogil=True)
def _run_components(rs, re, row0, b0, b1, b2, six, parent, root):
    """Components of the set of runs of _box_runs (26- or, ``six``, 6-adjacency) by union-find
    over the runs: root[u] the component (0 ..) of run u; returns (count, count of those with a
    voxel on a face of the box, i.e. 6-adjacent to the voxels around it)."""
    n = row0[b0 * b1]
    for u in range(n):
        parent[u] = u
    ext = 0 if six else 1
    for x in range(b0):
        for y in range(b1):
            r = x * b1 + y
            a0, a1 = row0[r], row0[r + 1]
            if a0 == a1:
                continue
            # the rows before this one (raster order) that may touch it
            for t in range(2 if six else 4):
                if six:
                    dx, dy = (-1, 0) if t == 0 else (0, -1)
                else:
                    dx, dy = (0, -1) if t == 3 else (-1, t - 1)
                xx, yy = x + dx, y + dy
                if xx < 0 or yy < 0 or yy >= b1:
                    continue
                q = xx * b1 + yy
                i, j, c1 = a0, row0[q], row0[q + 1]
                while i < a1 and j < c1:
                    if rs[j] <= re[i] + ext and re[j] + ext >= rs[i]:
                        ri = _find(parent, i)
                        rj = _find(parent, j)
                        if ri < rj:
                            parent[rj] = ri
                        elif rj < ri:
                            parent[ri] = rj
                    # the run that ends first touches nothing after the other one
                    if re[j] < re[i]:
                        j += 1
                    else:
                        i += 1
    count = 0
    for u in range(n):
        ru = _find(parent, u)
        if ru == u:
            root[u] = count
            count += 1
        else:
            root[u] = root[ru]  # ru < u: numbered already
    face = np.zeros(count, np.uint8)
    for x in range(b0):
        for y in range(b1):
            r = x * b1 + y
            edge = x == 0 or x == b0 - 1 or y == 0 or y == b1 - 1
            for u in range(row0[r], row0[r + 1]):
                if edge or rs[u] == 0 or re[u] == b2 - 1:
                    face[root[u]] = 1
    touching = 0
    for c in range(count):
        touching += face[c]
    return count, touching


@njit(cache=True, nogil=True)
def _slab_holds(a_flat, a_value, b_flat, b_value, dims, lo, hi, axis, at):
    """Whether the slab ``at`` of axis ``axis`` of the box [lo, hi) holds the label in the input
    ``a_flat`` (``a_value``) or the output ``b_flat`` (``b_value``)."""
    n0, n1, n2 = dims
    l0, l1, l2 = lo[0], lo[1], lo[2]
    h0, h1, h2 = hi[0], hi[1], hi[2]
    if axis == 0:
        l0, h0 = at, at + 1
    elif axis == 1:
        l1, h1 = at, at + 1
    else:
        l2, h2 = at, at + 1
    for x in range(l0, h0):
        for y in range(l1, h1):
            g = (x * n1 + y) * n2
            for z in range(l2, h2):
                if a_flat[g + z] == a_value or b_flat[g + z] == b_value:
                    return True
    return False


@njit(cache=True, nogil=True)
def change_box(a_flat, a_value, b_flat, b_value, dims, where, max_size, lo, hi):
    """A box [lo, hi) for label_intact around the changes of one label, without a pass over the
    volume: the bounding box of the voxels of ``where`` (every voxel the repair changed) that
    hold the label in the input or the output, with one voxel of margin, grown a slab at a time
    until no face inside the grid holds the label (input or output). Every component of the
    label that meets the box then lies in it, and every one outside it is unchanged, so
    label_intact on the box answers for the whole label. Returns 0 when no changed voxel holds
    the label (nothing of it changed), -1 when the box grew past ``max_size`` voxels, else 1."""
    a_keys = np.empty(1, a_flat.dtype)
    b_keys = np.empty(1, b_flat.dtype)
    a_keys[0] = a_value
    b_keys[0] = b_value
    l2 = np.empty((1, 3), np.int64)
    h2 = np.empty((1, 3), np.int64)
    found = np.empty(1, np.int64)
    change_boxes(a_flat, a_keys, b_flat, b_keys, dims, where, max_size, l2, h2, found)
    for t in range(3):
        lo[t] = l2[0, t]
        hi[t] = h2[0, t]
    return found[0]


@njit(cache=True, nogil=True)
def change_boxes(a_flat, a_keys, b_flat, b_keys, dims, where, max_size, lo, hi, found):
    """change_box for several labels at once (label u: ``a_keys[u]`` in the input,
    ``b_keys[u]`` in the output; its box in lo[u], hi[u], its answer in found[u]), with one
    pass over ``where`` for all of them."""
    n0, n1, n2 = dims
    n_k = a_keys.shape[0]
    m = np.zeros(n_k, np.int64)
    for u in range(n_k):
        for t in range(3):
            lo[u, t] = dims[t]
            hi[u, t] = 0
    for p in where:
        av = a_flat[p]
        bv = b_flat[p]
        c0 = -1
        c1 = c2 = 0
        for u in range(n_k):
            if av == a_keys[u] or bv == b_keys[u]:
                m[u] += 1
                if c0 < 0:
                    c0, c1, c2 = p // (n1 * n2), (p // n2) % n1, p % n2
                if c0 < lo[u, 0]:
                    lo[u, 0] = c0
                if c1 < lo[u, 1]:
                    lo[u, 1] = c1
                if c2 < lo[u, 2]:
                    lo[u, 2] = c2
                if c0 + 1 > hi[u, 0]:
                    hi[u, 0] = c0 + 1
                if c1 + 1 > hi[u, 1]:
                    hi[u, 1] = c1 + 1
                if c2 + 1 > hi[u, 2]:
                    hi[u, 2] = c2 + 1
    l1 = np.empty(3, np.int64)
    h1 = np.empty(3, np.int64)
    for u in range(n_k):
        if m[u] == 0:
            found[u] = 0
            continue
        for t in range(3):
            l1[t] = lo[u, t]
            h1[t] = hi[u, t]
        found[u] = _grow_box(a_flat, a_keys[u], b_flat, b_keys[u], dims, max_size, l1, h1)
        for t in range(3):
            lo[u, t] = l1[t]
            hi[u, t] = h1[t]


@njit(cache=True, nogil=True)
def _grow_box(a_flat, a_value, b_flat, b_value, dims, max_size, lo, hi):
    """change_box's box from the changed voxels' bounding box [lo, hi): -1 or 1 (see there)."""
    for t in range(3):
        lo[t] = max(lo[t] - 1, 0)
        hi[t] = min(hi[t] + 1, dims[t])
    # the box only grows: already too big (changes all over a large label), no slab is read
    if (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]) > max_size:
        return -1
    grown = True
    while grown:
        grown = False
        for t in range(3):
            if lo[t] > 0 and _slab_holds(a_flat, a_value, b_flat, b_value, dims, lo, hi, t,
                                         lo[t]):
                lo[t] -= 1
                grown = True
            if hi[t] < dims[t] and _slab_holds(a_flat, a_value, b_flat, b_value, dims, lo, hi,
                                               t, hi[t] - 1):
                hi[t] += 1
                grown = True
        if (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]) > max_size:
            return -1
    return 1


@njit(cache=True, nogil=True)
def label_intact(a_flat, a_value, b_flat, b_value, dims, lo, hi):
    """Whether the label (``a_value`` in the input ``a_flat``, ``b_value`` in the output) keeps
    its components and cavities: every input component's voxels left lie in one output
    component, no more components, no more cavities (complement components, 6-adjacent, that
    do not reach the outside). [lo, hi): a box holding the label with one voxel of margin
    where the grid allows, so that its faces belong to the outside. Components by union-find
    over the runs along axis 2 (_run_components), not voxel by voxel."""
    b0, b1, b2 = hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]
    n_rows = b0 * b1
    cap = n_rows * ((b2 + 2) // 2)  # runs of a set or its complement: at most this many
    ars, are_ = np.empty(cap, np.int64), np.empty(cap, np.int64)
    brs, bre = np.empty(cap, np.int64), np.empty(cap, np.int64)
    arow, brow = np.empty(n_rows + 1, np.int64), np.empty(n_rows + 1, np.int64)
    parent = np.empty(cap, np.int64)
    aroot, broot = np.empty(cap, np.int64), np.empty(cap, np.int64)
    _box_runs(a_flat, a_value, dims, lo, hi, ars, are_, arow)
    _box_runs(b_flat, b_value, dims, lo, hi, brs, bre, brow)
    na, _ = _run_components(ars, are_, arow, b0, b1, b2, False, parent, aroot)
    nb, _ = _run_components(brs, bre, brow, b0, b1, b2, False, parent, broot)
    if nb > na:
        return False
    # the voxels in both: each input component's in one output component
    first = np.full(na, -1, np.int64)
    for r in range(n_rows):
        i, i1 = arow[r], arow[r + 1]
        j, j1 = brow[r], brow[r + 1]
        while i < i1 and j < j1:
            if ars[i] <= bre[j] and brs[j] <= are_[i]:
                ca, cb = aroot[i], broot[j]
                if first[ca] < 0:
                    first[ca] = cb
                elif first[ca] != cb:
                    return False
            if bre[j] < are_[i]:
                j += 1
            else:
                i += 1
    crs, cre = np.empty(cap, np.int64), np.empty(cap, np.int64)
    crow = np.empty(n_rows + 1, np.int64)
    _gap_runs(brs, bre, brow, n_rows, b2, crs, cre, crow)
    mb, tb = _run_components(crs, cre, crow, b0, b1, b2, True, parent, broot)
    if mb == tb:
        return True  # no cavity at all
    _gap_runs(ars, are_, arow, n_rows, b2, crs, cre, crow)
    ma, ta = _run_components(crs, cre, crow, b0, b1, b2, True, parent, aroot)
    return mb - tb <= ma - ta


# --- the main loop ----------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def run(ranks, n_ranks, keep, frozen, buf, starts, caps, heads, tails, current, rng, stats,
        max_pops, topo, demoted):
    """Process up to ``max_pops`` pops; return (True when every queue is empty, buf).

    ``frozen[r]`` marks locked ranks: their voxels never change and they never gain one. If a
    configuration cannot be repaired under that constraint, its origin and rank are written to
    stats[STUCK_ORIGIN], stats[STUCK_RANK] and the run stops (returns True).
    ``topo[r]`` (uint8 per rank) non-zero anywhere: keep_topology, see _repair_topo; the
    unsafe steps are logged in segment ``keep + 1``; ``demoted`` (uint8, one bit per voxel,
    see _flag_at, when keep_topology is on, else any) flags the voxels already demoted. All
    zero: the paper's
    rule, exactly.
    """
    n0, n1, n2 = ranks.shape
    dims = (n0, n1, n2)
    plane = n1 * n2
    vals = np.empty(64, np.int64)
    before = np.empty(64, np.int64)
    choice_masks = np.empty(6, np.uint64)
    changed_ranks = np.empty(8, np.int64)
    cands = np.empty(6, np.int64)
    use_topo = False
    for t in range(topo.shape[0]):
        if topo[t]:
            use_topo = True
    t_tmp = np.empty(67, np.int64)  # (topo) work space of _repair_topo
    t_targets = np.empty(67, np.int64)
    t_cands = np.empty(67, np.int64)
    t_scratch = np.empty((3, 67), np.int64)
    cand_s = np.empty(24, np.uint64)
    cand_t = np.empty((18, 64), np.int64)
    new_rank = np.empty(64, np.int64)
    wmark = np.zeros(_WMAX + 1, np.int64)
    wstack = np.empty(_WMAX, np.int64)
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
        code = _pattern(ranks, i, j, k, r)
        if not _CRITICAL[code]:
            continue
        _block64(ranks, i, j, k, vals)
        if use_topo:
            for b in range(64):
                before[b] = vals[b]
            if tails[keep + 1] + 16 > caps[keep + 1]:  # (topo) room for _log_breaks
                buf = _reserve(buf, starts, caps, heads, tails, keep + 1, 16)
            status, s = _repair_topo(ranks, n_ranks, keep, frozen, topo, demoted, r, code, i, j,
                                     k, dims, vals, before, buf, starts, caps, heads, tails,
                                     rng, stats, t_tmp, t_targets, t_cands, t_scratch, cand_s,
                                     cand_t, new_rank, wmark, wstack)
            if status == 0:
                stats[STUCK_ORIGIN] = q
                stats[STUCK_RANK] = r
                return True, buf
            n_changed = 1
            changed_ranks[0] = r
            if tails[keep] + 8 > caps[keep]:  # (topo) room made once, as below
                buf = _reserve(buf, starts, caps, heads, tails, keep, 8)
            for w in range(8):  # (topo) the changes are inside the centre cube
                b = _CENTRE_SORTED[w]
                if (s >> np.uint64(b)) & _U1:
                    n_changed = _note(changed_ranks, n_changed, vals[b])
                    n_changed = _note(changed_ranks, n_changed, new_rank[b])
                    _set_voxel_room(ranks, vals, b, new_rank[b], i, j, k, buf, starts, tails,
                                    keep)
            _sort_small(changed_ranks, n_changed)
            for u in range(n_changed):
                t = changed_ranks[u]
                if t < keep:
                    if tails[t] + 27 > caps[t]:
                        buf = _reserve(buf, starts, caps, heads, tails, t, 27)
                    _update_room(before, vals, t, s, i, j, k, n1, n2, buf, starts, tails, stats)
            continue
        m = _block_mask(vals, r)
        # growth: B'(q) = choices whose voxels all have a less important rank than r (and
        # not locked): the centre voxels that may join X_r, then one test per choice
        free8 = 0
        for t in range(8):
            v = vals[_CENTRE_BITS[t]]
            if v > r and not frozen[v]:
                free8 |= 1 << t
        n_allowed = 0
        for c in range(_N_CHOICES[code]):
            cm = _CHOICES[code, c]
            if (cm & ~free8) == 0:
                choice_masks[n_allowed] = _CENTRE_TO_BLOCK[cm]
                n_allowed += 1
        # room for this pop's pushes made here, so that the hot helpers never grow ``buf``
        # (a call that returns an array costs reference counting on every call)
        if tails[keep] + 8 > caps[keep]:
            buf = _reserve(buf, starts, caps, heads, tails, keep, 8)
        # the centre voxels changed (``before``: their ranks before) and X_r's block set after
        if n_allowed > 0:
            stats[_CASE[code]] += 1
            s = choice_masks[_choose(m, choice_masks, n_allowed, False, rng, cands)]
            n_changed = 1
            changed_ranks[0] = r
            for u in range(8):  # in increasing block bit
                b = _CENTRE_SORTED[u]
                if (s >> np.uint64(b)) & _U1:
                    before[b] = vals[b]
                    n_changed = _note(changed_ranks, n_changed, vals[b])
                    _set_voxel_room(ranks, vals, b, r, i, j, k, buf, starts, tails, keep)
            m_after = m | s
        else:
            # fall-back removal: choices on the complement of X_r whose voxels all have a rank
            # to go to (always true without locks: every critical A holds a rank below r)
            comp = (~code) & 0xFF
            n_ch = 0
            for c in range(_N_CHOICES[comp]):
                cm = _CHOICES[comp, c]
                ok = True
                for t in range(8):
                    if (cm >> t) & 1 and _fallback_rank(code, t, vals, r, frozen) < 0:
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
            s = choice_masks[_choose(m, choice_masks, n_ch, True, rng, cands)]
            n_changed = 1
            changed_ranks[0] = r
            # the new ranks first (from the ranks before any change), then the writes
            for t in range(8):
                b = _CENTRE_BITS[t]
                if (s >> np.uint64(b)) & _U1:
                    new_rank[b] = _fallback_rank(code, t, vals, r, frozen)
            for t in range(8):
                b = _CENTRE_BITS[t]
                if not (s >> np.uint64(b)) & _U1:
                    continue
                before[b] = vals[b]
                n_changed = _note(changed_ranks, n_changed, new_rank[b])
                _set_voxel_room(ranks, vals, b, new_rank[b], i, j, k, buf, starts, tails, keep)
            m_after = m & ~s
        # ranks whose sets changed, in increasing order
        _sort_small(changed_ranks, n_changed)
        for u in range(n_changed):
            t = changed_ranks[u]
            if t < keep:
                if tails[t] + 27 > caps[t]:
                    buf = _reserve(buf, starts, caps, heads, tails, t, 27)
                if t == r:
                    _update_masks(m, m_after, t, s, i, j, k, n1, n2, buf, starts, tails, stats)
                else:
                    after_t = _block_mask(vals, t)
                    before_t = after_t & ~s
                    for w in range(8):
                        b = _CENTRE_BITS[w]
                        if (s >> np.uint64(b)) & _U1 and before[b] == t:
                            before_t |= _U1 << np.uint64(b)
                    _update_masks(before_t, after_t, t, s, i, j, k, n1, n2, buf, starts, tails,
                                  stats)
    return False, buf


# --- binary "greedy": the paper's phase by slabs (repair._paper_slabs) -------------------------


@njit(cache=True, nogil=True, inline="always")
def _room(a, n, need, head):
    """``a`` with room for ``need`` more items after a[head:n] (moved to the start when that
    frees enough, else copied to a buffer twice as big); returns (array, new head, new n)."""
    if n + need <= a.shape[0]:
        return a, head, n
    live = n - head
    if head > 0 and live + need <= a.shape[0] and head >= a.shape[0] // 2:
        for u in range(live):
            a[u] = a[head + u]
        return a, 0, live
    grown = np.empty(max(2 * a.shape[0], live + need, 64), np.int64)
    grown[:live] = a[head:n]
    return grown, 0, live


def slab_stream(seed, slab, rnd):
    """The splitmix64 state (a Python int) of slab ``slab`` in round ``rnd`` of the
    slab-parallel paper phase (repair._paper_slabs): ``seed`` xor the splitmix64 finalizer of
    ``slab << 32 | rnd``, which is 0 for slab 0 in round 0, whose stream is then the serial
    phase's. Plain Python: called once per slab and round."""
    z = ((int(slab) << 32) | int(rnd)) & _MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return (int(seed) & _MASK64) ^ z ^ (z >> 31)


def _face_masks():
    out = np.zeros(64, np.uint64)
    for b in range(64):
        x, y, z = b // 16, (b // 4) % 4, b % 4
        m = 0
        for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            u, v, w = x + d[0], y + d[1], z + d[2]
            if 0 <= u < 4 and 0 <= v < 4 and 0 <= w < 4:
                m |= 1 << (u * 16 + v * 4 + w)
        out[b] = m
    return out


_NB6 = _face_masks()  # block bits of the 6 face neighbours of block voxel b


@njit(cache=True, nogil=True, inline="always")
def _row4_rank0(flat, r):
    """The 4 bits (bit z: flat[r + z] == 0) of a row of 4 voxels of rank 0 or 1: the bytes'
    low bits inverted and gathered by one multiply (bits 0, 8, 16, 24 to 21..24)."""
    x = (np.uint64(flat[r]) | (np.uint64(flat[r + 1]) << np.uint64(8))
         | (np.uint64(flat[r + 2]) << np.uint64(16)) | (np.uint64(flat[r + 3]) << np.uint64(24)))
    return ((((x ^ np.uint64(0x01010101)) & np.uint64(0x01010101)) * np.uint64(0x204081))
            >> np.uint64(21)) & np.uint64(15)


def _cubes_of_centre():
    out = np.zeros(256, np.int64)
    for cm in range(256):
        s = int(CENTRE_TO_BLOCK[cm])
        out[cm] = sum(1 << o for o in range(27) if int(CUBE_BLOCK_MASKS[o]) & s)
    return out


# the cubes (bit o, o = ox * 9 + oy * 3 + oz as _cube_code) holding a voxel of the centre-cube
# pattern cm (bit t: cube bit t, CENTRE_TO_BLOCK): those whose count a change of cm can alter
_CUBES_OF_CENTRE = _cubes_of_centre()


# the block bit of the first voxel of cube o (as _cube_code)
_CUBE_SHIFT = np.array([(o // 9) * 16 + ((o // 3) % 3) * 4 + o % 3 for o in range(27)],
                       np.uint64)


@njit(cache=True, nogil=True, inline="always")
def _touching_at(m, s, o):
    """_touching_in(m, s, o) for a cube o known to hold a voxel of ``s`` (its first voxel's
    block bit from the table _CUBE_SHIFT)."""
    return _touching_code(_code22(np.int64((m >> _CUBE_SHIFT[o]) & np.uint64(0x3FFFFF))), s, o)


@njit(cache=True, nogil=True, inline="always")
def _count_cubes(m, s, cubes):
    """_count_touching(m, s) when ``cubes`` (27 bits) holds every cube o that holds a voxel of
    s and no other: those only, in increasing o."""
    n = 0
    c = np.uint64(cubes)
    while c != _U0:
        n += _touching_at(m, s, _cttz(c))
        c &= c - _U1
    return n


# GROWS18 (64 KB): _descent_nb.centre_table with the centre bit 13 taken as set: bit m & 0x3FFFF
# of GROWS18[0] or bit m >> 9 of GROWS18[1] is set exactly when a critical configuration of the
# four cubes around the centre holds the centre once it joins the set
# (_descent_nb._through_centre(m, True) != 0)
GROWS18 = centre_table(True)


@njit(cache=True, nogil=True, inline="always")
def _grows_through(m, b):
    """A critical configuration of the 4x4x4 block set ``m`` holds block voxel b (of the
    centre cube, in m): its 3x3x3 neighbourhood gathered (bit dx * 9 + dy * 3 + dz) and
    looked up in GROWS18 (the same answer as the cubes' count through b)."""
    x0 = b // 16 - 1
    y0 = (b // 4) % 4 - 1
    z0 = b % 4 - 1
    w = _U0
    for dx in range(3):
        for dy in range(3):
            row = (m >> np.uint64((x0 + dx) * 16 + (y0 + dy) * 4 + z0)) & np.uint64(7)
            w |= row << np.uint64(dx * 9 + dy * 3)
    a = w & np.uint64(0x3FFFF)
    c = (w >> np.uint64(9)) & np.uint64(0x3FFFF)
    return ((GROWS18[0, a >> np.uint64(6)] >> (a & np.uint64(63)))
            | (GROWS18[1, c >> np.uint64(6)] >> (c & np.uint64(63)))) & _U1 != _U0


@njit(cache=True, nogil=True, inline="always")
def _grow_creates(m, s):
    """_count_touching(m | s, s) > 0 for a set ``s`` of the centre cube: a configuration of
    m | s through one of its voxels (_grows_through each, the first found ends it)."""
    after = m | s
    x = s
    while x != _U0:
        if _grows_through(after, _cttz(x)):
            return True
        x &= x - _U1
    return False


@njit(cache=True, nogil=True, inline="always")
def _choose_notch(m, choice_masks, n, rng, cands):
    """_choose for growth with the rule's ties broken first by the most face neighbours in the
    set (summed over the choice's voxels: a notch filled before a bump grows), then at
    random (``cands``: scratch for 6). Whether a choice creates a configuration is looked up
    (_grow_creates; session 7 counted the cubes through it, _count_touching: the same choice
    and the same draws). Its first loop is _choose's with the lookup for the count: one
    helper for both (the test as an argument) made run_slab 1.2-3% slower (same-process A/B,
    session 9), so the loop is written twice."""
    n_c = 0
    best = 99
    for c in range(n):
        s = choice_masks[c]
        if not _grow_creates(m, s):
            size = _popcount64(s)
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
    top = -1
    n_t = 0
    for u in range(n_c):
        s = choice_masks[cands[u]]
        score = 0
        x = s
        while x != _U0:
            score += _popcount64(m & _NB6[_cttz(x)])
            x &= x - _U1
        if score > top:
            top = score
            n_t = 0
        if score == top:
            cands[n_t] = cands[u]
            n_t += 1
    if n_t == 1:
        return cands[0]
    return cands[below(rng, n_t)]


@njit(cache=True, nogil=True)
def run_slab(ranks, lo, hi, q, state, out, log, rng, stats, max_pops, notch):
    """The paper's phase on a binary rank image (ranks 0 and 1 only; rank 0 grows, one queue,
    nothing locked: the growth branch of ``run`` with keep = 1) for the origins of planes
    [lo, hi) of axis 0.
    ``notch``: the rule's ties broken by _choose_notch (else at random, as ``run``).

    ``q[state[0]:state[1]]``: the slab's FIFO; ``out[:state[2]]``: the origins of the
    configurations created outside [lo, hi) (in push order: the caller hands them to the slabs
    that own them); ``log[:state[3]]``: the voxels changed (repeats impossible: each goes from
    1 to 0 once). A pop reads planes [lo - 1, hi + 1] and writes [lo, hi] only, so slabs two
    or more planes apart can run at the same time. Processes up to ``max_pops`` pops; returns
    (True when the FIFO is empty, q, out, log), each possibly a new, bigger array. On a pop
    that the rule cannot repair (impossible without locks) its origin goes to
    stats[STUCK_ORIGIN] and the call returns True.
    """
    n0, n1, n2 = ranks.shape
    plane = n1 * n2
    q_lo = lo * plane
    q_hi = hi * plane
    vals = np.empty(64, np.int64)
    choice_masks = np.empty(6, np.uint64)
    choice_cubes = np.empty(6, np.int64)
    cands = np.empty(6, np.int64)
    flat = ranks.reshape(-1)
    head = state[0]
    tail = state[1]
    n_out = state[2]
    n_log = state[3]
    budget = max_pops
    done = False
    while True:
        if head >= tail:
            done = True
            break
        if budget <= 0:
            break
        p = q[head]
        head += 1
        budget -= 1
        stats[POPS] += 1
        i = p // plane
        rem = p - i * plane
        j = rem // n2
        k = rem - j * n2
        if 0 < i and i + 2 < n0 and 0 < j and j + 2 < n1 and 0 < k and k + 2 < n2:
            # the block's rank-0 set straight from the grid, J(p)'s pattern from it (the
            # centre cube, o = 13); the centre cube is inside
            m = _U0
            base = p - plane - n2 - 1
            for x in range(4):
                for y in range(4):
                    m |= _row4_rank0(flat, base + x * plane + y * n2) << np.uint64(x * 16 + y * 4)
            code = _cube_code(m, 13)
            if not _CRITICAL[code]:
                continue
            free8 = 0
            for t in range(8):
                if not (m >> np.uint64(_CENTRE_BITS[t])) & _U1:
                    free8 |= 1 << t
        else:
            code = _pattern(ranks, i, j, k, 0)
            if not _CRITICAL[code]:
                continue
            _block64(ranks, i, j, k, vals)
            m = _block_mask(vals, 0)
            free8 = 0
            for t in range(8):
                if vals[_CENTRE_BITS[t]] > 0:
                    free8 |= 1 << t
        n_allowed = 0
        for c in range(_N_CHOICES[code]):
            cm = _CHOICES[code, c]
            if (cm & ~free8) == 0:
                choice_masks[n_allowed] = _CENTRE_TO_BLOCK[cm]
                choice_cubes[n_allowed] = _CUBES_OF_CENTRE[cm]
                n_allowed += 1
        if n_allowed == 0:
            stats[STUCK_ORIGIN] = p
            stats[STUCK_RANK] = 0
            done = True
            break
        stats[_CASE[code]] += 1
        if notch:
            c = _choose_notch(m, choice_masks, n_allowed, rng, cands)
        else:
            c = _choose(m, choice_masks, n_allowed, False, rng, cands)
        s = choice_masks[c]
        cubes = choice_cubes[c]
        log, _, n_log = _room(log, n_log, 8, 0)
        x = s
        while x != _U0:  # in increasing block bit, as run
            b = _cttz(x)
            x &= x - _U1
            v = p + (b // 16 - 1) * plane + ((b // 4) % 4 - 1) * n2 + b % 4 - 1
            flat[v] = 0
            log[n_log] = v
            n_log += 1
        m_after = m | s
        # run's _update_masks for rank 0 (only the cubes through s can change), the pushes
        # routed by owner, in increasing o
        stats[ELIMINATED] += _count_cubes(m, s, cubes)
        q, head, tail = _room(q, tail, 27, head)
        out, _, n_out = _room(out, n_out, 27, 0)
        created = 0
        cc = np.uint64(cubes)
        while cc != _U0:
            o = _cttz(cc)
            cc &= cc - _U1
            n = _touching_at(m_after, s, o)
            if n:
                created += n
                origin = p + (o // 9 - 1) * plane + ((o // 3) % 3 - 1) * n2 + o % 3 - 1
                if q_lo <= origin < q_hi:
                    q[tail] = origin
                    tail += 1
                else:
                    out[n_out] = origin
                    n_out += 1
        stats[CREATED] += created
    state[0] = head
    state[1] = tail
    state[2] = n_out
    state[3] = n_log
    return done, q, out, log


@njit(cache=True, nogil=True)
def _first_nonzero(flat):
    zero = flat.dtype.type(0)
    n = flat.shape[0]
    first = 0
    while first < n and flat[first] == zero:
        first += 1
    return first


@njit(cache=True, nogil=True)
def _holds_other(flat, fill):
    """True if a value other than 0 and ``fill`` is in ``flat`` (a bool reduction over the
    whole array, which the compiler vectorizes; an early exit or a uint8 accumulator would
    not)."""
    zero = flat.dtype.type(0)
    other = False
    for t in range(flat.shape[0]):
        x = flat[t]
        other |= (x != zero) & (x != fill)
    return other


@njit(cache=True, nogil=True)
def foreground_value(flat):
    """(fill, single): the value for new foreground voxels, the mask's only nonzero value, else
    1; ``single`` when the mask holds no nonzero value other than ``fill``."""
    first = _first_nonzero(flat)
    if first == flat.shape[0]:
        return flat.dtype.type(1), True
    fill = flat[first]
    if _holds_other(flat, fill):
        return flat.dtype.type(1), False
    return fill, True


@njit(cache=True, nogil=True)
def foreground_fill(flat):
    """Value for new foreground voxels: the mask's only nonzero value, else 1."""
    return foreground_value(flat)[0]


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


@njit(cache=True, nogil=True)
def finish_binary_at(ranks_flat, mask_flat, fill, shrink, where, out_flat, changed_flat, write):
    """The binary repair's output where it can differ from the input: ``out_flat`` holds a copy
    of ``mask_flat``; at the voxels ``where`` (the log of changes, repeats allowed) write what
    :func:`finish_binary` writes (only with ``write``) and mark ``changed_flat`` where the rank
    is not the input's. Ranks as the run left them (``shrink``: rank 0 is the background).
    Returns the number of changed voxels."""
    f = fill[0]
    zero = mask_flat.dtype.type(0)
    s = 1 if shrink else 0
    count = 0
    for p in where:
        r = np.int64(ranks_flat[p])
        x = mask_flat[p]
        r0 = (1 if x == zero else 0) ^ s
        if r != r0 and not changed_flat[p]:
            changed_flat[p] = True
            count += 1
        if not write:
            continue
        if (r ^ s) == 0:
            out_flat[p] = x if x != zero else f
        else:
            out_flat[p] = zero
    return count


@njit(cache=True, nogil=True)
def finish_labels_at(ranks_flat, values, vol_flat, where, out_flat, changed_flat):
    """The label repair's output where it can differ from the input: ``out_flat`` holds a copy
    of ``vol_flat``; at the voxels ``where`` (repeats allowed) write ``values[rank]`` and mark
    ``changed_flat`` where that differs from the input. Returns the number of changed voxels."""
    count = 0
    for p in where:
        v = values[ranks_flat[p]]
        out_flat[p] = v
        if v != vol_flat[p] and not changed_flat[p]:
            changed_flat[p] = True
            count += 1
    return count


@njit(cache=True, nogil=True)
def mark_labels_at(ranks_flat, values, vol_flat, where, changed_flat):
    """:func:`finish_labels_at` without the output: mark ``changed_flat`` at the voxels
    ``where`` (repeats allowed) whose label ``values[rank]`` differs from the input; returns
    the number of changed voxels."""
    count = 0
    for p in where:
        if values[ranks_flat[p]] != vol_flat[p] and not changed_flat[p]:
            changed_flat[p] = True
            count += 1
    return count
