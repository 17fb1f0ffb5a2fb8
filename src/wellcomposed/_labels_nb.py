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
