"""The exact minimum repair of the full tissue masks (issue 6: is greedy <= 0.93x paper reachable?).

Run: ``NUMBA_CACHE_DIR=.numba_cache .venv/bin/python benchmarks/exact_full.py`` (options:
``--masks WM,GM,CSF``, ``--no-two-sided``, ``--cluster-limit S``, ``--budget S`` and
``--budget-two-sided S`` per mask, ``--neighbours``, ``--out docs/exact_full.md``,
``--no-write``). Prints a Markdown table and writes it,
with the date, machine, versions and command line, to docs/exact_full.md.

Method
------
The integer program is the one of ``wellcomposed._exact`` (one 0/1 variable per voxel, cost =
number of flipped voxels, one inequality ``sum_O (1 - x) + sum_Z x >= 1`` per critical pattern
of every in-grid 2x2 square and 2x2x2 cube), solved with the same lazy-constraint loop, but on
the full 197x233x189 volume and decomposed:

* the active elements (squares and cubes) start as the critical elements of the input (with
  ``--neighbours`` also every element sharing a voxel with one, as ``_exact`` does); after each
  round the whole image is checked and the elements critical in the combined solution are added
  (with their neighbours under ``--neighbours``);
* grow-only: the input foreground is fixed to 1, so a pattern with a fixed voxel among its
  zeros is satisfied for good and dropped, and fixed voxels are removed from the rows;
* the remaining rows are split into connected components (rows sharing a free voxel); each is
  an independent MILP (HiGHS via ``scipy.optimize.milp``, ``mip_rel_gap = 0``, optional time
  limit per component), or brute force when it has at most ``BRUTE`` free voxels;
* components whose rows did not change since an earlier round keep their solution;
* the sum over components of the optima (or, under a time limit, the dual bounds) of a round is
  the optimum (a lower bound) of a relaxation of the full program, so the largest one over the
  rounds is a lower bound of the full minimum; when the combined image of a round has no
  critical configuration anywhere and every component was solved to optimality, the image is a
  proven minimum.

The final images are checked with ``wc.count_critical`` (0, 0) and, grow-only, to be supersets
of the input.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse.csgraph import connected_components

import wellcomposed as wc
from wellcomposed import data

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

MASKS = {"WM": 3, "GM": 2, "CSF": 1}
SEEDS = range(10)
BRUTE = 12  # components with at most this many free voxels are enumerated

# element types: 0, 1, 2 = square with normal axis 0, 1, 2; 3 = cube. key = origin * 4 + type
SQ_PATTERNS = np.array([[1, 0, 0, 1], [0, 1, 1, 0]], np.int8)
CU_PATTERNS = np.array(
    [[1 if u in (t, 7 - t) else 0 for u in range(8)] for t in range(4)]
    + [[0 if u in (t, 7 - t) else 1 for u in range(8)] for t in range(4)],
    np.int8,
)


def _codes(p):
    return (p.astype(np.int64) << np.arange(p.shape[1])).sum(axis=1)


SQ_CRIT = np.zeros(16, bool)
SQ_CRIT[_codes(SQ_PATTERNS)] = True
CU_CRIT = np.zeros(256, bool)
CU_CRIT[_codes(CU_PATTERNS)] = True


class Grid:
    """Element geometry of one volume shape (corner offsets as in wellcomposed._exact)."""

    def __init__(self, shape):
        self.shape = tuple(shape)
        n0, n1, n2 = shape
        self.strides = np.array([n1 * n2, n2, 1], np.int64)
        self.offsets = {}  # type -> (ncorners,) linear offsets of the corners
        self.corner_xyz = {}  # type -> (ncorners, 3) coordinate offsets
        for d in range(3):
            ax = [e for e in range(3) if e != d]
            xyz = []
            for a in (0, 1):
                for b in (0, 1):
                    off = [0, 0, 0]
                    off[ax[0]], off[ax[1]] = a, b
                    xyz.append(off)
            self.corner_xyz[d] = np.array(xyz, np.int64)
        self.corner_xyz[3] = np.array(
            [[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], np.int64)
        for t, xyz in self.corner_xyz.items():
            self.offsets[t] = xyz @ self.strides
        # extent (max corner offset per axis) of each type, for the valid-origin test
        self.ext = {t: xyz.max(axis=0) for t, xyz in self.corner_xyz.items()}

    def critical_keys(self, img):
        """Sorted keys of every critical in-grid element of the 0/1 (uint8) volume ``img``."""
        n = np.array(self.shape)
        keys = []
        for t in range(4):
            ext = self.ext[t]
            lim = n - ext
            code = np.zeros(tuple(lim), np.uint8)
            for i, (a, b, c) in enumerate(self.corner_xyz[t]):
                code |= img[a:a + lim[0], b:b + lim[1], c:c + lim[2]] << np.uint8(i)
            crit = (SQ_CRIT if t < 3 else CU_CRIT)[code]
            o = np.nonzero(crit)
            if len(o[0]):
                lin = (np.stack(o, axis=1) @ self.strides)
                keys.append(lin * 4 + t)
        return np.sort(np.concatenate(keys)) if keys else np.zeros(0, np.int64)

    def corners(self, keys, t):
        """(len(keys of type t), ncorners) voxel indices of the elements of type ``t``."""
        k = keys[keys % 4 == t]
        return (k // 4)[:, None] + self.offsets[t][None, :]

    def touching(self, voxels):
        """Keys of every in-grid element containing one of the voxel indices ``voxels``."""
        n = np.array(self.shape)
        xyz = np.stack(np.unravel_index(voxels, self.shape), axis=1)
        out = []
        for t in range(4):
            cx = self.corner_xyz[t]
            lim = n - self.ext[t]
            org = (xyz[:, None, :] - cx[None, :, :]).reshape(-1, 3)
            ok = ((org >= 0) & (org < lim)).all(axis=1)
            out.append((org[ok] @ self.strides) * 4 + t)
        return np.unique(np.concatenate(out))


def build_rows(grid, keys, inp_flat, grow):
    """Constraint rows of the active elements ``keys``.

    Returns (row_id, entries_row, entries_voxel, entries_coef, lb): one row per
    (element, pattern) not satisfied for good by the fixed voxels; row_id = key * 8 + pattern.
    """
    rid, er, ev, ec, lbs = [], [], [], [], []
    base = 0
    for t in range(4):
        pats = SQ_PATTERNS if t < 3 else CU_PATTERNS
        cor = grid.corners(keys, t)  # (ne, nc)
        if len(cor) == 0:
            continue
        kt = keys[keys % 4 == t]
        ne, nc = cor.shape
        npat = len(pats)
        val = inp_flat[cor].astype(bool)  # (ne, nc)
        ones = np.broadcast_to(pats[None] == 1, (ne, npat, nc))
        if grow:
            fixed = np.broadcast_to(val[:, None, :], (ne, npat, nc))
            # a fixed 1 among the pattern's zeros satisfies the row for good
            keep = ~(fixed & ~ones).any(axis=2)
            free = ~fixed
        else:
            keep = np.ones((ne, npat), bool)
            free = np.ones((ne, npat, nc), bool)
        e_idx, p_idx = np.nonzero(keep)
        nr = len(e_idx)
        if nr == 0:
            continue
        fr = free[e_idx, p_idx]  # (nr, nc)
        on = ones[e_idx, p_idx]
        # row: -sum_{O free} x + sum_{Z free} x >= 1 - |O free|
        lb = 1.0 - (on & fr).sum(axis=1)
        rr, cc = np.nonzero(fr)
        er.append(rr + base)
        ev.append(cor[e_idx[rr], cc])
        ec.append(np.where(on[rr, cc], -1.0, 1.0))
        rid.append(kt[e_idx] * 8 + p_idx)
        lbs.append(lb)
        base += nr
    if not rid:
        z = np.zeros(0, np.int64)
        return z, z, z, np.zeros(0), np.zeros(0)
    return (np.concatenate(rid), np.concatenate(er), np.concatenate(ev), np.concatenate(ec),
            np.concatenate(lbs))


def solve_component(A, lb, cost, time_limit):
    """min cost.x, A x >= lb, x in {0,1}^n. Returns (x, fun, bound, optimal, seconds, how)."""
    t0 = time.perf_counter()
    n = A.shape[1]
    if n <= BRUTE:
        X = ((np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1).astype(float)
        ok = ((A @ X.T).T >= lb - 1e-9).all(axis=1) if A.shape[0] else np.ones(len(X), bool)
        if ok.any():
            vals = X @ cost
            vals[~ok] = np.inf
            i = int(np.argmin(vals))
            return X[i], float(vals[i]), float(vals[i]), True, time.perf_counter() - t0, "enum"
        raise RuntimeError("infeasible component")
    options = {"mip_rel_gap": 0.0, "presolve": True}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    res = milp(cost, integrality=np.ones(n), bounds=Bounds(np.zeros(n), np.ones(n)),
               constraints=[LinearConstraint(A, lb, np.inf)], options=options)
    dt = time.perf_counter() - t0
    if res.status == 0:
        return np.round(res.x), float(res.fun), float(res.fun), True, dt, "milp"
    bound = getattr(res, "mip_dual_bound", None)
    bound = -np.inf if bound is None or not np.isfinite(bound) else float(bound)
    if res.x is None:
        return None, np.inf, bound, False, dt, "milp"
    return np.round(res.x), float(res.fun), bound, False, dt, "milp"


def exact_full(mask, grow, cluster_limit=None, budget=None, log=print, name="",
               neighbours=False, proof_limit=None):
    """Lazy-constraint, component-decomposed exact repair of a full binary volume.

    Components get ``cluster_limit`` seconds each. When the loop has converged (no critical
    element left) but some components stopped on that limit, those are solved again with
    ``proof_limit`` seconds (and every later new component too), and the loop goes on.
    """
    t0 = time.perf_counter()
    grid = Grid(mask.shape)
    inp = (mask != 0).astype(np.uint8)
    inp_flat = inp.reshape(-1)
    n_vox = inp_flat.size
    active = np.zeros(0, np.int64)
    cache = {}  # bytes of sorted row ids -> (values, fun, bound, optimal, limit)
    img = inp.copy()
    best_bound = 0.0
    rounds = 0
    stats = {}
    limit_now = cluster_limit
    while True:
        crit = grid.critical_keys(img)
        over = budget is not None and time.perf_counter() - t0 > budget
        if len(crit) == 0:
            if (stats.get("nonopt", 0) and proof_limit is not None and not over
                    and (limit_now is not None and limit_now < proof_limit)):
                limit_now = proof_limit
                log(f"  [{name}] converged with {stats['nonopt']} components not proven: "
                    f"solving them again with {proof_limit} s each")
            else:
                break
        elif over:
            log(f"  [{name}] budget of {budget} s spent with {len(crit)} critical elements left")
            break
        rounds += 1
        if len(crit) == 0:
            pass
        elif neighbours:
            hot = np.unique(np.concatenate([grid.corners(crit, t).reshape(-1)
                                            for t in range(4)]))
            active = np.union1d(active, np.union1d(crit, grid.touching(hot)))
        else:
            active = np.union1d(active, crit)
        rid, er, ev, ec, lb = build_rows(grid, active, inp_flat, grow)
        nr = len(rid)
        vox, col = np.unique(ev, return_inverse=True)
        nc = len(vox)
        B = sparse.csr_array((ec, (er, col)), shape=(nr, nc))
        adj = sparse.bmat([[None, B != 0], [(B != 0).T, None]], format="csr")
        ncomp, lab = connected_components(adj, directed=False)
        rlab, clab = lab[:nr], lab[nr:]
        rorder = np.argsort(rlab, kind="stable")
        corder = np.argsort(clab, kind="stable")
        rcnt = np.bincount(rlab, minlength=ncomp)
        ccnt = np.bincount(clab, minlength=ncomp)
        rstart = np.concatenate([[0], np.cumsum(rcnt)])
        cstart = np.concatenate([[0], np.cumsum(ccnt)])
        Bs = B[rorder][:, corder].tocsr()
        lbs = lb[rorder]
        rids = rid[rorder]
        vox_s = vox[corder]
        x_full = inp_flat.copy()
        round_bound = 0.0  # sum of component costs (relative to the input) bounds
        n_solved = n_cached = n_nonopt = 0
        solve_s = 0.0
        comp_order = np.argsort(ccnt)  # small ones first
        for k in comp_order:
            r0, r1, c0, c1 = rstart[k], rstart[k + 1], cstart[k], cstart[k + 1]
            if r1 == r0:
                continue  # free voxels without rows (cannot happen) keep their value
            key = np.sort(rids[r0:r1]).tobytes()
            vk = vox_s[c0:c1]
            hit = cache.get(key)
            if hit is None or (not hit[3] and (limit_now is None or hit[4] < limit_now)):
                A = Bs[r0:r1, c0:c1]
                xin = inp_flat[vk].astype(float)
                cost = np.where(xin > 0, -1.0, 1.0)
                const = float(xin.sum())
                limit = limit_now
                if budget is not None:  # past the budget: finish the round quickly
                    left = budget - (time.perf_counter() - t0)
                    limit = max(5.0, left) if limit is None else min(limit, max(5.0, left))
                x, fun, bound, opt, dt, how = solve_component(A, lbs[r0:r1], cost, limit)
                solve_s += dt
                n_solved += 1
                if x is None:  # no incumbent: keep the input (fixed afterwards)
                    x = xin
                new = (x.astype(np.uint8), fun + const, bound + const, opt, limit)
                if hit is not None:  # a second, longer solve: keep the better of both
                    old = hit
                    new = (new[0] if new[1] <= old[1] else old[0], min(new[1], old[1]),
                           max(new[2], old[2]), new[3] or old[3], limit)
                hit = cache[key] = new
                if dt > 5 or not opt:
                    log(f"  [{name}] round {rounds}: component {c1 - c0} vars / {r1 - r0} rows "
                        f"{'optimal' if opt else 'NOT optimal'} {fun + const:.0f} "
                        f"(bound {bound + const:.1f}) in {dt:.1f} s")
            else:
                n_cached += 1
            x, fun, bound, opt, _ = hit
            x_full[vk] = x
            round_bound += bound
            n_nonopt += not opt
        img = x_full.reshape(inp.shape)
        best_bound = max(best_bound, round_bound)
        changed = int(np.count_nonzero(img != inp))
        stats = {"components": ncomp, "nonopt": n_nonopt, "rows": nr, "vars": nc,
                 "largest_vars": int(ccnt.max()) if ncomp else 0}
        log(f"  [{name}] round {rounds}: {len(crit)} critical, {len(active)} active elements, "
            f"{nr} rows, {nc} vars, {ncomp} components (largest {stats['largest_vars']} vars; "
            f"{n_solved} solved in {solve_s:.1f} s, {n_cached} cached, {n_nonopt} not optimal), "
            f"changed {changed}, round bound {round_bound:.1f}, "
            f"{time.perf_counter() - t0:.1f} s")
    crit_left = len(grid.critical_keys(img))
    feasible = crit_left == 0
    optimal = feasible and stats.get("nonopt", 0) == 0
    out = img.astype(bool)
    if not feasible:
        # the loop did not converge: make the last incumbent feasible with a heuristic
        # (paper, grow-only, keeps the superset; two-sided: minimal) for an upper bound
        method = "paper" if grow else "minimal"
        out = wc.repair(out, seed=0, method=method).image.astype(bool)
        log(f"  [{name}] incumbent with {crit_left} critical elements polished by {method}")
    changed = int(np.count_nonzero(out != inp.astype(bool)))
    bound = float(np.ceil(best_bound - 1e-6))
    if optimal:
        bound = float(changed)
    return {
        "image": out, "changed": changed, "bound": bound, "optimal": optimal,
        "converged": feasible, "rounds": rounds, "seconds": time.perf_counter() - t0,
        "critical_left": crit_left, "neighbours": neighbours, **stats,
    }


# --------------------------------------------------------------------------------------------

def machine():
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}; platform {platform.platform()}; os.cpu_count() = {os.cpu_count()}"


def versions():
    out = [f"Python {platform.python_version()}"]
    for pkg in ("wellcomposed", "numpy", "numba", "scipy", "highspy"):
        try:
            out.append(f"{pkg} {metadata.version(pkg)}")
        except metadata.PackageNotFoundError:
            pass
    try:
        from scipy.optimize._highspy import _highs_wrapper  # noqa: F401
        import scipy.optimize._highspy._core as hc
        ver = getattr(hc, "HIGHS_VERSION_MAJOR", None)
        if ver is not None:
            out.append(f"HiGHS {hc.HIGHS_VERSION_MAJOR}.{hc.HIGHS_VERSION_MINOR}."
                       f"{hc.HIGHS_VERSION_PATCH} (bundled with scipy)")
    except Exception:  # noqa: BLE001
        out.append("HiGHS (bundled with scipy)")
    try:
        rev = subprocess.run(["git", "-C", ROOT, "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
        if rev:
            out.append(f"git {rev}")
    except (OSError, subprocess.SubprocessError):
        pass
    return ", ".join(out)


def interval(r, others):
    """(lower, upper, source of upper) of the minimum: the solver's bound, and the best
    feasible image known (the solver's, or ``others`` = {name: changed} of the same or a
    stricter direction)."""
    src, upper = min([("solver", r["changed"])] + list(others.items()), key=lambda t: t[1])
    if r["optimal"]:
        return float(r["changed"]), r["changed"], "solver"
    return r["bound"], upper, src


def fmt_exact(r, lo, hi, src):
    how = (f"{r['rounds']} rounds, largest component {r['largest_vars']:,} vars, "
           f"{r['seconds']:.0f} s")
    if r["optimal"]:
        return f"**{r['changed']:,}** (proven optimal; {how})"
    gap = (hi - lo) / hi
    src = "" if src == "solver" else f" = {src}"
    conv = "" if r["converged"] else f"; stopped with {r['critical_left']:,} critical left"
    return f"{lo:,.0f} ≤ opt ≤ {hi:,}{src} (gap {100 * gap:.1f}%; {how}{conv})"


def ratio(num, lo, hi, invert=False):
    """num / opt, or opt / num with invert, for opt in [lo, hi]."""
    if lo == hi:
        return f"{(lo / num if invert else num / lo):.3f}"
    if invert:
        return f"{lo / num:.3f} – {hi / num:.3f}"
    return f"{num / hi:.3f} – {num / lo:.3f}"


# crops of docs/results.md ("Gap to the exact optimum on crops"): (mask, origin, size, direction)
CHECK_CROPS = (("GM", (58, 85, 72), 32, "grow"), ("CSF", (50, 47, 107), 32, "grow"),
               ("WM", (78, 99, 19), 20, "both"))


def self_check(lab, log):
    """This solver against ``wc.repair(method="exact")`` on crops (outside = background)."""
    out = []
    for name, o, n, direction in CHECK_CROPS:
        crop = (lab == MASKS[name])[o[0]:o[0] + n, o[1]:o[1] + n, o[2]:o[2] + n]
        mine = exact_full(crop, direction == "grow", 10, 120, lambda m: None, proof_limit=120)
        ref = wc.repair(crop, seed=0, method="exact", direction=direction, time_limit=120)
        ref_n = int(ref.changed.sum())
        ok = mine["optimal"] and mine["changed"] == ref_n
        line = (f"{name} {n}³ at {o}, {direction}: this script {mine['changed']} "
                f"({'proven' if mine['optimal'] else 'not proven'}), method=\"exact\" {ref_n}"
                f" — {'same' if ok else 'DIFFERENT'}")
        log("self-check: " + line)
        assert ok, line
        out.append(line)
    return out


IMAGES = ",".join([f"G2:{m}" for m in ("CSF", "GM", "WM")]
                  + [f"G3:{m}:{s}" for m in ("CSF", "GM", "WM") for s in (0.2, 0.3, 0.4, 0.5)])
IMG_BEGIN = "<!-- images: begin (benchmarks/exact_full.py --images) -->"
IMG_END = "<!-- images: end -->"
TARGETS = os.path.join(HERE, "exact_grow_targets.json")
# the solves of the full masks (no images), for --reuse without --images
MASK_SOLVES = os.path.join(HERE, "exact_full_masks.json")


def image_of(lab, spec):
    """(name, mask) of an image spec of docs/results.md: ``G2:GM`` or ``G3:GM:0.3``."""
    parts = spec.split(":")
    mask = lab == MASKS[parts[1]]
    if parts[0] == "G2":
        return f"G2 {parts[1]}", mask
    sigma = float(parts[2])
    # the noise of benchmarks/results.py (NOISE_SEED = 0)
    return f"G3 {parts[1]} σ={sigma}", data.add_noise_g3(mask, sigma, seed=0)


def main_images(args, log, table_out):
    """--images: the grow-only optimum (or a proven lower bound) of every image of
    docs/results.md, against greedy and paper, into a section of docs/exact_full.md and
    benchmarks/exact_grow_targets.json (read by benchmarks/results.py)."""
    import json

    t_all = time.perf_counter()
    lab = data.load_tissue()
    warm = np.zeros((4, 4, 4), bool)
    warm[1, 1, 1] = warm[2, 2, 2] = True
    for method in ("paper", "greedy"):
        wc.repair(warm, seed=0, method=method)
    old = {}
    if os.path.exists(TARGETS):
        with open(TARGETS) as f:
            old = json.load(f)
    for spec in args.images.split(","):
        name, mask = image_of(lab, spec)
        cc = wc.count_critical(mask)
        paper, greedy_runs, t_paper, t_greedy = [], [], [], []
        for s in range(3):  # interleaved, medians of the times
            t = time.perf_counter()
            paper.append(int(wc.repair(mask, seed=s).stats.changed))
            t_paper.append(time.perf_counter() - t)
            t = time.perf_counter()
            greedy_runs.append(int(wc.repair(mask, seed=s, method="greedy").stats.changed))
            t_greedy.append(time.perf_counter() - t)
        greedy = greedy_runs[0]
        times = dict(t_paper=float(np.median(t_paper)), t_greedy=float(np.median(t_greedy)),
                     greedy_seeds=greedy_runs)
        if args.reuse and spec in old:  # the solve of an earlier run, greedy/paper measured anew
            e = old[spec]
            e.update(paper=float(np.mean(paper)), greedy=greedy,
                     upper=min([e["upper"], greedy] + paper), **times)
            log(f"{name}: reused lower {e['lower']}, greedy {greedy}, paper {np.mean(paper):.1f}")
            with open(TARGETS, "w") as f:
                json.dump(old, f, indent=1, sort_keys=True)
            continue
        budget = args.budget if spec.startswith("G2") or spec.endswith("0.2") else (
            args.budget_noisy)
        r = exact_full(mask, True, args.cluster_limit, budget, log, name,
                       proof_limit=args.proof_limit)
        img = r["image"]
        crit = wc.count_critical(img)
        assert crit.total == 0, crit
        assert (img >= mask).all(), "grow-only solution is not a superset of the input"
        if args.save_dir:
            np.save(os.path.join(args.save_dir, spec.replace(":", "_") + ".npy"),
                    np.packbits(img & ~mask))
        upper = min([r["changed"], greedy] + paper)
        lower = r["changed"] if r["optimal"] else int(r["bound"])
        old[spec] = dict(name=name, configs=int(cc.total), lower=lower, upper=upper,
                         optimal=bool(r["optimal"]), rounds=r["rounds"],
                         seconds=round(r["seconds"], 1), largest_vars=r.get("largest_vars", 0),
                         critical_left=r["critical_left"], paper=float(np.mean(paper)),
                         greedy=greedy, date=datetime.date.today().isoformat(),
                         budget=float(budget), **times)
        log(f"{name}: lower {lower}, upper {upper}, optimal {r['optimal']}, greedy {greedy}, "
            f"paper {np.mean(paper):.1f}")
        with open(TARGETS, "w") as f:
            json.dump(old, f, indent=1, sort_keys=True)
    head = ["Image", "Configs", "paper (seeds 0–2)", "greedy (seed 0)",
            "grow-only optimum", "greedy / opt", "≤ 1.03", "greedy time / paper", "solve"]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|"]
    for spec in IMAGES.split(","):
        if spec not in old:
            continue
        e = old[spec]
        lo, hi = e["lower"], e["upper"]
        opt = f"**{lo:,}** (proven)" if e["optimal"] else f"{lo:,} ≤ opt ≤ {hi:,}"
        rat = (f"{e['greedy'] / lo:.3f}" if e["optimal"] else
               f"{e['greedy'] / hi:.3f} – {e['greedy'] / lo:.3f}")
        how = (f"{e['rounds']} rounds, largest component {e['largest_vars']:,} vars, "
               f"{e['seconds']:.0f} s" + ("" if e["optimal"] or not e["critical_left"] else
                                          f"; stopped with {e['critical_left']:,} critical "
                                          f"left") + f" ({e['date']}; budget "
               + (f"{e['budget']:.0f} s" if "budget" in e else "not recorded") + ")")
        ok = ("yes" if e["greedy"] <= 1.03 * lo else
              "**no**" if e["optimal"] or e["greedy"] > 1.03 * hi else "open")
        tr = (f"{e['t_greedy'] / e['t_paper']:.2f} ({e['t_greedy']:.2f} / {e['t_paper']:.2f} s)"
              if "t_paper" in e else "—")
        lines.append("| " + " | ".join([
            e["name"], f"{e['configs']:,}", f"{e['paper']:,.1f}", f"{e['greedy']:,}", opt,
            rat, ok, tr, how]) + " |")
    table = "\n".join(lines)
    print(table, file=table_out, flush=True)
    if args.no_write:
        return
    cmd = " ".join(shlex.quote(a) for a in [sys.executable] + sys.argv)
    section = IMG_DOC.format(date=datetime.date.today().isoformat(), machine=machine(),
                             versions=versions(), cmd=cmd, table=table,
                             total=time.perf_counter() - t_all, budget=args.budget,
                             budget_noisy=args.budget_noisy)
    with open(args.out) as f:
        doc = f.read()
    if IMG_BEGIN in doc:
        doc = doc[:doc.index(IMG_BEGIN)] + doc[doc.index(IMG_END) + len(IMG_END):].lstrip("\n")
    doc = doc.rstrip("\n") + "\n\n" + IMG_BEGIN + "\n" + section + IMG_END + "\n"
    with open(args.out, "w") as f:
        f.write(doc)
    log(f"wrote the images section of {args.out}")


IMG_DOC = """## Grow-only optimum of every image of docs/results.md (issue 14)

The target of issue 14 ("greedy within 3% of the grow-only optimum on every image of
results.md"): the same lazy, decomposed solver as above, grow-only only, on the G2 masks and the
G3 noisy masks of `benchmarks/results.py` (`add_noise_g3(mask, σ, seed=0)`). Where the loop did
not finish within the budget the lower bound is the largest summed relaxation bound of a round
(a relaxation of the full program, so a valid lower bound of the minimum) and the upper bound
the best feasible grow-only image known (the solver's, made feasible by `paper`, or greedy's or
paper's); the ratio is then the range.

* Date of this section: {date}; machine: {machine}
* Versions: {versions}
* Command: `{cmd}` (last run; each row carries the date it was solved, rows are kept in
  `benchmarks/exact_grow_targets.json` between runs)
* Budget per image of a run solving it: {budget:.0f} s (G2, σ=0.2), {budget_noisy:.0f} s (σ ≥ 0.3)
  in the last run; a row reused from an earlier run keeps the budget it was solved with (last
  column; "not recorded" for rows solved before the budget was stored). One solve at a time on
  a 2-core machine shared with other jobs, so the seconds are indicative.
* The budget is checked between lazy rounds, and one round on a σ ≥ 0.3 image takes minutes
  (hundreds of thousands of components, each solved on its own), hence solve times past it.
* The σ = 0.5 images (1.2 million configurations each) are not in the table: the first lazy
  round alone (hundreds of thousands of components, one solve each) did not finish within
  the budget, so not even a lower bound was obtained for them.
* The table at the top of this page and the one below were each measured on the date they
  give, with the `method="greedy"` of that date.
* greedy is the current `method="greedy"` at the time of the run (seed 0), paper the mean of
  seeds 0–2; the times are medians of three interleaved runs (seeds 0–2) of each, in the same
  process (numba compiled beforehand). With `--reuse` the solver columns come from an earlier
  run (its date in the last column) and only greedy and paper are measured again.

{table}

"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--masks", default="WM,GM,CSF")
    ap.add_argument("--images", default=None, nargs="?", const=IMAGES,
                    help="grow-only optimum of the images of docs/results.md instead "
                         "(comma-separated specs G2:GM or G3:GM:0.3; default all 15)")
    ap.add_argument("--budget-noisy", type=float, default=300.0,
                    help="--images: seconds per image with sigma >= 0.3 (default 300)")
    ap.add_argument("--reuse", action="store_true",
                    help="take the optimum / bounds already solved (--images: "
                         "benchmarks/exact_grow_targets.json; the masks: "
                         "benchmarks/exact_full_masks.json), only re-measure the heuristics")
    ap.add_argument("--machine-note", default="",
                    help="how busy the machine was (written next to the run time)")
    ap.add_argument("--save-dir", default=None,
                    help="--images: save the added voxels (np.packbits) of each solution here")
    ap.add_argument("--no-two-sided", action="store_true")
    ap.add_argument("--cluster-limit", type=float, default=10.0,
                    help="seconds per component MILP in the lazy loop (default 10)")
    ap.add_argument("--proof-limit", type=float, default=120.0,
                    help="seconds per unproven component once the loop converged "
                         "(default 120)")
    ap.add_argument("--budget", type=float, default=240.0,
                    help="seconds per mask, grow-only (default 240)")
    ap.add_argument("--budget-two-sided", type=float, default=360.0,
                    help="seconds per mask, two-sided (default 360)")
    ap.add_argument("--neighbours", action="store_true",
                    help="also activate the elements sharing a voxel with a critical one "
                         "(as wellcomposed._exact does; slower here, see docs/exact_full.md)")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "exact_full.md"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    T0 = time.perf_counter()
    # HiGHS writes occasional diagnostics to the C-level stdout: send them to stderr and
    # keep stdout for the table
    table_out = os.fdopen(os.dup(1), "w")
    sys.stdout.flush()
    os.dup2(2, 1)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if args.images:
        main_images(args, log, table_out)
        return
    lab = data.load_tissue()
    log(f"tissue {lab.shape}")
    warm = np.zeros((4, 4, 4), bool)
    warm[1, 1, 1] = warm[2, 2, 2] = True
    for method in ("paper", "greedy", "minimal"):  # compile outside the timings
        wc.repair(warm, seed=0, method=method)
    checks = self_check(lab, log)
    saved = {}
    if os.path.exists(MASK_SOLVES):
        with open(MASK_SOLVES) as f:
            saved = json.load(f)
    rows = []
    for name in args.masks.split(","):
        mask = lab == MASKS[name]
        cc = wc.count_critical(mask)
        configs = cc.c1 + cc.c2
        t = time.perf_counter()
        paper = [int(wc.repair(mask, seed=s).changed.sum()) for s in SEEDS]
        t_paper = (time.perf_counter() - t) / len(SEEDS)
        t = time.perf_counter()
        greedy = int(wc.repair(mask, seed=0, method="greedy").changed.sum())
        t_greedy = time.perf_counter() - t
        t = time.perf_counter()
        minimal = int(wc.repair(mask, seed=0, method="minimal").changed.sum())
        t_min = time.perf_counter() - t
        pm = float(np.mean(paper))
        log(f"{name}: {configs} configs, paper {pm:.1f} (min {min(paper)}), greedy {greedy}, "
            f"minimal {minimal}")

        stored = saved.get(name, {}) if args.reuse else {}
        if "grow" in stored:  # the solve of an earlier run (checked when it was made)
            grow = stored["grow"]
            ccg = wc.CriticalCounts(*grow["count_critical"])
            log(f"{name} grow-only: reused from {MASK_SOLVES} ({stored['date']}, "
                f"git {stored['git']})")
        else:
            grow = exact_full(mask, True, args.cluster_limit, args.budget, log,
                              f"{name} grow", neighbours=args.neighbours,
                              proof_limit=args.proof_limit)
            g_img = grow["image"]
            ccg = wc.count_critical(g_img)
            assert ccg.c1 + ccg.c2 == 0, ccg
            assert (g_img >= mask).all(), "grow-only solution is not a superset of the input"
            assert grow["changed"] == int(np.count_nonzero(g_img != mask))
            _store_solve(saved, name, "grow", grow, ccg, args.budget)
        g_lo, g_hi, g_src = interval(grow, {"paper (best seed)": min(paper),
                                            "greedy": greedy})
        log(f"{name} grow-only: {grow['changed']} (bound {grow['bound']}, optimal "
            f"{grow['optimal']}, {grow['seconds']:.1f} s), count_critical {tuple(ccg)}, "
            f"superset yes")

        both = ccb = None
        b_lo = b_hi = b_src = None
        if not args.no_two_sided:
            if "both" in stored:
                both = stored["both"]
                ccb = wc.CriticalCounts(*both["count_critical"])
                log(f"{name} two-sided: reused from {MASK_SOLVES}")
            else:
                both = exact_full(mask, False, args.cluster_limit, args.budget_two_sided,
                                  log, f"{name} both", neighbours=args.neighbours,
                                  proof_limit=args.proof_limit)
                ccb = wc.count_critical(both["image"])
                assert ccb.c1 + ccb.c2 == 0, ccb
                assert both["changed"] == int(np.count_nonzero(both["image"] != mask))
                _store_solve(saved, name, "both", both, ccb, args.budget_two_sided)
            # a grow-only optimum and the minimal heuristic are two-sided solutions too
            b_lo, b_hi, b_src = interval(both, {"minimal": minimal, "grow-only": g_hi})
            log(f"{name} two-sided: {both['changed']} (bound {both['bound']}, optimal "
                f"{both['optimal']}, {both['seconds']:.1f} s), count_critical {tuple(ccb)}")
        rows.append(dict(name=name, label=MASKS[name], configs=configs, paper=pm,
                         paper_min=min(paper), paper_max=max(paper), t_paper=t_paper,
                         greedy=greedy, t_greedy=t_greedy, minimal=minimal, t_min=t_min,
                         grow=grow, both=both, cc_grow=ccg, cc_both=ccb,
                         g_lo=g_lo, g_hi=g_hi, g_src=g_src, b_lo=b_lo, b_hi=b_hi,
                         b_src=b_src))

    if not args.reuse or any("grow" not in saved.get(r["name"], {}) for r in rows):
        with open(MASK_SOLVES, "w") as f:
            json.dump(saved, f, indent=1, sort_keys=True)
        log(f"wrote {MASK_SOLVES}")
    total = time.perf_counter() - T0
    head = ["Mask", "Configs", "paper (mean of 10 seeds)", "greedy", "minimal",
            "exact grow-only (opt)", "paper / opt", "greedy / opt", "opt / paper",
            "greedy / paper", "exact two-sided (opt₂)", "minimal / opt₂"]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|"]
    for r in rows:
        g, lo, hi = r["grow"], r["g_lo"], r["g_hi"]
        lines.append("| " + " | ".join([
            f"{r['name']} (label {r['label']})", f"{r['configs']:,}",
            f"{r['paper']:,.1f} ({r['paper_min']:,}–{r['paper_max']:,}; {r['t_paper']:.2f} s)",
            f"{r['greedy']:,} ({r['t_greedy']:.2f} s)",
            f"{r['minimal']:,} ({r['t_min']:.2f} s)",
            fmt_exact(g, lo, hi, r["g_src"]), ratio(r["paper"], lo, hi), ratio(r["greedy"], lo, hi),
            ratio(r["paper"], lo, hi, invert=True), f"{r['greedy'] / r['paper']:.3f}",
            "—" if r["both"] is None else fmt_exact(r["both"], r["b_lo"], r["b_hi"],
                                                    r["b_src"]),
            "—" if r["both"] is None else ratio(r["minimal"], r["b_lo"], r["b_hi"]),
        ]) + " |")
    table = "\n".join(lines)
    print(table, file=table_out)
    print(f"\ntotal {total:.0f} s", file=table_out, flush=True)
    if args.no_write:
        return
    cmd = " ".join(shlex.quote(a) for a in [sys.executable] + sys.argv)
    doc = DOC.format(
        date=datetime.date.today().isoformat(), machine=machine(), versions=versions(),
        cmd=cmd, table=table, total=total, note=_note(args, saved, rows), limit=args.cluster_limit, proof=args.proof_limit,
        budget=args.budget,
        budget2=args.budget_two_sided, brute=BRUTE, notes="\n".join(notes(rows)),
        checks="\n".join(f"* {c}" for c in checks),
        active=("the critical elements and every element sharing a voxel with one"
                if args.neighbours else "the critical elements only"),
    )
    if os.path.exists(args.out):  # keep the --images section of the page
        with open(args.out) as f:
            old = f.read()
        if IMG_BEGIN in old:
            doc = (doc.rstrip("\n") + "\n\n"
                   + old[old.index(IMG_BEGIN):old.index(IMG_END) + len(IMG_END)] + "\n")
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        f.write(doc)
    os.replace(tmp, args.out)
    log(f"wrote {args.out}")


def _note(args, saved, rows):
    """The run-time line's tail: how busy the machine was, and which solves were reused."""
    out = f"; {args.machine_note}" if args.machine_note else ""
    if args.reuse:
        runs = sorted({f"{saved[r['name']]['date']}, git {saved[r['name']]['git']}"
                       for r in rows if r["name"] in saved})
        budgets = sorted({f"{kind} {saved[r['name']][kind]['budget']:.0f} s"
                          for r in rows for kind in ("grow", "both")
                          if "budget" in saved.get(r["name"], {}).get(kind, {})})
        out += ("; the exact columns reused from `benchmarks/exact_full_masks.json` (solved on "
                + "; ".join(runs) + ", with the budgets "
                + (", ".join(budgets) if budgets else "not recorded (solved before budgets were "
                   "stored)")
                + "), paper / greedy / minimal measured anew")
    return out


def _store_solve(saved, name, kind, result, cc, budget):
    """Keep a mask's solve (without its image) for ``--reuse``, with its provenance and the
    budget it was solved with."""
    entry = saved.setdefault(name, {})
    entry[kind] = {k: (v.item() if isinstance(v, np.generic) else v)
                   for k, v in result.items() if k != "image"}
    entry[kind]["count_critical"] = [int(cc.c1), int(cc.c2)]
    entry[kind]["budget"] = float(budget)
    entry["date"] = datetime.date.today().isoformat()
    entry["git"] = _git_head()


def _git_head():
    try:
        return subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def notes(rows):
    out = []
    for r in rows:
        g, b = r["grow"], r["both"]
        lo, hi = r["g_lo"], r["g_hi"]
        if g["optimal"]:
            s = f"* **{r['name']}**: grow-only minimum **{g['changed']:,}**, proven optimal"
        else:
            s = f"* **{r['name']}**: grow-only minimum between {lo:,.0f} and {hi:,} (not proven)"
        s += (f" ({g['rounds']} lazy rounds, {g['components']:,} components in the last round, "
              f"largest {g['largest_vars']:,} free voxels, {g['seconds']:.0f} s; the image "
              f"checked: count_critical = {tuple(r['cc_grow'])}, a superset of the input). ")
        best = lo / r["paper"]
        s += f"No grow-only method can change fewer than {best:.3f}× paper's mean, so "
        s += ("0.93× is reachable (a grow-only image with "
              f"{hi / r['paper']:.3f}× exists)" if hi / r["paper"] <= 0.93 else
              "whether 0.93× is reachable is open" if best <= 0.93 else
              "**0.93× is not reachable by any grow-only method**")
        s += (f" (greedy: {r['greedy'] / r['paper']:.3f}×, "
              f"{r['greedy'] / hi - 1:+.1%} above the minimum"
              + ("" if g["optimal"] else " found") + ").")
        if b is not None:
            blo, bhi = r["b_lo"], r["b_hi"]
            if b["optimal"]:
                s += (f" Two-sided minimum **{b['changed']:,}**, proven optimal "
                      f"({b['seconds']:.0f} s); minimal is {r['minimal'] / blo - 1:+.1%} above.")
            else:
                s += (f" Two-sided minimum between {blo:,.0f} (lower bound) and {bhi:,} "
                      f"(best image known), not proven ({b['rounds']} rounds, "
                      f"{b['seconds']:.0f} s"
                      + ("" if b["converged"] else
                         f", {b['critical_left']:,} critical elements left in the relaxation's "
                         f"solution when the budget ran out") + "); minimal is at most "
                      f"{r['minimal'] / blo - 1:+.1%} above it.")
        out.append(s)
    return out


DOC = """# Exact minimum repair of the full tissue masks

Issue 6 asks for a grow-only `method="greedy"` changing at most 0.93× the voxels of
`method="paper"` on the real tissue masks (`wellcomposed.data.load_tissue()`, 197×233×189).
This page gives the true grow-only minimum of each full mask, and bounds on (or the value of)
the two-sided minimum, so the target can be judged against what any grow-only method can reach.

* Date: {date}
* Machine: {machine}
* Versions: {versions}
* Command: `{cmd}`
* Total run time: {total:.0f} s (one solve at a time, no multiprocessing{note})

{table}

*paper* is the mean over seeds 0–9 (range and time per run in parentheses), *greedy* and
*minimal* use seed 0 (times exclude the numba compilation). *opt* is the exact grow-only
minimum, *opt₂* the exact two-sided minimum (flips both ways; compare with *minimal*, which is
two-sided too). Where the minimum is not proven it is given as an interval: the lower bound from
the solver and the best feasible image known (the solver's incumbent made feasible, or a
heuristic's result: paper/greedy for grow-only; minimal or the grow-only image for two-sided),
and the ratios as the matching ranges.

{notes}

## Method

`benchmarks/exact_full.py`: the integer program of `wellcomposed._exact` (one binary variable
per voxel, cost = flipped voxels, one inequality per critical pattern of every in-grid 2×2
square and 2×2×2 cube) with its lazy-constraint loop, run on the full volume and decomposed.
Active elements start as {active}; after each round the whole image is checked and the
elements critical in the combined solution are added, until no critical configuration is left
anywhere. Grow-only fixes the input foreground to 1, so a pattern with an input-foreground voxel
among its zeros can never occur and is dropped, and fixed voxels leave the rows. The rows are
split into connected components (rows sharing a free voxel), each solved on its own:
enumeration up to {brute} free voxels, otherwise HiGHS (`scipy.optimize.milp`, `mip_rel_gap =
0`, {limit:.0f} s per component; once the loop has converged, components stopped by that limit
are solved again with {proof:.0f} s); components whose rows did not change keep their solution
from the round before. A round's summed component optima (dual bounds for components stopped by the
time limit) are the optimum (a lower bound) of a relaxation of the full program, hence a lower
bound of the minimum; once the combined image has no critical configuration anywhere and every
component was solved to optimality, it is a proven minimum. Budget per mask: {budget:.0f} s
grow-only, {budget2:.0f} s two-sided, checked between rounds (past it, components get 5 s); a
run stopped by the budget has its last incumbent made feasible by `paper` (grow-only) or
`minimal` (two-sided) for an upper bound. Every reported image was checked with
`wc.count_critical` = (0, 0), and the grow-only ones to be supersets of the input.

Self-check in the same run, against the package's `method="exact"` (`wellcomposed._exact`,
the whole crop in one HiGHS model) on crops of docs/results.md:

{checks}

Activating only the critical elements (rather than also their neighbours, as
`wellcomposed._exact` does, option `--neighbours`) takes more rounds but keeps the components
small. In a development run with neighbours (60 s per component) the GM grow-only relaxation
had one component of 21,401 free voxels / 98,805 rows that HiGHS did not close in 60 s (gap
about 1%; no proof after four rounds, 260 s), and CSF grow-only took 51 s; critical-only needs
more rounds (25 on GM) but no GM component has more than 1,190 free voxels, and all three
grow-only optima are proven in about a minute together. The two-sided program is much harder:
nothing is fixed, its LP relaxation is weak (x = ½ satisfies every row), removing foreground
creates new configurations further away so the lazy loop needs many rounds, and its components
grow to thousands of free voxels on which HiGHS stops on the time limit.
"""


if __name__ == "__main__":
    main()
