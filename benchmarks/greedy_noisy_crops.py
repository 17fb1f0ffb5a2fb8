"""How far binary "greedy" is from the grow-only optimum on crops of the NOISY images (issue 14).

docs/results.md can prove greedy within 3% of the grow-only optimum only where the full image's
optimum is known (the clean masks and sigma = 0.2); on sigma >= 0.3 the solver's lower bound is
too weak to decide. This script gives evidence instead: crops of the noisy images small enough
for ``method="exact"`` (grow-only) to be proven optimal, with greedy's and paper's voxels.

Run: ``NUMBA_CACHE_DIR=.numba_cache .venv/bin/python benchmarks/greedy_noisy_crops.py
[--size 16] [--per-image 2] [--seeds 3] [--time-limit 30] [--pad 0]``. Prints a Markdown
table, one row per crop, and the median and range of greedy / optimum per noise level. The
crops are cut at centres drawn with ``numpy.random.default_rng(5)`` at least 40 voxels inside
the volume, from ``data.add_noise_g3(mask, sigma, seed=0)`` (results.py's NOISE_SEED); all
methods see the same crop, and (as everywhere in the library) only the squares and cubes inside
the grid count.

``--pad P`` puts each crop inside P layers of background first (the image is then the crop
plus its frame). With ``--pad 0`` (results.md's crops) about a third of a 16³ crop's voxels lie
on the grid's border, where greedy's exact windows cannot change a voxel (a window voxel's
3x3x3 block must lie in the grid); the full noisy images have only about 3% of their voxels
there. ``--pad 2`` leaves no crop voxel on the border, so it measures greedy where its windows
reach, as in the inside of the full images.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wellcomposed as wc
from wellcomposed import data

TISSUES = (("CSF", 1), ("GM", 2), ("WM", 3))
SIGMAS = (0.3, 0.4, 0.5)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=16, help="crop edge (voxels)")
    ap.add_argument("--per-image", type=int, default=2, help="crops per noisy image")
    ap.add_argument("--seeds", type=int, default=3, help="seeds of greedy and paper (mean)")
    ap.add_argument("--time-limit", type=float, default=30.0, help="seconds per exact solve")
    ap.add_argument("--pad", type=int, default=0,
                    help="layers of background around each crop (0: the crop alone)")
    args = ap.parse_args(argv)
    labels = data.load_tissue()
    rng = np.random.default_rng(5)
    n = args.size
    ratios = {s: [] for s in SIGMAS}
    print("| tissue | σ | crop origin | configurations | paper | greedy | grow-only optimum "
          "| greedy / opt |")
    print("|:---|---:|:---|---:|---:|---:|---:|---:|")
    for tname, t in TISSUES:
        for sigma in SIGMAS:
            mask = data.add_noise_g3(labels == t, sigma, seed=0)
            for _ in range(args.per_image):
                c = [int(rng.integers(40, d - 40)) for d in mask.shape]
                crop = np.pad(mask[c[0]:c[0] + n, c[1]:c[1] + n, c[2]:c[2] + n], args.pad)
                g = np.mean([np.count_nonzero(wc.repair(crop, seed=s, method="greedy").changed)
                             for s in range(args.seeds)])
                p = np.mean([np.count_nonzero(wc.repair(crop, seed=s, method="paper").changed)
                             for s in range(args.seeds)])
                t0 = time.perf_counter()
                r = wc.repair(crop, method="exact", direction="grow", time_limit=args.time_limit)
                proven = bool(r.stats.solver.get("optimal"))
                e = int(np.count_nonzero(r.changed))
                opt = f"{e}" if proven else f"≤ {e} (not proven)"
                if proven:
                    ratios[sigma].append(g / e)
                print(f"| {tname} | {sigma} | {tuple(c)} | {wc.count_critical(crop).total} | "
                      f"{p:.1f} | {g:.1f} | {opt} ({time.perf_counter() - t0:.0f} s) | "
                      f"{g / e:.3f} |", flush=True)
    print()
    for sigma, rs in ratios.items():
        if rs:
            print(f"σ = {sigma}: greedy / optimum median {np.median(rs):.3f}, "
                  f"{min(rs):.3f}–{max(rs):.3f} over {len(rs)} proven crops")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
