"""Time of ``repair(method="greedy")`` against ``method="paper"`` on the binary images of
docs/results.md, with the polish kernel of this tree and of an earlier git revision.

Run: ``NUMBA_CACHE_DIR=.numba_cache .venv/bin/python benchmarks/bench_greedy.py [--ref REV]
[--reps N] [--images G2:GM,G3:CSF:0.2,...]``. Per image, ``paper``, ``greedy`` (this tree) and
``greedy`` with ``_descent_nb.polish`` taken from ``REV`` (default: the merge base with main)
run interleaved, ``N`` rounds (seed = round), and the table gives the medians and the ratios
of the same run. Only ``polish`` is swapped: the rest of greedy is this tree's. The script
checks that both greedy versions change the same voxels (same results) and prints a Markdown
table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import wellcomposed as wc
from wellcomposed import _descent_nb, data

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TISSUES = {"CSF": 1, "GM": 2, "WM": 3}
DEFAULT_IMAGES = ("G2:CSF,G2:GM,G2:WM,G3:CSF:0.2,G3:GM:0.2,G3:WM:0.2,G3:CSF:0.3,G3:GM:0.3,"
                  "G3:WM:0.3,G3:CSF:0.4,G3:GM:0.4,G3:WM:0.4,G3:CSF:0.5,G3:GM:0.5,G3:WM:0.5")


def old_polish(rev):
    """``_descent_nb.polish`` of git revision ``rev`` (its module loaded from ``git show``)."""
    src = subprocess.run(["git", "show", f"{rev}:src/wellcomposed/_descent_nb.py"], cwd=ROOT,
                         check=True, capture_output=True, text=True).stdout
    src = src.replace("from ._tables import", "from wellcomposed._tables import")
    src = src.replace("cache=True", "cache=False")
    path = os.path.join(tempfile.mkdtemp(), "_old_descent_nb.py")
    with open(path, "w") as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location("_old_descent_nb", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.polish


def image(labels, spec):
    parts = spec.split(":")
    mask = labels == TISSUES[parts[1]]
    if parts[0] == "G2":
        return mask
    return data.add_noise_g3(mask, float(parts[2]), seed=0)  # benchmarks/results.py's noise


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", help="git revision of the old polish (default: merge-base HEAD main)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--images", default=DEFAULT_IMAGES)
    args = ap.parse_args(argv)
    ref = args.ref or subprocess.run(["git", "merge-base", "HEAD", "main"], cwd=ROOT, check=True,
                                     capture_output=True, text=True).stdout.strip()
    new = _descent_nb.polish
    old = old_polish(ref)
    labels = data.load_tissue()
    warm = labels[60:100, 60:100, 60:100] == 2
    for f in (new, old):  # compile both before any timing
        _descent_nb.polish = f
        wc.repair(warm, seed=0, method="greedy")
    wc.repair(warm, seed=0, method="paper")
    rows = []
    for spec in args.images.split(","):
        mask = image(labels, spec)
        t = {"paper": [], "new": [], "old": []}
        changed = {"new": set(), "old": set()}
        for seed in range(args.reps):
            order = ("paper", "new", "old") if seed % 2 == 0 else ("old", "new", "paper")
            for name in order:
                kw = {"method": "paper" if name == "paper" else "greedy"}
                _descent_nb.polish = old if name == "old" else new
                t0 = time.perf_counter()
                r = wc.repair(mask, seed=seed, **kw)
                t[name].append(time.perf_counter() - t0)
                if name != "paper":
                    changed[name].add((seed, int(r.stats.changed)))
        _descent_nb.polish = new
        med = {k: float(np.median(v)) for k, v in t.items()}
        same = changed["new"] == changed["old"]
        rows.append((spec, med, same))
        print(f"{spec}: paper {med['paper']:.3f} s, greedy {med['new']:.3f} s "
              f"({med['new'] / med['paper']:.2f}x), old greedy {med['old']:.3f} s "
              f"({med['old'] / med['paper']:.2f}x), same results: {same}", flush=True)
    print(f"\nold = polish of {ref[:10]}; {args.reps} interleaved rounds, medians; load average "
          f"{os.getloadavg()[0]:.1f} at the end\n")
    print("| Image | paper (s) | greedy before (s) | greedy now (s) | before × paper | "
          "now × paper | speed-up | same result |")
    print("|:---|---:|---:|---:|---:|---:|---:|:---|")
    for spec, med, same in rows:
        print(f"| {spec} | {med['paper']:.3f} | {med['old']:.3f} | {med['new']:.3f} | "
              f"{med['old'] / med['paper']:.2f} | {med['new'] / med['paper']:.2f} | "
              f"{med['old'] / med['new']:.2f} | {'yes' if same else 'NO'} |")
    return 0 if all(s for *_, s in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
