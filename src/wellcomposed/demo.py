"""Headless demo on the bundled real sample: ``python -m wellcomposed.demo [OUTDIR]``.

Writes the bundled ICBM152 tissue segmentation (CSF, grey matter, white matter) to NIfTI and runs
the command line on it, as a pipeline would: ``wellcomposed check``, then ``wellcomposed repair``
of the label image (multi-label, §6) and of its white-matter mask (binary, §5), with the
changed-voxel masks and JSON reports. Prints critical configurations before/after, voxels changed
and time, and draws one axial slice with the changed voxels in yellow. Everything lands in
``demo-output/``.
"""

import argparse
import json
import os
import sys

import numpy as np

from wellcomposed import cli, data

NAMES = {0: "background", 1: "CSF", 2: "grey matter", 3: "white matter"}


def _run_cli(argv):
    print("$ wellcomposed " + " ".join(argv))
    status = cli.main(argv)
    if status not in (0, 1):
        raise SystemExit(f"wellcomposed {argv[0]} failed with exit status {status}")
    return status


def _figure(path, labels, repaired, changed_mask, changed_counts):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    # the axial slice (last axis) where the repair changed the most voxels
    z = int(np.argmax(changed_mask.sum(axis=(0, 1))))
    tissue = ListedColormap(["black", "#3b6fb6", "#9a9a9a", "#f2f2f2"])
    before = labels[:, :, z].T[::-1]
    after = repaired[:, :, z].T[::-1]
    changed = changed_mask[:, :, z].T[::-1]
    fig, axes = plt.subplots(1, 3, figsize=(13, 5.2), constrained_layout=True)
    ys, xs = np.nonzero(changed)
    cy, cx = (int(np.median(ys)), int(np.median(xs))) if len(ys) else after.shape
    half = 22
    for ax, img, title in ((axes[0], before, "input"), (axes[1], after, "repaired")):
        ax.imshow(img, cmap=tissue, vmin=0, vmax=3, interpolation="nearest")
        ax.set_title(f"{title} (axial slice {z})")
        ax.axis("off")
    axes[1].contour(changed, levels=[0.5], colors="yellow", linewidths=0.6)
    overlay = np.zeros(changed.shape + (4,))
    overlay[changed] = (1.0, 0.9, 0.0, 1.0)
    axes[2].imshow(after, cmap=tissue, vmin=0, vmax=3, interpolation="nearest")
    axes[2].imshow(overlay, interpolation="nearest")
    axes[2].set_xlim(cx - half, cx + half)
    axes[2].set_ylim(cy + half, cy - half)
    axes[2].set_title("close-up: changed voxels in yellow")
    axes[2].axis("off")
    text = ", ".join(f"{NAMES[k]} {v:+d}" for k, v in changed_counts.items() if v)
    fig.suptitle(f"wellcomposed: {int(changed_mask.sum())} voxels changed ({text})")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("outdir", nargs="?", default="demo-output")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    out = args.outdir
    os.makedirs(out, exist_ok=True)
    import nibabel as nib

    labels, affine, _ = data.load_tissue_with_geometry()
    print(f"bundled sample: ICBM152 2009a tissue labels, shape {labels.shape} "
          f"({labels.size / 1e6:.1f} Mvoxel)\n")
    paths = {name: os.path.join(out, name) for name in (
        "tissue.nii.gz", "tissue_repaired.nii.gz", "tissue_changed.nii.gz", "tissue_report.json",
        "wm.nii.gz", "wm_repaired.nii.gz", "wm_changed.nii.gz", "wm_report.json")}
    nib.save(nib.Nifti1Image(labels, affine), paths["tissue.nii.gz"])
    nib.save(nib.Nifti1Image((labels == 3).astype(np.uint8), affine), paths["wm.nii.gz"])

    cli._warm_up()  # load the compiled kernels once, so the times below are the repair itself
    _run_cli(["check", paths["tissue.nii.gz"]])
    print()
    _run_cli(["repair", paths["tissue.nii.gz"], paths["tissue_repaired.nii.gz"], "--order",
              "1,2,3,0", "--seed", str(args.seed), "--changed", paths["tissue_changed.nii.gz"],
              "--report", paths["tissue_report.json"], "--force", "--verbose"])
    _run_cli(["repair", paths["wm.nii.gz"], paths["wm_repaired.nii.gz"], "--seed", str(args.seed),
              "--changed", paths["wm_changed.nii.gz"], "--report", paths["wm_report.json"],
              "--force"])
    print()
    _run_cli(["check", paths["tissue_repaired.nii.gz"], paths["wm_repaired.nii.gz"]])

    (entry,) = json.load(open(paths["tissue_report.json"]))["files"]
    crit = entry["critical"]
    print(f"\nmulti-label repair, order CSF > GM > WM > background: "
          f"{crit['input']['total']} -> {crit['output']['total']} critical configurations\n"
          f"  per label (a configuration can be critical for several labels):")
    for lab in ("1", "2", "3", "0"):
        b, a = entry["input_counts"][lab], entry["output_counts"][lab]
        ch = entry["changed_per_label"].get(lab, {"gained": 0, "lost": 0})
        print(f"  {NAMES[int(lab)]:<12} C1 {b['c1']:>6} -> {a['c1']}   C2 {b['c2']:>6} -> "
              f"{a['c2']}   voxels +{ch['gained']} -{ch['lost']}")
    print(f"  {entry['changed']} voxels changed in {entry['repair_seconds'] * 1e3:.0f} ms "
          f"(seed {entry['seed']})")
    (wm,) = json.load(open(paths["wm_report.json"]))["files"]
    print(f"binary repair of the white-matter mask: {wm['critical']['input']['total']} "
          f"critical configurations, "
          f"{wm['changed']} voxels added in {wm['repair_seconds'] * 1e3:.0f} ms")

    repaired = np.asarray(nib.load(paths["tissue_repaired.nii.gz"]).dataobj)
    changed = np.asarray(nib.load(paths["tissue_changed.nii.gz"]).dataobj).astype(bool)
    deltas = {int(k): v["gained"] - v["lost"] for k, v in entry["changed_per_label"].items()}
    png = os.path.join(out, "tissue_repair.png")
    _figure(png, labels, repaired, changed, deltas)
    print(f"\nwrote {', '.join(sorted(os.listdir(out)))} into {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
