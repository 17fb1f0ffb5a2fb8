"""Volumes larger than memory: counting and repair on dask arrays, from and to zarr.

Needs the ``dask`` extra (``pip install 'wellcomposed[dask]'``: dask, distributed, zarr).

>>> import numpy as np, dask.array as da, wellcomposed as wc
>>> from wellcomposed import chunked
>>> x = da.from_array(np.random.default_rng(0).random((8, 8, 8)) < 0.3, chunks=4)
>>> chunked.count_critical(x) == wc.count_critical(x.compute())
True
>>> y = chunked.repair_chunked(x, seed=1)
>>> chunked.count_critical(y).total, bool((y >= x).all())
(0, True)

The algorithm, why it terminates and what it touches: docs/chunked.md.
"""

import itertools
import os
import shutil
import tempfile
import time
import weakref
from dataclasses import dataclass, field

import numpy as np

from . import _chunked_nb
from .detection import CriticalCounts
from .io import take_volume
from ._validation import check_float_values
from .repair import _resolve_seed, check_locked, repair, repair_labels

__all__ = [
    "ChunkedRepairInfo",
    "count_critical",
    "count_critical_labels",
    "count_critical_labels_total",
    "repair_chunked",
    "repair_labels_chunked",
]

#: half-thickness (voxels) of the seam windows, clipped to the chunk size along each axis
DEFAULT_HALO = 8

#: pending seam changes (voxels) the driver holds before writing them all to the store
_PENDING_CAP = 1 << 24

#: methods whose changes are monotone (grow-only binary; rank only decreases for labels)
_MONOTONE_METHODS = ("paper", "greedy")

# the 8 origin classes (bit d: the cube straddles a block boundary along axis d), in the order
# the seam loop visits them: interiors, faces (one axis), edges (two), corners (three)
_CLASS_ORDER = sorted(range(8), key=lambda c: (bin(c).count("1"), c))


def _dask():
    try:
        import dask
        import dask.array as da
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "wellcomposed.chunked needs dask: pip install 'wellcomposed[dask]'"
        ) from exc
    return dask, da


def _zarr():
    try:
        import zarr
    except ImportError as exc:  # pragma: no cover
        raise ImportError(
            "wellcomposed.chunked needs zarr: pip install 'wellcomposed[dask]'"
        ) from exc
    return zarr


def _is_zarr_array(a):
    try:
        zarr = _zarr()
    except ImportError:  # pragma: no cover
        return False
    return isinstance(a, zarr.Array)


def _as_dask(array, chunks=None):
    """A 3D dask array (2D gets a leading axis of length 1) and the input's ndim."""
    dask, da = _dask()
    if isinstance(array, da.Array):
        x = array
    elif _is_zarr_array(array):
        x = da.from_zarr(array)
    elif isinstance(array, np.ndarray):
        x = da.from_array(array, chunks=chunks if chunks is not None else "auto")
    else:
        raise TypeError(
            "expected a dask array, a zarr array or a numpy array; received "
            f"{type(array).__name__}."
        )
    ndim = x.ndim
    if ndim == 2:
        x = x[None]
    elif ndim != 3:
        raise ValueError(
            f"expected a 2D or 3D array; received {ndim}D with shape {x.shape}. For 4D data, "
            "iterate over the extra axis."
        )
    if not (x.dtype == np.bool_ or np.issubdtype(x.dtype, np.integer)
            or np.issubdtype(x.dtype, np.floating)):
        raise TypeError(f"expected a bool, integer or float array; received dtype {x.dtype}.")
    return x, ndim


def _block_grid(x, chunks, *, split_min=2):
    """Regular chunk shape (c0, c1, c2) of the block grid (``split_min``: the smallest block
    along an axis split into several; the repair needs 2, a census 1)."""
    if chunks is None:
        sizes = []
        for d, cs in enumerate(x.chunks):
            c = cs[0] if cs else 1
            regular = all(v == c for v in cs[:-1]) and (not cs or cs[-1] <= c)
            if not regular:
                c = max(cs)
            sizes.append(int(c))
        chunks = tuple(sizes)
    elif isinstance(chunks, (int, np.integer)):
        chunks = (int(chunks),) * 3
    else:
        chunks = tuple(int(c) for c in chunks)
        if len(chunks) == 2 and x.shape[0] == 1:
            chunks = (1,) + chunks
    if len(chunks) != 3 or any(c < 1 for c in chunks):
        raise ValueError(f"chunks must be one positive int or one per axis; received {chunks}.")
    for d in range(3):
        if x.shape[d] > chunks[d] and chunks[d] < split_min:
            raise ValueError(
                f"chunks along axis {d} must be at least 2 when the axis is split into several "
                f"blocks; received {chunks}."
            )
    return tuple(min(c, max(1, n)) for c, n in zip(chunks, x.shape))


def _nblocks(shape, chunks):
    return tuple(max(1, -(-n // c)) for n, c in zip(shape, chunks))


def _block_box(b, shape, chunks):
    lo = tuple(bi * c for bi, c in zip(b, chunks))
    hi = tuple(min(n, l + c) for l, n, c in zip(lo, shape, chunks))
    return lo, hi


def _slices(lo, hi):
    return tuple(slice(a, b) for a, b in zip(lo, hi))


# --------------------------------------------------------------------------------- counting


def _census_block(vol, ext, seams, labels):
    """(8, 2) int64: C1/C2 of J(p) for origins p in [0, ext), by origin class."""
    out = np.zeros((8, 2), np.int64)
    if vol.size == 0:
        return out
    if labels:
        vol = np.ascontiguousarray(vol)
        if vol.dtype == np.bool_:
            vol = vol.view(np.uint8)
        _chunked_nb.census_labels(vol, *ext, *seams, out)
    else:
        if vol.dtype == np.bool_ or vol.dtype == np.uint8:
            vol = np.ascontiguousarray(vol).view(np.uint8)
        else:
            vol = np.not_equal(vol, 0).view(np.uint8)
        _chunked_nb.census_binary(vol, *ext, *seams, out)
    return out


def _count_map(x, labels):
    dask, da = _dask()
    nb = x.numblocks
    orig = x.chunks

    def count(block, block_info=None):
        loc = block_info[0]["chunk-location"]
        ext = tuple(orig[d][loc[d]] for d in range(3))
        res = _census_block(block, ext, (-1, -1, -1), labels).sum(axis=0)
        return res.reshape(1, 1, 1, 2)

    depth = {d: (0, 1) for d in range(3)}
    y = x.map_overlap(
        count, depth=depth, boundary="none", trim=False, dtype=np.int64,
        chunks=tuple((1,) * n for n in nb) + ((2,),), new_axis=3, meta=np.empty((0,) * 4, np.int64),
    )
    return y.sum(axis=(0, 1, 2))


def _count_sum(array, labels, compute_kwargs):
    """CriticalCounts of :func:`_count_map` over ``array`` (binary, or summed over labels)."""
    dask, _ = _dask()
    x, _ = _as_dask(array)
    if x.size == 0:
        return CriticalCounts(0, 0)
    (res,) = dask.compute(_count_map(x, labels), **compute_kwargs)
    return CriticalCounts(int(res[0]), int(res[1]))


def count_critical(array, **compute_kwargs):
    """Count the critical configurations of a chunked binary image (nonzero = foreground).

    Each block is extended by one voxel on its high side (``map_overlap``) and counts the
    squares and cubes whose origin lies in the block itself, so every configuration is counted
    exactly once, whatever the chunking. Memory: one block plus its halo per task.

    Parameters
    ----------
    array : dask array, zarr array or numpy array, 2D or 3D
    **compute_kwargs : passed to ``dask.compute`` (e.g. ``scheduler="processes"``).

    Returns
    -------
    CriticalCounts
        Equal to ``wc.count_critical(np.asarray(array))``.
    """
    return _count_sum(array, False, compute_kwargs)


def _label_census_block(vol, ext):
    """One block of :func:`count_critical_labels`: ``({label: [c1, c2]}, c1, c2)``.

    ``vol`` is the block ``ext`` plus a one-voxel halo on its high side where a next block
    exists. Counted: the squares and cubes whose origin lies in the block itself, so every
    configuration is counted once whatever the blocks: all those of ``vol``, minus the C1
    squares lying in a halo plane (they belong to the next block along that axis). ``c1, c2``
    are the distinct configurations (critical for at least one label), the table per label.
    """
    from .detection import count_critical_labels as _count

    vol = np.asarray(vol)
    crit = _count(vol)
    table = {k: [int(c.c1), int(c.c2)] for k, c in crit.items()}
    c1, c2 = int(crit.distinct.c1), int(crit.distinct.c2)
    for d in range(vol.ndim):
        if vol.shape[d] == ext[d] + 1:
            plane = take_volume(vol, ext[d], d)
            pc = _count(plane)
            c1 -= int(pc.distinct.c1)
            for k, c in pc.items():
                table[k][0] -= int(c.c1)
    return table, c1, c2


def _label_census_tasks(dask, x3, grid, block_fn, *args):
    """``dask.delayed(block_fn)(block + high halo, ext, *args)`` for every block of ``grid``."""
    shape = x3.shape
    tasks = []
    for b in np.ndindex(*_nblocks(shape, grid)):
        lo, hi = _block_box(b, shape, grid)
        ext = tuple(h - l for l, h in zip(lo, hi))
        sl = tuple(slice(l, min(h + 1, n)) for l, h, n in zip(lo, hi, shape))
        tasks.append(dask.delayed(block_fn)(x3[sl], ext, *args))
    return tasks


def _merge_label_census(parts):
    """LabelCounts of the whole image from the blocks' ``(table, c1, c2)``."""
    from .detection import LabelCounts

    table, c1, c2 = {}, 0, 0
    for t, a, b in parts:
        c1, c2 = c1 + a, c2 + b
        for k, (p, q) in t.items():
            row = table.setdefault(k, [0, 0])
            row[0] += p
            row[1] += q
    return LabelCounts({k: CriticalCounts(*table[k]) for k in sorted(table)}, (c1, c2))


def count_critical_labels(array, *, chunks=None, **compute_kwargs):
    """Critical configurations of a chunked label image: distinct total and per-label table.

    The chunked twin of :func:`wellcomposed.count_critical_labels`, with the one definition of
    the count (docs/algorithm.md): ``.distinct`` (and ``.c1``, ``.c2``, ``.total``) counts the
    2x2 squares and 2x2x2 cubes critical for at least one label, each once; the mapping
    ``{label: CriticalCounts}`` is the per-label table (every value present, increasing).
    Each block, extended by one voxel on its high side, counts the configurations whose origin
    lies in it, so nothing is counted twice whatever the blocks. Memory: one block plus its
    halo per task.

    Parameters
    ----------
    array : dask array, zarr array or numpy array, 2D or 3D
    chunks : int or tuple of int, optional, keyword-only
        Block shape of the census; default: the array's chunks.
    **compute_kwargs : passed to ``dask.compute`` (e.g. ``scheduler="processes"``).

    Returns
    -------
    LabelCounts
        Equal to ``wc.count_critical_labels(np.asarray(array))``: the same table and the same
        ``.distinct``.

    Examples
    --------
    >>> import numpy as np, dask.array as da, wellcomposed as wc
    >>> from wellcomposed import chunked
    >>> a = np.random.default_rng(0).integers(0, 3, (9, 8, 7)).astype(np.uint8)
    >>> c = chunked.count_critical_labels(da.from_array(a, chunks=4))
    >>> ref = wc.count_critical_labels(a)
    >>> c.distinct == ref.distinct and dict(c) == dict(ref)
    True
    >>> c.total < sum(v.total for v in c.values())  # configurations shared by labels count once
    True
    """
    from .detection import LabelCounts

    dask, _ = _dask()
    x, _ = _as_dask(array)
    if x.size == 0:
        return LabelCounts({}, (0, 0))
    grid = _block_grid(x, chunks, split_min=1)
    parts = dask.compute(*_label_census_tasks(dask, x, grid, _label_census_block),
                         **compute_kwargs)
    return _merge_label_census(parts)


def count_critical_labels_total(array, **compute_kwargs):
    """Critical configurations of a chunked label image, summed over all label values.

    The per-label SUM: a configuration critical for two labels counts twice. Kept for the
    well-composedness test (zero exactly when ``wc.is_well_composed(np.asarray(array))`` holds
    for a label image; one fast numba pass per block); for the number of critical
    configurations (each counted once) and the per-label table use
    :func:`count_critical_labels`.
    """
    return _count_sum(array, True, compute_kwargs)


# ----------------------------------------------------------------------------------- repair


@dataclass
class ChunkedRepairInfo:
    """What :func:`repair_chunked` / :func:`repair_labels_chunked` did.

    Attributes
    ----------
    seed : the seed that reproduces the run (with the same chunks and halo).
    chunks, halo : the block shape and the seam half-thickness used.
    found_seams : configurations straddling block boundaries after phase 1 (for a label image
        summed over labels: one configuration critical for two labels counts twice).
    rounds : passes of the seam loop over the 27 (class, colour) steps (0: none was needed).
    windows : windows repaired in the seam loop, by origin class (0 = whole blocks again).
    changed_phase1, changed_seams : voxels changed by phase 1 and by the seam loop.
    max_window_voxels : largest region any task read (phase 1, seams or census).
    seconds : wall time of phase 1 and of the seam loop.
    keep_topology : whether the blocks and windows were repaired with ``keep_topology=True``.
    topology_breaks : with keep_topology, ``{label: [voxel, ...]}`` (index tuples of the whole
        array): the union of the reports of every block and window repair (each judged as an
        image of its own, see ``wc.repair_labels``).
    inner_face_changes : with keep_topology, ``{label: [voxel, ...]}``: voxels changed on a
        face of the block or window repaired that lies inside the array (their neighbours
        across that face were not seen by the topology tests), under the label they left and
        the one they joined. A split through the next block can only happen at such a voxel;
        these changes are not verified, so a label listed here may be split or have a new
        cavity there. Labels in neither mapping keep their components and cavities. (Called
        ``topology_unchecked`` before; that name, deprecated, still reads it. It is not
        ``RepairStats.topology_unchecked``, the labels too big to check.)
    unsafe : with keep_topology, the unsafe steps of all the repairs (see ``RepairStats``).
    """

    seed: int
    chunks: tuple
    halo: int
    found_seams: int = 0
    rounds: int = 0
    windows: dict = field(default_factory=dict)
    changed_phase1: int = 0
    changed_seams: int = 0
    max_window_voxels: int = 0
    seconds_phase1: float = 0.0
    seconds_seams: float = 0.0
    keep_topology: bool = False
    topology_breaks: dict = field(default_factory=dict)
    inner_face_changes: dict = field(default_factory=dict)
    unsafe: int = 0

    @property
    def topology_unchecked(self):
        """Deprecated name of :attr:`inner_face_changes`."""
        import warnings

        warnings.warn("ChunkedRepairInfo.topology_unchecked is deprecated; use "
                      "inner_face_changes (RepairStats.topology_unchecked is another thing: "
                      "the labels too big to check).", DeprecationWarning, stacklevel=2)
        return self.inner_face_changes


class _View3D:
    """A 2D zarr array seen as (1, n1, n2), so the 3D machinery can write into it."""

    def __init__(self, z):
        self.z = z
        self.shape = (1,) + tuple(z.shape)
        self.dtype = z.dtype

    def __getitem__(self, key):
        return self.z[key[1:]][None]

    def __setitem__(self, key, value):
        self.z[key[1:]] = value[0]


class _Output:
    """The output store as the tasks read and write it (picklable: zarr arrays pickle).

    zarr 3 compares every chunk written with the fill value (``write_empty_chunks=False``, its
    default) using ``np.array_equal(..., equal_nan=True)`` on its event-loop thread: ~80 ms per
    256³ uint8 chunk, holding the GIL, serialized over all the threads of the process -- more
    than the repair of the chunk. So non-empty blocks go through a handle with
    ``write_empty_chunks=True`` (same stored bytes), and the tasks check emptiness themselves
    with ``ndarray.any`` (~1 ms): an all-zero block of a store this run created (fill value 0,
    nothing written yet) is not written at all; otherwise it goes through the original handle,
    which stores nothing for it (as zarr would have).
    """

    def __init__(self, z, ndim, fresh):
        fast = z
        with_config = getattr(z, "with_config", None)  # zarr >= 3
        if with_config is not None:
            try:
                fast = with_config({"write_empty_chunks": True})
            except (TypeError, ValueError):  # pragma: no cover - other zarr versions
                fast = z
        self.sparse = z if ndim == 3 else _View3D(z)
        self.fast = fast if ndim == 3 else _View3D(fast)
        self.fresh = bool(fresh)
        self.shape = self.sparse.shape
        self.dtype = self.sparse.dtype

    def __getitem__(self, key):
        return self.fast[key]

    def write(self, key, vol, absent=False):
        """Write ``vol`` at ``key`` (whole chunks); ``absent``: the chunks hold nothing yet."""
        if vol.any():
            self.fast[key] = vol
        elif not (absent and self.fresh):
            self.sparse[key] = vol


def _derive_seed(seed, *path):
    ss = np.random.SeedSequence([int(seed), *[int(p) for p in path]])
    return int(ss.generate_state(1, np.uint64)[0])


def _fix(vol, kind, seed, value, options):
    """Repair one window in memory: (new window, changed mask, n changed, keep_topology
    report or None)."""
    keep = bool(options.get("keep_topology", False))
    if kind == "binary":
        mask = vol if vol.dtype == np.bool_ else vol != 0
        res = repair(mask, seed=seed, method=options["method"], keep_topology=keep)
        n = int(res.stats.changed)
        new = vol
        if n:
            new = vol.copy()
            new[res.changed] = value
    else:
        from .repair import _BlockOrder  # the whole file's order: labels absent here dropped

        res = repair_labels(vol, order=_BlockOrder(options["order"]), seed=seed,
                            method=options["method"], locked=options["locked"],
                            keep_topology=keep)
        new, n = res.image, int(res.stats.changed)
    report = None
    if keep:
        report = (res.stats.topology_breaks, int(res.stats.unsafe))
    return new, res.changed, n, report


def _topology_report(report, vol, new, changed, lo, hi, shape, kind):
    """keep_topology's report of one block or window [lo, hi) in whole-array coordinates:
    (breaks, face_changes, unsafe) -- ``face_changes``: the changes on the box's faces that
    lie inside the array, under the label left and the label joined (binary: 1)."""
    if report is None:
        return None
    breaks, unsafe = report
    off = np.array(lo)
    out_breaks = {k: [tuple(int(c) for c in np.array(v) + off) for v in where]
                  for k, where in breaks.items()}
    face = np.zeros(changed.shape, bool)
    for d in range(3):
        if lo[d] > 0:
            face[(slice(None),) * d + (0,)] = True
        if hi[d] < shape[d]:
            face[(slice(None),) * d + (-1,)] = True
    face_changes = {}
    pts = np.argwhere(changed & face)
    for p in pts:
        g = tuple(int(c) for c in p + off)
        labels = ((1,) if kind == "binary" else
                  tuple(dict.fromkeys((vol[tuple(p)].item(), new[tuple(p)].item()))))
        for lab in labels:
            face_changes.setdefault(lab, []).append(g)
    return out_breaks, face_changes, unsafe


def _faces_of(vol, lo, hi, shape):
    """The one-voxel faces of a block held in memory, as {(axis, side): 2D array}.

    side 0: the block's first layer along the axis (kept only when a block exists below it),
    side 1: its last layer (only when a block exists above it) -- exactly the voxels the seam
    census reads from this block.
    """
    out = {}
    for d in range(3):
        if lo[d] > 0:
            out[(d, 0)] = take_volume(vol, 0, d)
        if hi[d] < shape[d]:
            out[(d, 1)] = take_volume(vol, vol.shape[d] - 1, d)
    return out


def _nonzero_range(block):
    """(min, max) of the nonzero values of a block, or None when it has none."""
    if block.dtype == np.bool_:
        return (True, True) if block.any() else None
    if block.dtype.kind in "iu":
        if not block.size:
            return None
        n, lo, hi = _chunked_nb.nonzero_range(np.ascontiguousarray(block).reshape(-1))
        return (int(lo), int(hi)) if n else None
    nz = block[block != 0]
    if not nz.size:
        return None
    return nz.min().item(), nz.max().item()


def _phase1_task(block, out, lo, hi, shape, seed, kind, value, options):
    """Repair one input block on its own and write it to its (exclusive) chunk of ``out``.

    Returns (n changed, faces of the written block, nonzero range or None). ``value`` None
    (binary, default value): the block's only nonzero value, else 1 -- the driver checks
    afterwards that every block agrees with the whole input's value (:func:`_refill_task`).
    """
    block = np.asarray(block)
    if block.dtype.kind == "f":  # the same check, and message, as wc.repair's
        check_float_values(block, name="mask" if kind == "binary" else "labels")
    rng = None
    if kind == "binary" and value is None:
        rng = _nonzero_range(block)
        value = rng[0] if rng is not None and rng[0] == rng[1] else 1
    new, changed, n, report = _fix(block, kind, seed, value, options)
    report = _topology_report(report, block, new, changed, lo, hi, shape, kind)
    new = new.astype(out.dtype, copy=False)
    out.write(_slices(lo, hi), new, absent=True)
    return n, _faces_of(new, lo, hi, shape), rng, report


def _refill_task(block, out, lo, hi, shape, value):
    """Give the voxels phase 1 added to a block (input 0, output nonzero) the value ``value``."""
    block = np.asarray(block)
    vol = np.array(out[_slices(lo, hi)])
    vol[(block == 0) & (vol != 0)] = value
    out.write(_slices(lo, hi), vol)
    return _faces_of(vol, lo, hi, shape)


def _apply_overlay(vol, plo, overlay):
    """Write the pending seam changes ``overlay`` [(chunk lo, chunk shape, flat idx, values)]
    that fall in the box of ``vol`` (origin ``plo``)."""
    top = np.array(vol.shape)
    for clo, cshape, idx, vals in overlay:
        g = np.stack(np.unravel_index(idx, cshape), axis=1) + (np.array(clo) - np.array(plo))
        ok = ((g >= 0) & (g < top)).all(axis=1)
        if ok.any():
            vol[tuple(g[ok].T)] = vals[ok]


def _delta_box(region, clo, chi):
    """The part of a census region whose origins may see a change in the box [clo, chi).

    ``region`` (local box [rlo, rhi), origin extent, seam layers) as in :func:`_window_plan`;
    an origin's cube is p + {0,1}³, so only origins in [clo - 1, chi) can hold a changed voxel,
    and the census of the others is the same before and after. Returns the region restricted to
    those origins (read box clipped as the region's own, seams shifted), or None.
    """
    rlo, rhi, ext, seams = region
    olo = [max(r, c - 1) for r, c in zip(rlo, clo)]
    ohi = [min(r + e, c) for r, e, c in zip(rlo, ext, chi)]
    if any(a >= b for a, b in zip(olo, ohi)):
        return None
    bhi = [min(b + 1, r) for b, r in zip(ohi, rhi)]
    sub_seams = tuple(s_ - (o - r) if s_ >= 0 and s_ - (o - r) >= 0 else -1
                      for s_, o, r in zip(seams, olo, rlo))
    return olo, bhi, tuple(b - a for a, b in zip(olo, ohi)), sub_seams


def _window_task(out, lo, hi, plo, phi, regions, overlay, seed, kind, value, options, labels):
    """Repair the window [lo, hi) of the current content (store + pending ``overlay``).

    Reads the padded box [plo, phi) (the window plus one voxel on its inner sides, inside the
    blocks the window owns in this step), repairs the window as an image of its own, and returns
    None or (n changed, flat indices in the window, new values, class-0 census deltas): for each
    owned block (``regions``: local box, census extent and seam layers) the change of the
    census of its class-0 origins, counted before and after on the padded box -- only on the
    origins whose cube meets the bounding box of the changes (:func:`_delta_box`), the others
    being unchanged. Writes nothing: the driver keeps the changes and flushes them to the store.
    """
    vol = np.array(out[_slices(plo, phi)])
    _apply_overlay(vol, plo, overlay)
    wlo = [a - b for a, b in zip(lo, plo)]
    whi = [a - b for a, b in zip(hi, plo)]
    win = vol[_slices(wlo, whi)]
    new, changed, n, report = _fix(win, kind, seed, value, options)
    if not n:
        return None
    report = _topology_report(report, win, new, changed, lo, hi, out.shape, kind)
    idx = np.flatnonzero(changed)  # C order, as boolean indexing
    vals = new.reshape(-1)[idx].astype(vol.dtype, copy=False)
    where = np.unravel_index(idx, win.shape)
    clo = [int(c.min()) + w for c, w in zip(where, wlo)]
    chi = [int(c.max()) + 1 + w for c, w in zip(where, wlo)]
    boxes = [_delta_box(r, clo, chi) for r in regions]

    def census():
        return [0 if bx is None else
                int(_census_block(vol[_slices(bx[0], bx[1])], bx[2], bx[3], labels)[0].sum())
                for bx in boxes]

    before = census()
    win[where] = vals  # a view: updates vol for the census after
    after = census()
    return n, idx, vals, [a - b for a, b in zip(after, before)], report


def _flush_task(out, lo, hi, idx, vals):
    """Write the pending changes of one chunk: read it, set them, write the whole chunk."""
    vol = np.array(out[_slices(lo, hi)])
    vol.reshape(-1)[idx] = vals
    out.write(_slices(lo, hi), vol)
    return int(idx.size)


def _window_box(b, cls, shape, chunks, halo):
    """Region of the window of origin class ``cls`` for origin block ``b``.

    Along an axis of the class: the slab [e - h, e + h) around the block's high boundary e;
    along the others: the block's own extent.
    """
    lo, hi = _block_box(b, shape, chunks)
    lo, hi = list(lo), list(hi)
    for d in range(3):
        if cls >> d & 1:
            e = hi[d]
            h = min(halo, chunks[d])
            lo[d] = e - h
            hi[d] = min(shape[d], e + h)
    return tuple(lo), tuple(hi)


def _colour(b, cls):
    return tuple(b[d] % 2 for d in range(3) if cls >> d & 1)


def _window_plan(b, cls, shape, chunks, halo):
    """Window of (class, origin block): (lo, hi), padded box (plo, phi), owned blocks, regions.

    The window lies in the blocks ``b + o`` (``o`` in {0, 1} along the axes of the class): the
    blocks it *owns* during its step. For each, the class-0 census region: origins O whose cube
    meets the window part P of the block, O = [P.lo - 1, P.hi) in the block, read on
    R = [O.lo, O.hi + 1) in the block (a class-0 origin's cube is in its own block or outside
    the grid). The padded box is the bounding box of the window and the R's; it stays inside the
    owned blocks, so no other window of the step reads or writes it.
    """
    lo, hi = _window_box(b, cls, shape, chunks, halo)
    axes = [d for d in range(3) if cls >> d & 1]
    nb = _nblocks(shape, chunks)
    owned, boxes = [], []
    for o in itertools.product((0, 1), repeat=len(axes)):
        ob = list(b)
        for d, od in zip(axes, o):
            ob[d] += od
        ob = tuple(ob)
        if any(ob[d] >= nb[d] for d in range(3)):
            continue
        blo, bhi = _block_box(ob, shape, chunks)
        plo_ = [max(l, bl) for l, bl in zip(lo, blo)]
        phi_ = [min(h, bh) for h, bh in zip(hi, bhi)]
        if any(a >= c for a, c in zip(plo_, phi_)):
            continue
        olo = [max(a - 1, bl) for a, bl in zip(plo_, blo)]
        ohi = phi_
        rhi = [min(c + 1, bh) for c, bh in zip(ohi, bhi)]
        seams = tuple(
            (bhi[d] - 1 - olo[d]) if (bhi[d] < shape[d] and olo[d] <= bhi[d] - 1 < ohi[d]) else -1
            for d in range(3))
        ext = tuple(c - a for a, c in zip(olo, ohi))
        owned.append(ob)
        boxes.append((olo, rhi, ext, seams))
    plo = tuple(min([lo[d]] + [r[0][d] for r in boxes]) for d in range(3))
    phi = tuple(max([hi[d]] + [r[1][d] for r in boxes]) for d in range(3))
    regions = [(tuple(a - p for a, p in zip(rlo, plo)), tuple(c - p for c, p in zip(rhi, plo)),
                ext, seams) for rlo, rhi, ext, seams in boxes]
    return lo, hi, plo, phi, owned, regions


def _seam_census(b, faces, shape, chunks, nb, labels, classes=range(1, 8)):
    """(8,) census of the seam origins (``classes``, default 1..7) of block ``b``, from the
    kept faces (0 for the classes not counted).

    A class-D origin's cube has, along each axis of D, one voxel on the last layer of its block
    and one on the first layer of the next block, and along the other axes stays in its block
    (or leaves the grid): its voxels are on the faces of the blocks ``b + o``, o in {0,1}^D.
    For each class, assemble that 2 (per axis of D) x extent (other axes) box and count it.
    """
    lo, hi = _block_box(b, shape, chunks)
    ext = [h - l for l, h in zip(lo, hi)]
    nxt = [b[d] + 1 < nb[d] for d in range(3)]
    res = np.zeros(8, np.int64)
    for cls in classes:
        axes = [d for d in range(3) if cls >> d & 1]
        if not all(nxt[d] for d in axes):
            continue
        d0 = axes[0]
        box = None
        for o in itertools.product((0, 1), repeat=len(axes)):
            od = dict(zip(axes, o))
            ob = tuple(b[d] + od.get(d, 0) for d in range(3))
            face = faces[(d0, 1 - od[d0])][ob]
            other = [a for a in range(3) if a != d0]
            key = tuple(((face.shape[i] - 1) if od[a] == 0 else 0) if a in od else slice(None)
                        for i, a in enumerate(other))
            if box is None:
                box = np.empty([2 if d in od else ext[d] for d in range(3)], face.dtype)
            box[tuple(od[a] if a in od else slice(None) for a in range(3))] = face[key]
        e = tuple(1 if d in axes else ext[d] for d in range(3))
        seams = tuple(0 if d in axes else (ext[d] - 1 if nxt[d] else -1) for d in range(3))
        res[cls] = _census_block(box, e, seams, labels)[cls].sum()
    return res


def _patch_faces(faces, coords, vals, shape, chunks):
    """Apply changes (global coords (m, 3), values) to the kept faces they lie on.

    Returns the (m,) mask of the changes that lie on at least one kept face: the seam census
    reads only the faces, so the other changes cannot change it.
    """
    c = np.array(chunks)
    blk = coords // c
    on_any = np.zeros(len(coords), np.bool_)
    for d in range(3):
        other = [a for a in range(3) if a != d]
        for side in (0, 1):
            if side == 0:
                on = (coords[:, d] % c[d] == 0) & (coords[:, d] > 0)
            else:
                on = (coords[:, d] % c[d] == c[d] - 1) & ((blk[:, d] + 1) * c[d] < shape[d])
            if not on.any():
                continue
            on_any |= on
            sel = np.flatnonzero(on)
            keys, inv = np.unique(blk[sel], axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            for k, key in enumerate(keys):
                rows = sel[inv == k]
                face = faces[(d, side)][tuple(int(v) for v in key)]
                loc = coords[rows][:, other] - key[other] * c[other]
                face[loc[:, 0], loc[:, 1]] = vals[rows]
    return on_any


def _seam_blocks(coords, shape, chunks):
    """Seam origins within one voxel below a change at ``coords`` (on kept faces), by block.

    {block: set of the (non-empty) classes of those origins}: the only seam counts whose
    ``J(p)`` changed (an origin's cube is p + {0,1}³).
    """
    c = np.array(chunks)
    top = np.array(shape)
    found = {}
    for o in itertools.product((0, 1), repeat=3):
        q = coords - np.array(o)
        q = q[(q >= 0).all(axis=1)]
        cls = (((q % c) == c - 1) & (q + 1 < top)) @ np.array([1, 2, 4])
        q, cls = q[cls > 0], cls[cls > 0]
        if not len(q):
            continue
        keys = np.concatenate([q // c, cls[:, None]], axis=1)
        for key in np.unique(keys, axis=0):
            found.setdefault(tuple(int(v) for v in key[:3]), set()).add(int(key[3]))
    return found


def _open_output(store, shape, chunks, dtype, ndim):
    """(zarr array to return, :class:`_Output` to write, temp dir or None)."""
    zarr = _zarr()
    tmp = None
    if store is None:
        tmp = tempfile.mkdtemp(prefix="wellcomposed-chunked-")
        store = os.path.join(tmp, "repaired.zarr")
    if _is_zarr_array(store):
        z = store
        want = shape if ndim == 3 else shape[1:]
        have_chunks = tuple(z.chunks) if ndim == 3 else (1,) + tuple(z.chunks)
        if tuple(z.shape) != tuple(want):
            raise ValueError(f"store has shape {z.shape}; expected {want}.")
        if have_chunks != tuple(chunks):
            raise ValueError(
                f"store has chunks {z.chunks}; the repair writes blocks of {chunks}: create the "
                "store with those chunks (or pass chunks=store.chunks)."
            )
    else:
        zshape = shape if ndim == 3 else shape[1:]
        zchunks = chunks if ndim == 3 else chunks[1:]
        z = zarr.open_array(store=store, mode="w", shape=zshape, chunks=zchunks, dtype=dtype,
                            fill_value=0)
    return z, _Output(z, ndim, fresh=not _is_zarr_array(store)), tmp


def _run_chunked(array, *, chunks, seed, store, halo, kind, options, value, compute_kwargs,
                 return_info):
    dask, da = _dask()
    from dask import delayed

    x, ndim = _as_dask(array)
    if options["method"] not in _MONOTONE_METHODS:
        raise ValueError(
            f"method must be one of {', '.join(map(repr, _MONOTONE_METHODS))} for a chunked "
            f"repair (their changes are monotone, which the seam step needs to terminate); "
            f"received {options['method']!r}."
        )
    halo = int(halo)
    if halo < 1:
        raise ValueError(f"halo must be at least 1; received {halo}.")
    seed = _resolve_seed(seed)
    chunks = _block_grid(x, chunks)
    shape = tuple(int(n) for n in x.shape)
    nb = _nblocks(shape, chunks)
    want = tuple(tuple(min(c, n - i * c) for i in range(k)) for n, c, k in zip(shape, chunks, nb))
    if tuple(x.chunks) != want:
        x = x.rechunk(chunks)
    auto_value = kind == "binary" and value is None  # found by phase 1 (one read)
    out_dtype = x.dtype
    z, w, tmp = _open_output(store, shape, chunks, out_dtype, ndim)
    info = ChunkedRepairInfo(seed=seed, chunks=chunks, halo=halo)
    blocks = list(itertools.product(*(range(n) for n in nb)))
    labels = kind == "labels"

    # phase 1: every block on its own, each writing only its own chunk and returning its faces
    t0 = time.perf_counter()
    parts = x.to_delayed()
    tasks = []
    for b in blocks:
        lo, hi = _block_box(b, shape, chunks)
        tasks.append(delayed(_phase1_task, pure=False, traverse=False)(
            parts[b], w, lo, hi, shape, _derive_seed(seed, 0, *b), kind, value, options))
    faces = {(d, side): {} for d in range(3) for side in (0, 1)}
    ranges = {}
    info.keep_topology = bool(options.get("keep_topology", False))

    def add_report(report):
        if report is None:
            return
        breaks, face_changes, unsafe = report
        info.unsafe += unsafe
        for mine, theirs in ((info.topology_breaks, breaks),
                             (info.inner_face_changes, face_changes)):
            for lab, where in theirs.items():
                mine.setdefault(lab, []).extend(where if ndim == 3 else
                                                [v[1:] for v in where])

    for b, (n, fb, rng, report) in zip(blocks, dask.compute(*tasks, **compute_kwargs)):
        add_report(report)
        info.changed_phase1 += int(n)
        ranges[b] = (int(n), rng)
        for key, f in fb.items():
            faces[key][b] = f
    del tasks
    if auto_value:
        # as wc.repair on the whole input: its only nonzero value, else 1
        present = [r for _, r in ranges.values() if r is not None]
        lo_v = min((r[0] for r in present), default=None)
        hi_v = max((r[1] for r in present), default=None)
        value = lo_v if present and lo_v == hi_v else 1
        used = {b: (r[0] if r is not None and r[0] == r[1] else 1) for b, (_, r) in ranges.items()}
        redo = [b for b, (n, _) in ranges.items() if n and used[b] != value]
        if redo:
            res = dask.compute(*[
                delayed(_refill_task, pure=False, traverse=False)(
                    parts[b], w, *_block_box(b, shape, chunks), shape, value) for b in redo
            ], **compute_kwargs)
            for b, fb in zip(redo, res):
                for key, f in fb.items():
                    faces[key][b] = f
    del parts
    info.max_window_voxels = int(np.prod(chunks))
    info.seconds_phase1 = time.perf_counter() - t0

    # census: class 0 is zero after phase 1 (each block was repaired as an image of its own, and
    # a class-0 origin's cube lies in its block or outside the grid); the seam classes are
    # counted from the kept faces, in the driver, without reading the store
    t0 = time.perf_counter()
    census = np.zeros(nb + (8,), np.int64)
    for b in blocks:
        census[b] = _seam_census(b, faces, shape, chunks, nb, labels)
    info.found_seams = int(census.sum())

    # seam changes not yet in the store: chunk -> (flat indices in the chunk, values)
    pending = {}
    chunk_voxels = int(np.prod(chunks))

    def flush(which):
        which = sorted(which)
        if not which:
            return
        jobs = []
        for cb in which:
            idx, vals = pending.pop(cb)
            jobs.append(delayed(_flush_task, pure=False, traverse=False)(
                w, *_block_box(cb, shape, chunks), idx, vals))
        dask.compute(*jobs, **compute_kwargs)

    def add_pending(coords, vals):
        cblk = coords // np.array(chunks)
        keys, inv = np.unique(cblk, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        for k, key in enumerate(keys):
            cb = tuple(int(v) for v in key)
            rows = inv == k
            clo, chi = _block_box(cb, shape, chunks)
            cshape = tuple(h - l for l, h in zip(clo, chi))
            idx = np.ravel_multi_index(tuple((coords[rows] - np.array(clo)).T), cshape)
            v = vals[rows]
            if cb in pending:
                oi, ov = pending[cb]
                idx, v = np.concatenate([oi, idx]), np.concatenate([ov, v])
                # keep the newest value of a voxel changed twice (labels)
                _, last = np.unique(idx[::-1], return_index=True)
                keep = np.sort(idx.size - 1 - last)
                idx, v = idx[keep], v[keep]
            pending[cb] = (idx.astype(np.int64, copy=False), v)

    # seam loop: steps (class, colour); windows of one step never share a chunk of the store
    steps = []
    for cls in _CLASS_ORDER:
        axes = [d for d in range(3) if cls >> d & 1]
        for col in itertools.product((0, 1), repeat=len(axes)):
            steps.append((cls, col))
    max_rounds = 1 + int(np.prod(shape))  # never reached: every round flips >= 1 voxel
    while census.sum() > 0:
        if info.rounds >= max_rounds:  # pragma: no cover - impossible by the argument
            raise RuntimeError("seam resolution did not converge")
        info.rounds += 1
        for cls, col in steps:
            if census.sum() == 0:
                break
            todo = [b for b in blocks if census[b][cls] > 0 and _colour(b, cls) == col]
            if not todo:
                continue
            plans = [_window_plan(b, cls, shape, chunks, halo) for b in todo]
            jobs = []
            for b, (lo, hi, plo, phi, owned, regions) in zip(todo, plans):
                rng = [range(plo[d] // chunks[d], (phi[d] - 1) // chunks[d] + 1) for d in range(3)]
                over = []
                for cb in itertools.product(*rng):
                    if cb in pending:
                        clo, chi = _block_box(cb, shape, chunks)
                        over.append((clo, tuple(h - l for l, h in zip(clo, chi)), *pending[cb]))
                jobs.append(delayed(_window_task, pure=False, traverse=False)(
                    w, lo, hi, plo, phi, regions, over,
                    _derive_seed(seed, 1, info.rounds, cls, *b), kind, value, options, labels))
                info.max_window_voxels = max(info.max_window_voxels, int(np.prod(
                    [h - l for l, h in zip(plo, phi)])))
            res = dask.compute(*jobs, **compute_kwargs)
            info.windows[cls] = info.windows.get(cls, 0) + len(todo)
            # a window holds every configuration the census assigns to it, so its repair must
            # change something (docs/chunked.md); anything else is a bug, not a slow convergence
            affected = {}
            for b, (lo, hi, plo, phi, owned, regions), r in zip(todo, plans, res):
                if r is None:  # pragma: no cover
                    raise RuntimeError(f"seam window of block {b}, class {cls} changed nothing")
                n, idx, vals, deltas, report = r
                add_report(report)
                info.changed_seams += n
                coords = np.stack(np.unravel_index(idx, [h - l for l, h in zip(lo, hi)]),
                                  axis=1) + np.array(lo)
                for ob, dlt in zip(owned, deltas):
                    census[ob][0] += dlt
                add_pending(coords, vals)
                on_face = _patch_faces(faces, coords, vals, shape, chunks)
                for ab, acls in _seam_blocks(coords[on_face], shape, chunks).items():
                    affected.setdefault(ab, set()).update(acls)
            for b in sorted(affected):
                acls = sorted(affected[b])
                census[b][acls] = _seam_census(b, faces, shape, chunks, nb, labels, acls)[acls]
            # bound the driver's memory: write out chunks with many pending changes (the
            # content -- store plus pending -- is the same either way)
            total = sum(v[0].size for v in pending.values())
            flush([cb for cb, v in pending.items()
                   if total > _PENDING_CAP or v[0].size > chunk_voxels // 8])
    flush(list(pending))
    info.seconds_seams = time.perf_counter() - t0

    if tmp is not None:
        result = da.from_zarr(z)
        # the temporary store lives as long as the returned array's zarr handle
        weakref.finalize(z, shutil.rmtree, tmp, True)
    else:
        result = z
    return (result, info) if return_info else result


def repair_chunked(array, *, chunks=None, seed=0, method="paper", store=None, halo=DEFAULT_HALO,
                   value=None, keep_topology=False, return_info=False, **compute_kwargs):
    """Repair a binary image block by block so that it becomes well-composed (grow-only).

    Parameters
    ----------
    array : dask array, zarr array (or numpy array), 2D or 3D; nonzero = foreground.
    chunks : int or tuple, optional
        Block shape (regular). Default: the input's chunks. The result depends on it.
    seed : int or numpy.random.Generator or None
        Same seed, chunks and halo => bit-identical output, on any scheduler and any number of
        workers. Block and window seeds derive from it (``numpy.random.SeedSequence``).
    method : "paper" (default) or "greedy": both only add foreground.
    store : None, a path / zarr store, or a zarr array with chunks ``chunks``
        Where the result is written. None: a temporary zarr directory (removed when the
        returned array's zarr handle is garbage-collected) and a dask array over it is returned.
        Otherwise the zarr array written is returned.
    halo : int
        Half-thickness of the seam windows (clipped to the chunk size).
    value : scalar, optional
        Value of new foreground voxels; default: the input's only nonzero value, else 1 (no
        extra read: phase 1 finds it; bool input: True).
    keep_topology : bool
        Repair every block and window with ``keep_topology=True`` (``wc.repair``). Each is
        judged as an image of its own: see ``ChunkedRepairInfo.topology_breaks`` and
        ``inner_face_changes`` (docs/chunked.md, "keep_topology") for what is reported.
    return_info : bool
        Also return a :class:`ChunkedRepairInfo`.
    **compute_kwargs : passed to every ``dask.compute`` (e.g. ``scheduler="processes"``);
        without them dask's current scheduler is used (a ``distributed.Client`` if one is
        active).

    Returns
    -------
    dask array or zarr array (and ChunkedRepairInfo if ``return_info``)
        Same shape and dtype; a superset of the input; well-composed.
    """
    options = {"method": method, "keep_topology": _check_keep(keep_topology)}
    return _run_chunked(array, chunks=chunks, seed=seed, store=store, halo=halo, kind="binary",
                        options=options, value=value, compute_kwargs=compute_kwargs,
                        return_info=return_info)


def _default_order(x, dask):
    present = np.unique(dask.compute(dask.array.unique(x))[0])
    nonzero = [v.item() for v in present if v != 0]
    zero = [v.item() for v in present if v == 0]
    return tuple(sorted(nonzero)) + tuple(zero)


def _check_keep(keep_topology):
    if not isinstance(keep_topology, (bool, np.bool_)):
        raise TypeError(f"keep_topology must be True or False; received {keep_topology!r}.")
    return bool(keep_topology)


def repair_labels_chunked(array, *, order=None, chunks=None, seed=0, method="paper", locked=(),
                          store=None, halo=DEFAULT_HALO, keep_topology=False, return_info=False,
                          **compute_kwargs):
    """Multi-label repair (§6) block by block; see :func:`repair_chunked` and
    ``wc.repair_labels``.

    ``order`` lists the label values, most important first; default: the non-zero labels
    present, ascending, then 0 (found with one extra read of the input). The most important
    label only grows, the least important only shrinks, every change moves a voxel to a more
    important label, and ``locked`` labels never change. ``keep_topology``: as in
    :func:`repair_chunked` (every block and window repaired with ``keep_topology=True``).
    """
    dask, _ = _dask()
    keep_topology = _check_keep(keep_topology)
    locked = tuple(check_locked(locked))
    if order is None:
        x, _ = _as_dask(array)
        order = _default_order(x, dask)
    options = {"method": method, "order": tuple(order), "locked": locked,
               "keep_topology": keep_topology}
    return _run_chunked(array, chunks=chunks, seed=seed, store=store, halo=halo, kind="labels",
                        options=options, value=None, compute_kwargs=compute_kwargs,
                        return_info=return_info)
