"""How the call before a repair changes its time: page faults and wall time of ``repair`` on a
bundled tissue mask when the methods alternate in a fixed order, the previous result held (as
benchmarks/results.py holds it) or dropped.

Run: ``NUMBA_CACHE_DIR=.numba_cache .venv/bin/python benchmarks/call_order.py [--mask WM]
[--reps 8]``. Prints one row per (order, held or dropped, position): the method, the median
number of minor page faults of the call (``getrusage``) and its median wall time. Found in
session 7: with the result held, the call right after ``paper`` pays the faults of a fresh
volume-sized buffer and ``paper`` none, whichever method follows it; benchmarks/results.py
therefore rotates the order from one repetition to the next.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

import wellcomposed as wc
from wellcomposed import data

TISSUES = {"CSF": 1, "GM": 2, "WM": 3}
ORDERS = (("paper", "greedy"), ("greedy", "paper"), ("paper", "paper"),
          ("paper", "greedy", "minimal", "minimal"))


def _faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def measure(mask, order, hold, reps):
    """Per position of ``order``: (median faults, median seconds) over ``reps`` rounds."""
    res = None
    rows = [[] for _ in order]
    for r in range(reps):
        for i, m in enumerate(order):
            if not hold:
                res = None
            f0, t0 = _faults(), time.perf_counter()
            res = wc.repair(mask, seed=r, method=m)
            rows[i].append((_faults() - f0, time.perf_counter() - t0))
    del res
    return [(int(np.median([x[0] for x in v])), float(np.median([x[1] for x in v])))
            for v in rows]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mask", choices=sorted(TISSUES), default="WM")
    ap.add_argument("--reps", type=int, default=8)
    args = ap.parse_args(argv)
    mask = data.load_tissue() == TISSUES[args.mask]
    for m in ("paper", "greedy", "minimal"):  # compiled before anything is timed
        wc.repair(mask, seed=0, method=m)
    print(f"| order | previous result | position | method | page faults | ms |")
    print("|:---|:---|---:|:---|---:|---:|")
    for order in ORDERS:
        for hold in (True, False):
            for i, (f, s) in enumerate(measure(mask, order, hold, args.reps)):
                print(f"| {', '.join(order)} | {'held' if hold else 'dropped'} | {i} | "
                      f"{order[i]} | {f} | {s * 1e3:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
