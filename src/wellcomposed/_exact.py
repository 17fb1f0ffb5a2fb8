"""The exact minimum repair: an integer program solved by HiGHS (``scipy.optimize.milp``).

Model (binary image)
--------------------
One binary variable ``x_v`` per voxel (1 = foreground). Cost ``|x_v - input_v|``, i.e. minimize
``sum_{input=0} x_v - sum_{input=1} x_v`` plus the constant ``#{input = 1}``: the number of
flipped voxels. For every 2x2 square (three orientations, inside the grid) and every 2x2x2 cube,
every critical pattern is forbidden by one linear inequality: for a pattern with ones ``O`` and
zeros ``Z``, ``sum_O (1 - x) + sum_Z x >= 1``. A square has two C1 patterns (the two diagonals), a
cube eight C2 patterns (four diagonal pairs, each with 2 voxels in or 6 voxels in). Squares and
cubes sticking out of the grid are never critical (docs/algorithm.md), so they need no
constraint. With ``grow_only`` the voxels of the input foreground are fixed to 1 by their bounds.

Model (label image)
-------------------
One-hot variables ``x[v, l]`` for the labels present in the input (a voxel takes one of them,
``sum_l x[v, l] = 1``), cost ``sum_v (1 - x[v, input_v])`` = the number of voxels whose label
changes, and every label's C1/C2 patterns forbidden as above on the binary image ``x[., l]``.

Reduction (lazy constraints)
----------------------------
Writing all constraints of a 48^3 volume gives ~1.5 million rows, almost all of them slack. The
model is instead solved on a growing subset of squares and cubes ("elements"): first the
critical elements of the input and every element sharing a voxel with one of them; after each
solve the full image is checked, and the elements critical in the solution (plus those sharing
a voxel with them) are added, until the solution has no critical configuration anywhere. Only
voxels of active elements are variables; every other voxel keeps its input value, which is also
its best value in the relaxation since no active constraint involves it. Each round is therefore
a relaxation of the full program: when a round's optimum is feasible for the full program it is
the full program's optimum, and every round's dual bound is a valid lower bound.

Time limit
----------
``time_limit`` (seconds) bounds the whole run. When it expires HiGHS returns its incumbent (if it
has one) and its dual bound. If the incumbent is feasible for the full program it is returned as
is; if it still has critical configurations outside the active elements (the limit hit before
the lazy loop converged), they are repaired with the paper's grow-only
algorithm (seed 0), which keeps ``grow_only`` and gives a feasible image whose flip count is
reported as the objective. Without any incumbent, the paper's repair of the input is the
solution (it is always feasible: §5 for a mask, §6 for labels); of the polished incumbent and
the repaired input the one changing fewer voxels is returned. So a time limit never raises:
``info["optimal"]`` is False, ``polished`` True, and ``bound`` (at least 0, every round's
optimum and HiGHS's dual bound) and ``gap`` say how far from the minimum it may be.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp

from ._validation import as_volume

__all__ = ["MAX_VOXELS", "exact_binary", "exact_labels"]

#: the largest volume (in voxels) the exact methods accept: 48^3
MAX_VOXELS = 48**3

# forbidden patterns of a square (corner t = 2*a + b over its two in-plane axes): each row is
# the 0/1 value required at the 4 corners, i.e. ones O = {t : row[t] = 1}.
_SQUARE_PATTERNS = np.array([[1, 0, 0, 1], [0, 1, 1, 0]], np.int8)
# forbidden patterns of a cube (corner t = 4*a + 2*b + c): diagonal pair {t, 7 - t} with
# 2 voxels in, then with 6 voxels in.
_CUBE_PATTERNS = np.array(
    [[1 if u in (t, 7 - t) else 0 for u in range(8)] for t in range(4)]
    + [[0 if u in (t, 7 - t) else 1 for u in range(8)] for t in range(4)],
    np.int8,
)


def _codes(patterns):
    return (patterns.astype(np.int64) << np.arange(patterns.shape[1])).sum(axis=1)


_SQUARE_CRITICAL = np.zeros(16, bool)
_SQUARE_CRITICAL[_codes(_SQUARE_PATTERNS)] = True
_CUBE_CRITICAL = np.zeros(256, bool)
_CUBE_CRITICAL[_codes(_CUBE_PATTERNS)] = True

_STATUS = {0: "optimal", 1: "time limit", 2: "infeasible", 3: "unbounded", 4: "error"}


def _has_critical(crit):
    return bool(crit[0].any() or crit[1].any())


def _check_size(shape, name):
    n = int(np.prod(shape))
    if n > MAX_VOXELS:
        raise ValueError(
            f"the exact method is limited to volumes of at most 48^3 = {MAX_VOXELS} voxels; "
            f"{name} has shape {tuple(shape)} ({n} voxels). Crop the region of interest first "
            f"(e.g. around wc.find_critical(...) sites) or use a heuristic method "
            f"(method='paper', 'greedy' or 'minimal')."
        )


def _elements(shape):
    """Voxel linear indices of every in-grid square (N, 4) and cube (M, 8) of ``shape``."""
    n0, n1, n2 = shape
    idx = np.arange(n0 * n1 * n2, dtype=np.int64).reshape(shape)
    squares = []
    for d in range(3):
        ext = [n0, n1, n2]
        ax = [e for e in range(3) if e != d]
        for e in ax:
            ext[e] -= 1
        if min(ext) <= 0:
            continue
        corners = []
        for a in (0, 1):
            for b in (0, 1):
                off = [0, 0, 0]
                off[ax[0]], off[ax[1]] = a, b
                corners.append(
                    idx[off[0]:off[0] + ext[0], off[1]:off[1] + ext[1],
                        off[2]:off[2] + ext[2]].reshape(-1)
                )
        squares.append(np.stack(corners, axis=1))
    squares = np.concatenate(squares) if squares else np.empty((0, 4), np.int64)
    if min(n0, n1, n2) >= 2:
        corners = [
            idx[a:a + n0 - 1, b:b + n1 - 1, c:c + n2 - 1].reshape(-1)
            for a in (0, 1) for b in (0, 1) for c in (0, 1)
        ]
        cubes = np.stack(corners, axis=1)
    else:
        cubes = np.empty((0, 8), np.int64)
    return squares, cubes


def _critical(flat, elems, table):
    """Boolean per element: is it critical for the 0/1 image ``flat``?"""
    if len(elems) == 0:
        return np.zeros(0, bool)
    code = (flat[elems].astype(np.int64) << np.arange(elems.shape[1])).sum(axis=1)
    return table[code]


def _touching(voxels, elems):
    """Elements containing at least one voxel of the boolean voxel mask ``voxels``."""
    if len(elems) == 0:
        return np.zeros(0, bool)
    return voxels[elems].any(axis=1)


def _pattern_rows(elems, patterns, col_of, n_cols, stride=1, offset=None):
    """One inequality per (element, pattern): sum_O (1-x) + sum_Z x >= 1.

    As a row: coefficient -1 on O, +1 on Z, lower bound 1 - |O|. Columns ``col_of[voxel] *
    stride + offset`` (offset: per element, the label column; None = 0).
    """
    ne, nc = elems.shape
    npat = len(patterns)
    if ne == 0:
        return sparse.csr_array((0, n_cols)), np.zeros(0)
    coef = np.where(patterns == 1, -1.0, 1.0)  # (npat, nc)
    cols = col_of[elems] * stride  # (ne, nc)
    if offset is not None:
        cols = cols + offset[:, None]
    rows = np.arange(ne * npat).reshape(ne, npat)
    data = np.broadcast_to(coef[None], (ne, npat, nc)).reshape(-1)
    r = np.broadcast_to(rows[:, :, None], (ne, npat, nc)).reshape(-1)
    c = np.broadcast_to(cols[:, None, :], (ne, npat, nc)).reshape(-1)
    mat = sparse.csr_array((data, (r, c)), shape=(ne * npat, n_cols))
    lb = np.tile(1.0 - patterns.sum(axis=1), ne)
    return mat, lb


def _columns(n_vox, squares, cubes):
    """The voxels of ``squares`` and ``cubes`` (element index arrays), ascending, and the map
    voxel -> its column (-1 for the others)."""
    used = np.zeros(n_vox, bool)
    used[squares.reshape(-1)] = True
    used[cubes.reshape(-1)] = True
    vox = np.flatnonzero(used)
    col_of = np.full(n_vox, -1, np.int64)
    col_of[vox] = np.arange(len(vox))
    return vox, col_of


def _milp(c, constraints, lo, hi, time_left):
    options = {"mip_rel_gap": 0.0, "presolve": True}
    if time_left is not None:
        options["time_limit"] = max(float(time_left), 1e-3)
    return milp(
        c,
        integrality=np.ones(len(c)),
        bounds=Bounds(lo, hi),
        constraints=constraints,
        options=options,
    )


def _bound_of(res, const):
    bound = getattr(res, "mip_dual_bound", None)
    if bound is None or not np.isfinite(bound):
        return None
    return float(bound) + const


def _lazy_solve(n_vox, elem_sets, is_critical_all, build_and_solve, time_limit, t0):
    """Shared lazy-constraint loop.

    ``elem_sets``: (squares, cubes). ``is_critical_all(solution) -> (crit_sq, crit_cu)`` boolean
    per element for the current full solution. ``build_and_solve(active_sq, active_cu,
    time_left) -> (res, solution, const, n_vars, n_cons)``.
    """
    squares, cubes = elem_sets
    active_sq = np.zeros(len(squares), bool)
    active_cu = np.zeros(len(cubes), bool)
    solution = None
    crit_sq, crit_cu = is_critical_all(None)
    rounds = 0
    last = None
    best_bound = 0.0  # the optimum of a round is a lower bound for all later (larger) models
    while True:
        if not (crit_sq.any() or crit_cu.any()):
            return solution, last, rounds, best_bound
        # new elements: critical ones and everything sharing a voxel with them
        hot = np.zeros(n_vox, bool)
        hot[squares[crit_sq].reshape(-1)] = True
        hot[cubes[crit_cu].reshape(-1)] = True
        active_sq |= _touching(hot, squares)
        active_cu |= _touching(hot, cubes)
        rounds += 1
        time_left = None if time_limit is None else time_limit - (time.perf_counter() - t0)
        res, solution, const, n_vars, n_cons = build_and_solve(active_sq, active_cu, time_left)
        last = (res, const, n_vars, n_cons)
        if res.status != 0:
            return solution, last, rounds, best_bound
        best_bound = max(best_bound, float(res.fun) + const)
        crit_sq, crit_cu = is_critical_all(solution)


def _finish_info(res, const, objective, n_vars, n_cons, rounds, t0, feasible_from_milp,
                 best_bound):
    optimal = res is None or res.status == 0
    bound = float(objective) if res is None else _bound_of(res, const)
    if optimal:
        bound = float(objective)
    else:  # an earlier round's optimum (or 0) may beat this round's dual bound
        bound = best_bound if bound is None else max(bound, best_bound)
    if bound is not None:
        bound = float(np.ceil(bound - 1e-6))  # the objective is an integer
    gap = None
    if bound is not None:
        gap = 0.0 if objective == 0 else max(0.0, (objective - bound) / objective)
    return {
        "status": "optimal" if optimal else _STATUS.get(res.status, str(res.status)),
        "optimal": bool(optimal),
        "objective": int(objective),
        "bound": bound,
        "gap": gap,
        "n_variables": int(n_vars),
        "n_constraints": int(n_cons),
        "rounds": int(rounds),
        "polished": not feasible_from_milp,
        "seconds": time.perf_counter() - t0,
    }


def _settle(inp, solution, last, rounds, best_bound, is_critical_all, paper, t0):
    """The final solution of :func:`_lazy_solve`'s result and its info dict.

    ``last`` None: the input is already well-composed. An incumbent that is missing or not yet
    well-composed (time limit) is replaced by the better (fewer changes) of ``paper(incumbent)``
    and ``paper(inp)``: ``paper`` is the paper's repair, always feasible.
    """
    feasible_from_milp = True
    if last is None:
        solution = inp.copy()
        res, const, n_vars, n_cons = None, 0.0, 0, 0
    else:
        res, const, n_vars, n_cons = last
        if solution is None or _has_critical(is_critical_all(solution)):
            starts = [inp] if solution is None else [solution, inp]
            candidates = [paper(x) for x in starts]
            solution = min(candidates, key=lambda x: int(np.count_nonzero(x != inp)))
            feasible_from_milp = False
    objective = int(np.count_nonzero(solution != inp))
    return solution, _finish_info(res, const, objective, n_vars, n_cons, rounds, t0,
                                  feasible_from_milp, best_bound)


def exact_binary(mask3d_bool, *, grow_only=False, time_limit=None):
    """Minimum number of voxel flips making a binary image well-composed (integer program).

    Parameters
    ----------
    mask3d_bool : array_like, 2D or 3D
        Binary image (nonzero = foreground), at most 48^3 voxels. A 2D image is the one-slice
        volume ``(1, n1, n2)`` and only C1 constraints exist.
    grow_only : bool, keyword-only
        Only 0 -> 1 flips allowed (the input foreground is fixed by the variable bounds).
    time_limit : float or None, keyword-only
        Seconds for the whole solve (passed to HiGHS). On expiry the best solution found is
        returned with ``info["optimal"] = False``, its ``bound`` and ``gap``.

    Returns
    -------
    image : ndarray of bool, the input's shape, well-composed.
    info : dict
        ``status`` ("optimal" or "time limit"), ``optimal`` (bool), ``objective`` (voxels
        flipped), ``bound`` (lower bound on the minimum, = objective when optimal), ``gap``
        ((objective - bound) / objective, 0 when optimal), ``n_variables`` and
        ``n_constraints`` (of the last model solved), ``rounds`` (lazy-constraint rounds),
        ``polished`` (True if a time-limited incumbent needed the paper's repair to become
        feasible, see the module notes), ``seconds``.

    Raises
    ------
    ValueError
        If the volume has more than 48^3 voxels.
    """
    t0 = time.perf_counter()
    vol, ndim, _ = as_volume(mask3d_bool)
    _check_size(vol.shape, "the mask")
    inp = (vol != 0).reshape(-1).astype(np.int8)
    n_vox = inp.size
    squares, cubes = _elements(vol.shape)

    def is_critical_all(solution):
        img = inp if solution is None else solution
        return _critical(img, squares, _SQUARE_CRITICAL), _critical(img, cubes, _CUBE_CRITICAL)

    def build_and_solve(active_sq, active_cu, time_left):
        sq, cu = squares[active_sq], cubes[active_cu]
        vox, col_of = _columns(n_vox, sq, cu)
        nv = len(vox)
        m1, lb1 = _pattern_rows(sq, _SQUARE_PATTERNS, col_of, nv)
        m2, lb2 = _pattern_rows(cu, _CUBE_PATTERNS, col_of, nv)
        mat = sparse.vstack([m1, m2], format="csr")
        lb = np.concatenate([lb1, lb2])
        x0 = inp[vox].astype(float)
        c = np.where(x0 > 0, -1.0, 1.0)
        const = float(x0.sum())
        lo = x0.copy() if grow_only else np.zeros(nv)
        hi = np.ones(nv)
        res = _milp(c, [LinearConstraint(mat, lb, np.inf)], lo, hi, time_left)
        solution = None
        if res.x is not None:
            solution = inp.copy()
            solution[vox] = np.round(res.x).astype(np.int8)
        return res, solution, const, nv, mat.shape[0]

    solution, last, rounds, best_bound = _lazy_solve(
        n_vox, (squares, cubes), is_critical_all, build_and_solve, time_limit, t0
    )
    def paper(x):  # the paper's grow-only repair: always feasible, and keeps grow_only
        from .repair import repair  # lazy: repair may import this module

        return repair(x.reshape(vol.shape).astype(bool), seed=0,
                      method="paper").image.reshape(-1).astype(np.int8)

    solution, info = _settle(inp, solution, last, rounds, best_bound, is_critical_all, paper, t0)
    image = solution.reshape(vol.shape).astype(bool)
    if ndim == 2:
        image = image[0]
    return image, info


def exact_labels(labels3d_int, *, time_limit=None):
    """Minimum number of voxels whose label changes so that every label is well-composed.

    One-hot integer program over the labels present in the input (0 included: every label's
    binary image, the background's too, must be free of C1/C2, as in ``wc.is_well_composed``).
    A voxel only ever takes a label present in the input.

    Parameters
    ----------
    labels3d_int : array_like, 2D or 3D, integer
        Label image, at most 48^3 voxels.
    time_limit : float or None, keyword-only
        As in :func:`exact_binary`.

    Returns
    -------
    image : ndarray, the input's shape and dtype.
    info : dict
        As in :func:`exact_binary` (``objective`` = voxels whose label changed;
        ``n_constraints`` includes the one-hot rows), plus ``labels`` (the label values of the
        model).

    Raises
    ------
    ValueError
        If the volume has more than 48^3 voxels.
    """
    t0 = time.perf_counter()
    vol, ndim, in_dtype = as_volume(labels3d_int, name="labels")
    _check_size(vol.shape, "the label image")
    values, inv = np.unique(vol.reshape(-1), return_inverse=True)
    k = len(values)
    inp = inv.astype(np.int64)
    n_vox = inp.size
    squares, cubes = _elements(vol.shape)

    def is_critical_all(solution):
        img = inp if solution is None else solution
        csq = np.zeros(len(squares), bool)
        ccu = np.zeros(len(cubes), bool)
        for lab in range(k):
            b = (img == lab).astype(np.int8)
            csq |= _critical(b, squares, _SQUARE_CRITICAL)
            ccu |= _critical(b, cubes, _CUBE_CRITICAL)
        return csq, ccu

    def build_and_solve(active_sq, active_cu, time_left):
        sq, cu = squares[active_sq], cubes[active_cu]
        vox, col_of = _columns(n_vox, sq, cu)
        nv = len(vox)
        n_cols = nv * k
        blocks, lbs = [], []
        for lab in range(k):
            for elems, pats in ((sq, _SQUARE_PATTERNS), (cu, _CUBE_PATTERNS)):
                m, lb = _pattern_rows(elems, pats, col_of, n_cols, stride=k,
                                      offset=np.full(len(elems), lab, np.int64))
                blocks.append(m)
                lbs.append(lb)
        mat = sparse.vstack(blocks, format="csr")
        lb = np.concatenate(lbs)
        onehot = sparse.csr_array(
            (np.ones(n_cols), (np.repeat(np.arange(nv), k), np.arange(n_cols))),
            shape=(nv, n_cols),
        )
        c = np.zeros(n_cols)
        c[np.arange(nv) * k + inp[vox]] = -1.0
        const = float(nv)
        res = _milp(
            c,
            [LinearConstraint(mat, lb, np.inf), LinearConstraint(onehot, 1.0, 1.0)],
            np.zeros(n_cols), np.ones(n_cols), time_left,
        )
        solution = None
        if res.x is not None:
            solution = inp.copy()
            solution[vox] = np.round(res.x).reshape(nv, k).argmax(axis=1)
        return res, solution, const, n_cols, mat.shape[0] + nv

    solution, last, rounds, best_bound = _lazy_solve(
        n_vox, (squares, cubes), is_critical_all, build_and_solve, time_limit, t0
    )
    def paper(x):  # the paper's §6 repair (ranks in label order): always feasible
        from .repair import repair_labels  # lazy: repair may import this module

        return repair_labels(x.reshape(vol.shape), order=list(range(k)), seed=0,
                             method="paper").image.reshape(-1).astype(np.int64)

    solution, info = _settle(inp, solution, last, rounds, best_bound, is_critical_all, paper, t0)
    info["labels"] = tuple(v.item() for v in values)
    image = values[solution].reshape(vol.shape).astype(in_dtype, copy=False)
    if ndim == 2:
        image = image[0]
    return image, info
