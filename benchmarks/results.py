"""Results that mirror the paper's §7 (Tables 2-11) on the bundled sample: writes docs/results.md.

Run (about 10-15 minutes on 2 cores)::

    NUMBA_CACHE_DIR=.numba_cache .venv/bin/python benchmarks/results.py

``--quick`` is a smoke run of every section (fewer images, seeds and crops, about a minute); it
writes to /tmp unless ``--out``/``--img`` are given. Everything is seeded: the same command gives
the same numbers apart from the times.

Sections: configurations of the G2/G3 images (Table 2), PWCD and Hausdorff per method over
seeds (Tables 3/4), case frequencies (Table 5), the multi-label repair per label and importance
order (Tables 8-11), the gap to ``method="exact"`` on crops, topology before/after (Table 6),
morphological closing/opening (§5.3), and a plot of changed voxels vs configurations.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import itertools
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata

import numpy as np
from scipy import ndimage

import wellcomposed as wc
from wellcomposed import data

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, ".."))

HEURISTICS = ("paper", "greedy", "minimal", "minimal+topo")
#: the keyword arguments of each heuristic: "minimal+topo" is "minimal" with preserve_topology
KWARGS = {m: dict(method=m) for m in HEURISTICS[:3]}
KWARGS["minimal+topo"] = dict(method="minimal", preserve_topology=True)
TISSUES = ((1, "CSF"), (2, "GM"), (3, "WM"))
SIGMAS = (0.2, 0.3, 0.4, 0.5)
NOISE_SEED = 0  # the same noise field for every mask and sigma
SQRT3 = 3 ** 0.5


# --------------------------------------------------------------------------------------------
# Hausdorff distance, exact but local
# --------------------------------------------------------------------------------------------
#
# wc.hausdorff computes a full Euclidean distance transform (2-3 s per call on the 8.7 Mvoxel
# sample); the tables need a few hundred calls. Points in both sets contribute 0, so only the
# voxels that changed matter: for each, scan the offsets of a ball of radius R in increasing
# distance and stop at the first hit, which is then the nearest voxel of the other set. Points
# with no hit within R (none on this data) fall back to the distance transform, so the result
# is exact. Checked against wc.hausdorff in every run (see `check_hausdorff`).

_R = 4
_OFFS = np.array([o for o in itertools.product(range(-_R, _R + 1), repeat=3)
                  if 0 < o[0] ** 2 + o[1] ** 2 + o[2] ** 2 <= _R * _R], np.int64)
_OFFS = _OFFS[np.argsort((_OFFS ** 2).sum(1), kind="stable")]
_D2 = (_OFFS ** 2).sum(1)


def _directed(points, target):
    """max over `points` (N x 3) of the distance to the nearest True voxel of `target`."""
    shape = np.array(target.shape)
    flat = target.ravel()
    strides = np.array([target.shape[1] * target.shape[2], target.shape[2], 1], np.int64)
    todo = points
    best = 0
    i = 0
    while len(todo) and i < len(_OFFS):
        d2 = _D2[i]
        hit_any = np.zeros(len(todo), bool)
        while i < len(_OFFS) and _D2[i] == d2:
            q = todo + _OFFS[i]
            ok = np.all((q >= 0) & (q < shape), axis=1)
            hit = np.zeros(len(todo), bool)
            hit[ok] = flat[q[ok] @ strides]
            hit_any |= hit
            i += 1
        if hit_any.any():
            best = max(best, int(d2))
        todo = todo[~hit_any]
    if len(todo):  # nothing within R: exact distance transform for the rest
        dist = ndimage.distance_transform_edt(~target)
        return max(best ** 0.5, float(dist[tuple(todo.T)].max()))
    return best ** 0.5


def fast_hausdorff(fa, fb):
    """wc.hausdorff(fa, fb) for boolean 3D arrays, computed locally around the differences."""
    if not fa.any() or not fb.any():
        return wc.hausdorff(fa, fb)
    h = 0.0
    only_a = np.argwhere(fa & ~fb)
    only_b = np.argwhere(fb & ~fa)
    if len(only_a):
        h = max(h, _directed(only_a, fb))
    if len(only_b):
        h = max(h, _directed(only_b, fa))
    return h


HAUSDORFF_CHECKS = []  # (what, fast, wc.hausdorff)


def check_hausdorff(what, fa, fb, fast, label=None):
    ref = wc.hausdorff(fa, fb, label=label)
    HAUSDORFF_CHECKS.append((what, fast, ref))
    if abs(ref - fast) > 1e-9:
        raise AssertionError(f"local Hausdorff {fast} != wc.hausdorff {ref} on {what}")


# --------------------------------------------------------------------------------------------
# formatting
# --------------------------------------------------------------------------------------------

def fi(x):
    return f"{int(round(x)):,}"


def ff(x, d=1):
    return f"{x:,.{d}f}"


def table(header, rows, align=None):
    align = align or ["---:"] * len(header)
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def yes(flag):
    return "yes" if flag else "**no**"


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
    mem = ""
    try:
        with open("/proc/meminfo") as f:
            kb = int(f.readline().split()[1])
            mem = f", {kb / 2 ** 20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    osname = platform.platform()
    try:
        with open("/etc/os-release") as f:
            for line in f:
                if line.startswith("PRETTY_NAME="):
                    osname = line.split("=", 1)[1].strip().strip('"')
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, {osname}"


def versions():
    out = [f"Python {platform.python_version()}"]
    for pkg in ("wellcomposed", "numpy", "numba", "scipy", "scikit-image", "matplotlib"):
        try:
            out.append(f"{pkg} {metadata.version(pkg)}")
        except metadata.PackageNotFoundError:
            pass
    try:
        rev = subprocess.run(["git", "-C", ROOT, "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
        if rev:
            out.append(f"git {rev}")
    except (OSError, subprocess.SubprocessError):
        pass
    return ", ".join(out)


# --------------------------------------------------------------------------------------------
# the experiments
# --------------------------------------------------------------------------------------------

def images(labels, quick):
    """[(name, tissue name, sigma or None, mask)] of G2 and G3."""
    out = []
    sigmas = (0.2, 0.3) if quick else SIGMAS
    for lab, tname in TISSUES:
        out.append((f"G2, {lab}", tname, None, labels == lab))
    for lab, tname in TISSUES:
        for s in sigmas:
            out.append((f"G3, {lab}", tname, s, data.add_noise_g3(labels == lab, s,
                                                                  seed=NOISE_SEED)))
    return out


def _rotated(methods, rep):
    """``methods`` in the order of repetition ``rep``: rotated by ``rep``, so that each method
    follows each other one as often (see run_binary)."""
    k = rep % len(methods)
    return tuple(methods[k:]) + tuple(methods[:k])


def seeds_for(sigma, quick):
    if quick:
        return 2 if sigma is None or sigma <= 0.2 else 1
    return {None: 10, 0.2: 10, 0.3: 5, 0.4: 3, 0.5: 2}[sigma]


def run_binary(imgs, quick, log):
    """Repairs of every image by every heuristic: per (image index, method) a list of runs."""
    runs = {}
    max_sigma = max(s for _, _, s, _ in imgs if s is not None)
    last = max(k for k, (_, _, s, _) in enumerate(imgs) if s == max_sigma)
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        nseeds = seeds_for(sigma, quick)
        rows_of = {method: [] for method in HEURISTICS}
        # methods interleaved seed by seed: a burst of load from other jobs then hits every
        # method, not just one, so the time ratios stay fair on a shared machine; their order
        # rotates from seed to seed, because a call's time depends on the one before it (while
        # the previous result is still held, the next call's volume-sized buffers may come
        # from fresh pages: measured, 0 page faults for paper and ~1,270 for greedy per call
        # on G2 WM in the fixed order paper, greedy, ...; the order reversed, the reverse)
        for seed in range(nseeds):
            for method in _rotated(HEURISTICS, seed):
                rows = rows_of[method]
                t = time.perf_counter()
                r = wc.repair(mask, seed=seed, **KWARGS[method])
                dt = time.perf_counter() - t
                out = r.image != 0
                if wc.count_critical(out).total:
                    raise AssertionError(f"{method} left configurations on {name} {sigma}")
                hd = fast_hausdorff(mask, out)
                if seed == 0 and (sigma is None or (sigma == max_sigma and k == last)):
                    check_hausdorff(f"{name} σ={sigma} {method}", mask, out, hd)
                rows.append(dict(pwcd=wc.pwcd(mask, out), hd=hd, seconds=dt,
                                 cases=dict(r.stats.cases), pops=r.stats.pops,
                                 grown=int(np.count_nonzero(out & ~mask)),
                                 shrunk=int(np.count_nonzero(mask & ~out)),
                                 image=out if seed == 0 and sigma is None else None))
        for method, rows in rows_of.items():
            runs[k, method] = rows
            log(f"  {name} σ={sigma} {method}: {nseeds} seeds, "
                f"{np.mean([x['pwcd'] for x in rows]):.0f} changed, "
                f"{np.median([x['seconds'] for x in rows]):.2f} s")
    return runs


def sec_table2(imgs, configs):
    rows = []
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        c1, c2 = configs[k]
        rows.append([name, tname if sigma is None else f"{tname}, σ={sigma}", fi(c1), fi(c2),
                     fi(c1 + c2), fi(np.count_nonzero(mask)), fi(mask.size)])
    return table(["Image", "Tissue / noise", "#C1", "#C2", "#C1+#C2", "# Fore.", "# Points"],
                 rows, [":---", ":---"] + ["---:"] * 5)


def label_of(imgs, k):
    name, tname, sigma, _ = imgs[k]
    return name, (tname if sigma is None else f"σ={sigma}")


def sec_table3(imgs, configs, runs):
    rows = []
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        fore = np.count_nonzero(mask)
        base = np.mean([x["pwcd"] for x in runs[k, "paper"]])
        for method in HEURISTICS:
            p = np.array([x["pwcd"] for x in runs[k, method]], float)
            n, nm = label_of(imgs, k)
            rows.append([n, nm, method, len(p), ff(p.mean()), fi(p.min()), fi(p.max()),
                         ff(p.std()), f"{100 * p.mean() / fore:.2f}",
                         f"{100 * p.mean() / mask.size:.3f}", f"{p.mean() / sum(configs[k]):.2f}",
                         f"{p.mean() / base:.3f}"])
    return table(["Image", "Noise", "Method", "Seeds", "Average", "Min.", "Max.", "St. Dev.",
                  "% F. P.", "% G. P.", "/ configs", "/ paper"], rows,
                 [":---", ":---", ":---"] + ["---:"] * 9)


def sec_table4(imgs, runs):
    rows = []
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        tbase = np.median([x["seconds"] for x in runs[k, "paper"]])
        for method in HEURISTICS:
            h = np.array([x["hd"] for x in runs[k, method]])
            t = np.median([x["seconds"] for x in runs[k, method]])
            n, nm = label_of(imgs, k)
            rows.append([n, nm, method, len(h), f"{h.mean():.2f}", f"{h.min():.2f}",
                         f"{h.max():.2f}", f"{h.std():.2f}", f"{t:.3f}", f"{t / tbase:.2f}"])
    return table(["Image", "Noise", "Method", "Seeds", "HD avg", "HD min", "HD max", "HD std",
                  "time (s, median)", "time / paper"], rows,
                 [":---", ":---", ":---"] + ["---:"] * 7)


CASES = ("A1", "A2", "A3(1)", "A3(2)", "B(1)", "B(2)")


def sec_table5(imgs, runs):
    rows = []
    for k, _ in enumerate(imgs):
        rs = runs[k, "paper"]
        pops = np.mean([x["pops"] for x in rs])
        cases = {c: np.mean([x["cases"].get(c, 0) for x in rs]) for c in CASES}
        n, nm = label_of(imgs, k)
        rows.append([n, nm, fi(pops)] + [f"{100 * cases[c] / pops:.2f}" for c in CASES]
                    + [f"{100 * sum(cases.values()) / pops:.1f}"])
    return table(["Image", "Noise", "pops"] + [f"{c} (%)" for c in CASES] + ["sum (%)"], rows,
                 [":---", ":---"] + ["---:"] * 8)


BINARY_HEADS = ("## Targets per image", "## Table 3 — PWCD per method",
                "## Table 4 — Hausdorff distance and time per method",
                "## Table 5 — case frequencies (paper method)")


def binary_sections(imgs, configs, runs, ttab):
    """{heading: the section's text from its heading on} of the sections that only need the
    binary repairs (the full document and ``--only binary`` write the same text)."""
    worst = max(np.mean([x["pwcd"] for x in runs[k, "paper"]]) / sum(configs[k])
                for k in range(len(imgs)))
    intro = [
        "Mean voxels changed by `greedy` and `minimal` over `paper`'s, median time over "
        "`paper`'s, against issue 6's targets; the last column is the largest Hausdorff "
        "distance of any method and seed on the clean masks.\n\n" + ttab,
        "Voxels changed (PWCD) over the seeds; as % of the foreground and of the grid points, "
        "per configuration of the input, and relative to `paper` on the same image. Theorem "
        f"5.1 bounds `paper`'s expectation by 1.5 per configuration; the largest ratio here is "
        f"{worst:.2f}.\n\n" + sec_table3(imgs, configs, runs),
        "`paper` and `greedy` only add voxels; `minimal` also removes them. Times are "
        "wall-clock medians of one `wc.repair` call (compiled; Hausdorff not included; the "
        "methods interleaved seed by seed, in an order rotated from one seed to the next).\n\n"
        + sec_table4(imgs, runs),
        "Mean number of queue pops and the share of pops that applied each case of the rule of "
        "choice (§5; A3 split into its two sub-cases); the other pops found their cube no "
        "longer critical. The paper's table has the same convention (its rows do not sum to "
        "100%).\n\n" + sec_table5(imgs, runs),
    ]
    return {h: f"{h}\n\n{t}\n" for h, t in zip(BINARY_HEADS, intro)}


def _summary_helpers(imgs, runs):
    """``mean_pwcd(k, method)``, ``ratio(method, images)`` (voxels summed, relative to paper)
    and ``misses(method, goal)`` (the images above ``goal`` × paper's voxels or 3× its time),
    for the Summary bullets."""

    def mean_pwcd(k, method):
        return np.mean([x["pwcd"] for x in runs[k, method]])

    def ratio(method, ks):
        return sum(mean_pwcd(k, method) for k in ks) / sum(mean_pwcd(k, "paper") for k in ks)

    def misses(method, goal):
        out_ = []
        for k in range(len(imgs)):
            r = mean_pwcd(k, method) / mean_pwcd(k, "paper")
            tr = (np.median([x["seconds"] for x in runs[k, method]])
                  / np.median([x["seconds"] for x in runs[k, "paper"]]))
            if r > goal or tr > 3:
                why = f"{r:.3f}×" + (f", time {tr:.1f}×" if tr > 3 else "")
                out_.append(f"{' '.join(label_of(imgs, k))} ({why})")
        return out_

    return mean_pwcd, ratio, misses


def summary_binary(imgs, runs, quick):
    """{prefix: bullet} of the Summary bullets that only need the binary repairs."""
    g2 = [k for k in range(len(imgs)) if imgs[k][2] is None]
    g3 = [k for k in range(len(imgs)) if imgs[k][2] is not None]

    mean_pwcd, ratio, misses = _summary_helpers(imgs, runs)

    maxhd_clean_m = {m: max(x["hd"] for k in g2 for x in runs[k, m]) for m in HEURISTICS}
    maxhd_clean = max(maxhd_clean_m.values())
    gm, mm = misses("greedy", 0.93), misses("minimal", 0.80)
    out = {}
    p = "- Voxels changed relative to `paper`, summed over the images:"
    out[p] = (f"{p} `greedy` "
              f"**{ratio('greedy', g2):.3f}×** on G2 and {ratio('greedy', g3):.3f}× on G3; "
              f"`minimal` **{ratio('minimal', g2):.3f}×** on G2 and "
              f"{ratio('minimal', g3):.3f}× on G3; `minimal+topo` (`method=\"minimal\", "
              f"preserve_topology=True`) **{ratio('minimal+topo', g2):.3f}×** on G2 ("
              + ", ".join(f"{imgs[k][1]} "
                          f"{mean_pwcd(k, 'minimal+topo') / mean_pwcd(k, 'paper'):.3f}×"
                          for k in g2)
              + f") and {ratio('minimal+topo', g3):.3f}× on G3.")
    p = "- Issue 6 targets per image"
    out[p] = (f"{p} (≤ 0.93× / ≤ 0.80× the voxels, ≤ 3× the time): `greedy` "
              + ("met on every image" if not gm else
                 f"**missed on {len(gm)} of {len(imgs)}**: " + "; ".join(gm))
              + ". `minimal` " + ("met on every image" if not mm else
                                  f"**missed on {len(mm)} of {len(imgs)}**: " + "; ".join(mm))
              + ".")
    p = "- Hausdorff on the clean G2 masks:"
    out[p] = (f"{p} max {maxhd_clean:.2f} (" +
              ", ".join(f"`{m}` {v:.2f}" for m, v in maxhd_clean_m.items()) +
              f"); target ≤ √3 ≈ 1.73: {yes(maxhd_clean <= SQRT3 + 1e-9)}.")
    return out


def splice_binary(path, bsec, bullets, note):
    """Replace, in an existing results.md, the sections of ``bsec`` (each from its heading to
    the next heading or section marker) and the Summary bullets of ``bullets`` (by prefix),
    and put ``note`` under the Summary heading (replacing an earlier such note)."""
    text = open(path).read()
    for head, body in bsec.items():
        if head not in text:
            continue
        a = text.index(head)
        ends = [i for i in (text.find("\n## ", a + 1), text.find("\n<!--", a + 1)) if i >= 0]
        b = min(ends) + 1 if ends else len(text)
        text = text[:a] + body + "\n" + text[b:]
    lines = text.split("\n")
    for i, line in enumerate(lines):
        for prefix, bullet in bullets.items():
            if line.startswith(prefix):
                lines[i] = bullet
    text = "\n".join(lines)
    mark = "<!-- binary re-run -->"
    if note is None:  # keep the existing note
        pass
    elif mark in text:
        a = text.index(mark)
        text = text[:a] + text[text.index("\n", a) + 2:]
    if note is not None and "## Summary\n" in text:
        i = text.index("## Summary\n") + len("## Summary\n")
        text = text[:i] + "\n" + mark + " " + note + "\n" + text[i:]
    with open(path, "w") as f:
        f.write(text)


def targets_table(imgs, runs):
    rows = []
    allmet = {"greedy": True, "minimal": True}
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        base = np.mean([x["pwcd"] for x in runs[k, "paper"]])
        tbase = np.median([x["seconds"] for x in runs[k, "paper"]])
        row = list(label_of(imgs, k))
        for method, goal in (("greedy", 0.93), ("minimal", 0.80)):
            r = np.mean([x["pwcd"] for x in runs[k, method]]) / base
            tr = np.median([x["seconds"] for x in runs[k, method]]) / tbase
            met = r <= goal and tr <= 3
            allmet[method] &= met
            row += [f"{r:.3f}", f"{tr:.2f}", yes(met)]
        hd = max(x["hd"] for m in HEURISTICS for x in runs[k, m]) if sigma is None else None
        row.append("—" if hd is None else f"{hd:.2f} {yes(hd <= SQRT3 + 1e-9)}")
        rows.append(row)
    t = table(["Image", "Noise", "greedy / paper", "time ×", "≤ 0.93, ≤ 3×",
               "minimal / paper", "time ×", "≤ 0.80, ≤ 3×", "max HD ≤ √3 (clean)"], rows,
              [":---", ":---"] + ["---:"] * 7)
    return t, allmet


# ---- multi-label ---------------------------------------------------------------------------

def run_labels(labels, quick, log):
    orders = [(1, 2, 3, 0)] + [p + (0,) for p in itertools.permutations((1, 2, 3))
                               if p != (1, 2, 3)]
    if quick:
        orders = orders[:2]
    nseeds = 2 if quick else 10
    present = (0, 1, 2, 3)
    masks = {lab: labels == lab for lab in present}
    res = {}
    for order in orders:
        for method in HEURISTICS:
            rows = []
            for seed in range(nseeds):
                t = time.perf_counter()
                r = wc.repair_labels(labels, order=list(order), seed=seed, **KWARGS[method])
                dt = time.perf_counter() - t
                out = r.image
                if sum(c.total for c in wc.count_critical_labels(out).values()):
                    raise AssertionError(f"labels {order} {method} not well-composed")
                per = {}
                for lab in present:
                    ob = out == lab
                    hd = fast_hausdorff(masks[lab], ob)
                    if seed == 0 and order == orders[0] and method == "paper":
                        check_hausdorff(f"labels {order} {method} label {lab}", labels, out,
                                        hd, label=lab)
                    per[lab] = (int(np.count_nonzero(masks[lab] != ob)), hd)
                rows.append(dict(per=per, changed=int(np.count_nonzero(out != labels)),
                                 seconds=dt, image=out if seed == 0 else None))
            res[order, method] = rows
            log(f"  labels order {order} {method}: "
                f"{np.mean([x['changed'] for x in rows]):.0f} changed")
    return orders, res


def sec_table8(labels, orders, res):
    counts = {lab: int(np.count_nonzero(labels == lab)) for lab in (0, 1, 2, 3)}
    order = orders[0]
    rows = []
    for method in HEURISTICS:
        for lab in order:
            p = np.array([x["per"][lab][0] for x in res[order, method]], float)
            h = np.array([x["per"][lab][1] for x in res[order, method]])
            rows.append([method, lab, fi(counts[lab]), ff(p.mean()), fi(p.min()), fi(p.max()),
                         ff(p.std(), 2), f"{100 * p.mean() / counts[lab]:.2f}",
                         f"{h.mean():.2f}", f"{h.min():.2f}", f"{h.max():.2f}",
                         f"{h.std():.2f}"])
    return table(["Method", "Label", "# points", "PWCD avg", "min", "max", "std", "% points",
                  "HD avg", "HD min", "HD max", "HD std"], rows,
                 [":---", ":---"] + ["---:"] * 10)


def sec_table9(orders, res):
    rows = []
    for order in orders:
        for lab in order:
            row = [",".join(map(str, order)), lab]
            for method in HEURISTICS:
                row.append(ff(np.mean([x["per"][lab][0] for x in res[order, method]])))
            for method in HEURISTICS:
                h = [x["per"][lab][1] for x in res[order, method]]
                row.append(f"{np.mean(h):.2f} ({np.max(h):.2f})")
            rows.append(row)
        row = [",".join(map(str, order)), "all (voxels changed)"]
        for method in HEURISTICS:
            row.append("**" + ff(np.mean([x["changed"] for x in res[order, method]])) + "**")
        rows.append(row + ["", "", ""])
    return table(["Order", "Label"] + [f"PWCD {m}" for m in HEURISTICS]
                 + [f"HD {m} avg (max)" for m in HEURISTICS], rows,
                 [":---", ":---"] + ["---:"] * 6)


# ---- greedy against the grow-only optimum (issue 14) ---------------------------------------

TARGETS = os.path.join(HERE, "exact_grow_targets.json")


def image_spec(name, tname, sigma):
    """The key of benchmarks/exact_grow_targets.json (benchmarks/exact_full.py --images)."""
    return f"G2:{tname}" if sigma is None else f"G3:{tname}:{sigma}"


def sec_grow_optimum(imgs, runs):
    """greedy's mean voxels over this run's seeds against the grow-only optimum (or its bounds)
    that ``benchmarks/exact_full.py --images`` solved, and greedy's median time over paper's."""
    import json

    if not os.path.exists(TARGETS):
        return "(benchmarks/exact_grow_targets.json missing: run benchmarks/exact_full.py --images)"
    with open(TARGETS) as f:
        targets = json.load(f)
    rows, met, open_, missed, absent = [], 0, 0, [], []
    for k, (name, tname, sigma, _) in enumerate(imgs):
        e = targets.get(image_spec(name, tname, sigma))
        if e is None:
            absent.append(" ".join(label_of(imgs, k)))
            continue
        g = float(np.mean([x["pwcd"] for x in runs[k, "greedy"]]))
        tr = (np.median([x["seconds"] for x in runs[k, "greedy"]])
              / np.median([x["seconds"] for x in runs[k, "paper"]]))
        lo = e["lower"]
        hi = min(e["upper"], min(x["pwcd"] for x in runs[k, "greedy"]),
                 min(x["pwcd"] for x in runs[k, "paper"]))
        if e["optimal"]:
            opt, rat = f"**{lo:,}** (proven)", f"{g / lo:.3f}"
        else:
            opt, rat = f"{lo:,} ≤ opt ≤ {hi:,}", f"{g / hi:.3f} – {g / lo:.3f}"
        ok = "yes" if g <= 1.03 * lo else ("**no**" if g > 1.03 * hi else "open")
        met += ok == "yes"
        open_ += ok == "open"
        if ok == "**no**":
            missed.append(" ".join(label_of(imgs, k)))
        rows.append([name, tname if sigma is None else f"σ={sigma}", f"{g:,.1f}", opt, rat, ok,
                     f"{tr:.2f}", "yes" if tr <= 2 else "**no**"])
    head = ["Image", "Noise", "greedy (mean)", "grow-only optimum", "greedy / opt", "≤ 1.03",
            "time × paper", "≤ 2×"]
    out = [("The target of issue 14: `greedy` within 3% of the grow-only optimum on every "
            "image, at most 2× `paper`'s time. The optimum (or, where the solver ran out of "
            "budget, a proven lower bound and the best grow-only image known) is from "
            "`benchmarks/exact_full.py --images` (docs/exact_full.md, stored in "
            "`benchmarks/exact_grow_targets.json`); greedy's voxels and both times are from this "
            f"run. Within 3%: {met} of {len(rows)} images proven"
            + (f", {open_} open (the lower bound is too weak to decide)" if open_ else "")
            + (f"; missed: {', '.join(missed)}" if missed else "")
            + (f". No bound at all for {', '.join(absent)} (not solved within the budget)"
               if absent else "") + ".\n")]
    out.append("| " + " | ".join(head) + " |")
    out.append("|" + "|".join([":---", ":---"] + ["---:"] * (len(head) - 2)) + "|")
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


# ---- exact on crops ------------------------------------------------------------------------

def pick_crops(mask, n, k, rng):
    """k non-overlapping crop origins of size n, centred on randomly drawn configurations."""
    sites = wc.find_critical(mask)
    pts = np.vstack([sites.c1, sites.c2])
    if not len(pts):
        return []
    cand = pts[rng.permutation(len(pts))[:200]]
    starts = np.clip(np.floor(cand - n / 2 + 0.5).astype(int), 0, np.array(mask.shape) - n)
    chosen = []
    for s in starts:
        if len(chosen) >= k:
            break
        if all(np.any(np.abs(s - c) >= n) for c in chosen):
            chosen.append(s)
    return chosen


def run_exact(labels, quick, time_limit, budget, log):
    rng = np.random.default_rng(6)
    sizes = (20, 32)
    per = 1 if quick else 2
    rows = []
    spent = 0.0
    skipped = 0
    for lab, tname in (TISSUES[:1] if quick else TISSUES):
        mask = labels == lab
        for n in sizes:
            for s in pick_crops(mask, n, per, rng):
                crop = np.ascontiguousarray(mask[s[0]:s[0] + n, s[1]:s[1] + n, s[2]:s[2] + n])
                if spent > budget:
                    skipped += 1
                    continue
                row = dict(tissue=tname, n=n, origin=tuple(int(x) for x in s),
                           configs=wc.count_critical(crop).total)
                for key, direction in (("exact", "both"), ("exact_grow", "grow")):
                    t = time.perf_counter()
                    r = wc.repair(crop, seed=0, method="exact", direction=direction,
                                  time_limit=time_limit)
                    dt = time.perf_counter() - t
                    spent += dt
                    row[key] = int(np.count_nonzero(r.image != crop))
                    row[key + "_solver"] = r.stats.solver
                    row[key + "_s"] = dt
                    sol = r.stats.solver or {}
                    bound = sol.get("bound")
                    row[key + "_lb"] = (row[key] if sol.get("optimal") or bound is None
                                        else int(np.ceil(bound - 1e-6)))
                for method in HEURISTICS:
                    r = wc.repair(crop, seed=0, **KWARGS[method])
                    row[method] = int(np.count_nonzero((r.image != 0) != crop))
                rows.append(row)
                log(f"  crop {tname} {n}³ at {row['origin']}: {row['configs']} configs, exact "
                    f"{row['exact']} / grow {row['exact_grow']}, minimal {row['minimal']}")
    return rows, skipped


def solver_note(sol):
    if sol.get("optimal"):
        return "opt"
    gap = sol.get("gap")
    return f"gap {100 * gap:.1f}%" if gap is not None else str(sol.get("status"))


def sec_exact(rows):
    out = []

    def pair(val, best, lb):
        """val / best solution, and val / lower bound when the solver was not optimal."""
        s = f"{val / max(best, 1):.3f}"
        return s if lb == best else s + f" (≤ {val / max(lb, 1):.3f})"

    for r in rows:
        lbnote = "" if r["exact_lb"] == r["exact"] else f", bound {r['exact_lb']}"
        out.append([r["tissue"], f"{r['n']}³", str(r["origin"]), r["configs"],
                    f"{r['exact']} ({solver_note(r['exact_solver'])}{lbnote}, "
                    f"{r['exact_s']:.1f} s)",
                    f"{r['exact_grow']} ({solver_note(r['exact_grow_solver'])}, "
                    f"{r['exact_grow_s']:.1f} s)",
                    r["paper"], r["greedy"], r["minimal"],
                    pair(r["minimal"], r["exact"], r["exact_lb"]),
                    pair(r["greedy"], r["exact_grow"], r["exact_grow_lb"]),
                    pair(r["paper"], r["exact_grow"], r["exact_grow_lb"])])
    keys = ("configs", "exact", "exact_lb", "exact_grow", "exact_grow_lb") + HEURISTICS
    tot = {k: sum(r[k] for r in rows) for k in keys}
    out.append(["**all**", "", "", tot["configs"], tot["exact"], tot["exact_grow"],
                tot["paper"], tot["greedy"], tot["minimal"],
                "**" + pair(tot["minimal"], tot["exact"], tot["exact_lb"]) + "**",
                "**" + pair(tot["greedy"], tot["exact_grow"], tot["exact_grow_lb"]) + "**",
                "**" + pair(tot["paper"], tot["exact_grow"], tot["exact_grow_lb"]) + "**"])
    t = table(["Mask", "Crop", "Origin", "Configs", "exact (two-sided)", "exact grow-only",
               "paper", "greedy", "minimal", "minimal / exact", "greedy / exact grow",
               "paper / exact grow"], out, [":---", ":---", ":---"] + ["---:"] * 9)
    return t, tot


def summary_crops(exact_rows, etot):
    """The Summary bullet on the crops (``sec_exact``'s rows and totals)."""
    nopt = sum(bool(r["exact_solver"].get("optimal")) for r in exact_rows)
    g_inc = etot["minimal"] / max(etot["exact"], 1)
    g_lb = etot["minimal"] / max(etot["exact_lb"], 1)
    gap_s = (f"**{g_inc:.3f}×** the two-sided optimum" if nopt == len(exact_rows) else
             f"**{g_inc:.3f}×** the best two-sided solution HiGHS found and at most "
             f"{g_lb:.3f}× the proven lower bound ({nopt} of {len(exact_rows)} solves "
             f"proven optimal within the time limit)")
    met = ("yes" if g_lb <= 1.05 else ("**no**" if g_inc > 1.05 else
                                       "yes against the solutions, not proven"))
    return (f"- Gap to `exact` on {len(exact_rows)} crops (20³, 32³): `minimal` changes "
            f"{gap_s}; target ≤ 1.05×: {met}. Against the grow-only optimum (every grow-only "
            f"solve proven optimal: "
            f"{yes(all(r['exact_grow_solver'].get('optimal') for r in exact_rows))}): `paper` "
            f"{etot['paper'] / max(etot['exact_grow'], 1):.3f}×, `greedy` "
            f"{etot['greedy'] / max(etot['exact_grow'], 1):.3f}× the optimum; two-sided changes "
            f"need {etot['exact'] / max(etot['exact_grow'], 1):.3f}× the grow-only optimum.")


def sec_crops_head(time_limit, skipped, budget):
    """The text of the crops section above its table."""
    text = (f"Crops of the G2 masks centred on randomly drawn detected configurations (each "
            f"crop is the whole image: only the squares and cubes inside it count, and all "
            f"methods see the same crop). `exact` is the HiGHS "
            f"integer program with a time limit of {time_limit:.0f} s per solve: *opt* = proven "
            f"optimal, otherwise the best solution found, its gap and lower bound; a ratio in "
            f"parentheses is the heuristic against that bound (the true ratio lies between the "
            f"two).")
    if skipped:
        text += f" {skipped} crops were skipped after the exact budget of {budget:.0f} s ran out."
    return text


# ---- topology ------------------------------------------------------------------------------

TOPO = []  # (image, state, LabelTopology) of every row


def topo_row(name, state, t, image=None):
    TOPO.append((image or name, state, t))
    return [name, state, fi(t.voxels), t.b0, t.b1, t.b2, t.euler, yes(t.well_composed),
            fi(t.mesh_components), fi(t.mesh_euler), fi(t.genus), yes(t.closed_manifold)]


def run_topology(imgs, runs, labels, lres, orders, quick, log):
    rows = []
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        if sigma is not None or (quick and k > 0):
            continue
        rows.append(topo_row(f"{name} ({tname})", "input", wc.topology(mask)[True]))
        for method in HEURISTICS:
            rows.append(topo_row("", method, wc.topology(runs[k, method][0]["image"])[True],
                                 image=f"{name} ({tname})"))
        log(f"  topology {name}")
    order = orders[0]
    multi = []
    before = wc.topology(labels)
    after = {m: wc.topology(lres[order, m][0]["image"]) for m in HEURISTICS}
    for lab, tname in TISSUES:
        multi.append(topo_row(f"label {lab} ({tname})", "input", before[lab]))
        for m in HEURISTICS:
            multi.append(topo_row("", f"repair_labels {m}", after[m][lab],
                                  image=f"label {lab} ({tname})"))
    header = ["Image", "State", "voxels", "b0", "b1", "b2", "euler", "well-composed",
              "mesh comps", "mesh χ", "genus", "closed manifold"]
    align = [":---", ":---"] + ["---:"] * 10
    return table(header, rows, align), table(header, multi, align)


# ---- morphology ----------------------------------------------------------------------------

MORPH = []  # dict per (mask, operation)


def run_morphology(imgs, runs, log):
    rows = []
    pad = 4
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        if sigma is not None:
            continue
        c = wc.count_critical(mask)
        rows.append([f"{name} ({tname})", "input", "—", fi(c.c1), fi(c.c2), fi(c.total), ""])
        p = np.pad(mask, pad)
        for op in ("closing", "opening"):
            for size in (2, 3):
                se = np.ones((size,) * 3, bool)
                f = ndimage.binary_closing if op == "closing" else ndimage.binary_opening
                out = f(p, structure=se)[pad:-pad, pad:-pad, pad:-pad]
                c = wc.count_critical(out)
                MORPH.append(dict(image=name, op=op, size=size, changed=wc.pwcd(mask, out),
                                  left=c.total, before=wc.count_critical(mask).total,
                                  paper=runs[k, "paper"][0]["pwcd"]))
                rows.append(["", f"{op} {size}×{size}×{size}", fi(wc.pwcd(mask, out)), fi(c.c1),
                             fi(c.c2), fi(c.total), yes(c.total == 0)])
        for method in HEURISTICS:
            rows.append(["", f"repair {method}", fi(runs[k, method][0]["pwcd"]), 0, 0, 0,
                         yes(True)])
        log(f"  morphology {name}")
    return table(["Image", "Operation", "voxels changed", "#C1 left", "#C2 left", "total left",
                  "well-composed"], rows, [":---", ":---"] + ["---:"] * 5)


# ---- plot ----------------------------------------------------------------------------------

def plot(imgs, configs, runs, exact_rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), dpi=100)
    style = {"paper": ("o", "C0", 70), "greedy": ("s", "C1", 36), "minimal": ("^", "C2", 44),
             "minimal+topo": ("D", "C3", 30)}
    xs = np.array([sum(configs[k]) for k in range(len(imgs))], float)
    ex = np.array([r["configs"] for r in exact_rows], float)
    for ax, per in zip(axes, (False, True)):
        def y(v, x):
            return np.asarray(v, float) / (x if per else 1)

        for method in HEURISTICS:
            ys = [np.mean([x["pwcd"] for x in runs[k, method]]) for k in range(len(imgs))]
            m, c, size = style[method]
            ax.scatter(xs, y(ys, xs), marker=m, s=size, facecolors="none" if method == "paper"
                       else c, edgecolors=c, linewidths=1.5, label=f"{method}, G2/G3 images",
                       zorder=3)
        if exact_rows:
            for key, m, c, lab in (("exact", "x", "k", "exact two-sided, crops"),
                                   ("exact_grow", "+", "0.4", "exact grow-only, crops"),
                                   ("minimal", "v", "C2", "minimal, crops"),
                                   ("paper", "D", "C0", "paper, crops")):
                kw = dict(facecolors="none", edgecolors=c) if m in "vD" else dict(c=c)
                ax.scatter(ex, y([max(r[key], 0.5) for r in exact_rows], ex), marker=m,
                           s=30, label=lab, zorder=4, **kw)
        if per:
            ax.axhline(1.0, ls="--", color="0.6", lw=1, label="one change per configuration")
            ax.axhline(1.5, ls=":", color="0.6", lw=1, label="1.5 (Theorem 5.1)")
            ax.set_ylabel("voxels changed per configuration")
            ax.set_ylim(0, 1.8)
            ax.set_title("(b) changes per configuration")
        else:
            lo = min(xs.min(), ex.min() if len(ex) else xs.min())
            grid = np.array([max(lo, 1) / 2, xs.max() * 2])
            ax.plot(grid, grid, "--", color="0.6", lw=1, label="changed = configurations")
            ax.plot(grid, 1.5 * grid, ":", color="0.6", lw=1, label="1.5 × (Theorem 5.1)")
            ax.set_yscale("log")
            ax.set_ylabel("voxels changed (mean over seeds)")
            ax.set_title("(a) voxels changed")
        ax.set_xscale("log")
        ax.set_xlabel("critical configurations of the input (#C1 + #C2)")
        ax.grid(True, which="both", alpha=0.3)
        if per:  # same markers as (a); label the two reference lines in place
            ax.text(0.99, 1.52, "1.5 (Theorem 5.1)", transform=ax.get_yaxis_transform(),
                    ha="right", va="bottom", fontsize=7, color="0.4")
            ax.text(0.99, 1.02, "one change per configuration", ha="right", va="bottom",
                    transform=ax.get_yaxis_transform(), fontsize=7, color="0.4")
        else:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Changed voxels vs configurations per method (bundled tissue sample)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------------------------

# ---- keeping every label in one piece (issue 14) ------------------------------------------

#: the rows of the keep_topology section: (name, keyword arguments of repair_labels)
KT_METHODS = (
    ("paper", dict(method="paper")),
    ("paper+keep", dict(method="paper", keep_topology=True)),
    ("greedy", dict(method="greedy")),
    ("greedy+keep", dict(method="greedy", keep_topology=True)),
    ("minimal", dict(method="minimal")),
    ("minimal+topo", dict(method="minimal", preserve_topology=True)),
    ("minimal+keep", dict(method="minimal", keep_topology=True)),
)
#: where the time goes, measured by hand (tissue, seeds 0-6, min of 7; 2026-12-16, shared)
KT_TIME = """### Time

Session 4 (2026-12-16, measured by hand, this machine shared with three other sessions at load
3.5-4.9 on 2 cores; details in docs/benchmarks.md, "keep_topology kernel speed"). Where
`paper+keep`'s time goes, thread time per part, medians of 5 interleaved calls (`paper` /
`paper+keep`, ms), before this session's kernel changes: the `run` kernel tissue 8.4 / 27.0,
parcellation(84) 10.9 / 32.8, Voronoi 11.4 / 35.0, parcellation(200) 11.3 / 34.6; fix-up 2.8,
4.5, 8.7, 31.5 (the path bridges); report check 2.2, 7.7, 16.1, 6.5. After them (the same run,
old and new code interleaved in one process, the same output on every data set and seed):
kernel 21.4, 28.0, 29.6, 28.6 ms (keep / paper kernel 3.1-3.2× → 2.5-2.6×), whole call
1.96× → 1.72×, 2.01× → 1.63×, 2.27× → 2.13×, 2.55× → 2.24×. The changes: the 3×3×3 tests
read off the block's 64-bit label sets with one flood per half of a step's test, "creates a
configuration" from the cubes of the change only, removals' strictness from their own step
tests, the 17³ window flooded as bit rows near the flood only. What is left: the kernel's
keep_topology work (about 2.5× `paper`'s kernel) and, on Voronoi, the report check (about 15 ms:
whole-box labelling of four parcels) and on parcellation(200) the fix-up's path bridges (about
30 ms), each as big as the kernel's extra there. Then (kt4, same output on every data set and seeds 0-2):
the report check runs one label per task on the scan's thread pool (Voronoi 15-17 → 10-12 ms
with the second core free), and the fix-up's bridge searches test a refused voxel once instead
of once per neighbouring piece voxel (`bridge_candidates` 6 → 2.6 ms, `fix_splits` 10 → 5-6 ms
on parcellation(200)). The table's `× paper time` is the whole call. On the idle machine (load
0.6-1.0, the lead's two runs after merging everything, 17:14-17:18 UTC): tissue 2.02 / 1.96,
parcellation(84) 1.71 / 1.74, Voronoi 1.99 / 2.08, parcellation(200) 1.98 / 2.00 (before kt4:
2.13, 1.80, 2.20, 2.33). `paper` runs its scans on two threads, most of keep_topology's extra
work on one, so the ratio is worse on an idle machine than on a loaded one. The ≤ 2× target is
met on one data set with margin and at the limit on the other three: not met. Session 5 (kt5,
same output on every data set, seeds 0-6; docs/benchmarks.md, "Session 5 (kt5)"): numba takes
and drops a reference on every array argument of a non-inlined call, and `_repair_topo` (once
per pop, 19 arrays), `_change_eval` and `_removal_targets` (per candidate) were such calls; they
are inlined now and `_repair_topo`'s work space is no longer views made per pop: kernel thread
time tissue 21.2 → 19.2 ms, parcellation(84) 27.4 → 25.0, Voronoi 28.9 → 27.3,
parcellation(200) 32.6 → 26.8 (`paper`'s kernel 8.5-11.6). The whole call after that change
(results.md's section, two runs 19:18-19:22 UTC, the machine shared with two other helpers and
the lead, load 1.8-2.5): tissue 1.94 / 2.18, parcellation(84) 1.55 / 1.45, Voronoi 1.97 / 1.93,
parcellation(200) 1.93 / 1.91. On the idle machine after merging all of session 5 (the lead's three runs, 19:45-19:50 UTC, load 0.8-1.0): tissue 1.86 / 1.87 / 1.91, parcellation(84) 1.55 / 1.45 / 1.66, Voronoi 1.85 / 1.80 / 1.85, parcellation(200) 1.85 / 1.88 / 1.84: the ≤ 2× target holds on every data set in every run, with a margin of 0.09 or more (this table is a fourth run). What is left: the kernel's keep_topology work (≈ 2.3× `paper`'s kernel), the fix-up on
parcellation(200) (≈ 18 ms thread time: the `fix_splits` kernel 5.4, path bridges 6.5,
`bridge_candidates` 2.6) and the report check on Voronoi (8-10 ms), all on one thread; ≤ 1.7×
everywhere is not reached (only parcellation(84)). Session 7 (kt7; docs/benchmarks.md, "Session 7
(kt7)"; the same output and stats as main on every data set for `paper+keep`, seeds 0-3, and
`greedy+keep` / `minimal+keep`, seeds 0-1, and on 120 random label images with all three): the
report check's `label_intact` labels the runs along one axis by union-find
instead of flooding voxel by voxel (about 4× faster: thread time of all its calls, Voronoi
13.9 → 4.2 ms, parcellation(84) 6.0 → 2.3, parcellation(200) 4.5 → 1.9), and the boxes of every
reported label come from one pass over the changed voxels, given up before reading the volume
when the first box is already too big (the tissue's grey and white matter); the fix-up's
volume-sized flags are lazily zeroed pages, the kernel's `demoted` flags one bit per voxel (each
was a memset of the volume, up to 0.9 ms), its floods walk neighbours by offsets, a piece is not
flooded twice when nothing moved, the path bridges find the piece's input component by one flood
instead of scipy labelling, and the undo copy of the volume is made on the second core while the
first pieces are looked at (fix-up on parcellation(200) 18.0 → 13.0 ms thread time). The caller's
thread time of the whole call (same process, main interleaved, load 2.2): tissue 30.4 → 29.6 ms,
parcellation(84) 53.5 → 51.3, Voronoi 67.2 → 61.8, parcellation(200) 71.6 → 65.7 (`paper` 16-36,
unchanged). The `run` kernel's keep_topology work is not changed (18-25 ms, ≈ 2.3× `paper`'s
kernel): it is now most of what is left everywhere, with the fix-up on parcellation(200). On
the idle machine after merging all of session 7 (the lead's five runs, 01:29–01:58 UTC, load
0.7–1.1; the last two with the methods' order rotated, which removed a bias against the call
right after `paper`, docs/benchmarks.md "Session 7, the lead's idle runs"): paper+keep ÷ paper
1.34–1.83× (tissue 1.70–1.78, parcellation(84) 1.34–1.45, Voronoi 1.61–1.83, parcellation(200)
1.69–1.74; session 6's two idle runs: 1.52–2.08). After session 8 (keep_topology's code
unchanged; the lead's two idle runs, 04:29–04:31 UTC): 1.50–1.77× (tissue 1.62 / 1.71,
parcellation(84) 1.50 / 1.53, Voronoi 1.66 / 1.70, parcellation(200) 1.77 / 1.77); the table above
is the first of them.
"""

#: the fix-up's path bridges: what they cost, measured by hand (2026-12-16, shared machine)
KT_PATHS = """### Path bridges (the cut by the most important label)

Session 4 (2026-12-16, measured by hand with `paper+keep` with and without
`repair._path_bridge`, interleaved with `paper`, 7 seeds, medians; this machine shared with three
other sessions, load 3.9-4.5 on 2 cores). At every site where `load_parcellation(200)` was left
split (1024 twice, 1058, 1077) each cube critical for the label there holds only the label and
the left white matter (rank 0): the kernel may only take one of the label's voxels, and each
such step cuts it; no voxel next to the cut touches both pieces except white matter. The path
bridges are tried 5 times per repair there (3 join a piece; the other two find 1024 already
joined) and cost 14.1 ms of a 225 ms repair (`paper` 93 ms; the ratios moved by ±0.5 between
runs at this load, so only the path time is a measurement); on the tissue,
`load_parcellation(84)` and the Voronoi parcels they are never called (no piece is left after
the one-voxel bridges). Over seeds 0-7 no label of `load_parcellation(200)` is split (before:
1024, 1058 and 1077 on every seed, and 1067 on seed 4, whose piece lay 4 voxels from the unsafe
step: the fix-up now looks 4 voxels around it, not 2). At most 64 pieces per repair are tried
(a noisy 96³ six-label image left over 1500, joined 1-3, for a third of its repair time).
"""

#: the tunnel (b1) guards tried, measured by hand (seed 0, 2026-12-16, this machine, shared)
KT_TUNNELS = """### Tunnels (b1)

keep_topology protects components and cavities, not tunnels: a step whose neighbours are
connected only through the 7³ / 17³ window is taken (it only opens or closes a tunnel), and the
key prefers steps that are simple points (tunnels kept) only after "creates no new
configuration". On `data.load_parcellation(84)` that lets the CSF (label 24) gain +1019 tunnels,
almost all through demotions (growth of CSF into a more important label). Two cheap guards were
measured (seed 0, `paper+keep`, with the fix-up pass) and rejected:

| Guard | parcellation(84): split (+comp), voxels × paper, largest b1 increase | tissue: largest b1 increase | Voronoi: split (+comp) |
|:---|:---|:---|:---|
| none (this release) | 0 (+0), 0.85, +1019 (label 24) | +34 (label 3) | 0 (+0) |
| demotions only at strict simple points | 3 (+3), 0.95, +9 (label 1008) | +180 (label 3) | 1 (+1) |
| "strict" before "no new configuration" in the key | 0 (+0), **1.06**, +25 (label 24) | +199 (label 3) | 1 (+1) |

The first brings labels apart again (the demotions are what keeps thin strands whole); the
second changes more voxels than `paper`. Neither is on by default: tunnels stay unprotected,
and `wc.topology` before/after (`topology=True`) shows their change per label.
"""

KT_BEGIN = "<!-- keep_topology: begin (benchmarks/results.py --only keep-topology) -->"
KT_END = "<!-- keep_topology: end -->"


def voronoi_parcellation(labels, n_gm=64, n_wm=16, seed=0):
    """A harsher atlas-like image than data.load_parcellation: the GM *and* the WM of the
    sample cut into Voronoi cells of random seeds (GM 100.., WM 200..), CSF 1, background 0:
    82 labels, many thin parcel strands between more important ones."""
    from scipy.spatial import cKDTree

    out = np.zeros(labels.shape, np.uint16)
    out[labels == 1] = 1
    rng = np.random.default_rng(seed)
    for tissue, n, base in ((2, n_gm, 100), (3, n_wm, 200)):
        pts = np.argwhere(labels == tissue)
        seeds = pts[rng.choice(len(pts), n, replace=False)]
        out[tuple(pts.T)] = base + cKDTree(seeds).query(pts)[1]
    return out


def kt_datasets(labels, quick):
    sets = [("tissue (4 labels)", labels, [1, 2, 3, 0])]
    parc, _, _ = data.load_parcellation(84)
    sets.append(("`data.load_parcellation(84)` (85 labels)", parc, None))
    vor = voronoi_parcellation(labels)
    sets.append(("Voronoi GM+WM parcels (82 labels)", vor, None))
    # a Destrieux-sized atlas (the napari preview's finding, issue 14): built the same way
    parc200, _, _ = data.load_parcellation(200)
    sets.append(("`data.load_parcellation(200)` (201 labels)", parc200, None))
    if quick:  # crops: a smoke run of the code, not the numbers
        sets = [(n + ", crop", np.ascontiguousarray(a[60:124, 70:134, 50:114]), o)
                for n, a, o in sets]
    return sets


def _b012(volume, values):
    t = wc.topology(volume, mesh=False)
    return {v: ((t[v].b0, t[v].b1, t[v].b2) if v in t else (0, 0, 0)) for v in values}


def run_keep_topology(labels, quick, log):
    """Per data set and method: voxels and time over seeds (interleaved, medians), and for
    seed 0 the per-label b0/b1/b2 before and after, split labels, components and cavities
    added, and whether every split label is in stats.topology_breaks."""
    nrep = 1 if quick else 5
    out = []
    for name, a, order in kt_datasets(labels, quick):
        values = [v for v in np.unique(a).tolist() if v != 0]
        before = _b012(a, values)
        times = {m: [] for m, _ in KT_METHODS}
        changed = {m: [] for m, _ in KT_METHODS}
        first = {}
        for rep in range(nrep):  # interleaved: every method once per repetition, the order
            for m, kw in _rotated(KT_METHODS, rep):  # rotated (see run_binary)
                t = time.perf_counter()
                r = wc.repair_labels(a, order=order, seed=rep, **kw)
                times[m].append(time.perf_counter() - t)
                changed[m].append(r.stats.changed)
                if rep == 0:
                    if not wc.is_well_composed(r.image):
                        raise AssertionError(f"{name} {m}: not well-composed")
                    first[m] = r
        rows = {}
        for m, _ in KT_METHODS:
            r = first[m]
            after = _b012(r.image, values)
            split = [v for v in values if after[v][0] > before[v][0]]
            cav = [v for v in values if after[v][2] > before[v][2]]
            breaks = r.stats.topology_breaks
            rows[m] = dict(
                seconds=float(np.median(times[m])), changed=float(np.mean(changed[m])),
                # the median over repetitions of the time ratio to "paper" in the same one
                ratio=float(np.median(np.array(times[m]) / np.array(times["paper"]))),
                reconnected=r.stats.reconnected, dissolved=r.stats.dissolved,
                split=split, added=sum(after[v][0] - before[v][0] for v in split),
                cav=cav, cav_added=sum(after[v][2] - before[v][2] for v in cav),
                after=after, unsafe=r.stats.unsafe, demotions=r.stats.demotions,
                breaks={k: len(v) for k, v in breaks.items()},
                unchecked=list(getattr(r.stats, "topology_unchecked", ())),
                first_break={k: v[0] for k, v in breaks.items()},
                reported=all(v in breaks for v in split + cav) if "keep" in m else None)
            log(f"  {name} {m}: {rows[m]['changed']:.0f} changed, {len(split)} labels split "
                f"(+{rows[m]['added']}), {len(cav)} with new cavities, "
                f"{rows[m]['seconds']:.2f} s")
        out.append(dict(name=name, values=values, before=before, rows=rows, nrep=nrep,
                        n_labels=len(values)))
    return out


def sec_keep_topology(kt):
    doc = []
    w = doc.append
    w("## Keeping every label in one piece (`keep_topology=True`, issue 14)\n")
    w("`repair_labels(..., keep_topology=True)`: at each configuration the paper's phase "
      "prefers, among the changes §6 allows (and growth into a more important label or a "
      "removal to a less important one, each voxel at most once, never rank 0 shrinking or the "
      "last label growing), one whose every voxel step splits no label, adds no component and "
      "opens no cavity (a local test, widened to a 7³ then 17³ window when the 26-neighbourhood "
      "is not enough; bit-parallel), then §5's rule; where none exists it makes the paper's "
      "choice (an *unsafe step*). After the run a fix-up pass looks at each unsafe step: a "
      "piece of the label cut off there (at most 4096 voxels, connected to the rest in the "
      "input) is joined back by one voxel, or by one voxel followed by a keep_topology run "
      "from the configurations it creates (kept only if that run is safe and joins it), or "
      "else, if at most 128 voxels, dissolved into its neighbours, every move staying "
      "well-composed, or else joined by a shortest path (at most 12 voxels, within 12 of the "
      "cut) through voxels of other labels that may change, followed by such a run (*fixed*: "
      "joined / dissolved pieces). `stats.topology_breaks` then lists the labels of the unsafe steps "
      "left, except those a check of the label finds intact (in a box grown around its "
      "changed voxels until no face holds it, up to 2²¹ voxels); *reported* = labels in it / labels actually split or with a new cavity. "
      "b0/b1/b2 are `wc.topology` (26-connected labels, 6-connected complements) of every "
      "non-zero label; *split* = labels whose b0 grew, *+comp* the components added, *cav* "
      "labels whose b2 grew. Voxels: mean over seeds; s: median; × paper time: median over the "
      "interleaved repetitions (seeds 0, 1, …; the methods' order rotated from one to the "
      "next) of the ratio to `paper` in the same repetition.\n")
    summary = []
    for d in kt:
        rows = d["rows"]
        p = rows["paper"]
        w(f"### {d['name']}\n")
        body = []
        for m, _ in KT_METHODS:
            r = rows[m]
            keep = "keep" in m
            rep = "" if r["reported"] is None else yes(r["reported"])
            broken = len(set(r["split"] + r["cav"]))
            body.append([m, fi(r["changed"]), f"{r['changed'] / p['changed']:.3f}",
                         f"{r['seconds']:.2f}", f"{r['ratio']:.2f}",
                         f"{len(r['split'])} of {d['n_labels']}", fi(r["added"]),
                         str(len(r["cav"])), fi(r["unsafe"]) if keep else "",
                         f"{r['reconnected']} / {r['dissolved']}" if keep else "",
                         (f"{len(r['breaks'])} / {broken}"
                          + (f" ({len(r['unchecked'])} unchecked)" if r["unchecked"] else ""))
                         if keep else "", rep])
        w(table(["Method", "Voxels", "× paper", "s", "× paper time", "Labels split", "+comp",
                 "cav", "unsafe steps", "fixed", "reported", "all splits reported"], body,
                [":---"] + ["---:"] * 11) + "\n")
        # per label b0/b1/b2 for the labels whose b0 or b2 changed under any method
        moved = [v for v in d["values"] if any(
            rows[m]["after"][v][0] != d["before"][v][0] or rows[m]["after"][v][2] !=
            d["before"][v][2] for m, _ in KT_METHODS)]
        shown = moved if len(d["values"]) <= 8 else [
            v for v in moved if any(v in rows[m]["split"] for m, _ in KT_METHODS)]
        if shown:
            w("b0/b1/b2 per label, input → each method (seed 0)"
              + ("" if len(d["values"]) <= 8 else
                 "; only the labels some method splits") + ":\n")
            body = []
            for v in shown:
                body.append([str(v), "/".join(map(str, d["before"][v]))]
                            + ["/".join(map(str, rows[m]["after"][v])) for m, _ in KT_METHODS])
            w(table(["Label", "input"] + [m for m, _ in KT_METHODS], body,
                    [":---"] + ["---:"] * (1 + len(KT_METHODS))) + "\n")
        k = rows["paper+keep"]
        db1 = {m: max(((rows[m]["after"][v][1] - d["before"][v][1], v) for v in d["values"]),
                      default=(0, None)) for m in ("paper", "paper+keep")}
        w(f"Tunnels are not protected (only components and cavities are): the largest b1 "
          f"increase of a label is {db1['paper'][0]:+d} (label {db1['paper'][1]}) with `paper`, "
          f"{db1['paper+keep'][0]:+d} (label {db1['paper+keep'][1]}) with `paper+keep`.\n")
        if k["unchecked"]:
            w(f"Listed in `topology_breaks` without a check (too big to check whole, "
              f"`stats.topology_unchecked`: *may* be split): "
              f"{', '.join(map(str, k['unchecked']))}.\n")
        if k["split"] or k["cav"]:
            where = "; ".join(f"{v} at {k['first_break'].get(v, '?')}"
                              for v in sorted(set(k["split"] + k["cav"])))
            w(f"Where `paper+keep` could not keep a label (label at its first reported voxel): "
              f"{where}.\n")
        summary.append((d["name"], p, k, rows["greedy+keep"], rows["minimal+keep"],
                        d["n_labels"]))
    w("### Targets\n")
    body = []
    for name, p, k, g, mk, n in summary:
        body.append([name, f"{len(p['split'])} (+{p['added']})",
                     f"{len(k['split'])} (+{k['added']})",
                     f"{len(g['split'])} (+{g['added']}) / {len(mk['split'])} (+{mk['added']})",
                     yes(k["reported"]), f"{k['changed'] / p['changed']:.3f}",
                     yes(k["changed"] <= p["changed"]), f"{k['ratio']:.2f}",
                     yes(k["ratio"] <= 2)])
    w(table(["Data", "paper: split (+comp)", "paper+keep: split (+comp)",
             "greedy+keep / minimal+keep", "every split reported", "voxels × paper",
             "≤ 1.0×", "time × paper", "≤ 2×"], body, [":---"] + ["---:"] * 8) + "\n")
    w("Where `paper+keep` still reports a label, no change allowed at that configuration "
      "kept it and the fix-up found no well-composed way to join or dissolve the piece cut off "
      "(or the label was too big to check as a whole: then it is also in "
      "`stats.topology_unchecked`, *may* be split; the tissue's grey and white matter, "
      "intact by the b0/b2 counts); the CLI and the widget say `split (not fixed)` with the "
      "voxel, never that it is unavoidable (the fix-up's search is local). "
      "On `load_parcellation(200)` the left white matter, the most important label, which "
      "only grows, cuts labels 1024, 1058 and 1077 (pieces of 971, 1315 and 441 voxels): it "
      "fills the rest of a cube whose two diagonal voxels are the label's only link there, so "
      "every change allowed cuts the label, and no voxel next to the cut can join the pieces "
      "(its neighbours there are white matter). Without the path bridges these three stayed "
      "split (and 1024's b0 did not grow: another of its components merged); the nearest way "
      "round is 3-6 voxels through neighbouring parcels, and a path there followed by a "
      "keep_topology run joins each (`tests/test_keep_topology_paths.py`).\n")
    w(KT_TIME)
    w(KT_PATHS)
    w(KT_TUNNELS)
    return "\n".join(doc)


GO_BEGIN = "<!-- grow-optimum: begin (benchmarks/results.py --only grow-optimum) -->"
GO_END = "<!-- grow-optimum: end -->"


def run_grow_optimum(imgs, quick, log):
    """paper and greedy on every image, interleaved, seeds 0.. (at most 3): runs[k, method] =
    [{"pwcd", "seconds"}] as run_binary gives them."""
    runs = {}
    for k, (name, tname, sigma, mask) in enumerate(imgs):
        for m in ("paper", "greedy"):
            runs[k, m] = []
        for seed in range(min(3, seeds_for(sigma, quick))):
            for m in _rotated(("paper", "greedy"), seed):  # (see run_binary)
                t = time.perf_counter()
                r = wc.repair(mask, seed=seed, method=m)
                dt = time.perf_counter() - t
                assert (r.image >= mask).all() and wc.count_critical(r.image).total == 0
                runs[k, m].append({"pwcd": int(r.stats.changed), "seconds": dt})
        g = np.mean([x["pwcd"] for x in runs[k, "greedy"]])
        log(f"  {name} {tname if sigma is None else sigma}: greedy {g:.1f}, paper "
            f"{np.mean([x['pwcd'] for x in runs[k, 'paper']]):.1f}")
    return runs


def splice_section(path, section, begin, end):
    """Replace the section between ``begin`` and ``end`` of an existing file (or insert it
    before the first "## " heading)."""
    text = open(path).read() if os.path.exists(path) else ""
    block = begin + "\n" + section + "\n" + end
    if begin in text and end in text:
        text = text[:text.index(begin)] + block + text[text.index(end) + len(end):]
    elif "\n## " in text:
        i = text.index("\n## ") + 1
        text = text[:i] + block + "\n\n" + text[i:]
    else:
        text = text + "\n" + block + "\n"
    with open(path, "w") as f:
        f.write(text)


def splice_keep_topology(path, section):
    """Replace the keep_topology section of an existing results.md (or append it)."""
    text = open(path).read() if os.path.exists(path) else ""
    block = KT_BEGIN + "\n" + section + "\n" + KT_END
    if KT_BEGIN in text and KT_END in text:
        a = text.index(KT_BEGIN)
        b = text.index(KT_END) + len(KT_END)
        text = text[:a] + block + text[b:]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    with open(path, "w") as f:
        f.write(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fast smoke run of every section")
    ap.add_argument("--out", help="Markdown output (default docs/results.md; "
                                  "/tmp/wellcomposed-results-quick.md with --quick)")
    ap.add_argument("--img", help="plot output (default docs/img/results-changed-vs-configs.png)")
    ap.add_argument("--time-limit", type=float, default=30.0,
                    help="seconds per exact solve (default 30)")
    ap.add_argument("--exact-budget", type=float, default=300.0,
                    help="stop starting exact solves after this many seconds (default 300)")
    ap.add_argument("--machine-note", default="",
                    help="said after the load average in the keep-topology section's header "
                         "(e.g. 'shared with three other sessions')")
    ap.add_argument("--only", choices=["keep-topology", "grow-optimum", "binary", "crops"],
                    help="run only this section and replace it in the output file")
    args = ap.parse_args(argv)
    out = args.out or ("/tmp/wellcomposed-results-quick.md" if args.quick
                       else os.path.join(ROOT, "docs", "results.md"))
    img = args.img or ("/tmp/results-changed-vs-configs-quick.png" if args.quick
                       else os.path.join(ROOT, "docs", "img", "results-changed-vs-configs.png"))
    command = " ".join(["python", "benchmarks/results.py"] + [shlex.quote(a) for a in
                                                               (argv or sys.argv[1:])])
    t0 = time.perf_counter()
    timing = {}

    def log(msg):
        print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

    # warm the JIT so compilation is not counted in the first timings
    warm = np.zeros((6, 6, 6), np.uint8)
    warm[1, 1, 1] = warm[2, 2, 2] = 1
    for method in HEURISTICS:
        wc.repair(warm, seed=0, **KWARGS[method])
        wc.repair_labels(warm * 2 + (warm[::-1] != 0), seed=0, **KWARGS[method])

    for _, kw in KT_METHODS:
        wc.repair_labels(warm * 2 + (warm[::-1] != 0), seed=0, **kw)

    labels = data.load_tissue()
    if args.only == "grow-optimum":
        log("greedy against the grow-only optimum (issue 14)")
        imgs = images(labels, args.quick)
        runs = run_grow_optimum(imgs, args.quick, log)
        section = (f"Section produced by `NUMBA_CACHE_DIR=.numba_cache .venv/bin/{command}` on "
                   f"{_dt.date.today().isoformat()} ({machine()}; load average "
                   f"{os.getloadavg()[0]:.1f} at the end, times indicative), in {time.perf_counter() - t0:.0f} s. It supersedes "
                   "the `greedy` rows of the tables below where they are older (those predate "
                   "greedy's polish pass when the header's date is before this one).\n\n"
                   "## Greedy against the grow-only optimum (issue 14)\n\n"
                   + sec_grow_optimum(imgs, runs) + "\n")
        if args.quick and not args.out:
            out = "/tmp/wellcomposed-results-quick.md"
        splice_section(out, section, GO_BEGIN, GO_END)
        print(f"wrote the grow-optimum section of {out}")
        return
    if args.only == "binary":
        # the binary repairs only: Targets per image, Tables 3-5, the grow-optimum section
        # and the Summary bullets they give, replaced in the existing file
        log("binary repairs (Tables 3-5, targets, grow-only optimum)")
        imgs = images(labels, args.quick)
        configs = [tuple(wc.count_critical(m)) for *_, m in imgs]
        runs = run_binary(imgs, args.quick, log)
        ttab, _ = targets_table(imgs, runs)
        when = (f"`NUMBA_CACHE_DIR=.numba_cache .venv/bin/{command}` on "
                f"{_dt.date.today().isoformat()} ({machine()}; load average "
                f"{os.getloadavg()[0]:.1f} at the end, times indicative), in {time.perf_counter() - t0:.0f} s")
        if args.quick and not args.out:
            out = "/tmp/wellcomposed-results-quick.md"
        splice_section(out, f"Section produced by {when}, from the binary repairs of Tables "
                       "3-5.\n\n## Greedy against the grow-only optimum (issue 14)\n\n"
                       + sec_grow_optimum(imgs, runs) + "\n", GO_BEGIN, GO_END)
        splice_binary(out, binary_sections(imgs, configs, runs, ttab),
                      summary_binary(imgs, runs, args.quick),
                      f"*Targets per image, Tables 3-5, the grow-only optimum section and the "
                      f"Summary bullets on voxels, issue 6 targets and Hausdorff were re-run "
                      f"by {when}; the rest of this file is from the date in its header.*")
        print(f"wrote the binary sections of {out}")
        return
    if args.only == "crops":
        # the exact solves on crops: their section and Summary bullet, replaced in the file
        log("exact on crops")
        time_limit = min(args.time_limit, 10.0) if args.quick else args.time_limit
        exact_rows, skipped = run_exact(labels, args.quick, time_limit, args.exact_budget, log)
        etab, etot = sec_exact(exact_rows)
        when = (f"`NUMBA_CACHE_DIR=.numba_cache .venv/bin/{command}` on "
                f"{_dt.date.today().isoformat()} ({machine()}; load average "
                f"{os.getloadavg()[0]:.1f} at the end, times indicative), in "
                f"{time.perf_counter() - t0:.0f} s")
        if args.quick and not args.out:
            out = "/tmp/wellcomposed-results-quick.md"
        head = "## Gap to the exact optimum on crops\n"
        text = open(out).read()
        if head in text:  # the section, as splice_binary replaces one
            splice_binary(out, {head: head + "\n" + sec_crops_head(time_limit, skipped,
                                                                   args.exact_budget)
                                + f" Re-run by {when}.\n\n" + etab + "\n"},
                          {} if not exact_rows else {
                              "- Gap to `exact` on ": summary_crops(exact_rows, etot)
                              + f" *(Re-run on {_dt.date.today().isoformat()} by `--only "
                              "crops`, see its section.)*"}, None)
        print(f"wrote the crops section of {out}")
        return
    if args.only == "keep-topology":
        log("keep_topology (issue 14)")
        load0 = os.getloadavg()[0]
        kt = run_keep_topology(labels, args.quick, log)
        section = (f"Section produced by `NUMBA_CACHE_DIR=.numba_cache .venv/bin/{command}` on "
                   f"{_dt.date.today().isoformat()} ({machine()}; "
                   f"load average {load0:.1f} at the start and "
                   f"{os.getloadavg()[0]:.1f} at the end"
                   + (f", {args.machine_note}" if args.machine_note else "")
                   + ": times indicative, the ratios are "
                   f"same-run medians), in {time.perf_counter() - t0:.0f} s.\n\n"
                   + sec_keep_topology(kt))
        if args.quick and not args.out:
            out = "/tmp/wellcomposed-results-quick.md"
        splice_keep_topology(out, section)
        print(f"wrote the keep_topology section of {out}")
        return
    imgs = images(labels, args.quick)
    configs = [tuple(wc.count_critical(m)) for *_, m in imgs]

    t = time.perf_counter()
    log("binary repairs (Tables 3-5)")
    runs = run_binary(imgs, args.quick, log)
    timing["binary repairs, Tables 3-5"] = time.perf_counter() - t

    t = time.perf_counter()
    log("multi-label repairs (Tables 8-11)")
    orders, lres = run_labels(labels, args.quick, log)
    timing["multi-label repairs, Tables 8-11"] = time.perf_counter() - t

    t = time.perf_counter()
    log("exact on crops")
    time_limit = min(args.time_limit, 10.0) if args.quick else args.time_limit
    exact_rows, skipped = run_exact(labels, args.quick, time_limit, args.exact_budget, log)
    timing["exact on crops"] = time.perf_counter() - t

    t = time.perf_counter()
    log("topology")
    topo_bin, topo_multi = run_topology(imgs, runs, labels, lres, orders, args.quick, log)
    timing["topology"] = time.perf_counter() - t

    t = time.perf_counter()
    log("morphology")
    morph = run_morphology(imgs, runs, log)
    timing["morphology"] = time.perf_counter() - t

    t = time.perf_counter()
    log("keep_topology (issue 14)")
    kt = run_keep_topology(labels, args.quick, log)
    timing["keep_topology"] = time.perf_counter() - t

    plot(imgs, configs, runs, exact_rows, img)
    total = time.perf_counter() - t0
    log(f"done in {total:.0f} s")

    # ---------------------------------------------------------------- the document
    ttab, allmet = targets_table(imgs, runs)
    etab, etot = sec_exact(exact_rows)
    g2 = [k for k in range(len(imgs)) if imgs[k][2] is None]
    g3 = [k for k in range(len(imgs)) if imgs[k][2] is not None]

    mean_pwcd, ratio, misses = _summary_helpers(imgs, runs)

    maxhd_clean_m = {m: max(x["hd"] for k in g2 for x in runs[k, m]) for m in HEURISTICS}
    maxhd_clean = max(maxhd_clean_m.values())
    fine_seeds = ", ".join(("clean" if s is None else f"σ={s}") + f": {seeds_for(s, args.quick)}"
                           for s in (None,) + ((0.2, 0.3) if args.quick else SIGMAS))
    relpath = os.path.relpath(img, os.path.dirname(os.path.abspath(out)))
    lorder = orders[0]
    ltot = {(o, m): np.mean([x["changed"] for x in lres[o, m]]) for o in orders
            for m in HEURISTICS}
    lchanged = {m: ltot[lorder, m] for m in HEURISTICS}
    order_s = ",".join(map(str, lorder))

    doc = []
    w = doc.append
    w("# Results that mirror the paper (§7)\n")
    if args.quick:
        w("> **Quick smoke run** (`--quick`): fewer images, seeds and crops. Not the reference "
          "numbers.\n")
    w(f"Produced by `NUMBA_CACHE_DIR=.numba_cache .venv/bin/{command}` on "
      f"{_dt.date.today().isoformat()}; every table and sentence with a number below is "
      f"written by that script.\n")
    w(f"- Machine: {machine()}; shared with other jobs, so times are indicative.")
    w(f"- Versions: {versions()}.")
    w(f"- Run time: {total:.0f} s in all (" +
      ", ".join(f"{k} {v:.0f} s" for k, v in timing.items()) + ").")
    w("- Data: the bundled ICBM152 2009a tissue sample (197×233×189 = 8,675,289 voxels; 0 "
      "background, 1 CSF, 2 GM, 3 WM), not the paper's BrainWeb phantom, so absolute numbers "
      "differ from the paper's; the tables keep the paper's layout. G2 = the three tissue "
      f"masks, G3 = each with `add_noise_g3(mask, σ, seed={NOISE_SEED})`.")
    rel = max(np.std([x["pwcd"] for x in v]) / max(np.mean([x["pwcd"] for x in v]), 1)
              for v in runs.values() if len(v) > 1)
    w(f"- Repair seeds 0, 1, …: {fine_seeds}. Fewer seeds on the noisiest images keep the run "
      "under 15 minutes (column *Seeds*); over seeds the PWCD varies little (relative "
      f"standard deviation at most {100 * rel:.2f}%). Every output was checked "
      "well-composed.")
    w("- Hausdorff distances are computed exactly by a local search around the changed voxels "
      "(`fast_hausdorff` in the script; `wc.hausdorff` runs a full distance transform, 2–3 s "
      f"a call) and were checked equal to `wc.hausdorff` on {len(HAUSDORFF_CHECKS)} cases in "
      "this run.\n")

    w("## Summary\n")
    gm, mm = misses("greedy", 0.93), misses("minimal", 0.80)
    w(f"- Voxels changed relative to `paper`, summed over the images: `greedy` "
      f"**{ratio('greedy', g2):.3f}×** on G2 and {ratio('greedy', g3):.3f}× on G3; `minimal` "
      f"**{ratio('minimal', g2):.3f}×** on G2 and {ratio('minimal', g3):.3f}× on G3; "
      f"`minimal+topo` (`method=\"minimal\", preserve_topology=True`) "
      f"**{ratio('minimal+topo', g2):.3f}×** on G2 ("
      + ", ".join(f"{imgs[k][1]} {mean_pwcd(k, 'minimal+topo') / mean_pwcd(k, 'paper'):.3f}×"
                  for k in g2)
      + f") and {ratio('minimal+topo', g3):.3f}× on G3.")
    topo_of = {(img_, state): t for img_, state, t in TOPO}
    b0s = []
    for k in g2:
        key = f"{imgs[k][0]} ({imgs[k][1]})"
        if (key, "input") in topo_of:
            b0s.append(f"{imgs[k][1]} {topo_of[key, 'input'].b0} → " + " / ".join(
                str(topo_of[key, m].b0) for m in HEURISTICS))
    if b0s:
        w("- Components (b0) of the G2 masks, input → " + " / ".join(f"`{m}`" for m in HEURISTICS)
          + ": " + "; ".join(b0s) + ". `minimal` splits thin tissue (Table 6); "
          "`preserve_topology` only makes simple, local flips in the descent.")
    w(f"- Issue 6 targets per image (≤ 0.93× / ≤ 0.80× the voxels, ≤ 3× the time): `greedy` "
      + ("met on every image" if not gm else
         f"**missed on {len(gm)} of {len(imgs)}**: " + "; ".join(gm))
      + f". `minimal` " + ("met on every image" if not mm else
                          f"**missed on {len(mm)} of {len(imgs)}**: " + "; ".join(mm)) + ".")
    if exact_rows:
        w(summary_crops(exact_rows, etot))
    w("- The exact minimum of the *full* masks (grow-only proven; two-sided proven or bounded) "
      "is in [exact_full.md](exact_full.md) (`benchmarks/exact_full.py`).")
    w(f"- Hausdorff on the clean G2 masks: max {maxhd_clean:.2f} (" +
      ", ".join(f"`{m}` {v:.2f}" for m, v in maxhd_clean_m.items()) +
      f"); target ≤ √3 ≈ 1.73: {yes(maxhd_clean <= SQRT3 + 1e-9)}.")
    w(f"- Multi-label (order {order_s}): voxels changed `paper` {fi(lchanged['paper'])}, "
      f"`greedy` {fi(lchanged['greedy'])} ({lchanged['greedy'] / lchanged['paper']:.3f}×), "
      f"`minimal` {fi(lchanged['minimal'])} "
      f"({lchanged['minimal'] / lchanged['paper']:.3f}×), `minimal+topo` "
      f"{fi(lchanged['minimal+topo'])} ({lchanged['minimal+topo'] / lchanged['paper']:.3f}×).")
    nwc = sum(d["left"] == 0 for d in MORPH)
    w(f"- Morphological closing/opening made {nwc} of {len(MORPH)} mask/element combinations "
      "well-composed (§5.3).\n")

    w("## Table 2 — configurations\n")
    big = max(range(len(imgs)), key=lambda k: sum(configs[k]))
    w("Critical configurations, foreground and grid points of the G2 masks and the G3 noisy "
      "versions. CSF (thin) has the most configurations per foreground voxel, as in the "
      f"paper; the noisiest image has {100 * sum(configs[big]) / imgs[big][3].size:.1f}% of "
      "the grid points in a configuration (paper: up to 15%).\n")
    w(sec_table2(imgs, configs) + "\n")

    bsec = binary_sections(imgs, configs, runs, ttab)
    w(bsec["## Targets per image"])
    w("## Greedy against the grow-only optimum (issue 14)\n")
    w(sec_grow_optimum(imgs, runs) + "\n")
    for head in BINARY_HEADS[1:]:
        w(bsec[head])

    w("## Tables 8–11 — multi-label repair\n")
    nls = len(lres[lorder, "paper"])
    w(f"`repair_labels` on the 4-label sample, {nls} seeds. Per label, PWCD counts the voxels "
      "that enter or leave the label and HD is `wc.hausdorff(input, output, label=l)`. Table 8/10 "
      f"analogue for order {order_s}:\n")
    w(sec_table8(labels, orders, lres) + "\n")
    spread = {m: (min(ltot[o, m] for o in orders), max(ltot[o, m] for o in orders))
              for m in HEURISTICS}
    w("Tables 9/11 analogue: " + ("every permutation of 1,2,3 followed by 0" if len(orders) == 6
                                  else f"{len(orders)} orders") +
      "; mean PWCD and mean (max) HD per label. The total number of changed voxels over the "
      "orders ranges " + "; ".join(f"`{m}` {fi(a)}–{fi(b)}" for m, (a, b) in spread.items()) +
      ".\n")
    w(sec_table9(orders, lres) + "\n")

    w("## Gap to the exact optimum on crops\n")
    w(sec_crops_head(time_limit, skipped, args.exact_budget) + "\n")
    w(etab + "\n")

    w("## Table 6 analogue — topology before and after\n")
    after_rows = [(im, st, t) for im, st, t in TOPO if st != "input"]
    allman = all(t.closed_manifold for _, _, t in after_rows)
    chi_ok = all(t.mesh_euler == 2 * t.euler for _, _, t in after_rows)
    inputs = {im: t for im, st, t in TOPO if st == "input"}
    moved = max(after_rows, key=lambda r: abs(r[2].b1 - inputs[r[0]].b1))
    w("`wc.topology`, seed 0: b0/b1/b2 and Euler characteristic of the union of closed voxel "
      "cubes, and the marching-cubes surface (components, χ, genus, closed 2-manifold). "
      f"After repair the surface is a closed manifold in every row: {yes(allman)}; "
      f"mesh χ = 2·euler in every row: {yes(chi_ok)}. The repair does change the topology of "
      f"the foreground; the largest change of b1 is {moved[0]} with {moved[1]} "
      f"({inputs[moved[0]].b1} → {moved[2].b1} tunnels).\n")
    w(topo_bin + "\n")
    w(f"The same per label after `repair_labels` (order {order_s}, seed 0):\n")
    w(topo_multi + "\n")

    w("## What a user would try instead: closing and opening (§5.3)\n")
    clo = [d for d in MORPH if d["op"] == "closing"]
    ope = [d for d in MORPH if d["op"] == "opening"]

    def pct(ds):
        v = [100 * d["left"] / max(d["before"], 1) for d in ds]
        return f"{min(v):.0f}–{max(v):.0f}%"

    def times(ds):
        v = [d["changed"] / max(d["paper"], 1) for d in ds]
        return f"{min(v):.1f}–{max(v):.1f}×"

    w("`scipy.ndimage.binary_closing` / `binary_opening` with a cubic structuring element "
      "(mask padded by 4 background voxels, so the border does not erode). Closing leaves "
      f"{pct(clo)} of the configurations while changing {times(clo)} the voxels `paper` "
      f"changes; opening leaves {pct(ope)} while changing {times(ope)}. "
      f"{nwc} of {len(MORPH)} results are well-composed: a morphological operator cannot "
      "guarantee a repair (§5.3), and on real data it does not give one.\n")
    w(morph + "\n")

    w(KT_BEGIN + "\n" + sec_keep_topology(kt) + "\n" + KT_END + "\n")

    w("## Changed voxels vs configurations\n")
    w(f"![changed voxels vs configurations]({relpath})\n")
    w(f"(a) mean voxels changed, log-log; (b) the same divided by the configurations of the "
      f"input (legend of (a) for both). Filled markers: the {len(imgs)} G2/G3 images; open "
      "markers and crosses: the crops of the exact comparison. Dashed: one change per "
      "configuration; dotted: Theorem 5.1's 1.5.\n")

    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        f.write("\n".join(doc))
    print(f"wrote {out} and {img}")


if __name__ == "__main__":
    main()
