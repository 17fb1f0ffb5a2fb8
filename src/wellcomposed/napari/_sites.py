"""Critical configurations of a label image, one entry per distinct square/cube (no Qt here).

A 2x2 square or 2x2x2 cube can be critical for several labels at once (in a binary image, for
the foreground and the background alike); the paper (§7) counts it once. :func:`label_sites`
takes them from :func:`wellcomposed.find_critical_labels`: one pass over the volume for every
label, one row per distinct configuration with the labels it is critical for (the former
one-pass-per-label merge is the slow reference of ``tests/napari/test_sites.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import wellcomposed as wc

__all__ = ["LabelSites", "label_values", "label_sites", "is_lazy", "as_dask", "region_sites",
           "block_boxes", "lazy_values", "lazy_sites", "KIND_COLORS", "site_features",
           "site_colors", "preview_codes", "YELLOW", "is_binary"]

KIND_COLORS = {"C1": (1.0, 0.0, 1.0, 1.0), "C2": (0.0, 1.0, 1.0, 1.0)}  # magenta / cyan
YELLOW = (1.0, 0.9, 0.0, 1.0)  # the paper's changed voxels
TRANSPARENT = (0.0, 0.0, 0.0, 0.0)


def label_values(data):
    """Sorted distinct values of an integer/bool array, as Python scalars."""
    data = np.asarray(data)
    if data.size == 0:
        return []
    # the core's one-pass presence table (much faster than np.unique on numpy 2.4)
    from wellcomposed._labels import label_values as _present

    values = _present(data)[0].tolist()
    return [int(v) for v in values] if data.dtype == np.bool_ else values


@dataclass
class LabelSites:
    """Distinct critical configurations of a label image.

    Attributes
    ----------
    coords : (P, ndim) float64, index coordinates (C1 edge midpoints first, then C2 corners).
    kind : (P,) str array, ``"C1"`` or ``"C2"``.
    axis : (P,) int array, the normal axis of a C1 square, -1 for a C2.
    labels : (P,) object array of str, the labels a configuration is critical for, e.g. "1,2".
    per_label : {label: (c1, c2)}, configurations of every label's own binary image.
    label_codes, label_combos : optional; ``labels == label_combos[label_codes]`` (the few
        distinct label combinations and each site's index into them: a categorical, cheap to
        hand to pandas / napari).
    c1_mask : optional (P,) bool, ``kind == "C1"`` (made once, with the sites).
    """

    coords: np.ndarray
    kind: np.ndarray
    axis: np.ndarray
    labels: np.ndarray
    per_label: dict = field(default_factory=dict)
    label_codes: np.ndarray = None
    label_combos: np.ndarray = None
    c1_mask: np.ndarray = None

    def __len__(self):
        return len(self.coords)

    @property
    def is_c1(self):
        """(P,) bool: which sites are C1 squares (the others are C2 cubes)."""
        if self.c1_mask is None or len(self.c1_mask) != len(self.kind):
            self.c1_mask = np.asarray(self.kind) == "C1"
        return self.c1_mask

    @property
    def n_c1(self):
        return int(np.count_nonzero(self.is_c1))

    @property
    def n_c2(self):
        return len(self.kind) - self.n_c1


def _origin_mask(points, lo, hi):
    """Points whose square / cube origin (lowest corner: ``floor`` of the point) is in
    [lo, hi) along every axis (None: unbounded)."""
    keep = np.ones(len(points), bool)
    if not len(points):
        return keep
    origin = np.floor(points)
    for d in range(points.shape[1]):
        if lo is not None and lo[d] is not None:
            keep &= origin[:, d] >= lo[d]
        if hi is not None and hi[d] is not None:
            keep &= origin[:, d] < hi[d]
    return keep


def _label_combos(label_index, values):
    """(codes, combos): the distinct label combinations as "1,2"-style strings (one join per
    combination) and each configuration's index into them."""
    n = len(label_index)
    if n == 0:
        return np.empty(0, np.intp), np.empty(0, object)
    index = np.asarray(label_index)
    base = len(values) + 1
    if base ** index.shape[1] < 2 ** 62:  # one int64 key per row: hashed, not sorted
        import pandas as pd

        weights = base ** np.arange(index.shape[1] - 1, -1, -1, dtype=np.int64)
        key = (index.astype(np.int64) + 1) @ weights
        inverse, uniq = pd.factorize(key)  # O(N) (np.unique sorted the 20k keys: 8x slower)
        order = np.argsort(uniq)  # the few combinations in increasing key, as np.unique gave
        rank = np.empty(len(order), np.intp)
        rank[order] = np.arange(len(order))
        inverse = rank[inverse]
        uniq = uniq[order]
        rows = (uniq[:, None] // weights) % base - 1
    else:
        rows, inverse = np.unique(index, axis=0, return_inverse=True)
    text = [str(v) for v in values]
    combos = np.empty(len(rows), object)  # one join per combination, on Python ints
    combos[:] = [",".join([text[k] for k in row if k >= 0]) for row in rows.tolist()]
    return inverse.reshape(-1), combos


def _label_strings(label_index, values):
    """"1,2"-style strings of the labels of every configuration (one join per combination)."""
    codes, combos = _label_combos(label_index, values)
    return combos[codes]


def site_features(sites):
    """The Points layer's features table of ``sites``: kind, labels (categoricals), axis.

    Built in the worker thread, so the GUI thread only hands it to napari."""
    import pandas as pd

    n = len(sites)
    if n and sites.label_codes is not None:
        labels = pd.Categorical.from_codes(sites.label_codes, categories=sites.label_combos)
    elif n:
        combos, inverse = np.unique(sites.labels.astype(str), return_inverse=True)
        labels = pd.Categorical.from_codes(inverse.reshape(-1), categories=combos)
    else:
        labels = np.empty(0, str)
    is_c1 = sites.is_c1 if isinstance(sites, LabelSites) else np.asarray(sites.kind) == "C1"
    kind = pd.Categorical.from_codes((~is_c1).view(np.int8), categories=["C1", "C2"]) if n \
        else pd.Categorical([], categories=["C1", "C2"])
    return pd.DataFrame({"kind": kind, "labels": labels, "axis": sites.axis})


def site_colors(kind):
    """(P, 4) float32 face colours of the sites: magenta C1, cyan C2 (``kind``: the
    ``"C1"`` / ``"C2"`` strings, or a bool array, True for C1)."""
    kind = np.asarray(kind)
    is_c1 = kind if kind.dtype == np.bool_ else kind == "C1"
    table = np.array([KIND_COLORS["C2"], KIND_COLORS["C1"]], np.float32)
    return table[is_c1.view(np.uint8)]


def preview_codes(shape, changed_index, new_values, values, colors, *, by_label=False):
    """(uint8 codes, {code: RGBA}) of the changed-voxels layer (numpy only: made in the worker).

    Default: every changed voxel is code 1, the paper's yellow, whatever label it joins (so it
    shows against the label colours). ``by_label``: code = the label it became, in its colour.
    """
    codes = np.zeros(shape, np.uint8)
    cmap = {None: TRANSPARENT, 0: TRANSPARENT}
    if not by_label or len(values) > 254:
        codes[changed_index] = 1
        cmap[1] = YELLOW
        return codes, cmap
    values = np.asarray(sorted(values))
    pos = np.searchsorted(values, new_values)
    codes[changed_index] = (pos + 1).astype(np.uint8)
    for k, v in enumerate(values.tolist()):
        c = colors.get(v)
        cmap[k + 1] = tuple(c[:3]) + (1.0,) if c is not None else (0.85, 0.85, 0.85, 1.0)
    return codes, cmap


def _from_core(found, origin_lo=None, origin_hi=None, counts=None):
    """LabelSites from :func:`wellcomposed.find_critical_labels` (one pass, all labels);
    ``counts``: the scan's per-label ``(c1, c2)`` arrays (else counted from the sites)."""
    values = found.values
    if isinstance(values, np.ndarray) and values.dtype != np.bool_:
        py_values = values.tolist()  # Python ints, in one call
    else:
        py_values = [int(v) if isinstance(v, (bool, np.bool_)) else
                     (v.item() if hasattr(v, "item") else v) for v in values]
    points, kind, axis, index = found.points, found.kind, found.axis, found.label_index
    if origin_lo is not None or origin_hi is not None:
        keep = _origin_mask(points, origin_lo, origin_hi)
        points, kind, axis, index = points[keep], kind[keep], axis[keep], index[keep]
        counts = None  # those of the sites kept
    is_c1 = kind == 1
    k = len(values)
    if counts is not None:
        c1, c2 = (np.asarray(c).tolist() for c in counts)
    else:
        flat = index.reshape(-1)
        rows_kind = np.repeat(is_c1, index.shape[1])
        ok = flat >= 0
        c1 = np.bincount(flat[ok & rows_kind], minlength=k).tolist()
        c2 = np.bincount(flat[ok & ~rows_kind], minlength=k).tolist()
    per_label = dict(zip(py_values, zip(c1, c2)))
    kinds = np.where(is_c1, "C1", "C2").astype("<U2")
    codes, combos = _label_combos(index, py_values)
    return LabelSites(np.asarray(points, np.float64), kinds, np.asarray(axis, np.int64),
                      combos[codes], per_label, codes, combos, is_c1)


def label_sites(data, values=None, binary=None, origin_lo=None, origin_hi=None, progress=None):
    """Distinct critical configurations of ``data`` (2D or 3D integer or bool array), from one
    :func:`wellcomposed.find_critical_labels` pass over the volume for every label (a binary
    image's configurations are listed for ``0`` and the foreground alike: the same squares and
    cubes). ``values`` and ``binary`` are accepted for older callers and not needed.

    ``origin_lo`` / ``origin_hi`` (one int or None per axis): keep only the configurations
    whose origin (the lowest corner of the square or cube) lies in [lo, hi) -- used to count
    each configuration of a big volume once when it is searched region by region, every region
    read with one extra voxel on its high sides.

    ``progress(done, total)`` is called during the scan; if it returns False the search stops
    with :class:`wellcomposed.RepairCancelled`.
    """
    data = np.asarray(data)
    if data.size == 0:
        return LabelSites(np.empty((0, data.ndim)), np.empty(0, "<U2"),
                          np.empty(0, np.int64), np.empty(0, object), {})
    from wellcomposed.detection import _find_labels

    found, c1, c2 = _find_labels(data, progress=progress)  # find_critical_labels + its counts
    return _from_core(found, origin_lo, origin_hi, (c1, c2))


# --- big (dask / zarr) volumes: regions and blocks ------------------------------------------


def is_lazy(data):
    """True for array-likes that are not numpy arrays (dask, zarr, ...): read them in parts."""
    return not isinstance(data, np.ndarray)


def as_dask(data):
    """A dask array over ``data`` (dask as is, zarr through ``da.from_zarr``), nothing read."""
    import dask.array as da

    if isinstance(data, da.Array):
        return data
    try:
        import zarr

        if isinstance(data, zarr.Array):
            return da.from_zarr(data)
    except ImportError:  # pragma: no cover
        pass
    chunks = getattr(data, "chunks", None)
    return da.from_array(data, chunks=chunks if isinstance(chunks, tuple) else "auto")


def is_binary(values):
    """Sorted label ``values`` of a binary image, as the CLI reads one: one value, or {0, v}
    (the core repairs it with ``repair``; one definition for the widget and the big layers)."""
    return len(values) <= 1 or (len(values) == 2 and values[0] == 0)


def _read_box(lo, hi, shape):
    """The box to read for the configurations with origin in [lo, hi): one more voxel on the
    high side (clipped), and the origin bounds in the box's coordinates (None: unbounded)."""
    rhi = tuple(min(n, h + 1) for h, n in zip(hi, shape))
    olo = tuple(None if l == 0 else 0 for l in lo)
    ohi = tuple(None if h >= n else h - l for l, h, n in zip(lo, hi, shape))
    return rhi, olo, ohi


def _box_task(vol, lo, olo, ohi, cap):
    """Sites of one box (numpy), origins filtered, coordinates made global; at most ``cap``
    points kept (counts are of all of them)."""
    vol = np.asarray(vol)
    values = label_values(vol)
    s = label_sites(vol, values, binary=is_binary(values), origin_lo=olo, origin_hi=ohi)
    n1, n2 = s.n_c1, s.n_c2
    keep = slice(0, max(0, int(cap))) if cap is not None else slice(None)
    coords = s.coords[keep] + np.asarray(lo, float)
    return dict(n_c1=n1, n_c2=n2, per_label=s.per_label, values=values,
                sites=LabelSites(coords, s.kind[keep], s.axis[keep], s.labels[keep]))


def region_sites(x, lo, hi, **compute_kwargs):
    """Critical configurations of the big volume ``x`` (dask, 2D/3D) whose origin lies in the
    box [lo, hi): exactly those of the whole volume there, read with one extra voxel layer.

    Returns (LabelSites in global index coordinates, label values read).
    """
    import dask

    lo = tuple(int(v) for v in lo)
    hi = tuple(int(v) for v in hi)
    rhi, olo, ohi = _read_box(lo, hi, x.shape)
    (vol,) = dask.compute(x[tuple(slice(a, b) for a, b in zip(lo, rhi))], **compute_kwargs)
    r = _box_task(vol, lo, olo, ohi, None)
    s = r["sites"]
    s.per_label = r["per_label"]
    return s, r["values"]


def block_boxes(x):
    """(lo, hi) of every chunk of the dask array ``x``, in C order."""
    import itertools

    edges = [np.concatenate([[0], np.cumsum(c)]).astype(int) for c in x.chunks]
    out = []
    for idx in itertools.product(*(range(len(c)) for c in x.chunks)):
        out.append((tuple(int(edges[d][i]) for d, i in enumerate(idx)),
                    tuple(int(edges[d][i + 1]) for d, i in enumerate(idx))))
    return out


def _batches(n, size):
    for start in range(0, n, size):
        yield range(start, min(n, start + size))


def _default_batch():
    import os

    return max(4, 2 * (os.cpu_count() or 1))


def lazy_values(x, *, batch=None, cancelled=None, progress=None, **compute_kwargs):
    """Sorted label values of the big volume ``x``: one read, block by block."""
    import dask
    from dask import delayed

    boxes = block_boxes(x)
    found = set()
    batch = batch or _default_batch()
    for rng in _batches(len(boxes), batch):
        if cancelled is not None and cancelled():
            raise wc.RepairCancelled("cancelled")
        tasks = [delayed(label_values, pure=True)(x[tuple(slice(a, b) for a, b in zip(*boxes[i]))])
                 for i in rng]
        for vals in dask.compute(*tasks, **compute_kwargs):
            found.update(vals)
        if progress is not None:
            progress(rng.stop, len(boxes))
    values = sorted(found)
    return [int(v) for v in values] if x.dtype == np.bool_ else values


@dataclass
class BigSites:
    """What :func:`lazy_sites` found: exact counts, and at most ``cap`` points to show."""

    sites: LabelSites  # the points kept (global index coordinates)
    n_c1: int
    n_c2: int
    per_label: dict
    values: list
    blocks: int
    capped: bool

    @property
    def total(self):
        return self.n_c1 + self.n_c2


def lazy_sites(x, *, cap=200_000, batch=None, cancelled=None, progress=None,
               **compute_kwargs):
    """Critical configurations of the whole big volume ``x`` (dask, 2D/3D), block by block.

    Every chunk is read with one extra voxel on its high sides and keeps the configurations
    whose origin lies in the chunk itself, so each is counted once whatever the chunking (as
    ``wellcomposed.chunked.count_critical``). Counts are exact; only the first ``cap`` points
    (in block order) are kept. ``cancelled()`` is asked between batches of blocks;
    ``progress(done, total)`` reports per mille.

    Binary volumes (values {0, v}): the label values (one read), the counts from
    ``chunked.count_critical`` (one read), then points block by block only until ``cap`` is
    reached. Label volumes: every block is searched (the counts merge the labels).
    """
    import dask
    from dask import delayed

    boxes = block_boxes(x)
    batch = batch or _default_batch()
    ndim = x.ndim
    kept, n1, n2, per_label, values = [], 0, 0, {}, set()
    n_kept = 0

    def report(f):
        if progress is not None:
            progress(int(1000 * f), 1000)

    first = lazy_values(x, batch=batch, cancelled=cancelled,
                        progress=lambda i, n: report(0.1 * i / max(n, 1)), **compute_kwargs)
    binary = is_binary(first)
    if binary:
        from wellcomposed import chunked

        counts = chunked.count_critical(x, **compute_kwargs)
        report(0.2)
    for rng in _batches(len(boxes), batch):
        if cancelled is not None and cancelled():
            raise wc.RepairCancelled("cancelled")
        room = max(0, cap - n_kept)
        if binary and room == 0:
            break
        tasks = []
        for i in rng:
            lo, hi = boxes[i]
            rhi, olo, ohi = _read_box(lo, hi, x.shape)
            part = x[tuple(slice(a, b) for a, b in zip(lo, rhi))]
            tasks.append(delayed(_box_task, pure=True)(part, lo, olo, ohi, room))
        for r in dask.compute(*tasks, **compute_kwargs):
            if binary:  # counts and values known already
                r["n_c1"] = r["n_c2"] = 0
                r["per_label"] = {}
            n1 += r["n_c1"]
            n2 += r["n_c2"]
            values.update(r["values"])
            for v, (a, b) in r["per_label"].items():
                c = per_label.get(v, (0, 0))
                per_label[v] = (c[0] + a, c[1] + b)
            s = r["sites"]
            take = min(len(s), cap - n_kept)
            if take > 0:
                kept.append(LabelSites(s.coords[:take], s.kind[:take], s.axis[:take],
                                       s.labels[:take]))
                n_kept += take
        report((0.2 if binary else 0.1) + (0.8 if binary else 0.9) * rng.stop / len(boxes))
    report(1.0)
    if binary:
        n1, n2 = counts.c1, counts.c2
        values = set(first)
        per_label = {v: (n1, n2) for v in first}
    if kept:
        sites = LabelSites(np.concatenate([k.coords for k in kept]).reshape(-1, ndim),
                           np.concatenate([k.kind for k in kept]).astype("<U2"),
                           np.concatenate([k.axis for k in kept]).astype(np.int64),
                           np.concatenate([k.labels for k in kept]).astype(object))
    else:
        sites = LabelSites(np.empty((0, ndim)), np.empty(0, "<U2"), np.empty(0, np.int64),
                           np.empty(0, object))
    vals = sorted(values)
    per_label = {v: per_label[v] for v in sorted(per_label)}
    sites.per_label = per_label
    return BigSites(sites=sites, n_c1=n1, n_c2=n2, per_label=per_label,
                    values=[int(v) for v in vals] if x.dtype == np.bool_ else vals,
                    blocks=len(boxes), capped=n1 + n2 > n_kept)
