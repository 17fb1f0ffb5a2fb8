"""numba kernels that map label values to dense ranks and back. No validation here.

Label images are piecewise constant: the kernels work in blocks of ``_BLOCK`` voxels and treat
a block holding one value with one lookup (the one-value test is a branch-free reduction the
compiler vectorizes), so a pass costs about a copy of the data.
"""

import numpy as np
from numba import njit

_BLOCK = 64


@njit(cache=True, nogil=True)
def min_max(flat):
    lo = flat[0]
    hi = flat[0]
    for x in flat:
        if x < lo:
            lo = x
        if x > hi:
            hi = x
    return lo, hi


@njit(cache=True, nogil=True, inline="always")
def _one_value(flat, a):
    """True if flat[a:a + _BLOCK] holds one value (a uint8 OR-reduction: it vectorizes)."""
    v = flat[a]
    acc = np.uint8(0)
    for t in range(_BLOCK):
        acc |= np.uint8(flat[a + t] != v)
    return acc == 0


@njit(cache=True, nogil=True)
def present(flat, lo, size):
    """seen[x - lo[0]] = 1 for every x in flat (``lo`` a 1-element array of flat's dtype)."""
    base = lo[0]
    seen = np.zeros(size, np.uint8)
    n = flat.shape[0]
    whole = n - n % _BLOCK
    for a in range(0, whole, _BLOCK):
        if _one_value(flat, a):
            seen[np.int64(flat[a] - base)] = 1
        else:
            for t in range(a, a + _BLOCK):
                seen[np.int64(flat[t] - base)] = 1
    for t in range(whole, n):
        seen[np.int64(flat[t] - base)] = 1
    return seen


@njit(cache=True, nogil=True)
def apply_lut(flat, lo, lut, out):
    base = lo[0]
    n = flat.shape[0]
    whole = n - n % _BLOCK
    for a in range(0, whole, _BLOCK):
        if _one_value(flat, a):
            r = lut[np.int64(flat[a] - base)]
            for t in range(a, a + _BLOCK):
                out[t] = r
        else:
            for t in range(a, a + _BLOCK):
                out[t] = lut[np.int64(flat[t] - base)]
    for t in range(whole, n):
        out[t] = lut[np.int64(flat[t] - base)]


@njit(cache=True, nogil=True)
def apply_sorted(flat, sorted_values, rank_of_position, out):
    for n in range(flat.shape[0]):
        out[n] = rank_of_position[np.searchsorted(sorted_values, flat[n])]


@njit(cache=True, nogil=True)
def take(values, ranks_flat, out):
    n = ranks_flat.shape[0]
    whole = n - n % _BLOCK
    for a in range(0, whole, _BLOCK):
        if _one_value(ranks_flat, a):
            v = values[ranks_flat[a]]
            for t in range(a, a + _BLOCK):
                out[t] = v
        else:
            for t in range(a, a + _BLOCK):
                out[t] = values[ranks_flat[t]]
    for t in range(whole, n):
        out[t] = values[ranks_flat[t]]


# --- few labels: branch-free selects over a fixed number of keys -------------------------------
#
# A per-voxel table lookup is a gather the compiler does not vectorize (~1 ns a voxel); with at
# most _FEW keys, eight compares and selects per voxel are, and cost about a copy.

_FEW = 8


@njit(cache=True, nogil=True)
def present_few(flat, keys):
    """seen[e] = 1 if keys[e] is in flat (``keys`` exactly _FEW values of flat's dtype)."""
    k0, k1, k2, k3, k4, k5, k6, k7 = (keys[0], keys[1], keys[2], keys[3], keys[4], keys[5],
                                      keys[6], keys[7])
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = False
    for t in range(flat.shape[0]):
        x = flat[t]
        s0 |= x == k0
        s1 |= x == k1
        s2 |= x == k2
        s3 |= x == k3
        s4 |= x == k4
        s5 |= x == k5
        s6 |= x == k6
        s7 |= x == k7
    return np.array([s0, s1, s2, s3, s4, s5, s6, s7], np.uint8)


@njit(cache=True, nogil=True)
def apply_few(flat, keys, ranks, out):
    """out[t] = ranks[e] where flat[t] == keys[e]: ``keys`` and ``ranks`` exactly _FEW entries
    (pad with copies of the first pair), every value of flat one of the keys."""
    k1, k2, k3, k4, k5, k6, k7 = keys[1], keys[2], keys[3], keys[4], keys[5], keys[6], keys[7]
    q0, q1, q2, q3, q4, q5, q6, q7 = (ranks[0], ranks[1], ranks[2], ranks[3], ranks[4],
                                      ranks[5], ranks[6], ranks[7])
    for t in range(flat.shape[0]):
        x = flat[t]
        r = q0
        r = q1 if x == k1 else r
        r = q2 if x == k2 else r
        r = q3 if x == k3 else r
        r = q4 if x == k4 else r
        r = q5 if x == k5 else r
        r = q6 if x == k6 else r
        r = q7 if x == k7 else r
        out[t] = r


@njit(cache=True, nogil=True)
def ranks_to_values_few(buf, values):
    """buf[t] = values[buf[t]] in place: ``buf`` one-byte ranks (below _FEW), ``values`` _FEW
    entries of buf's dtype (the labels' bytes; pad with copies of the first)."""
    q1, q2, q3, q4, q5, q6, q7 = (values[1], values[2], values[3], values[4], values[5],
                                  values[6], values[7])
    q0 = values[0]
    for t in range(buf.shape[0]):
        x = buf[t]
        r = q0
        r = q1 if x == 1 else r
        r = q2 if x == 2 else r
        r = q3 if x == 3 else r
        r = q4 if x == 4 else r
        r = q5 if x == 5 else r
        r = q6 if x == 6 else r
        r = q7 if x == 7 else r
        buf[t] = r
