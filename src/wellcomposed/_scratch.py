"""Volume-sized scratch arrays kept for the next call (binary "greedy"'s bit sets and marks).

Binary "greedy" needs two arrays of one bit and two bits per voxel that it uses sparsely and
hands back all zero: the critical voxels' bits and the prunes' marks. Fresh ones cost page
faults when the caller holds the previous result (as a benchmark or a pipeline does) and a
memset; kept ones cost neither (session 8, G2 GM, 8.7 M voxels, a fresh process, paper and
greedy in pairs: 762 page faults per greedy call right after a paper call without the store,
492 with it; what is left is the output buffers', which paper pays alike: 421-496 after greedy).

:func:`take` hands out an array of ``n`` items of ``dtype`` (a kept one if there is one of
that size and kind, else a new one); :func:`give` keeps it for the next :func:`take`. An array
is only ever in the store or with one caller: ``take`` removes it from the store under a lock,
so two repairs running at the same time (threads) never get the same array, and only
scratch arrays are given (never an array a result refers to, nor a view). Bounded: arrays of
at most MAX_ARRAY_BYTES (8 MB) are kept, MAX_BYTES (24 MB) in all; a ``give`` over the bound
drops the oldest arrays kept first. Binary "greedy" keeps 3/8 byte per voxel (the bits 1/8,
the prunes' marks 1/4): all of it for volumes up to 2^25 voxels (8 MB of marks, 12 MB in all),
so at most two such sets. An exception on the way leaves the arrays it had taken to the
garbage collector. :func:`clear` empties the store.
"""

import os
import threading

import numpy as np

MAX_ARRAY_BYTES = 8 << 20
MAX_BYTES = 24 << 20

_LOCK = threading.Lock()
_STORE = []  # (key, array), oldest first; key = (dtype.str, n, zero)
_BYTES = [0]


def take(n, dtype, zero):
    """An array of ``n`` items of ``dtype``: zero if ``zero`` (a kept zero one, or
    np.zeros), else undefined (a kept one of either kind, or np.empty)."""
    dtype = np.dtype(dtype)
    with _LOCK:
        for u in range(len(_STORE) - 1, -1, -1):  # the newest first (the most likely cached)
            (s, m, z), a = _STORE[u]
            if s == dtype.str and m == n and (z or not zero):
                del _STORE[u]
                _BYTES[0] -= a.nbytes
                return a
    return np.zeros(n, dtype) if zero else np.empty(n, dtype)


def give(a, zero):
    """Keep ``a`` (from :func:`take`, no longer used by anyone) for a later :func:`take`;
    ``zero``: every item of ``a`` is zero."""
    if (a.nbytes > min(MAX_ARRAY_BYTES, MAX_BYTES) or a.base is not None
            or not a.flags.c_contiguous):
        return
    with _LOCK:
        while _STORE and _BYTES[0] + a.nbytes > MAX_BYTES:
            _BYTES[0] -= _STORE.pop(0)[1].nbytes
        _STORE.append(((a.dtype.str, a.shape[0], bool(zero)), a))
        _BYTES[0] += a.nbytes


def clear():
    """Drop every array kept."""
    with _LOCK:
        _STORE.clear()
        _BYTES[0] = 0


def _after_fork():  # the lock may have been held by a thread the child does not have
    global _LOCK
    _LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)
