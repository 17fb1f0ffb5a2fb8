"""Watertight label surfaces of a well-composed image, and surface files.

The surface of a label is scikit-image's marching cubes (Lewiner) of the label's binary mask,
padded with one layer of background, at level 0.5 (the same surface as
:func:`wellcomposed.topology.label_surface`). For a *well-composed* label it is a closed
2-manifold: every edge lies in exactly two triangles and the triangles around every vertex form
one fan, and its Euler characteristic is twice the label's (``V - E + F = 2 * euler``). One
closed surface per boundary component: the outer surface of every 26-connected component and
the surface of every cavity (``b0 + b2`` closed surfaces).

A label with a critical configuration (C1 or C2) has no such surface: its marching-cubes
surface has edges shared by four triangles. :func:`surface` refuses it with
:class:`NotWellComposedError` (repair the image first with :func:`wellcomposed.repair` or
:func:`wellcomposed.repair_labels`).

Geometry
--------
Vertices are in world coordinates: voxel ``(i, j, k)`` has its centre at ``A @ (i, j, k, 1)``
for the 4x4 voxel-to-world ``affine`` ``A`` (NIfTI convention), or at
``(i * s0, j * s1, k * s2)`` for a voxel ``spacing``; default: index coordinates. The surface
passes half-way between the centres of a label voxel and its non-label neighbours, so its
bounding box in index coordinates is the label's voxel bounding box widened by half a voxel on
each side (the voxels as unit cubes around their centres).

Triangles are oriented outward: seen from outside the label, their vertices run
counter-clockwise, i.e. the right-hand normal ``(b - a) x (c - a)`` points away from the label
(into a cavity, for a cavity's surface), for every affine, including those with a negative
determinant (a mirror), where the triangles are flipped.

Files
-----
:func:`write_surface` writes with meshio (the ``mesh`` extra: ``pip install
'wellcomposed[mesh]'``), the format chosen by the extension: ``.stl`` (binary), ``.ply``
(binary), ``.obj``, ``.off``, ``.vtk`` (legacy, binary), ``.vtu`` (VTK XML, binary). Writes are
atomic and an existing file is refused unless ``force=True``.

>>> import numpy as np, wellcomposed as wc
>>> ball = np.zeros((7, 7, 7), np.uint8); ball[2:5, 2:5, 2:5] = 1
>>> s = wc.surface(ball, 1, spacing=(2.0, 1.0, 1.0))
>>> len(s.faces), s.vertices.min(axis=0).tolist(), s.vertices.max(axis=0).tolist()
(104, [3.0, 1.5, 1.5], [9.0, 4.5, 4.5])
"""

from __future__ import annotations

import functools
import os
from typing import Any, NamedTuple

import numpy as np

from ._validation import as_volume

__all__ = [
    "SURFACE_FORMATS",
    "NotWellComposedError",
    "Surface",
    "surface",
    "surfaces",
    "write_surface",
]

#: output extension -> (meshio file format, writer options)
SURFACE_FORMATS = {
    ".stl": ("stl", {"binary": True}),
    ".ply": ("ply", {"binary": True}),
    ".obj": ("obj", {}),
    ".off": ("off", {}),
    ".vtk": ("vtk", {"binary": True}),
    ".vtu": ("vtu", {"binary": True}),
}


class NotWellComposedError(ValueError):
    """A label has critical configurations, so its surface would not be a closed 2-manifold."""


class Surface(NamedTuple):
    """A closed, outward-oriented triangle surface of one label.

    Attributes
    ----------
    vertices : ndarray of float64, shape (N, 3)
        World coordinates (see the module notes).
    faces : ndarray of int64, shape (M, 3)
        Vertex indices of each triangle, counter-clockwise seen from outside.
    label : the label value the surface bounds (``True`` for a bool mask).
    """

    vertices: np.ndarray
    faces: np.ndarray
    label: Any

    @property
    def euler(self):
        """``V - E + F`` (2 per sphere-like closed surface, 0 per torus)."""
        f = self.faces.astype(np.int64)
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        n_edges = _n_distinct(e[:, 0] * max(len(self.vertices), 1) + e[:, 1])
        return _n_distinct(f.reshape(-1)) - n_edges + len(f)


def _n_distinct(x):
    """Number of distinct values (sort-based: numpy 2.4's plain np.unique is slow on ints)."""
    if len(x) == 0:
        return 0
    s = np.sort(x)
    return int(np.count_nonzero(s[1:] != s[:-1])) + 1


# --- geometry -------------------------------------------------------------------------------


def _world_matrix(spacing, affine, ndim):
    """The 4x4 voxel-to-world matrix from ``spacing`` or ``affine`` (one clear error if bad)."""
    if spacing is not None and affine is not None:
        raise TypeError("pass either spacing or affine, not both (the affine holds the spacing).")
    if affine is not None:
        a = np.asarray(affine, dtype=np.float64)
        if a.shape == (3, 4):
            a = np.vstack([a, [0.0, 0.0, 0.0, 1.0]])
        if a.shape != (4, 4):
            raise ValueError(f"affine must be a 4x4 voxel-to-world matrix; received shape "
                             f"{a.shape}.")
        if ndim != 3:
            raise ValueError("an affine needs a 3D volume; for a 2D image pass spacing.")
        if not np.isfinite(a).all():
            raise ValueError("affine contains non-finite values; expected a finite 4x4 matrix.")
        if not np.allclose(a[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"affine's last row must be [0, 0, 0, 1]; received {a[3].tolist()}.")
        if abs(np.linalg.det(a[:3, :3])) < 1e-12:
            raise ValueError("affine is singular (its 3x3 part has determinant 0); expected an "
                             "invertible voxel-to-world matrix.")
        return a
    a = np.eye(4)
    if spacing is not None:
        sp = np.asarray(spacing, dtype=np.float64).reshape(-1)
        if len(sp) != ndim:
            raise ValueError(f"spacing must have one value per axis ({ndim}); received "
                             f"{sp.tolist()}.")
        if not (np.isfinite(sp).all() and (sp > 0).all()):
            raise ValueError(f"spacing must be positive and finite; received {sp.tolist()}.")
        sp = np.concatenate([[1.0], sp]) if ndim == 2 else sp
        a[[0, 1, 2], [0, 1, 2]] = sp
    return a


# --- extraction -----------------------------------------------------------------------------


def _label_box(vol, value):
    """Bounding-box slices of ``vol == value`` (None if absent)."""
    m = vol == value
    if not m.any():
        return None
    box = []
    for ax in range(3):
        other = tuple(a for a in range(3) if a != ax)
        nz = np.flatnonzero(m.any(axis=other))
        box.append(slice(int(nz[0]), int(nz[-1]) + 1))
    return tuple(box)


def _boxes(vol, values):
    """{value: bounding-box slices} for the ``values`` present in ``vol`` (one pass if integral)."""
    integral = all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
                   for v in values)
    if (vol.dtype.kind in "iu" and integral and len(values) and min(values) > 0
            and max(values) < (1 << 24)):
        from scipy import ndimage

        lo = int(vol.min()) if vol.dtype.kind == "i" else 0
        if lo >= 0:
            objs = ndimage.find_objects(vol, max_label=int(max(values)))
            return {v: objs[int(v) - 1] for v in values if objs[int(v) - 1] is not None}
    out = {}
    for v in values:
        box = _label_box(vol, v)
        if box is not None:
            out[v] = box
    return out


def _padded_mask(vol, value, box):
    """The label's mask on its bounding box, padded with one layer of background, and the
    index of the padded crop's origin."""
    crop = vol[box] == value
    return np.pad(crop, 1), np.array([s.start - 1 for s in box], np.float64)


def _critical_error(label, p, offset):
    from .detection import count_critical, find_critical

    counts = count_critical(p)
    if counts.total == 0:
        return None
    sites = find_critical(p)
    first = sites.c1[0] if len(sites.c1) else sites.c2[0]
    where = tuple(round(float(x), 1) for x in first + offset)
    return (f"label {label!r} is not well-composed: {counts.total} critical configurations "
            f"(C1 {counts.c1}, C2 {counts.c2}), the first at voxel index {where}; its surface "
            f"would not be a closed 2-manifold. Repair the image first (wellcomposed.repair or "
            f"repair_labels; on the command line `wellcomposed mesh --repair`).")


@functools.lru_cache(maxsize=1)
def _skimage_winds_inward():
    """Whether scikit-image's marching cubes winds the triangles of a solid inward.

    Its triangle tables orient every cell the same way with respect to the gradient, so the
    answer for one voxel holds for every surface; asked once per process (a 3x3x3 probe)
    rather than assumed, and checked on every test surface by winding numbers.
    """
    from .topology import _surface_padded

    probe = np.zeros((3, 3, 3), bool)
    probe[1, 1, 1] = True
    verts, faces = _surface_padded(probe)
    v = verts.astype(np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b - a, c - a))) < 0


def _mesh_kernel(p, offset, world):
    """Marching cubes of the padded mask ``p``; vertices through ``world``, outward triangles."""
    from .topology import _surface_padded

    verts, faces = _surface_padded(p)
    # outward in index coordinates, then mirrored once more by an affine with det < 0
    flip = _skimage_winds_inward() != (np.linalg.det(world[:3, :3]) < 0)
    faces = np.ascontiguousarray(faces[:, ::-1] if flip else faces, dtype=np.int64)
    m = world[:3, :3]
    t = world[:3, 3] + m @ offset
    verts = verts.astype(np.float64)
    if not np.array_equal(m, np.eye(3)):
        verts = verts @ m.T
    verts += t
    return verts, faces


def _prepare(volume):
    vol, ndim, _ = as_volume(np.asarray(volume), name="volume")
    return vol, ndim


def _present(vol):
    if vol.dtype == np.bool_:
        return [True] if vol.any() else []
    return [v.item() for v in np.unique(vol) if v != 0]


def _match(vol, label, present):
    """``label`` as a value of ``vol`` (one clear error if it is not there)."""
    if vol.dtype == np.bool_:
        if label not in (None, True, 1):
            raise ValueError(f"a bool mask has only the label True; received label {label!r}.")
        value = True
    else:
        value = label
    if value not in present:
        shown = ", ".join(map(repr, present[:20])) + (" ..." if len(present) > 20 else "")
        raise ValueError(f"label {label!r} is not in the volume; labels present (non-zero): "
                         f"{shown or 'none (the volume is empty)'}.")
    return value


def surface(volume, label=None, *, spacing=None, affine=None):
    """The closed, outward-oriented triangle surface of one label of a well-composed image.

    Parameters
    ----------
    volume : array_like, 2D or 3D
        A bool mask or an integer label image (a 2D image is the one-slice volume
        ``(1, n1, n2)``). Never modified.
    label : value, optional
        The label whose surface is wanted; default: the foreground of a bool mask, or the only
        non-zero label of a label image.
    spacing : sequence of float, keyword-only
        Voxel size along each array axis; vertices at ``index * spacing``.
    affine : (4, 4) array_like, keyword-only
        Voxel-to-world matrix (e.g. a NIfTI affine); vertices at ``affine @ (i, j, k, 1)``.
        At most one of ``spacing`` and ``affine``; neither: index coordinates.

    Returns
    -------
    Surface
        ``vertices`` (N, 3) float64 world coordinates, ``faces`` (M, 3) int64 triangles
        oriented outward, ``label``. A closed 2-manifold per boundary component, with
        ``V - E + F = 2 * wc.topology(volume)[label].euler``.

    Raises
    ------
    NotWellComposedError
        If the label has critical configurations (the message says how many and where).
    ValueError
        If the label is absent or the geometry is invalid.

    See Also
    --------
    surfaces : every label at once. write_surface : write STL, PLY, OBJ, OFF, VTK, VTU.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> ring = np.zeros((5, 7, 7), bool); ring[1:4, 1:6, 1:6] = True; ring[:, 3, 3] = False
    >>> s = wc.surface(ring)
    >>> s.euler, wc.topology(ring)[True].euler  # a torus: V - E + F = 2 * 0
    (0, 0)
    >>> wc.surface(np.eye(3, dtype=bool))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    wellcomposed.mesh.NotWellComposedError: label True is not well-composed: 2 critical ...
    """
    vol, ndim = _prepare(volume)
    world = _world_matrix(spacing, affine, ndim)
    if label is None and vol.dtype != np.bool_:
        present = _present(vol)
        if len(present) != 1:
            raise ValueError(f"the volume has {len(present)} non-zero labels "
                             f"({', '.join(map(repr, present[:20]))}); pick one with label=..., "
                             f"or use surfaces() for all of them.")
        label = present[0]
    if vol.dtype == np.bool_ or label == 0:
        value = _match(vol, label, _present(vol))
    else:
        value = label
    box = _boxes(vol, [value]).get(value)
    if box is None:
        _match(vol, label, _present(vol))  # raises: the label is absent
    return _surface_of(vol, value, box, world)


def _surface_of(vol, value, box, world):
    p, offset = _padded_mask(vol, value, box)
    message = _critical_error(value, p, offset)
    if message is not None:
        raise NotWellComposedError(message)
    verts, faces = _mesh_kernel(p, offset, world)
    return Surface(verts, faces, value)


def surfaces(volume, labels=None, *, spacing=None, affine=None):
    """The surface of every label (or of ``labels``) of a well-composed image.

    Parameters
    ----------
    volume : array_like, 2D or 3D
        A bool mask or an integer label image. Never modified.
    labels : sequence of values, optional
        The labels wanted; default: every non-zero label present.
    spacing, affine : keyword-only
        As in :func:`surface`.

    Returns
    -------
    dict ``{label: Surface}`` in the order asked (default: increasing label value).

    Raises
    ------
    NotWellComposedError
        If any of the labels has critical configurations; the message names the first and how many
        more. Nothing is meshed then.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> two = np.zeros((6, 6, 10), np.uint8); two[1:5, 1:5, 1:4] = 1; two[1:5, 1:5, 6:9] = 2
    >>> {k: len(s.faces) for k, s in wc.surfaces(two, affine=np.diag([1, 1, -1, 1])).items()}
    {1: 156, 2: 156}
    """
    vol, ndim = _prepare(volume)
    world = _world_matrix(spacing, affine, ndim)
    present = _present(vol)
    if labels is None:
        values = present
    else:
        if isinstance(labels, (str, bytes)) or not hasattr(labels, "__iter__"):
            raise TypeError(f"labels must be a sequence of label values; received "
                            f"{labels!r}. For one label use surface(volume, label).")
        values = [_match(vol, v, present) for v in labels]
    boxes = _boxes(vol, values)
    problems = []
    for v in values:  # check every label before meshing any (crops rebuilt below: less memory)
        message = _critical_error(v, *_padded_mask(vol, v, boxes[v]))
        if message is not None:
            problems.append(message)
    if problems:
        head = problems[0]
        if len(problems) > 1:
            head += f" ({len(problems) - 1} more label(s) are not well-composed either.)"
        raise NotWellComposedError(head)
    out = {}
    for v in values:
        verts, faces = _mesh_kernel(*_padded_mask(vol, v, boxes[v]), world)
        out[v] = Surface(verts, faces, v)
    return out


# --- writing ----------------------------------------------------------------------------------


def _format_of(path):
    name = os.fspath(path).lower()
    for ext, fmt in SURFACE_FORMATS.items():
        if name.endswith(ext):
            return ext, fmt
    raise ValueError(f"unknown surface file extension for {os.fspath(path)!r}; use one of "
                     f"{', '.join(SURFACE_FORMATS)} (the format is chosen by the extension).")


def _stage_surface(path, surf, *, force=False):
    """Write ``surf`` to a temporary file next to ``path``; return an io.Staged to commit."""
    import tempfile

    from .io import Staged, VolumeError, _remove

    path = os.fspath(path)
    ext, (fmt, options) = _format_of(path)
    if os.path.lexists(path) and not force:
        raise VolumeError(f"{path!r} exists; pass --force (force=True) to overwrite it.")
    if os.path.isdir(path):
        raise VolumeError(f"{path!r} is a directory; expected a surface file name.")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise VolumeError(f"the output directory {directory!r} does not exist; create it first.")
    verts = np.asarray(surf.vertices, dtype=np.float64)
    faces = np.asarray(surf.faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"expected vertices (N, 3) and faces (M, 3); received shapes "
                         f"{verts.shape} and {faces.shape}.")
    if len(faces) == 0:
        raise ValueError(f"the surface has no triangles; nothing to write to {path!r}.")
    try:
        import meshio
    except ImportError:
        raise VolumeError("writing surface files needs meshio; install it with "
                          "`pip install 'wellcomposed[mesh]'`.") from None
    base = os.path.basename(path)
    fd, tmp = tempfile.mkstemp(prefix="." + base[: len(base) - len(ext)] + ".tmp-", suffix=ext,
                               dir=directory)
    os.close(fd)
    try:
        index = np.int32 if len(verts) < (1 << 31) else np.int64  # PLY has no int64
        mesh = meshio.Mesh(verts, [("triangle", faces.astype(index))])
        meshio.write(tmp, mesh, file_format=fmt, **options)
    except BaseException as exc:
        _remove(tmp)
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VolumeError(f"cannot write {path!r} as {fmt}: {reason}.") from None
    return Staged(tmp, path, fmt, force)


def write_surface(path, surf, *, force=False):
    """Write a surface to ``path``, the format chosen by its extension (via meshio).

    Parameters
    ----------
    path : str or os.PathLike
        ``.stl`` (binary), ``.ply`` (binary), ``.obj``, ``.off``, ``.vtk`` (legacy, binary) or
        ``.vtu`` (VTK XML, binary); see :data:`SURFACE_FORMATS`.
    surf : Surface, or a ``(vertices, faces)`` pair
    force : bool, keyword-only
        Overwrite an existing file (default: refuse it).

    The file is written to a temporary file next to ``path`` and then renamed over it, so an
    interrupted write never leaves a partial file.

    Examples
    --------
    >>> import numpy as np, os, tempfile, wellcomposed as wc
    >>> cube = np.zeros((4, 4, 4), bool); cube[1:3, 1:3, 1:3] = True
    >>> path = os.path.join(tempfile.mkdtemp(), "cube.stl")
    >>> wc.write_surface(path, wc.surface(cube))
    >>> os.path.getsize(path) == 84 + 50 * len(wc.surface(cube).faces)  # binary STL
    True
    """
    if not isinstance(surf, Surface):
        verts, faces = surf
        surf = Surface(np.asarray(verts), np.asarray(faces), None)
    _stage_surface(path, surf, force=force).commit()
