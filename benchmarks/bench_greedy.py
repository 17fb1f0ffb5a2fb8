"""Time of ``repair(method="greedy")`` against ``method="paper"`` on the binary images of
docs/results.md, for this tree and an earlier git revision.

Run: ``NUMBA_CACHE_DIR=.numba_cache .venv/bin/python benchmarks/bench_greedy.py [--ref REV]
[--rounds N] [--images G2:GM,G3:CSF:0.2,...]``. ``REV`` (default: the merge base with main) is
extracted with ``git archive`` to a temporary directory. Each round runs one worker process per
tree, alternating which goes first; a worker times ``paper`` and ``greedy`` (seed = round,
numba compiled beforehand, its own cache directory) on every image, the two methods
interleaved. The table gives, per image, the medians over the rounds and the ratios greedy /
paper of the same processes, and checks that both trees' greedy changed the same voxels.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TISSUES = {"CSF": 1, "GM": 2, "WM": 3}
DEFAULT_IMAGES = ("G2:CSF,G2:GM,G2:WM,G3:CSF:0.2,G3:GM:0.2,G3:WM:0.2,G3:CSF:0.3,G3:GM:0.3,"
                  "G3:WM:0.3,G3:CSF:0.4,G3:GM:0.4,G3:WM:0.4,G3:CSF:0.5,G3:GM:0.5,G3:WM:0.5")


def worker(src, images, seed):
    """One round in this process: {image: [paper s, greedy s, greedy voxels changed]}."""
    sys.path.insert(0, src)
    import wellcomposed as wc
    from wellcomposed import data

    assert os.path.dirname(wc.__file__).startswith(src), wc.__file__
    labels = data.load_tissue()
    # compile (or load from the cache) every kernel of both paths before timing: a crop and a
    # full-size noisy mask (the full-size scans take other kernels than a crop's)
    noisy = data.add_noise_g3(labels == 3, 0.2, seed=1)
    for warm in (labels[60:100, 60:100, 60:100] == 2, noisy):
        for method in ("paper", "greedy"):
            wc.repair(warm, seed=0, method=method)
    out = {}
    for spec in images.split(","):
        parts = spec.split(":")
        mask = labels == TISSUES[parts[1]]
        if parts[0] == "G3":
            mask = data.add_noise_g3(mask, float(parts[2]), seed=0)  # results.py's noise
        res = {}
        for method in (("paper", "greedy") if seed % 2 == 0 else ("greedy", "paper")):
            t0 = time.perf_counter()
            r = wc.repair(mask, seed=seed, method=method)
            res[method] = (time.perf_counter() - t0, int(r.stats.changed))
        out[spec] = [res["paper"][0], res["greedy"][0], res["greedy"][1]]
    print(json.dumps(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", help="git revision to compare (default: merge-base HEAD main)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--images", default=DEFAULT_IMAGES)
    ap.add_argument("--worker", nargs=2, metavar=("SRC", "SEED"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker[0], args.images, int(args.worker[1]))
        return 0
    git = ["git", "-C", ROOT]
    ref = args.ref or subprocess.run(git + ["merge-base", "HEAD", "main"], check=True,
                                     capture_output=True, text=True).stdout.strip()
    tmp = tempfile.mkdtemp(prefix="bench-greedy-")
    archive = os.path.join(tmp, "old.tar")
    subprocess.run(git + ["archive", "-o", archive, ref, "src"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(os.path.join(tmp, "old"), filter="data")
    trees = {"before": os.path.join(tmp, "old", "src"), "now": os.path.join(ROOT, "src")}
    res = {name: [] for name in trees}
    t0 = time.perf_counter()
    for rnd in range(-1, args.rounds):  # round -1: fill each tree's numba cache, not timed
        for name in (("before", "now") if rnd % 2 == 0 else ("now", "before")):
            env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, f"cache-{name}"))
            p = subprocess.run([sys.executable, os.path.abspath(__file__), "--images",
                                args.images, "--worker", trees[name], str(max(rnd, 0))],
                               env=env, check=True, capture_output=True, text=True)
            if rnd >= 0:
                res[name].append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(f"[{time.perf_counter() - t0:6.0f} s] round {rnd} {name} done", flush=True)
    head = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    print(f"\nbefore = {ref[:10]}, now = {head} (+ working tree); {args.rounds} rounds, "
          f"medians; load average {os.getloadavg()[0]:.1f} at the end\n")
    print("| Image | paper (s) | greedy before (s) | greedy now (s) | before × paper | "
          "now × paper | speed-up | same result |")
    print("|:---|---:|---:|---:|---:|---:|---:|:---|")
    ok = True
    for spec in args.images.split(","):
        med = {}
        for name in trees:
            rows = np.array([r[spec] for r in res[name]])
            med[name] = (np.median(rows[:, 0]), np.median(rows[:, 1]),
                         np.median(rows[:, 1] / rows[:, 0]))
        same = all(a[spec][2] == b[spec][2] for a, b in zip(res["before"], res["now"]))
        ok &= same
        paper = np.median([r[spec][0] for name in trees for r in res[name]])
        print(f"| {spec} | {paper:.3f} | {med['before'][1]:.3f} | {med['now'][1]:.3f} | "
              f"{med['before'][2]:.2f} | {med['now'][2]:.2f} | "
              f"{med['before'][1] / med['now'][1]:.2f} | {'yes' if same else 'NO'} |")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
