"""numba kernels that scan a volume for critical configurations. No validation here.

Every kernel works on a C-contiguous 3D array and a slab ``[i0, i1)`` of the first axis, so the
caller can split long scans into bounded batches. Cubes are visited for every origin of the grid;
a cube that sticks out past the last index reads "not in the set" there, which counts the squares
of the last slices exactly once and never invents a configuration (see docs/algorithm.md).
"""

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.extending import intrinsic

from ._tables import C1_FACES, C2, PACKED_COUNTS

_PACKED = PACKED_COUNTS
_C1_FACES = C1_FACES.astype(np.int64)
_C2 = C2
_LOW32 = (1 << 32) - 1
_W0 = np.uint64(0)
_W1 = np.uint64(1)


# --- bit-packing: 64 bytes -> one word by one vector compare --------------------------------
# (numba's loops over 64 bytes compile to narrow vector code; these intrinsics give LLVM the
# compare of a <64 x i8> vector and its <64 x i1> mask as one i64, which it lowers to a single
# mask instruction where the CPU has one, e.g. vptestmb + kmovq on AVX-512, pmovmskb on AVX2)

_V64 = ir.VectorType(ir.IntType(8), 64)


def _load64(context, builder, aryty, ary, start):
    data = context.make_array(aryty)(context, builder, ary).data
    return builder.load(builder.bitcast(builder.gep(data, [start]), _V64.as_pointer()), align=1)


@intrinsic
def _nonzero64(typingctx, arr, start):
    """Bits of (arr.flat[start + b] != 0), b < 64, for a C-contiguous one-byte array."""
    sig = types.uint64(arr, types.intp)

    def codegen(context, builder, signature, args):
        v = _load64(context, builder, signature.args[0], args[0], args[1])
        ne = builder.icmp_unsigned("!=", v, ir.Constant(_V64, None))
        return builder.bitcast(ne, ir.IntType(64))

    return sig, codegen


@intrinsic
def _cttz(typingctx, x):
    """Index of the lowest set bit of a nonzero uint64."""
    sig = types.int64(types.uint64)

    def codegen(context, builder, signature, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))

    return sig, codegen


@njit(cache=True, nogil=True, inline="always")
def _column(r00, r01, r10, r11, k):
    # bit a*2+b of the 4-voxel column (i+a, j+b, k)
    return (
        np.int64(r00[k] != 0)
        | (np.int64(r01[k] != 0) << 1)
        | (np.int64(r10[k] != 0) << 2)
        | (np.int64(r11[k] != 0) << 3)
    )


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


# --- label images scanned as they are (no rank volume), skipping uniform rows and cubes --------


@njit(cache=True, nogil=True, inline="always")
def _rows_uniform(r00, r01, r10, r11, n2):
    """True if the four rows hold one value (a branch-free reduction the compiler vectorizes)."""
    v0 = r00[0]
    acc = False
    for k in range(n2):
        v = r00[k]
        acc |= (r01[k] != v) | (r10[k] != v) | (r11[k] != v) | (v != v0)
    return not acc


@njit(cache=True, nogil=True, inline="always")
def _c1_any(p, q, r, s):
    """Square with diagonals (p, q) and (r, s): critical for some label (p's or r's)."""
    return ((p == q) & (r != p) & (s != p)) | ((r == s) & (p != r) & (q != r))


@njit(cache=True, nogil=True, inline="always")
def _maybe_critical(a, b, c, d, e, f, g, h):
    """Necessary condition for the cube (values in code-bit order) to be critical for some label:
    a C1 on one of its three low faces, or two opposite corners each differing from its three
    neighbours (true of every C2, of either kind). Branch-free, so a row of it vectorizes."""
    face2 = _c1_any(a, d, b, c)  # normal 2: bits 0..3
    face1 = _c1_any(a, g, c, e)  # normal 1: bits 0, 2, 4, 6
    face0 = _c1_any(a, f, b, e)  # normal 0: bits 0, 1, 4, 5
    # the 12 edges of the cube: bit t and t ^ 1, t ^ 2, t ^ 4
    ab = a != b
    ac = a != c
    ae = a != e
    bd = b != d
    bf = b != f
    cd = c != d
    cg = c != g
    dh = d != h
    ef = e != f
    eg = e != g
    fh = f != h
    gh = g != h
    iso0 = ab & ac & ae
    iso7 = dh & fh & gh
    iso1 = ab & bd & bf
    iso6 = cg & eg & gh
    iso2 = ac & cd & cg
    iso5 = bf & ef & fh
    iso3 = bd & cd & dh
    iso4 = ae & ef & eg
    c2 = (iso0 & iso7) | (iso1 & iso6) | (iso2 & iso5) | (iso3 & iso4)
    return face0 | face1 | face2 | c2


@njit(cache=True, nogil=True, inline="always")
def _crit_flags(r00, r01, r10, r11, n2, flags):
    """flags[k]: the cube at column k may be critical for some label (see _maybe_critical);
    rows and columns outside the grid must read as a face neighbour (they then never flag)."""
    for k in range(n2 - 1):
        kk = k + 1
        flags[k] = _maybe_critical(r00[k], r01[k], r10[k], r11[k],
                                   r00[kk], r01[kk], r10[kk], r11[kk])
    k = n2 - 1
    flags[k] = _maybe_critical(r00[k], r01[k], r10[k], r11[k], r00[k], r01[k], r10[k], r11[k])


@njit(cache=True, nogil=True, inline="always")
def _inside_bits(hi, hj, hk):
    """Code bits of the cube voxels inside the grid (bit t = c*4 + a*2 + b)."""
    inside = 0xFF
    if not hj:
        inside &= 0x55  # b = 1 outside
    if not hi:
        inside &= 0x33  # a = 1 outside
    if not hk:
        inside &= 0x0F  # c = 1 outside
    return inside


@njit(cache=True, nogil=True, inline="always")
def _eq_bits(r00, r01, r10, r11, k, kk, v):
    """Code bits of the cube voxels at columns k, kk equal to v."""
    return (
        np.int64(r00[k] == v)
        | (np.int64(r01[k] == v) << 1)
        | (np.int64(r10[k] == v) << 2)
        | (np.int64(r11[k] == v) << 3)
        | (np.int64(r00[kk] == v) << 4)
        | (np.int64(r01[kk] == v) << 5)
        | (np.int64(r10[kk] == v) << 6)
        | (np.int64(r11[kk] == v) << 7)
    )


@njit(cache=True, nogil=True, inline="always")
def _voxel(r00, r01, r10, r11, k, kk, t):
    """Value of cube voxel t (code-bit order)."""
    row = r00
    if t & 3 == 1:
        row = r01
    elif t & 3 == 2:
        row = r10
    elif t & 3 == 3:
        row = r11
    return row[kk] if t >= 4 else row[k]


@njit(cache=True, nogil=True)
def scan_values_slab(vol, lo, i0, i1, pos, seen, c1, c2, dist, stop, sites,
                     origin, kind, labs):
    """One pass over the cube origins of slab [i0, i1) of a label volume, for every label.

    Labels are read as *slots* ``value - lo[0]`` (``lo`` a 1-element array of vol's dtype, the
    smallest value; slots below ``len(seen)``). Marks ``seen[slot]`` for every value of the
    slab, adds each label's critical squares / cubes to ``c1[slot]`` / ``c2[slot]``, the distinct
    configurations (critical for at least one label, each once) to ``dist[0]`` / ``dist[1]``.

    With ``sites``, writes each distinct configuration: ``origin`` (linear index of its origin),
    ``kind`` (0, 1, 2: square of that normal axis; 3: cube) and ``labs`` (the slots it is
    critical for, ascending, padded with -1), and returns how many. The scan starts at row
    ``pos = [i, j]``; when fewer than ``4 * n2`` entries are left it stops at a row boundary and
    leaves the next row in ``pos`` (the caller continues with new buffers), else it sets
    ``pos[0] = i1``. With ``stop`` it returns at the first configuration.

    Rows whose four voxel rows hold one value, and cubes holding one value, are skipped (only a
    cube with two or more values can be critical for any label); a two-value cube costs a few
    comparisons and four table loads.
    """
    n0, n1, n2 = vol.shape
    base = lo[0]
    n_words = (n2 + 63) // 64
    flags = np.zeros(64 * n_words, np.bool_)  # past n2: always False
    chg = np.zeros(64 * n_words, np.bool_)
    crit_slot = np.empty(8, np.int64)
    crit_code = np.empty(8, np.int64)
    face_labs = np.empty((3, 2), np.int64)
    face_n = np.zeros(3, np.int64)
    cube_labs = np.empty(4, np.int64)
    cap = origin.shape[0]
    m = 0
    first_row = True
    for i in range(pos[0], i1):
        hi = i + 1 < n0
        j_start = pos[1] if first_row else 0
        first_row = False
        for j in range(j_start, n1):
            if sites and cap - m < 4 * n2 + 4:
                pos[0] = i
                pos[1] = j
                return m
            hj = j + 1 < n1
            r00 = vol[i, j]
            # rows outside the grid read as r00 (their bits are masked below): a configuration
            # needs two values inside
            r01 = vol[i, j + 1] if hj else r00
            r10 = vol[i + 1, j] if hi else r00
            r11 = vol[i + 1, j + 1] if (hi and hj) else (r10 if hi else r01)
            if _rows_uniform(r00, r01, r10, r11, n2):
                seen[np.int64(r00[0] - base)] = 1
                continue
            _crit_flags(r00, r01, r10, r11, n2, flags)
            chg[0] = False
            for k in range(1, n2):
                chg[k] = r00[k] != r00[k - 1]
            base_index = (i * n1 + j) * n2
            inside_row = _inside_bits(hi, hj, True)
            seen[np.int64(r00[0] - base)] = 1
            # the columns flagged or where r00 changes value, 64 at a time by their bits
            for w in range(n_words):
                fw = _nonzero64(flags, 64 * w)
                cw = _nonzero64(chg, 64 * w)
                todo = fw | cw
                while todo != _W0:
                    b = _cttz(todo)
                    todo &= todo - _W1
                    k = 64 * w + b
                    if (cw >> np.uint64(b)) & _W1:  # every value of r00, where it starts
                        seen[np.int64(r00[k] - base)] = 1
                    if not (fw >> np.uint64(b)) & _W1:
                        continue
                    kk = k + 1
                    inside = inside_row
                    if kk == n2:
                        kk = k  # column k again, masked out
                        inside = _inside_bits(hi, hj, False)
                    v0 = r00[k]
                    code0 = _eq_bits(r00, r01, r10, r11, k, kk, v0) & inside
                    rest = inside & ~code0
                    t1 = 0
                    while not (rest >> t1) & 1:
                        t1 += 1
                    v1 = _voxel(r00, r01, r10, r11, k, kk, t1)
                    code1 = _eq_bits(r00, r01, r10, r11, k, kk, v1) & inside
                    s0 = np.int64(v0 - base)
                    s1 = np.int64(v1 - base)
                    seen[s0] = 1
                    seen[s1] = 1
                    n_crit = 0
                    if code0 | code1 == inside:  # two values (the usual case)
                        if _C1_FACES[code0] | _C2[code0]:
                            crit_slot[n_crit] = s0
                            crit_code[n_crit] = code0
                            n_crit += 1
                        if _C1_FACES[code1] | _C2[code1]:
                            crit_slot[n_crit] = s1
                            crit_code[n_crit] = code1
                            n_crit += 1
                        if n_crit == 0:
                            continue
                    else:  # three or more values: every value with its code
                        left = inside
                        while left:
                            t = 0
                            while not (left >> t) & 1:
                                t += 1
                            v = _voxel(r00, r01, r10, r11, k, kk, t)
                            code = _eq_bits(r00, r01, r10, r11, k, kk, v) & inside
                            left &= ~code
                            sv = np.int64(v - base)
                            seen[sv] = 1
                            if _C1_FACES[code] | _C2[code]:
                                crit_slot[n_crit] = sv
                                crit_code[n_crit] = code
                                n_crit += 1
                        if n_crit == 0:
                            continue
                    # the tally and the sites below repeat scan_labels_slab's on purpose: the
                    # same code as two shared helpers (inlined or not) made this scan 1.09-1.23x
                    # slower (same-process A/B, thread time, parcellation(200) and the tissue,
                    # 2026-12-16), though it runs at critical cubes only
                    face_n[0] = 0
                    face_n[1] = 0
                    face_n[2] = 0
                    n_cube = 0
                    for q in range(n_crit):
                        r = crit_slot[q]
                        code = crit_code[q]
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
                        if sites:
                            origin[m] = base_index + k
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
                        if sites:
                            origin[m] = base_index + k
                            kind[m] = 3
                            for t in range(n_cube):  # insertion sort of at most 4 slots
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
                        pos[0] = i1
                        return m
    pos[0] = i1
    return m


# --- binary images on bit-packed rows: 64 voxels per machine word ------------------------------


# uint64 constants as globals: numba freezes them (np.uint64(...) inside a kernel is a call)
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U4 = np.uint64(4)
_U56 = np.uint64(56)
_U63 = np.uint64(63)
_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)


@njit(cache=True, nogil=True, inline="always")
def _popcount(x):
    x = x - ((x >> _U1) & _M1)
    x = (x & _M2) + ((x >> _U2) & _M2)
    x = (x + (x >> _U4)) & _M4
    return np.int64((x * _H01) >> _U56)


@njit(cache=True, nogil=True)
def scan_packed_slab(packed, n_planes, i_global, n2, pos, counts, stop, sites, origin, kind,
                     once=False):
    """C1 / C2 of a bit-packed binary slab, 64 cube origins per step.

    ``packed[p, j, w]`` bit b is voxel (i_global + p, j, 64 w + b); the array has one zero
    plane, row and word more than the slab's voxels (n_planes + 1, n1 + 1, nw + 1) (or the next
    plane of the volume as its last plane), so outside reads as background with no branch and
    no array view in the loop. Cube origins of planes p < n_planes are scanned. Each
    configuration is added to counts[0] (C1) / counts[1] (C2); with ``sites`` its origin (linear
    index) and kind (0, 1, 2: square of that normal axis; 3: cube) are written, starting at row
    ``pos = [p, j]`` and stopping at a row boundary when fewer than ``4 * 64 * nw`` entries are
    left. With ``once`` (the repair's initial queue), each origin with a critical configuration
    is written once, in increasing linear index, and ``kind`` is not written.
    """
    n1 = packed.shape[1] - 1
    nw = packed.shape[2] - 1
    cap = origin.shape[0]
    m = 0
    first_row = True
    for p in range(pos[0], n_planes):
        j_start = pos[1] if first_row else 0
        first_row = False
        for j in range(j_start, n1):
            if sites and cap - m < 4 * 64 * nw + 4:
                pos[0] = p
                pos[1] = j
                return m
            base_index = ((i_global + p) * n1 + j) * n2
            for w in range(nw):
                x0 = packed[p, j, w]
                x1 = packed[p, j + 1, w]
                x2 = packed[p + 1, j, w]
                x3 = packed[p + 1, j + 1, w]
                x4 = (x0 >> _U1) | (packed[p, j, w + 1] << _U63)
                x5 = (x1 >> _U1) | (packed[p, j + 1, w + 1] << _U63)
                x6 = (x2 >> _U1) | (packed[p + 1, j, w + 1] << _U63)
                x7 = (x3 >> _U1) | (packed[p + 1, j + 1, w + 1] << _U63)
                if (x0 == x1) and (x0 == x2) and (x0 == x3) and (x0 == x4) and (x0 == x5) \
                        and (x0 == x6) and (x0 == x7):
                    continue
                f2 = ~(x0 ^ x3) & ~(x1 ^ x2) & (x0 ^ x1)  # normal 2: x0 x1 x2 x3
                f1 = ~(x0 ^ x6) & ~(x2 ^ x4) & (x0 ^ x2)  # normal 1: x0 x2 x4 x6
                f0 = ~(x0 ^ x5) & ~(x1 ^ x4) & (x0 ^ x1)  # normal 0: x0 x1 x4 x5
                # C2: opposite corners (t, 7 - t) equal, the other six equal and different
                # ones. Relative to voxel 0: y_t = x_t ^ x0.
                y1 = x1 ^ x0
                y2 = x2 ^ x0
                y3 = x3 ^ x0
                y4 = x4 ^ x0
                y5 = x5 ^ x0
                y6 = x6 ^ x0
                y7 = x7 ^ x0
                # pair (0, 7): y7 = 0, the others 1
                c2 = ~y7 & y1 & y2 & y3 & y4 & y5 & y6
                # pair (1, 6): y1 = y6, the other six (0, 2, 3, 4, 5, 7) equal, i.e. y = 0,
                # and y1 = 1; similarly for (2, 5) and (3, 4)
                c2 |= y1 & y6 & ~(y2 | y3 | y4 | y5 | y7)
                c2 |= y2 & y5 & ~(y1 | y3 | y4 | y6 | y7)
                c2 |= y3 & y4 & ~(y1 | y2 | y5 | y6 | y7)
                if (f0 | f1 | f2 | c2) == _U0:
                    continue
                n0_ = _popcount(f0)
                n1_ = _popcount(f1)
                n2_ = _popcount(f2)
                nc = _popcount(c2)
                counts[0] += n0_ + n1_ + n2_
                counts[1] += nc
                if sites and once:
                    k0 = base_index + 64 * w
                    u = f0 | f1 | f2 | c2
                    bit = _U1
                    for b in range(64):
                        if u & bit:
                            origin[m] = k0 + b
                            m += 1
                        bit <<= _U1
                elif sites:
                    k0 = base_index + 64 * w
                    bit = _U1
                    for b in range(64):
                        if (f0 | f1 | f2 | c2) & bit:
                            if f0 & bit:
                                origin[m] = k0 + b
                                kind[m] = 0
                                m += 1
                            if f1 & bit:
                                origin[m] = k0 + b
                                kind[m] = 1
                                m += 1
                            if f2 & bit:
                                origin[m] = k0 + b
                                kind[m] = 2
                                m += 1
                            if c2 & bit:
                                origin[m] = k0 + b
                                kind[m] = 3
                                m += 1
                        bit <<= _U1
                else:
                    m += n0_ + n1_ + n2_ + nc
                if stop and m:
                    pos[0] = n_planes
                    return m
    pos[0] = n_planes
    return m


@njit(cache=True, nogil=True)
def repair_scan_ranks_slab(ranks, n_ranks, keep, i0, i1, out, n, found):
    """The repair's initial scan of slices [i0, i1) (``rescan_origins`` on every origin): for
    every origin p in increasing linear index and rank r < keep, ascending, with J(p) critical
    for X_r, write ``p * keep + r`` to ``out[n]``; add the configurations to ``found[0]``.

    Rows of one rank and cubes that cannot be critical for any rank are skipped first
    (_rows_uniform, _crit_flags). Stops before a slice that might not fit in ``out``; returns
    (n, first slice not scanned).
    """
    n0, n1, n2 = ranks.shape
    n_words = (n2 + 63) // 64
    flags = np.zeros(64 * n_words, np.bool_)  # past n2: always False
    crit = np.empty(8, np.int64)
    per_slice = min(keep, 8) * n1 * n2
    for i in range(i0, i1):
        if out.shape[0] - n < per_slice:
            return n, i
        hi = i + 1 < n0
        for j in range(n1):
            hj = j + 1 < n1
            r00 = ranks[i, j]
            r01 = ranks[i, j + 1] if hj else r00
            r10 = ranks[i + 1, j] if hi else r00
            r11 = ranks[i + 1, j + 1] if (hi and hj) else (r10 if hi else r01)
            if _rows_uniform(r00, r01, r10, r11, n2):
                continue
            _crit_flags(r00, r01, r10, r11, n2, flags)
            base = (i * n1 + j) * n2
            inside_row = _inside_bits(hi, hj, True)
            for w in range(n_words):  # the flagged columns, 64 at a time by their bits
                todo = _nonzero64(flags, 64 * w)
                while todo != _W0:
                    k = 64 * w + _cttz(todo)
                    todo &= todo - _W1
                    kk = k + 1
                    inside = inside_row
                    if kk == n2:
                        kk = k
                        inside = _inside_bits(hi, hj, False)
                    left = inside
                    n_crit = 0
                    while left:
                        t = 0
                        while not (left >> t) & 1:
                            t += 1
                        v = _voxel(r00, r01, r10, r11, k, kk, t)
                        code = _eq_bits(r00, r01, r10, r11, k, kk, v) & inside
                        left &= ~code
                        r = np.int64(v)
                        if r < keep and (_C1_FACES[code] | _C2[code]):
                            packed = _PACKED[code]
                            found[0] += (packed & _LOW32) + (packed >> 32)
                            u = n_crit  # insertion: ranks ascending
                            while u > 0 and crit[u - 1] > r:
                                crit[u] = crit[u - 1]
                                u -= 1
                            crit[u] = r
                            n_crit += 1
                    for q in range(n_crit):
                        out[n] = (base + k) * keep + crit[q]
                        n += 1
    return n, i1


@njit(cache=True, nogil=True)
def site_keys(origins, kinds, n1, n2, reverse, spans, x, key):
    """Twice the coordinates of each site into ``x`` (N, 3) (a C1 of normal d at 2 * origin + 1
    off axis d, a C2, kind 3, at 2 * origin + 1; columns reversed with ``reverse``) and the sort
    key (C2 after C1, then lexicographic by position; ``spans`` the ranges of the 3 columns)."""
    plane = n1 * n2
    for t in range(origins.shape[0]):
        o = origins[t]
        d = kinds[t]
        c0 = 2 * (o // plane) + 1
        c1 = 2 * ((o // n2) % n1) + 1
        c2 = 2 * (o % n2) + 1
        if d == 0:
            c0 -= 1
        elif d == 1:
            c1 -= 1
        elif d == 2:
            c2 -= 1
        if reverse:
            c0, c2 = c2, c0
        x[t, 0] = c0
        x[t, 1] = c1
        x[t, 2] = c2
        key[t] = ((np.int64(d == 3) * spans[0] + c0) * spans[1] + c1) * spans[2] + c2


@njit(cache=True, nogil=True)
def merge_order(kinds, key, order):
    """``order`` = the indices sorting ``key`` when the sites of each kind (0, 1, 2: squares of
    that normal; 3: cubes, whose keys are above every square's) come in increasing key, as a
    scan of the cube origins in order emits them: a merge of the three square streams, then
    the cubes, O(N) instead of a sort. Returns False (``order`` unusable) if a stream is out
    of order or two keys tie."""
    n = kinds.shape[0]
    start = np.zeros(5, np.int64)
    for t in range(n):
        start[kinds[t] + 1] += 1
    for d in range(4):
        start[d + 1] += start[d]
    fill = start[:4].copy()
    idx = np.empty(n, np.int64)
    for t in range(n):
        d = kinds[t]
        idx[fill[d]] = t
        fill[d] += 1
    for d in range(4):
        for u in range(start[d] + 1, start[d + 1]):
            if key[idx[u]] <= key[idx[u - 1]]:
                return False
    big = np.iinfo(np.int64).max
    p0, p1, p2 = start[0], start[1], start[2]
    for m in range(start[3]):
        k0 = key[idx[p0]] if p0 < start[1] else big
        k1 = key[idx[p1]] if p1 < start[2] else big
        k2 = key[idx[p2]] if p2 < start[3] else big
        if k0 <= k1 and k0 <= k2:
            if k0 == k1 or k0 == k2:
                return False
            order[m] = idx[p0]
            p0 += 1
        elif k1 <= k2:
            if k1 == k2:
                return False
            order[m] = idx[p1]
            p1 += 1
        else:
            order[m] = idx[p2]
            p2 += 1
    for u in range(start[3], n):
        order[u] = idx[u]
    return True


@njit(cache=True, nogil=True)
def gather_points(x, order, first_col, out):
    """out[t] = x[order[t], first_col:] / 2 (float64)."""
    m = out.shape[1]
    for t in range(order.shape[0]):
        r = order[t]
        for c in range(m):
            out[t, c] = x[r, first_col + c] * 0.5





@intrinsic
def _nonzero64_ranks(typingctx, arr, ranks, start, rz):
    """:func:`_nonzero64`, also writing ranks.flat[start + b] = (arr.flat[start + b] != 0) ^ rz
    (both C-contiguous one-byte arrays of one shape)."""
    sig = types.uint64(arr, ranks, types.intp, types.uint8)

    def codegen(context, builder, signature, args):
        v = _load64(context, builder, signature.args[0], args[0], args[2])
        ne = builder.icmp_unsigned("!=", v, ir.Constant(_V64, None))
        splat = builder.insert_element(ir.Constant(_V64, ir.Undefined), args[3],
                                       ir.Constant(ir.IntType(32), 0))
        splat = builder.shuffle_vector(splat, ir.Constant(_V64, ir.Undefined),
                                       ir.Constant(ir.VectorType(ir.IntType(32), 64), None))
        r = builder.xor(builder.zext(ne, _V64), splat)
        data = context.make_array(signature.args[1])(context, builder, args[1]).data
        builder.store(r, builder.bitcast(builder.gep(data, [args[2]]), _V64.as_pointer()),
                      align=1)
        return builder.bitcast(ne, ir.IntType(64))

    return sig, codegen


@intrinsic
def _other64(typingctx, arr, start, f):
    """Bits of (x != 0 and x != f), x = arr.flat[start + b], b < 64 (one-byte arrays)."""
    sig = types.uint64(arr, types.intp, types.uint8)

    def codegen(context, builder, signature, args):
        v = _load64(context, builder, signature.args[0], args[0], args[1])
        splat = builder.insert_element(ir.Constant(_V64, ir.Undefined), args[2],
                                       ir.Constant(ir.IntType(32), 0))
        splat = builder.shuffle_vector(splat, ir.Constant(_V64, ir.Undefined),
                                       ir.Constant(ir.VectorType(ir.IntType(32), 64), None))
        ne = builder.and_(builder.icmp_unsigned("!=", v, ir.Constant(_V64, None)),
                          builder.icmp_unsigned("!=", v, splat))
        return builder.bitcast(ne, ir.IntType(64))

    return sig, codegen


@njit(cache=True, nogil=True)
def pack_slab(vol, i0, i1, packed, ranks, zero_rank, find):
    """Bit-pack the nonzero set of planes [i0, min(n0, i1 + 1)) of ``vol`` (3D, C-contiguous,
    uint8) into ``packed`` ((i1 - i0 + 1, n1 + 1, nw + 1) uint64, the layout of
    :func:`scan_packed_slab`: bit b of packed[p, j, w] is voxel (i0 + p, j, 64 w + b); every
    other word is written 0), in the same pass, on the slab's own planes [i0, i1):

    * with ``zero_rank`` 0 or 1 (else -1), write the repair's ranks, ``ranks[i, j, k] =
      (vol[i, j, k] != 0) ^ zero_rank`` (``ranks``: uint8, the shape of ``vol``);
    * with ``find[0]`` set (int64[3]), write ``find[1]`` = the value of the slab's first
      nonzero voxel (0: none) and ``find[2]`` = 1 if the slab holds a nonzero value other than
      that one (the repair's fill value, see _repair_nb.foreground_value).
    """
    n0, n1, n2 = vol.shape
    nw = packed.shape[2] - 1
    n_full = n2 // 64
    with_ranks = zero_rank >= 0
    rz = np.uint8(zero_rank if with_ranks else 0)
    want = find[0] != 0
    f = np.uint8(0)
    other = False
    hi = min(n0, i1 + 1)
    for p in range(i1 - i0 + 1):
        i = i0 + p
        if i >= hi:
            for j in range(n1 + 1):
                for w in range(nw + 1):
                    packed[p, j, w] = _U0
            continue
        own = i < i1
        for j in range(n1):
            row = (i * n1 + j) * n2
            for w in range(nw):
                k0 = 64 * w
                if w < n_full:
                    if own and with_ranks:
                        acc = _nonzero64_ranks(vol, ranks, row + k0, rz)
                    else:
                        acc = _nonzero64(vol, row + k0)
                else:
                    acc = _U0
                    for b in range(n2 - k0):
                        nz = vol[i, j, k0 + b] != 0
                        acc |= np.uint64(nz) << np.uint64(b)
                        if own and with_ranks:
                            ranks[i, j, k0 + b] = np.uint8(nz) ^ rz
                packed[p, j, w] = acc
                if want and own and acc != _U0 and not other:
                    if f == 0:  # the slab's first nonzero voxel: its value
                        b = 0
                        while not (acc >> np.uint64(b)) & _U1:
                            b += 1
                        f = vol[i, j, k0 + b]
                    if w < n_full:
                        other = _other64(vol, row + k0, f) != _U0
                    else:
                        for b in range(n2 - k0):
                            x = vol[i, j, k0 + b]
                            if x != 0 and x != f:
                                other = True
            packed[p, j, nw] = _U0
        for w in range(nw + 1):
            packed[p, n1, w] = _U0
    if want:
        find[1] = np.int64(f)
        find[2] = 1 if other else 0


if config.DISABLE_JIT:  # pure Python (coverage runs): the same results, from numpy

    def _bits_of(nonzero):
        return np.uint64(int.from_bytes(np.packbits(nonzero, bitorder="little").tobytes(),
                                        "little"))

    def _nonzero64(arr, start):  # noqa: F811
        return _bits_of(arr.reshape(-1)[start:start + 64] != 0)

    def _nonzero64_ranks(arr, ranks, start, rz):  # noqa: F811
        nonzero = arr.reshape(-1)[start:start + 64] != 0
        ranks.reshape(-1)[start:start + 64] = nonzero.astype(np.uint8) ^ np.uint8(rz)
        return _bits_of(nonzero)

    def _other64(arr, start, f):  # noqa: F811
        x = arr.reshape(-1)[start:start + 64]
        return _bits_of((x != 0) & (x != f))

    def _cttz(x):  # noqa: F811
        x = int(x)
        return (x & -x).bit_length() - 1
