"""Lookup tables over the 256 patterns of a 2x2x2 cube, built from the definitions.

A cube with origin ``p`` holds the voxels ``p + (a, b, c)``, ``a, b, c in {0, 1}``. Its
8-bit *code* has bit ``c * 4 + a * 2 + b`` set when that voxel is in the set: the low nibble is
the column at ``k = p[2]`` and the high nibble the column at ``k + 1``, so the code of the next
cube along the fastest axis is ``(code >> 4) | (next_column << 4)``.

Everything here is plain Python run once at import (a few milliseconds); the numba kernels read
the resulting arrays as compile-time constants.
"""

from itertools import combinations

import numpy as np

#: offsets (a, b, c) of the 8 cube voxels, indexed by code bit
CUBE_OFFSETS = np.array(
    [((t >> 1) & 1, t & 1, t >> 2) for t in range(8)], dtype=np.int64
)

CASE_NAMES = ("A1", "A2", "A3(1)", "A3(2)", "B(1)", "B(2)")


def _bit(a, b, c):
    return c * 4 + a * 2 + b


def _face_bits(axis):
    """Bits of the square through the origin whose normal is ``axis`` (the 'low' face)."""
    return [t for t in range(8) if CUBE_OFFSETS[t][axis] == 0]


FACE_BITS = tuple(tuple(_face_bits(d)) for d in range(3))
#: 8-bit masks of the three low faces
FACE_MASKS = np.array([sum(1 << t for t in FACE_BITS[d]) for d in range(3)], dtype=np.int64)


def _is_c1(code, axis):
    """Definition 4.2 on the low face of normal ``axis``: two in, two out, the two in diagonal."""
    inside = [t for t in FACE_BITS[axis] if code >> t & 1]
    if len(inside) != 2:
        return False
    u, v = (CUBE_OFFSETS[t] for t in inside)
    return int(np.abs(u - v).sum()) == 2  # diagonal on a square: differ in both in-plane axes


def _is_c2(code):
    """Definition 4.3: two (or six) in, and the two in (or out) are opposite corners."""
    n = bin(code).count("1")
    if n == 2:
        odd = [t for t in range(8) if code >> t & 1]
    elif n == 6:
        odd = [t for t in range(8) if not code >> t & 1]
    else:
        return False
    u, v = (CUBE_OFFSETS[t] for t in odd)
    return int(np.abs(u - v).sum()) == 3


def _lex_key(t):
    a, b, c = CUBE_OFFSETS[t]
    return int(a * 4 + b * 2 + c)  # order of the voxels' linear indices


def _choices(code):
    """B(q) for the set whose pattern is ``code``: minimal sets hitting every config's background.

    Returned in the canonical order of docs/algorithm.md (tuples of linear indices, sorted).
    """
    faces = [d for d in range(3) if _is_c1(code, d)]
    backgrounds = [int(FACE_MASKS[d]) & ~code for d in faces]
    if _is_c2(code):
        backgrounds.append(~code & 0xFF)
    if not backgrounds:
        return []
    union = 0
    for m in backgrounds:
        union |= m
    bits = [t for t in range(8) if union >> t & 1]
    hitting = []
    for size in range(1, len(bits) + 1):
        for subset in combinations(bits, size):
            s = sum(1 << t for t in subset)
            if all(s & m for m in backgrounds) and not any(h & s == h for h in hitting):
                hitting.append(s)
    hitting.sort(key=lambda s: sorted(_lex_key(t) for t in range(8) if s >> t & 1))
    return hitting


def _case(code):
    faces = [d for d in range(3) if _is_c1(code, d)]
    if len(faces) == 1:
        return 0
    if len(faces) == 2:
        return 1
    if len(faces) == 3:
        return 2 if not code & 1 else 3  # origin voxel q (bit 0) out: A3(1); in: A3(2)
    if _is_c2(code):
        return 4 if bin(code).count("1") == 6 else 5
    return -1


def _build():
    c1_faces = np.zeros(256, np.uint8)  # bit d: low face of normal d is C1
    c1_count = np.zeros(256, np.int64)
    c2 = np.zeros(256, np.int64)
    case = np.full(256, -1, np.int64)
    n_choices = np.zeros(256, np.int64)
    choices = np.zeros((256, 6), np.int64)
    for code in range(256):
        for d in range(3):
            if _is_c1(code, d):
                c1_faces[code] |= 1 << d
                c1_count[code] += 1
        c2[code] = _is_c2(code)
        case[code] = _case(code)
        ch = _choices(code)
        n_choices[code] = len(ch)
        choices[code, : len(ch)] = ch
    # c1 count in the low 32 bits, c2 in the high 32 bits: one table load per cube
    packed = c1_count + (c2 << 32)
    return c1_faces, c1_count, c2, case, n_choices, choices, packed


C1_FACES, C1_COUNT, C2, CASE, N_CHOICES, CHOICES, PACKED_COUNTS = _build()
CRITICAL = (C1_FACES > 0) | (C2 > 0)

# --- the 4x4x4 block around an origin q, used by the repair kernel -------------------------
# Block voxel (x, y, z), x, y, z in 0..3, is q + (x-1, y-1, z-1); its block bit is x*16 + y*4 + z,
# so increasing block bit is increasing linear index of the grid voxel.


def _block_bit(x, y, z):
    return x * 16 + y * 4 + z


#: block bit of cube bit t of the cube with block-local origin o (27 origins, lexicographic)
BLOCK_ORIGINS = np.array(
    [(x, y, z) for x in range(3) for y in range(3) for z in range(3)], dtype=np.int64
)
CUBE_BLOCK_BITS = np.array(
    [[_block_bit(*(o + CUBE_OFFSETS[t])) for t in range(8)] for o in BLOCK_ORIGINS],
    dtype=np.int64,
)
CUBE_BLOCK_MASKS = np.array(
    [sum(1 << int(b) for b in row) for row in CUBE_BLOCK_BITS], dtype=np.uint64
)
FACE_BLOCK_MASKS = np.array(
    [
        [sum(1 << int(CUBE_BLOCK_BITS[i][t]) for t in FACE_BITS[d]) for d in range(3)]
        for i in range(len(BLOCK_ORIGINS))
    ],
    dtype=np.uint64,
)
#: index of the central cube (origin q itself) among BLOCK_ORIGINS
CENTRE = 13

#: block mask of each 8-bit pattern of the central cube
CENTRE_TO_BLOCK = np.array(
    [
        sum(1 << int(CUBE_BLOCK_BITS[CENTRE][t]) for t in range(8) if m >> t & 1)
        for m in range(256)
    ],
    dtype=np.uint64,
)

# --- the 3x3x3 block around one voxel v, used by the descent kernels -------------------------
# Block voxel (x, y, z), x, y, z in 0..2, is v + (x-1, y-1, z-1), block index x*9 + y*3 + z; the
# 8 cubes containing v have block-local origins o in {0, 1}^3, numbered ox*4 + oy*2 + oz.
CUBE27_BITS = np.array(
    [
        [
            (ox + int(CUBE_OFFSETS[t][0])) * 9
            + (oy + int(CUBE_OFFSETS[t][1])) * 3
            + (oz + int(CUBE_OFFSETS[t][2]))
            for t in range(8)
        ]
        for ox in range(2) for oy in range(2) for oz in range(2)
    ],
    dtype=np.int64,
)
#: bit d set: the low face of normal d of cube o contains v (v's local coordinate along d is 0)
CUBE27_FACES_WITH_CENTRE = np.array(
    [(ox << 0) | (oy << 1) | (oz << 2) for ox in range(2) for oy in range(2) for oz in range(2)],
    dtype=np.int64,
)

#: SUB9[s, oy*2 + oz]: the 2x2 square at (oy, oz) of a 3x3 slab mask s (bit y*3 + z), placed at
#: the code bits c*4 + b of its (b, c) voxels; a cube's code is SUB9[slab a=0] | SUB9[slab a=1] << 2
SUB9 = np.array(
    [
        [
            sum(((s >> ((oy + b) * 3 + oz + c)) & 1) << (c * 4 + b) for b in range(2) for c in range(2))
            for oy in range(2) for oz in range(2)
        ]
        for s in range(512)
    ],
    dtype=np.int64,
)
#: THROUGH_CENTRE[code, o]: critical configurations of cube o (of the 8 around v) that hold v
THROUGH_CENTRE = np.array(
    [
        [int(C2[code]) + bin(int(C1_FACES[code]) & int(CUBE27_FACES_WITH_CENTRE[o])).count("1")
         for o in range(8)]
        for code in range(256)
    ],
    dtype=np.int64,
)

# --- simple points on the 3x3x3 block (topology-preserving moves of the descent) ------------
# Block index x*9 + y*3 + z as above; CENTRE27 is v itself. A voxel is *simple* for a set X with
# 26-adjacency for X and 6-adjacency for its complement when X minus v, within the 26
# neighbours, is one 26-component, and the complement within the 18 neighbours has exactly one
# 6-component 6-adjacent to v (Bertrand's topological numbers T26 = T6bar = 1). Adding or
# removing a simple voxel changes no component, tunnel or cavity.
CENTRE27 = 13


def _block_xyz(b):
    return b // 9 - 1, (b // 3) % 3 - 1, b % 3 - 1


def _l1(b):
    return sum(abs(c) for c in _block_xyz(b))


#: the 26 neighbours of v in the block, and the 18 (face or edge adjacent) ones, as bit masks
NEIGHBOURS26_MASK = sum(1 << b for b in range(27) if b != CENTRE27)
NEIGHBOURS18_MASK = sum(1 << b for b in range(27) if 1 <= _l1(b) <= 2)
FACES6_MASK = sum(1 << b for b in range(27) if _l1(b) == 1)
#: ADJ26[b]: the block voxels 26-adjacent to b, without v; ADJ6_IN18[b]: 6-adjacent to b, in N18
ADJ26 = np.array(
    [sum(1 << u for u in range(27) if u != b and u != CENTRE27
         and max(abs(p - q) for p, q in zip(_block_xyz(b), _block_xyz(u))) == 1)
     for b in range(27)],
    dtype=np.int64,
)
ADJ6_IN18 = np.array(
    [sum(1 << u for u in range(27) if (NEIGHBOURS18_MASK >> u) & 1
         and sum(abs(p - q) for p, q in zip(_block_xyz(b), _block_xyz(u))) == 1)
     for b in range(27)],
    dtype=np.int64,
)
