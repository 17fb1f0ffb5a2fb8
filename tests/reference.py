"""Slow, obviously-correct reference implementation of ``docs/algorithm.md``.

Written from the definitions, for clarity and not for speed (volumes up to about 8x8x8).
Nothing here imports ``wellcomposed``: the test-suite compares the fast numba kernels of the
package against this module, so the two must stay independent.

Conventions (docs/algorithm.md, "Grid, coordinates, outside"):

* a volume has shape ``(n0, n1, n2)``; a 2D image of shape ``(n1, n2)`` is the volume
  ``(1, n1, n2)``;
* a voxel is a tuple ``(i, j, k)``; its linear index is ``(i * n1 + j) * n2 + k``;
* a *configuration* is ``(kind, p)``: ``kind`` 0, 1, 2 is the 2x2 square ``N_kind(p)`` (normal
  axis ``kind``), ``kind`` 3 the 2x2x2 cube ``N(p)``; ``p`` is its origin (smallest corner).
  Only configurations lying entirely inside the grid exist.
"""

from __future__ import annotations

import itertools
from collections import deque

import numpy as np

MASK64 = (1 << 64) - 1
CUBE = 3
KINDS = (0, 1, 2, CUBE)
CASES = ("A1", "A2", "A3(1)", "A3(2)", "B(1)", "B(2)")


# --------------------------------------------------------------------------------------------
# random numbers
# --------------------------------------------------------------------------------------------


class SplitMix64:
    """splitmix64 exactly as in docs/algorithm.md, "Random numbers"."""

    def __init__(self, seed):
        self.state = int(seed) & MASK64

    def next(self):
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK64
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        return z ^ (z >> 31)

    def below(self, n):
        return ((self.next() >> 32) * n) >> 32


# --------------------------------------------------------------------------------------------
# grid
# --------------------------------------------------------------------------------------------


def as_volume(a):
    """A 2D image (n1, n2) as the volume (1, n1, n2); 3D unchanged."""
    a = np.asarray(a)
    if a.ndim == 2:
        a = a.reshape((1,) + a.shape)
    if a.ndim != 3:
        raise ValueError(f"expected a 2D or 3D array, got shape {a.shape}")
    return a


def linear_index(v, shape):
    i, j, k = v
    n0, n1, n2 = shape
    return (i * n1 + j) * n2 + k


def in_grid(v, shape):
    return all(0 <= v[d] < shape[d] for d in range(3))


def grid_voxels(shape):
    """All voxels in increasing linear index."""
    return [tuple(v) for v in itertools.product(*(range(n) for n in shape))]


def add(u, w):
    return (u[0] + w[0], u[1] + w[1], u[2] + w[2])


def sub(u, w):
    return (u[0] - w[0], u[1] - w[1], u[2] - w[2])


def offsets(kind):
    """Offsets of the voxels of N_kind(p) (kind 0, 1, 2) or N(p) (kind 3) from p."""
    result = []
    for off in itertools.product((0, 1), repeat=3):
        if kind == CUBE or off[kind] == 0:
            result.append(off)
    return result


def config_voxels(config):
    kind, p = config
    return [add(p, off) for off in offsets(kind)]


def config_in_grid(config, shape):
    return all(in_grid(v, shape) for v in config_voxels(config))


def J(p, shape):
    """The configurations of J(p) = {N0(p), N1(p), N2(p), N(p)} that lie inside the grid."""
    return [(kind, p) for kind in KINDS if config_in_grid((kind, p), shape)]


def all_configs(shape):
    """Every in-grid square and cube once, by origin in increasing linear index."""
    result = []
    for p in grid_voxels(shape):
        result.extend(J(p, shape))
    return result


def configs_containing(v, shape):
    """Every in-grid square and cube that contains voxel v."""
    result = []
    for kind in KINDS:
        for off in offsets(kind):
            p = sub(v, off)
            if in_grid(p, shape) and config_in_grid((kind, p), shape):
                result.append((kind, p))
    return result


# Definitions 3.1 - 3.3 (delta = 1)
def face_adjacent(u, w):
    return sum(abs(u[d] - w[d]) for d in range(3)) == 1


def edge_adjacent(u, w):
    diffs = sorted(abs(u[d] - w[d]) for d in range(3))
    return diffs == [0, 1, 1]


def corner_adjacent(u, w):
    return all(abs(u[d] - w[d]) == 1 for d in range(3))


# --------------------------------------------------------------------------------------------
# critical configurations (Definitions 4.2, 4.3)
# --------------------------------------------------------------------------------------------


def is_critical(config, member):
    """member(v) -> bool tells whether voxel v is in the set X."""
    kind, _ = config
    voxels = config_voxels(config)
    inside = [v for v in voxels if member(v)]
    outside = [v for v in voxels if not member(v)]
    if kind != CUBE:  # Definition 4.2 (C1)
        return (
            len(inside) == 2
            and edge_adjacent(inside[0], inside[1])
            and edge_adjacent(outside[0], outside[1])
        )
    # Definition 4.3 (C2)
    if len(inside) == 2:
        return corner_adjacent(inside[0], inside[1])
    if len(inside) == 6:
        return corner_adjacent(outside[0], outside[1])
    return False


def _member_of_mask(vol):
    return lambda v: bool(vol[v])


def ref_count_critical(mask):
    """(c1, c2): the numbers of C1 squares and C2 cubes of a binary image."""
    vol = as_volume(mask).astype(bool)
    member = _member_of_mask(vol)
    c1 = c2 = 0
    for config in all_configs(vol.shape):
        if is_critical(config, member):
            if config[0] == CUBE:
                c2 += 1
            else:
                c1 += 1
    return c1, c2


def ref_find_critical(mask):
    """(c1_points (N,3) float, c1_axis (N,) int, c2_points (M,3) float).

    A C1 of N_d(p) sits at the midpoint of the shared grid edge: p + 1/2 on the two axes other
    than d; a C2 of N(p) at p + (1/2, 1/2, 1/2).  Listed in scan order (origin, then axis).
    """
    vol = as_volume(mask).astype(bool)
    member = _member_of_mask(vol)
    c1_points, c1_axis, c2_points = [], [], []
    for config in all_configs(vol.shape):
        if not is_critical(config, member):
            continue
        kind, p = config
        if kind == CUBE:
            c2_points.append([p[0] + 0.5, p[1] + 0.5, p[2] + 0.5])
        else:
            point = [p[d] + (0.0 if d == kind else 0.5) for d in range(3)]
            c1_points.append(point)
            c1_axis.append(kind)
    return (
        np.array(c1_points, dtype=np.float64).reshape(-1, 3),
        np.array(c1_axis, dtype=np.int64),
        np.array(c2_points, dtype=np.float64).reshape(-1, 3),
    )


def ref_count_critical_labels(labels):
    """{label value: (c1, c2)} for every value present in labels (0 included)."""
    vol = as_volume(labels)
    return {v.item(): ref_count_critical(vol == v) for v in np.unique(vol)}


def ref_find_critical_labels(labels):
    """The distinct critical configurations of a label image, from the per-label definitions.

    Returns ``(rows, values)``: ``values`` the sorted label values present; ``rows`` one tuple
    ``(kind, position, axis, labels)`` per configuration critical for at least one label --
    ``kind`` 1 (C1) or 2 (C2), ``position`` as in :func:`ref_find_critical` (2 coordinates for
    2D input), ``axis`` the square's normal (-1 for a cube), ``labels`` the sorted tuple of label
    values it is critical for -- C1 rows first, then C2, each sorted by position.
    """
    a = np.asarray(labels)
    vol = as_volume(a)
    values = sorted(np.unique(vol).tolist())
    merged = {}
    for value in values:
        c1, axis, c2 = ref_find_critical(vol == value)
        for point, d in zip(c1.tolist(), axis.tolist()):
            merged.setdefault((1, tuple(point), d), []).append(value)
        for point in c2.tolist():
            merged.setdefault((2, tuple(point), -1), []).append(value)
    rows = []
    for (kind, point, d), labs in merged.items():
        if a.ndim == 2:
            point = point[1:]
        rows.append((kind, point, d, tuple(sorted(labs))))
    rows.sort(key=lambda r: (r[0], r[1]))
    return rows, values


# --------------------------------------------------------------------------------------------
# choices B(q), case, rule of choice
# --------------------------------------------------------------------------------------------


def critical_in_J(q, member, shape):
    return [c for c in J(q, shape) if is_critical(c, member)]


def classify(q, crit, member):
    """The case of Table 1 for the critical configurations `crit` of J(q) for the set X."""
    n_c1 = sum(1 for c in crit if c[0] != CUBE)
    n_c2 = sum(1 for c in crit if c[0] == CUBE)
    assert not (n_c1 and n_c2), "a J(q) cannot contain both C1 and C2"
    assert n_c2 <= 1
    if n_c2 == 1:
        n_in = sum(1 for v in config_voxels(crit[0]) if member(v))
        return {6: "B(1)", 2: "B(2)"}[n_in]
    if n_c1 == 1:
        return "A1"
    if n_c1 == 2:
        return "A2"
    if n_c1 == 3:
        return "A3(2)" if member(q) else "A3(1)"
    raise AssertionError("no critical configuration")


def minimal_hitting_sets(sets):
    """All inclusion-minimal sets S meeting every set of `sets` (brute force)."""
    sets = [frozenset(s) for s in sets]
    universe = sorted(set().union(*sets))
    hitting = []
    for n in range(len(universe) + 1):
        for combo in itertools.combinations(universe, n):
            s = frozenset(combo)
            if all(s & t for t in sets):
                hitting.append(s)
    return [s for s in hitting if not any(t < s for t in hitting)]


def canonical_key(choice, shape):
    return tuple(sorted(linear_index(v, shape) for v in choice))


def choices_B(crit, member, shape):
    """B(q) for the set X given by `member`, in canonical order (list of frozensets)."""
    bgs = [[v for v in config_voxels(c) if not member(v)] for c in crit]
    return sorted(minimal_hitting_sets(bgs), key=lambda s: canonical_key(s, shape))


def count_new(choice, member_after, shape):
    """new(S): in-grid squares and cubes critical after the change that contain a voxel of S."""
    configs = set()
    for v in choice:
        configs.update(configs_containing(v, shape))
    return sum(1 for c in configs if is_critical(c, member_after))


def rule_of_choice(choices, new_counts, rng):
    """Return (chosen, candidates)."""
    zero = [s for s, n in zip(choices, new_counts) if n == 0]
    if zero:
        smallest = min(len(s) for s in zero)
        candidates = [s for s in zero if len(s) == smallest]
    else:
        candidates = list(choices)
    if len(candidates) == 1:
        return candidates[0], candidates
    return candidates[rng.below(len(candidates))], candidates


# --------------------------------------------------------------------------------------------
# multi-label repair (binary is the special case k = 2)
# --------------------------------------------------------------------------------------------


def ref_repair_ranks(ranks, seed, k=None, trace=None):
    """Repair a rank image (ints 0..k-1, rank 0 most important).

    Returns (ranks_out, stats).  ``k`` defaults to ``ranks.max() + 1``.  If ``trace`` is a list,
    one dict per non-trivial pop is appended to it (for debugging disagreements).
    """
    vol = as_volume(ranks)
    in_shape = np.asarray(ranks).shape
    shape = vol.shape
    rank = {v: int(vol[v]) for v in grid_voxels(shape)}
    if k is None:
        k = (max(rank.values()) + 1) if rank else 1
    if any(not (0 <= r < k) for r in rank.values()):
        raise ValueError("ranks must be in 0..k-1")

    kept = [0] if k == 2 else list(range(k))
    rng = SplitMix64(seed)
    queues = {r: deque() for r in kept}
    stats = {
        "cases": {c: 0 for c in CASES},
        "found": 0,
        "created": 0,
        "eliminated": 0,
        "pops": 0,
        "removals": 0,
    }

    def member_of_rank(t):
        return lambda v: rank[v] == t

    # ---- initial scan
    for p in grid_voxels(shape):
        for r in range(k):
            if r in kept and critical_in_J(p, member_of_rank(r), shape):
                queues[r].append(p)
    for r in kept:
        member = member_of_rank(r)
        stats["found"] += sum(1 for c in all_configs(shape) if is_critical(c, member))

    # ---- applying a change and enqueueing
    def apply_change(new_rank_of):
        old_rank_of = {v: rank[v] for v in new_rank_of}
        touched = sorted(set(old_rank_of.values()) | set(new_rank_of.values()))
        before = {}
        for t in touched:
            if t not in kept:
                continue
            changed_t = [v for v in new_rank_of if (old_rank_of[v] == t) != (new_rank_of[v] == t)]
            configs = set()
            for v in changed_t:
                configs.update(configs_containing(v, shape))
            member = member_of_rank(t)
            stats["eliminated"] += sum(1 for c in configs if is_critical(c, member))
            before[t] = configs
        for v, t in new_rank_of.items():
            rank[v] = t
        for t in touched:  # increasing t
            if t not in kept:
                continue
            member = member_of_rank(t)
            new_critical = [c for c in before[t] if is_critical(c, member)]
            stats["created"] += len(new_critical)
            origins = sorted({c[1] for c in new_critical}, key=lambda p: linear_index(p, shape))
            queues[t].extend(origins)

    # ---- main loop
    max_pops = 64 * k * max(1, len(rank)) + 64
    while any(queues[r] for r in kept):
        r = min(t for t in kept if queues[t])
        while queues[r]:
            q = queues[r].popleft()
            stats["pops"] += 1
            if stats["pops"] > max_pops:
                raise RuntimeError("reference repair does not terminate")
            member = member_of_rank(r)
            crit = critical_in_J(q, member, shape)
            if not crit:
                continue
            B = choices_B(crit, member, shape)
            B_valid = [s for s in B if all(rank[v] > r for v in s)]
            if B_valid:
                action = "growth"
                case = classify(q, crit, member)  # Table 1 for the set being grown
                stats["cases"][case] += 1
                choices = B_valid
                news = [
                    count_new(s, (lambda v, s=s: v in s or rank[v] == r), shape) for s in choices
                ]
                chosen, candidates = rule_of_choice(choices, news, rng)
                new_rank_of = {v: r for v in chosen}
            else:
                action = "removal"
                stats["removals"] += 1
                assert r >= 1

                def complement(v):
                    return rank[v] != r

                # the case of the image whose background is flipped: the complement of X_r
                case = classify(q, crit, complement)
                stats["cases"][case] += 1
                choices = choices_B(crit, complement, shape)
                news = [
                    count_new(s, (lambda v, s=s: v not in s and rank[v] == r), shape)
                    for s in choices
                ]
                chosen, candidates = rule_of_choice(choices, news, rng)
                new_rank_of = {}
                for v in chosen:
                    levels = []
                    for c in crit:
                        if v in config_voxels(c):
                            more_important = [rank[u] for u in config_voxels(c) if rank[u] < r]
                            assert more_important, "fall-back: a critical A without rank < r"
                            levels.append(max(more_important))
                    assert levels
                    new_rank_of[v] = max(levels)
            if trace is not None:
                trace.append(
                    {
                        "pop": stats["pops"],
                        "q": q,
                        "r": r,
                        "case": case,
                        "action": action,
                        "choices": [canonical_key(s, shape) for s in choices],
                        "new": news,
                        "candidates": [canonical_key(s, shape) for s in candidates],
                        "chosen": canonical_key(chosen, shape),
                        "new_ranks": {linear_index(v, shape): t for v, t in new_rank_of.items()},
                    }
                )
            apply_change(new_rank_of)

    out = np.empty(shape, dtype=np.int64)
    for v, t in rank.items():
        out[v] = t
    return out.reshape(in_shape), stats


def ref_repair(mask, seed, return_stats=False, trace=None):
    """Binary repair: foreground = rank 0, background = rank 1 (k = 2). Output is a bool array."""
    m = np.asarray(mask).astype(bool)
    ranks = np.where(m, 0, 1)
    out, stats = ref_repair_ranks(ranks, seed, k=2, trace=trace)
    image = out == 0
    return (image, stats) if return_stats else image


def default_order(labels):
    """Non-zero label values present, ascending, then 0 (if present)."""
    values = [v.item() for v in np.unique(np.asarray(labels))]
    return [v for v in values if v != 0] + [v for v in values if v == 0]


def ref_repair_labels(labels, order=None, seed=0, return_stats=False, trace=None):
    """Multi-label repair; `order` lists label values, most important first.

    `order` must list every label present; values of `order` absent from the image are dropped,
    so k = number of labels present.  (docs/algorithm.md does not say what k is when `order`
    names absent labels; it matters for the k == 2 rule.  Dropping them is what the package
    does, and the only reading under which an absent label cannot change the run.)
    """
    lab = np.asarray(labels)
    if order is None:
        order = default_order(lab)
    order = [v.item() if hasattr(v, "item") else v for v in order]
    if len(set(order)) != len(order):
        raise ValueError("order has repeated values")
    present = set(default_order(lab))
    order = [v for v in order if v in present]
    rank_of = {value: i for i, value in enumerate(order)}
    ranks = np.empty(lab.shape, dtype=np.int64)
    for idx in np.ndindex(lab.shape):
        value = lab[idx].item()
        if value not in rank_of:
            raise ValueError(f"label {value} not in order")
        ranks[idx] = rank_of[value]
    out_ranks, stats = ref_repair_ranks(ranks, seed, k=len(order), trace=trace)
    out = np.empty(lab.shape, dtype=lab.dtype)
    for idx in np.ndindex(lab.shape):
        out[idx] = order[out_ranks[idx]]
    return (out, stats) if return_stats else out
