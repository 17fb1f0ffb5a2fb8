"""Find and count critical configurations (paper §4, Definitions 4.2 and 4.3)."""

from typing import NamedTuple

import numpy as np

from . import _detect_nb
from ._labels import to_ranks
from ._validation import as_volume

__all__ = [
    "CriticalCounts",
    "CriticalLabelSites",
    "CriticalSites",
    "LabelCounts",
    "count_critical",
    "count_critical_labels",
    "find_critical",
    "find_critical_labels",
    "is_well_composed",
]

# voxels per kernel call: bounded batches keep numba calls short (responsive callers)
_SLAB_VOXELS = 1 << 23


class CriticalCounts(NamedTuple):
    """Numbers of critical configurations: ``c1`` squares and ``c2`` cubes."""

    c1: int
    c2: int

    @property
    def total(self):
        return self.c1 + self.c2


class CriticalSites(NamedTuple):
    """Where the critical configurations of a binary image are, in voxel index coordinates.

    Attributes
    ----------
    c1 : ndarray of float64, shape (N, 3)
        Midpoint of the grid edge shared by the four voxels of each C1.
    c1_axis : ndarray of int, shape (N,)
        Normal axis of each C1 square (the axis that shared edge is parallel to).
    c2 : ndarray of float64, shape (M, 3)
        Grid vertex shared by the eight voxels of each C2.
    """

    c1: np.ndarray
    c1_axis: np.ndarray
    c2: np.ndarray


def _binary_volume(mask):
    """3D uint8-or-bool C-contiguous view/copy of the nonzero set, and whether it is transposed.

    Counting is invariant under reversing the axes, so a Fortran-ordered input is scanned as its
    (C-ordered) transpose instead of being copied.
    """
    vol, ndim, _ = as_volume(mask)
    transposed = False
    if not vol.flags.c_contiguous and vol.flags.f_contiguous:
        vol = vol.T
        transposed = True
    if vol.dtype == np.bool_ or vol.dtype.itemsize == 1:
        vol = np.ascontiguousarray(vol).view(np.uint8)
    else:
        vol = np.not_equal(vol, 0, order="C").view(np.uint8)
    return vol, ndim, transposed


def _slabs(shape):
    n0, n1, n2 = shape
    step = max(1, _SLAB_VOXELS // max(1, n1 * n2))
    for i0 in range(0, n0, step):
        yield i0, min(n0, i0 + step)


def count_critical(mask):
    """Count the critical configurations of a binary image.

    Parameters
    ----------
    mask : array_like, 2D or 3D
        Binary image; nonzero voxels are foreground. Outside the grid is background.

    Returns
    -------
    CriticalCounts
        Named tuple ``(c1, c2)``.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> wc.count_critical(np.array([[1, 0], [0, 1]]))
    CriticalCounts(c1=1, c2=0)
    >>> cube = np.zeros((2, 2, 2), bool); cube[0, 0, 0] = cube[1, 1, 1] = True
    >>> wc.count_critical(cube)
    CriticalCounts(c1=0, c2=1)
    """
    vol, _, _ = _binary_volume(mask)
    if vol.size == 0:
        return CriticalCounts(0, 0)
    c1 = c2 = 0
    for i0, i1 in _slabs(vol.shape):
        a, b = _detect_nb.count_binary_slab(vol, i0, i1)
        c1 += int(a)
        c2 += int(b)
    return CriticalCounts(c1, c2)


def find_critical(mask):
    """Locate the critical configurations of a binary image.

    Parameters
    ----------
    mask : array_like, 2D or 3D
        Binary image; nonzero voxels are foreground.

    Returns
    -------
    CriticalSites
        ``.c1`` (N, 3) shared-edge midpoints, ``.c1_axis`` (N,) normal axis of each square,
        ``.c2`` (M, 3) shared corners, in index coordinates of the input (for 2D input, 2
        columns). Each array sorted lexicographically by coordinates.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> sites = wc.find_critical(np.array([[0, 1], [1, 0]]))
    >>> sites.c1
    array([[0.5, 0.5]])
    >>> sites.c1_axis
    array([0])
    """
    vol, ndim, transposed = _binary_volume(mask)
    total = count_critical(vol)  # exact sizes; the scan is cheap next to the fill
    origins1 = np.empty(total.c1, np.int64)
    axes = np.empty(total.c1, np.int64)
    origins2 = np.empty(total.c2, np.int64)
    m1 = m2 = 0
    for i0, i1 in _slabs(vol.shape):
        a, b = _detect_nb.find_binary_slab(
            vol, i0, i1, origins1[m1:], axes[m1:], origins2[m2:]
        )
        m1 += a
        m2 += b
    shape = vol.shape
    p1 = np.stack(np.unravel_index(origins1, shape), axis=1).astype(np.float64)
    p2 = np.stack(np.unravel_index(origins2, shape), axis=1).astype(np.float64)
    p1 += 0.5
    p1[np.arange(len(axes)), axes] -= 0.5  # the shared edge runs along the normal axis
    p2 += 0.5
    if transposed:
        p1 = p1[:, ::-1]
        p2 = p2[:, ::-1]
        axes = 2 - axes
    # lexicographic by coordinates, whatever the memory layout scanned
    order1 = np.lexsort(p1.T[::-1])
    order2 = np.lexsort(p2.T[::-1])
    p1, axes, p2 = p1[order1], axes[order1], p2[order2]
    if ndim == 2:
        p1 = p1[:, 1:]
        p2 = p2[:, 1:]
    return CriticalSites(np.ascontiguousarray(p1), axes, np.ascontiguousarray(p2))


class LabelCounts(dict):
    """Critical configurations of a label image: the per-label table and the distinct total.

    A ``dict`` ``{label: CriticalCounts}`` (each label's own binary image, every value present,
    increasing), plus the numbers of *distinct* configurations, the one count used everywhere
    (docs/algorithm.md): squares and cubes critical for at least one label, each counted once.

    Attributes
    ----------
    distinct : CriticalCounts
        ``(c1, c2)`` of the distinct configurations.
    c1, c2, total : int
        Those of ``distinct``.
    """

    def __init__(self, per_label=(), distinct=None):
        super().__init__(per_label)
        self.distinct = CriticalCounts(0, 0) if distinct is None else CriticalCounts(*distinct)

    @property
    def c1(self):
        return self.distinct.c1

    @property
    def c2(self):
        return self.distinct.c2

    @property
    def total(self):
        return self.distinct.total

    def __reduce__(self):
        return (type(self), (dict(self), tuple(self.distinct)))


class CriticalLabelSites(NamedTuple):
    """The distinct critical configurations of a label image, one row each.

    Attributes
    ----------
    points : ndarray of float64, shape (N, ndim)
        Index coordinates: a C1 at the midpoint of the edge its four voxels share, a C2 at the
        grid vertex its eight voxels share. C1 rows first, then C2, each in lexicographic order
        of position.
    kind : ndarray of uint8, shape (N,)
        1 for a C1 square, 2 for a C2 cube.
    axis : ndarray of int8, shape (N,)
        Normal axis of a C1 square in the 3D volume (a 2D image is the one-slice volume
        ``(1, n1, n2)``, so its squares have axis 0); -1 for a C2.
    label_index : ndarray of int32, shape (N, 4)
        Indices into ``values`` of the labels each configuration is critical for, ascending,
        padded with -1 (a square is critical for at most 2 labels, a cube for at most 4).
    values : ndarray, shape (K,)
        The label values present, ascending, in the input dtype.
    """

    points: np.ndarray
    kind: np.ndarray
    axis: np.ndarray
    label_index: np.ndarray
    values: np.ndarray


def _cancelled(progress, done, total):
    if progress is not None and progress(done, total) is False:
        from .repair import RepairCancelled

        raise RepairCancelled("cancelled by the progress callback")


def _scan_labels(labels, *, sites=False, stop=False, progress=None):
    """One pass over a label image for every label: (ranks shape, values, c1, c2, dist, found).

    ``found`` is (origins, kinds, rank lists) when ``sites``; the scan runs in slabs of
    ``_SLAB_VOXELS`` voxels, asking ``progress(done, total)`` between them.
    """
    vol, ndim, _ = as_volume(labels, name="labels")
    slabs = list(_slabs(vol.shape)) if vol.size else []
    total = len(slabs) + 1
    _cancelled(progress, 0, total)
    ranks, values = to_ranks(vol)
    _cancelled(progress, 1, total)
    n = len(values)
    c1 = np.zeros(n + 1, np.int64)
    c2 = np.zeros(n + 1, np.int64)
    dist = np.zeros(2, np.int64)
    found = []
    cap = 4096 if sites else 0
    for s, (i0, i1) in enumerate(slabs):
        while True:
            origin = np.empty(cap, np.int64)
            kind = np.empty(cap, np.int8)
            labs = np.empty((cap, 4), np.int32)
            sc1 = np.zeros(n + 1, np.int64)
            sc2 = np.zeros(n + 1, np.int64)
            sdist = np.zeros(2, np.int64)
            m = _detect_nb.scan_labels_slab(
                ranks, n, i0, i1, sc1, sc2, sdist, stop, origin, kind, labs
            )
            if m <= cap or not sites:
                break
            cap = int(m)  # room for every site of this slab, then scan it again
        c1 += sc1
        c2 += sc2
        dist += sdist
        if sites:
            found.append((origin[:m], kind[:m], labs[:m]))
        if stop and m:
            break
        _cancelled(progress, s + 2, total)
    return vol.shape, ndim, values, c1, c2, dist, found


def count_critical_labels(labels, *, progress=None):
    """Count the critical configurations of a label image: distinct, and per label.

    Parameters
    ----------
    labels : array_like, 2D or 3D, integer
        Label image. Each value present (0 included) defines the binary image ``labels == v``.
    progress : callable, optional
        ``progress(done, total)`` between slabs of the scan; returning ``False`` cancels it
        (``wellcomposed.RepairCancelled``).

    Returns
    -------
    LabelCounts
        ``{label: CriticalCounts}`` for every label value present, in increasing value (each
        label's own binary image), with ``.distinct`` (and ``.c1``, ``.c2``, ``.total``): the
        squares and cubes critical for at least one label, each counted once.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> counts = wc.count_critical_labels(np.array([[1, 2], [2, 1]]))
    >>> counts
    {1: CriticalCounts(c1=1, c2=0), 2: CriticalCounts(c1=1, c2=0)}
    >>> counts.distinct
    CriticalCounts(c1=1, c2=0)
    """
    _, _, values, c1, c2, dist, _ = _scan_labels(labels, progress=progress)
    per_label = {_py(v): CriticalCounts(int(c1[r]), int(c2[r])) for r, v in enumerate(values)}
    return LabelCounts(per_label, (int(dist[0]), int(dist[1])))


def find_critical_labels(labels, *, progress=None):
    """Locate the critical configurations of a label image, with the labels of each, in one pass.

    Parameters
    ----------
    labels : array_like, 2D or 3D, integer or bool
        Label image. Each value present (0 included) is a label.
    progress : callable, optional
        ``progress(done, total)`` between slabs of the scan; returning ``False`` cancels it
        (``wellcomposed.RepairCancelled``).

    Returns
    -------
    CriticalLabelSites
        One row per distinct configuration (critical for at least one label), so
        ``len(sites.points) == count_critical_labels(labels).total``.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> sites = wc.find_critical_labels(np.array([[1, 2], [2, 1]]))
    >>> sites.points
    array([[0.5, 0.5]])
    >>> sites.kind, sites.axis
    (array([1], dtype=uint8), array([0], dtype=int8))
    >>> sites.values[sites.label_index[0, :2]]
    array([1, 2])
    """
    shape, ndim, values, _, _, _, found = _scan_labels(labels, sites=True, progress=progress)
    if found:
        origin = np.concatenate([f[0] for f in found])
        kind = np.concatenate([f[1] for f in found])
        labs = np.concatenate([f[2] for f in found])
    else:
        origin = np.empty(0, np.int64)
        kind = np.empty(0, np.int8)
        labs = np.empty((0, 4), np.int32)
    points = np.stack(np.unravel_index(origin, shape), axis=1).astype(np.float64) + 0.5
    is_c1 = kind < 3
    rows = np.flatnonzero(is_c1)
    points[rows, kind[rows]] -= 0.5  # the shared edge runs along the normal axis
    if ndim == 2:
        points = points[:, 1:]
    # C1 first, then C2, each lexicographic by position
    order = np.lexsort(tuple(points.T[::-1]) + (~is_c1,))
    points = np.ascontiguousarray(points[order])
    kind = kind[order]
    axis = np.where(kind < 3, kind, -1).astype(np.int8)
    kinds = np.where(kind < 3, 1, 2).astype(np.uint8)
    return CriticalLabelSites(points, kinds, axis, labs[order], values)


def is_well_composed(volume):
    """True if the image has no critical configuration.

    A bool array is a binary image; any other array is a label image and is well-composed when
    every label's binary image is (for a 0/1 image both readings agree). A label image's scan
    stops at the first configuration.

    Examples
    --------
    >>> import numpy as np, wellcomposed as wc
    >>> wc.is_well_composed(np.array([[1, 1], [0, 1]], bool))
    True
    >>> wc.is_well_composed(np.array([[1, 2], [2, 1]]))
    False
    """
    vol, _, _ = as_volume(volume, name="volume")
    if vol.dtype == np.bool_:
        return count_critical(vol).total == 0
    dist = _scan_labels(vol, stop=True)[5]
    return int(dist.sum()) == 0


def _py(value):
    """numpy scalar -> Python scalar, for dict keys that print and compare naturally."""
    return value.item() if hasattr(value, "item") else value

