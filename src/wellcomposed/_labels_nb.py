"""numba kernels that map label values to dense ranks and back. No validation here."""

import numpy as np
from numba import njit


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


@njit(cache=True, nogil=True)
def histogram(flat, lo, size):
    """Counts of flat - lo[0]; ``lo`` is a 1-element array of flat's dtype (no mixed types)."""
    base = lo[0]
    counts = np.zeros(size, np.int64)
    for x in flat:
        counts[np.int64(x - base)] += 1
    return counts


@njit(cache=True, nogil=True)
def apply_lut(flat, lo, lut, out):
    base = lo[0]
    for n in range(flat.shape[0]):
        out[n] = lut[np.int64(flat[n] - base)]


@njit(cache=True, nogil=True)
def apply_sorted(flat, sorted_values, rank_of_position, out):
    for n in range(flat.shape[0]):
        out[n] = rank_of_position[np.searchsorted(sorted_values, flat[n])]


@njit(cache=True, nogil=True)
def take(values, ranks_flat, out):
    for n in range(ranks_flat.shape[0]):
        out[n] = values[ranks_flat[n]]
