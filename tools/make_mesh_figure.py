"""Render docs/img/mesh-repair.png: one label's surface before and after repair (issue 13).

Left: the marching-cubes surface of the unrepaired white-matter mask of the bundled sample, in
the small window holding most critical configurations; the edges shared by four triangles
(non-manifold) in red, a dot on each. Right: ``wc.surface`` of the same window after
``wc.repair`` (binary, seed 0: grow only), a closed 2-manifold.
Run: ``.venv/bin/python tools/make_mesh_figure.py [OUT.png]``.
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection  # noqa: E402

import wellcomposed as wc  # noqa: E402
from wellcomposed import data  # noqa: E402
from wellcomposed.topology import label_surface  # noqa: E402

LABEL, N = 3, 14  # white matter, window size


def bad_edges(faces):
    f = faces.astype(np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    u, counts = np.unique(e, axis=0, return_counts=True)
    return u[counts != 2]


def pick_window(mask):
    """The N^3 window holding most critical configurations of ``mask``."""
    sites = wc.find_critical(mask)
    pts = np.concatenate([sites.c1, sites.c2]).astype(int)
    best, best_n = None, -1
    for p in pts[:: max(1, len(pts) // 400)]:
        lo = np.clip(p - N // 2, 0, np.array(mask.shape) - N)
        n = int(np.all((pts >= lo) & (pts < lo + N), axis=1).sum())
        if n > best_n:
            best, best_n = lo, n
    return tuple(slice(a, a + N) for a in best)


def draw(ax, verts, faces, title, edges=None):
    tri = verts[faces]
    # simple Lambert shading from the (outward) normals
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    light = np.array([0.4, -0.5, 0.75])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(np.abs(n @ light), 0, 1)
    base = np.array([0.93, 0.86, 0.72])
    colours = base * shade[:, None]
    coll = Poly3DCollection(tri, facecolors=colours, edgecolors=colours, linewidths=0.3,
                            zorder=1)
    ax.add_collection3d(coll)
    if edges is not None and len(edges):
        seg = verts[edges]
        ax.add_collection3d(Line3DCollection(seg, colors="red", linewidths=3, zorder=5))
        mid = seg.mean(axis=1)
        ax.scatter(*mid.T, s=10, c="red", depthshade=False, zorder=6)
    lo, hi = verts.min(0), verts.max(0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.view_init(elev=28, azim=-58)
    ax.set_axis_off()
    ax.computed_zorder = False  # draw the marks over the surface
    ax.set_title(title, fontsize=10)


def main(out="docs/img/mesh-repair.png"):
    labels, affine, _ = data.load_tissue_with_geometry()
    mask = labels == LABEL
    fixed = wc.repair(mask, seed=0).image
    box = pick_window(mask)
    before = mask[box]
    after = fixed[box]
    v0, f0 = label_surface(before)
    bad = bad_edges(f0)
    s1 = wc.surface(after)
    c = wc.count_critical(before)
    fig = plt.figure(figsize=(10, 5.4), dpi=110)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    draw(ax, v0, f0, f"unrepaired: {c.c1} C1 + {c.c2} C2 in the window,\n{len(bad)} non-manifold "
         f"edges (red, each in 4 triangles)", bad)
    ax = fig.add_subplot(1, 2, 2, projection="3d")
    added = int(after.sum() - before.sum())
    draw(ax, s1.vertices, s1.faces, f"after wc.repair (grow only, +{added} voxels): "
         f"wc.surface,\na closed 2-manifold, {len(bad_edges(s1.faces))} non-manifold edges")
    where = ", ".join(f"{s.start}:{s.stop}" for s in box)
    fig.suptitle(f"White matter of the bundled ICBM152 sample, voxels [{where}] (the window is "
                 f"closed at its faces)", fontsize=10, y=0.98)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.86, wspace=0.0)
    fig.savefig(out)
    print(out, box, c, len(bad), len(f0), len(s1.faces))


if __name__ == "__main__":
    main(*sys.argv[1:])
