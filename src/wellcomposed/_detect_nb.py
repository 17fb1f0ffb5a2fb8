"""numba kernels that scan a volume for critical configurations. No validation here.

Every kernel works on a C-contiguous 3D array and a slab ``[i0, i1)`` of the first axis, so the
caller can split long scans into bounded batches. Cubes are visited for every origin of the grid;
a cube that sticks out past the last index reads "not in the set" there, which counts the squares
of the last slices exactly once and never invents a configuration (see docs/algorithm.md).
"""

import numpy as np
from numba import njit

from ._tables import C1_FACES, C2, PACKED_COUNTS

_PACKED = PACKED_COUNTS
_C1_FACES = C1_FACES.astype(np.int64)
_C2 = C2
_LOW32 = (1 << 32) - 1


@njit(cache=True, nogil=True, inline="always")
def _column(r00, r01, r10, r11, k):
    # bit a*2+b of the 4-voxel column (i+a, j+b, k)
    return (
        np.int64(r00[k] != 0)
        | (np.int64(r01[k] != 0) << 1)
        | (np.int64(r10[k] != 0) << 2)
        | (np.int64(r11[k] != 0) << 3)
    )


@njit(cache=True, nogil=True)
def count_binary_slab(vol, i0, i1):
    """(c1, c2) of the nonzero set for cube origins with first index in [i0, i1)."""
    n0, n1, n2 = vol.shape
    zrow = np.zeros(n2, vol.dtype)
    total = np.int64(0)
    c1 = np.int64(0)
    c2 = np.int64(0)
    for i in range(i0, i1):
        for j in range(n1):
            r00 = vol[i, j]
            r01 = vol[i, j + 1] if j + 1 < n1 else zrow
            r10 = vol[i + 1, j] if i + 1 < n0 else zrow
            r11 = vol[i + 1, j + 1] if (i + 1 < n0 and j + 1 < n1) else zrow
            col = _column(r00, r01, r10, r11, 0)
            for k in range(n2 - 1):
                nxt = _column(r00, r01, r10, r11, k + 1)
                total += _PACKED[col | (nxt << 4)]
                col = nxt
            total += _PACKED[col]
        # flush per slice so the packed low half cannot overflow
        c1 += total & _LOW32
        c2 += total >> 32
        total = 0
    return c1, c2


@njit(cache=True, nogil=True)
def find_binary_slab(vol, i0, i1, c1_out, c1_axis, c2_out):
    """Write origins (linear index) of C1 squares / C2 cubes; return how many of each."""
    n0, n1, n2 = vol.shape
    zrow = np.zeros(n2, vol.dtype)
    m1 = 0
    m2 = 0
    for i in range(i0, i1):
        for j in range(n1):
            r00 = vol[i, j]
            r01 = vol[i, j + 1] if j + 1 < n1 else zrow
            r10 = vol[i + 1, j] if i + 1 < n0 else zrow
            r11 = vol[i + 1, j + 1] if (i + 1 < n0 and j + 1 < n1) else zrow
            col = _column(r00, r01, r10, r11, 0)
            base = (i * n1 + j) * n2
            for k in range(n2):
                nxt = _column(r00, r01, r10, r11, k + 1) if k + 1 < n2 else 0
                code = col | (nxt << 4)
                faces = _C1_FACES[code]
                if faces:
                    for d in range(3):
                        if faces >> d & 1:
                            c1_out[m1] = base + k
                            c1_axis[m1] = d
                            m1 += 1
                elif _C2[code]:
                    c2_out[m2] = base + k
                    m2 += 1
                col = nxt
    return m1, m2


@njit(cache=True, nogil=True, inline="always")
def gather_cube(r00, r01, r10, r11, k, n2, outside, vals):
    """Values of the cube at column k into vals (code-bit order); True if they are all equal
    (then vals is left as it was: a uniform cube is critical for no rank)."""
    kk = k + 1
    v0 = np.int64(r00[k])
    if kk < n2:
        if (
            r01[k] == v0 and r10[k] == v0 and r11[k] == v0
            and r00[kk] == v0 and r01[kk] == v0 and r10[kk] == v0 and r11[kk] == v0
        ):
            return True
        vals[4] = r00[kk]
        vals[5] = r01[kk]
        vals[6] = r10[kk]
        vals[7] = r11[kk]
    else:
        for t in range(4, 8):
            vals[t] = outside
    vals[0] = v0
    vals[1] = r01[k]
    vals[2] = r10[k]
    vals[3] = r11[k]
    return False


@njit(cache=True, nogil=True)
def count_ranks_slab(ranks, n_ranks, i0, i1, c1, c2):
    """Add each rank's (c1, c2) to c1[r], c2[r]. ``ranks`` holds 0..n_ranks-1.

    Only cubes with two or more distinct values can be critical for any rank, so uniform cubes
    are skipped after eight loads.
    """
    n0, n1, n2 = ranks.shape
    outside = n_ranks  # a value that is no rank
    zrow = np.full(n2, outside, ranks.dtype)
    vals = np.empty(8, np.int64)
    for i in range(i0, i1):
        for j in range(n1):
            r00 = ranks[i, j]
            r01 = ranks[i, j + 1] if j + 1 < n1 else zrow
            r10 = ranks[i + 1, j] if i + 1 < n0 else zrow
            r11 = ranks[i + 1, j + 1] if (i + 1 < n0 and j + 1 < n1) else zrow
            for k in range(n2):
                if gather_cube(r00, r01, r10, r11, k, n2, outside, vals):
                    continue
                for t in range(8):
                    r = vals[t]
                    if r == outside:
                        continue
                    seen = False
                    for u in range(t):
                        if vals[u] == r:
                            seen = True
                            break
                    if seen:
                        continue
                    code = 0
                    for u in range(8):
                        if vals[u] == r:
                            code |= 1 << u
                    packed = _PACKED[code]
                    c1[r] += packed & _LOW32
                    c2[r] += packed >> 32


@njit(cache=True, nogil=True)
def scan_labels_slab(ranks, n_ranks, i0, i1, c1, c2, dist, stop, origin, kind, labs):
    """One pass over the cube origins of slab [i0, i1) for every rank at once.

    Adds each rank's critical squares / cubes to ``c1[r]`` / ``c2[r]`` and the *distinct*
    configurations (critical for at least one rank, each once) to ``dist[0]`` / ``dist[1]``.
    Sites are written while they fit: ``origin`` (linear index of the origin), ``kind`` (0, 1, 2:
    square of that normal axis; 3: cube) and ``labs`` (the ranks it is critical for, ascending,
    padded with -1); the number of distinct sites of the slab is returned, even when it exceeds
    ``len(origin)`` (then the caller scans the slab again with room for them all). With ``stop``
    the scan returns at the first configuration found.
    """
    n0, n1, n2 = ranks.shape
    outside = n_ranks  # a value that is no rank
    zrow = np.full(n2, outside, ranks.dtype)
    vals = np.empty(8, np.int64)
    face_labs = np.empty((3, 2), np.int64)
    face_n = np.zeros(3, np.int64)
    cube_labs = np.empty(4, np.int64)
    cap = origin.shape[0]
    m = 0
    for i in range(i0, i1):
        for j in range(n1):
            r00 = ranks[i, j]
            r01 = ranks[i, j + 1] if j + 1 < n1 else zrow
            r10 = ranks[i + 1, j] if i + 1 < n0 else zrow
            r11 = ranks[i + 1, j + 1] if (i + 1 < n0 and j + 1 < n1) else zrow
            base = (i * n1 + j) * n2
            for k in range(n2):
                if gather_cube(r00, r01, r10, r11, k, n2, outside, vals):
                    continue
                face_n[0] = 0
                face_n[1] = 0
                face_n[2] = 0
                n_cube = 0
                for t in range(8):
                    r = vals[t]
                    if r == outside:
                        continue
                    seen = False
                    for u in range(t):
                        if vals[u] == r:
                            seen = True
                            break
                    if seen:
                        continue
                    code = 0
                    for u in range(t, 8):
                        if vals[u] == r:
                            code |= 1 << u
                    faces = _C1_FACES[code]
                    if faces:
                        for d in range(3):
                            if faces >> d & 1:
                                c1[r] += 1
                                face_labs[d, face_n[d]] = r
                                face_n[d] += 1
                    elif _C2[code]:
                        c2[r] += 1
                        cube_labs[n_cube] = r
                        n_cube += 1
                for d in range(3):
                    nl = face_n[d]
                    if nl == 0:
                        continue
                    dist[0] += 1
                    if m < cap:
                        origin[m] = base + k
                        kind[m] = d
                        a = face_labs[d, 0]
                        b = face_labs[d, 1] if nl == 2 else -1
                        if nl == 2 and b < a:
                            a, b = b, a
                        labs[m, 0] = a
                        labs[m, 1] = b
                        labs[m, 2] = -1
                        labs[m, 3] = -1
                    m += 1
                if n_cube:
                    dist[1] += 1
                    if m < cap:
                        origin[m] = base + k
                        kind[m] = 3
                        for t in range(n_cube):  # insertion sort of at most 4 ranks
                            x = cube_labs[t]
                            u = t
                            while u > 0 and labs[m, u - 1] > x:
                                labs[m, u] = labs[m, u - 1]
                                u -= 1
                            labs[m, u] = x
                        for t in range(n_cube, 4):
                            labs[m, t] = -1
                    m += 1
                if stop and m:
                    return m
    return m
