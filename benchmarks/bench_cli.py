"""Command-line benchmark: peak memory and time of ``wellcomposed`` on atlas-like files.

Builds realistic inputs from the bundled ICBM152 tissue sample (cropped to the brain's bounding
box, 1 mm, with its affine):

* ``atlas.nii.gz`` -- ``wellcomposed.data.load_parcellation(--labels)`` (default 110 labels:
  the cortex cut into Voronoi parcels, white matter, CSF; FreeSurfer-style values), whose parcel
  boundaries follow the real, jagged tissue boundaries like those of DK / Destrieux atlases;
* ``prob4d.nii.gz`` -- a 4D probabilistic atlas with ``--volumes`` volumes (default 100): volume
  i is the blurred indicator of region i, as uint8 percent (0..100), like the issue's 113-volume
  atlas; about 0.6 GB in memory, 4 MB on disk;
* ``t1.nii.gz`` -- an int16 intensity image (tissue means + smooth bias + noise).

Then runs each command in a fresh process (``python -m wellcomposed ...``) and records its wall
time and peak RSS (``ru_maxrss`` of the child, from ``os.wait4``): ``repair --volume N
--threshold 25`` on the 4D file against the same repair of a 3D file holding just that volume,
and against loading the whole 4D file; ``info`` on the 4D file; ``check`` / ``repair`` on the
atlas. Repetitions are interleaved, medians reported.

``--formats``: instead, ``repair --volume 5 --threshold 25`` of the same 4D atlas stored as
NRRD (gzip and raw) and TIFF (uncompressed and zlib), with ``--compare-src`` the same commands
with an older package (which read NRRD and TIFF whole).

Run: ``.venv/bin/python benchmarks/bench_cli.py [--dir DIR] [--repeat 3] [--formats]``.
"""

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np


def _crop(labels, affine, margin=2):
    idx = np.argwhere(labels > 0)
    lo = np.maximum(idx.min(0) - margin, 0)
    hi = np.minimum(idx.max(0) + margin + 1, labels.shape)
    crop = labels[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    shift = np.eye(4)
    shift[:3, 3] = lo
    return np.ascontiguousarray(crop), affine @ shift


def make_atlas(n_labels=110, seed=0):
    """(atlas uint16, affine): ``wellcomposed.data.load_parcellation`` (cortex cut into Voronoi
    parcels, FreeSurfer-style values), cropped to the brain."""
    from wellcomposed import data

    atlas, affine, _ = data.load_parcellation(n_labels, seed=seed)
    return _crop(atlas, affine)


def make_prob4d(atlas, n_volumes=100, sigma=2.0):
    """(x, y, z, n_volumes) uint8 percent maps: blurred indicator of regions 1..n_volumes."""
    from scipy.ndimage import find_objects, gaussian_filter

    out = np.zeros(atlas.shape + (n_volumes,), np.uint8)
    values = [v for v in np.unique(atlas) if v != 0]
    dense = np.searchsorted(values, atlas) + 1
    dense[atlas == 0] = 0
    boxes = find_objects(dense)
    pad = int(4 * sigma) + 1
    for i in range(n_volumes):
        box = boxes[i % len(boxes)]
        if box is None:
            continue
        sl = tuple(slice(max(b.start - pad, 0), min(b.stop + pad, n))
                   for b, n in zip(box, atlas.shape))
        ind = (dense[sl] == (i % len(boxes)) + 1).astype(np.float32)
        out[sl + (i,)] = np.round(100 * np.clip(gaussian_filter(ind, sigma), 0, 1))
    return out


def make_t1(seed=0):
    """An int16 'T1': tissue means, a smooth bias field, Gaussian noise; 0 outside the head."""
    from scipy.ndimage import gaussian_filter

    from wellcomposed import data

    rng = np.random.default_rng(seed)
    tissue, affine, _ = data.load_tissue_with_geometry()
    tissue, _ = _crop(np.asarray(tissue), affine)
    means = np.array([0, 300, 600, 900], float)
    img = means[tissue]
    img = gaussian_filter(img, 1.0)
    zz = np.linspace(-1, 1, img.shape[2])
    img *= 1 + 0.1 * zz[None, None, :]
    img += rng.normal(0, 25, img.shape)
    img[tissue == 0] = 0
    return np.clip(np.round(img), 0, 32767).astype(np.int16)


def build(directory, n_labels=110, n_volumes=100):
    import nibabel as nib

    paths = {k: os.path.join(directory, f) for k, f in (
        ("atlas", "atlas.nii.gz"), ("prob4d", "prob4d.nii.gz"), ("vol", "vol5.nii.gz"),
        ("t1", "t1.nii.gz"))}
    if all(os.path.exists(p) for p in paths.values()):
        return paths
    atlas, affine = make_atlas(n_labels)
    nib.save(nib.Nifti1Image(atlas, affine), paths["atlas"])
    prob = make_prob4d(atlas, n_volumes)
    img = nib.Nifti1Image(prob, affine)
    img.header.set_xyzt_units("mm", "unknown")
    nib.save(img, paths["prob4d"])
    nib.save(nib.Nifti1Image(np.ascontiguousarray(prob[..., 5]), affine), paths["vol"])
    del prob
    nib.save(nib.Nifti1Image(make_t1(), affine), paths["t1"])
    return paths


def build_formats(directory, paths):
    """The 4D atlas as NRRD (gzip, raw; volumes along the last axis, kinds ``list``) and TIFF
    (volumes along axis 0: uncompressed, zlib)."""
    import nibabel as nib
    import nrrd
    import tifffile

    out = {k: os.path.join(directory, f) for k, f in (
        ("nrrd gzip", "prob4d.nrrd"), ("nrrd raw", "prob4d_raw.nrrd"),
        ("tiff", "prob4d.tif"), ("tiff zlib", "prob4d_zlib.tif"))}
    if all(os.path.exists(p) for p in out.values()):
        return out
    prob = np.asarray(nib.load(paths["prob4d"]).dataobj)
    kinds = ["domain", "domain", "domain", "list"]
    nrrd.write(out["nrrd gzip"], prob, {"encoding": "gzip", "kinds": kinds})
    nrrd.write(out["nrrd raw"], prob, {"encoding": "raw", "kinds": kinds})
    moved = np.ascontiguousarray(np.moveaxis(prob, 3, 0))
    del prob
    tifffile.imwrite(out["tiff"], moved)
    tifffile.imwrite(out["tiff zlib"], moved, compression="zlib")
    return out


_LOAD_ALL = ("import sys, numpy as np, nibabel as nib; "
             "d = np.asarray(nib.load(sys.argv[1]).dataobj); print(d.shape)")


def run(argv, cold=False, pythonpath=None):
    """(seconds, peak RSS MiB, exit status) of one fresh process.

    ``cold``: with an empty numba cache (a fresh NUMBA_CACHE_DIR): the first run after install.
    """
    env = dict(os.environ)
    tmp = None
    if cold:
        tmp = tempfile.mkdtemp(prefix="wc-cold-numba-")
        env["NUMBA_CACHE_DIR"] = tmp
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - t0
    proc.stderr.close()
    if tmp is not None:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return seconds, usage.ru_maxrss / 1024, os.waitstatus_to_exitcode(status)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dir", default=None, help="where the inputs are built (kept)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--labels", type=int, default=110)
    p.add_argument("--volumes", type=int, default=100)
    p.add_argument("--compare-src", metavar="DIR",
                   help="also run --volume and info with the package found in DIR (e.g. the "
                   "src/ of an older commit: git archive REV src | tar -x -C /tmp/old)")
    p.add_argument("--formats", action="store_true",
                   help="only --volume on the 4D file as NRRD (gzip, raw) and TIFF (plain, zlib)")
    args = p.parse_args()
    directory = args.dir or os.path.join(tempfile.gettempdir(), "wellcomposed-bench-cli")
    os.makedirs(directory, exist_ok=True)
    t0 = time.perf_counter()
    paths = build(directory, args.labels, args.volumes)
    print(f"inputs in {directory} ({time.perf_counter() - t0:.1f} s to build or find)")
    out = os.path.join(directory, "out")
    os.makedirs(out, exist_ok=True)
    wc = [sys.executable, "-m", "wellcomposed"]
    cases = [
        ("python: import only (baseline)", [sys.executable, "-c", "import wellcomposed"]),
        ("nibabel: load the whole 4D file", [sys.executable, "-c", _LOAD_ALL, paths["prob4d"]]),
        ("repair 4D --volume 5 --threshold 25",
         wc + ["repair", paths["prob4d"], os.path.join(out, "v5.nii.gz"), "--volume", "5",
               "--threshold", "25", "--seed", "0", "--force", "-q"]),
        ("repair 3D (volume 5 alone) --threshold 25",
         wc + ["repair", paths["vol"], os.path.join(out, "v5b.nii.gz"), "--threshold", "25",
               "--seed", "0", "--force", "-q"]),
        ("info 4D (per-volume facts)", wc + ["info", paths["prob4d"], "-q"]),
        ("check atlas", wc + ["check", paths["atlas"], "-q"]),
        ("repair atlas", wc + ["repair", paths["atlas"], os.path.join(out, "atlas.nii.gz"),
                               "--seed", "0", "--force", "-q"]),
        ("repair atlas, cold numba cache (first run)",
         wc + ["repair", paths["atlas"], os.path.join(out, "atlas.nii.gz"), "--seed", "0",
               "--force", "-q"], True),
    ]
    if args.formats:
        fmts = build_formats(directory, paths)
        cases = [cases[0], cases[2]]
        for what, path in fmts.items():
            ext = ".nrrd" if path.endswith(".nrrd") else ".tif"
            cases.append((f"repair 4D {what} --volume 5",
                          wc + ["repair", path, os.path.join(out, "v5" + ext), "--volume", "5",
                                "--threshold", "25", "--seed", "0", "--force", "-q"]))
            if args.compare_src:
                cases.append((f"  same, {os.path.basename(args.compare_src.rstrip('/'))}: "
                              f"{what}", cases[-1][1], False, args.compare_src))
        if args.compare_src:
            run(wc + ["check", paths["vol"], "--threshold", "25", "-q"],
                pythonpath=args.compare_src)
    elif args.compare_src:
        old = args.compare_src
        cases += [
            (f"  same, {os.path.basename(old.rstrip('/'))}: repair 4D --volume 5",
             cases[2][1], False, old),
            (f"  same, {os.path.basename(old.rstrip('/'))}: info 4D", cases[4][1], False, old),
        ]
        run(wc + ["check", paths["vol"], "--threshold", "25", "-q"], pythonpath=old)
    run(wc + ["check", paths["vol"], "--threshold", "25", "-q"])  # warm numba's cache
    results = {case[0]: [] for case in cases}
    for _ in range(args.repeat):  # interleaved repetitions
        for name, argv, *extra in cases:
            cold = bool(extra[0]) if extra else False
            path = extra[1] if len(extra) > 1 else None
            results[name].append(run(argv, cold=cold, pythonpath=path))
    print(f"\nwellcomposed CLI, {platform.node()} ({os.cpu_count()} CPUs, shared), "
          f"{time.strftime('%Y-%m-%d')}, median of {args.repeat}")
    print(f"{'case':45s} {'seconds':>8s} {'peak RSS MiB':>13s} {'exit':>5s}")
    for name, rows in results.items():
        sec = statistics.median(r[0] for r in rows)
        rss = statistics.median(r[1] for r in rows)
        codes = sorted({r[2] for r in rows})
        print(f"{name:45s} {sec:8.2f} {rss:13.0f} {','.join(map(str, codes)):>5s}")


if __name__ == "__main__":
    main()
