"""Benchmark of wc.surface: meshing time and triangle count (issue 13).

Cases: every label of the bundled tissue sample after ``repair_labels`` (seed 0), with its
affine, the 84-label parcellation of the sample (``data.load_parcellation``, all labels at once),
and two 256^3 masks (the two-ball phantom, clean and with G3 noise sigma 0.2, repaired
with ``repair``, seed 0). Per case, timed interleaved (the cases take turns, ``--repeat``
rounds, medians):

* ``check``: the well-composed check of the label's padded bounding box (``count_critical``);
* ``mc``: scikit-image's marching cubes alone on the same padded mask (the floor);
* ``surface``: the whole ``wc.surface`` call (box, check, marching cubes, orientation, affine);
* ``stl`` / ``ply``: ``wc.write_surface`` to a binary STL / PLY in a temporary directory.

``surface / mc`` is the overhead ratio of the library over bare marching cubes, measured in the
same run. Run: ``.venv/bin/python benchmarks/bench_mesh.py [--repeat N]``.
"""

import argparse
import os
import platform
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

import wellcomposed as wc  # noqa: E402
from wellcomposed import data  # noqa: E402
from wellcomposed.mesh import _boxes, _padded_mask  # noqa: E402


def cases():
    labels, affine, _ = data.load_tissue_with_geometry()
    fixed = wc.repair_labels(labels, seed=0).image
    out = []
    for value, name in ((1, "CSF"), (2, "GM"), (3, "WM")):
        out.append((f"tissue {name} (label {value})", fixed, value, affine))
    for sigma in (0.0, 0.2):
        m = data.noisy_phantom((256, 256, 256), sigma=sigma, seed=0)
        m = wc.repair(m, seed=0).image
        out.append((f"256³ phantom σ={sigma:g}", m, True, None))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import meshio
    import numba
    import skimage
    from skimage.measure import marching_cubes

    print(f"# bench_mesh {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}, numba {numba.__version__}, scikit-image "
          f"{skimage.__version__}, meshio {meshio.__version__}; medians of {args.repeat} "
          f"interleaved rounds")
    all_cases = cases()
    # warm the kernels (numba cache, first marching-cubes call)
    warm = np.zeros((6, 6, 6), bool)
    warm[2:4, 2:4, 2:4] = True
    wc.surface(warm)
    tmp = tempfile.mkdtemp()
    prepared = []
    for name, vol, value, affine in all_cases:
        v = vol if vol.dtype != np.bool_ else vol
        box = _boxes(v, [value])[value]
        p, _ = _padded_mask(v, value, box)
        prepared.append((name, vol, value, affine, p))
    times = {c[0]: {k: [] for k in ("check", "mc", "surface", "stl", "ply")} for c in all_cases}
    result = {}
    for _ in range(args.repeat):
        for name, vol, value, affine, p in prepared:
            t = times[name]
            t0 = time.perf_counter()
            wc.count_critical(p)
            t["check"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            marching_cubes(p.astype(np.float32), level=0.5, allow_degenerate=False)
            t["mc"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            s = wc.surface(vol, value, affine=affine)
            t["surface"].append(time.perf_counter() - t0)
            result[name] = s
            for ext in ("stl", "ply"):
                path = os.path.join(tmp, f"s.{ext}")
                t0 = time.perf_counter()
                wc.write_surface(path, s, force=True)
                t[ext].append(time.perf_counter() - t0)
            del s
    print()
    print("| case | voxels | triangles | vertices | check | marching cubes | wc.surface | "
          "surface / mc | write STL | write PLY | STL size |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, vol, value, affine, p in prepared:
        med = {k: float(np.median(v)) for k, v in times[name].items()}
        s = result[name]
        voxels = int(np.count_nonzero(p))
        size = 84 + 50 * len(s.faces)
        print(f"| {name} | {voxels:,} | {len(s.faces):,} | {len(s.vertices):,} | "
              f"{med['check'] * 1e3:.0f} ms | {med['mc'] * 1e3:.0f} ms | "
              f"{med['surface'] * 1e3:.0f} ms | ×{med['surface'] / med['mc']:.2f} | "
              f"{med['stl'] * 1e3:.0f} ms | {med['ply'] * 1e3:.0f} ms | {size / 2**20:.1f} MiB |")
    # all labels of the sample at once
    fixed, affine = all_cases[0][1], all_cases[0][3]
    ts = []
    for _ in range(max(1, args.repeat // 2)):
        t0 = time.perf_counter()
        wc.surfaces(fixed, affine=affine)
        ts.append(time.perf_counter() - t0)
    print(f"\nwc.surfaces(tissue, every label): {np.median(ts) * 1e3:.0f} ms (median of "
          f"{len(ts)})")
    # the 84-label atlas-like parcellation of the sample (data.load_parcellation), repaired
    parc, paff, _ = data.load_parcellation(84)
    parc = wc.repair_labels(parc, seed=0).image
    ts = []
    for _ in range(max(1, args.repeat // 2)):
        t0 = time.perf_counter()
        got = wc.surfaces(parc, affine=paff)
        ts.append(time.perf_counter() - t0)
    n_tri = sum(len(s.faces) for s in got.values())
    print(f"wc.surfaces(parcellation, 84 labels): {np.median(ts) * 1e3:.0f} ms (median of "
          f"{len(ts)}), {n_tri:,} triangles in all")
    for f in os.listdir(tmp):
        os.remove(os.path.join(tmp, f))
    os.rmdir(tmp)


if __name__ == "__main__":
    main()
