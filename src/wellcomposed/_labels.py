"""Label values <-> dense ranks 0..k-1 (rank 0 = most important), any integer dtype."""

import numpy as np

from . import _labels_nb
from ._validation import native_c_contiguous

# dense lookup tables up to this many distinct possible values (16 MiB of int32)
_LUT_RANGE = 1 << 22


def rank_dtype(n_ranks):
    """Smallest unsigned dtype holding ranks 0..n_ranks-1 plus one 'outside' value."""
    if n_ranks < 255:
        return np.uint8
    if n_ranks < 65535:
        return np.uint16
    return np.int32


def label_values(vol):
    """Sorted distinct values of an integer/bool volume (native C-contiguous copy if needed)."""
    flat = native_c_contiguous(vol).reshape(-1)
    if flat.dtype == np.bool_:
        flat = flat.view(np.uint8)
    if flat.size == 0:
        return np.empty(0, vol.dtype), flat
    lo, hi = _labels_nb.min_max(flat)
    span = int(hi) - int(lo) + 1
    if span <= _labels_nb._FEW:
        # lo .. lo + 7 in flat's dtype (wrap-around past hi is harmless: no value is there)
        keys = np.full(_labels_nb._FEW, lo, flat.dtype) + np.arange(_labels_nb._FEW).astype(
            flat.dtype)
        seen = _labels_nb.present_few(flat, keys)[:span]
        values = keys[:span][seen != 0]
    elif span <= _LUT_RANGE:
        # lo travels as a 1-element array of flat's own dtype: numba never converts an array
        # argument, so a uint64 lo >= 2**63 cannot meet an int64 specialization of an earlier
        # call, and the offsets stay in flat's dtype (wrap-around arithmetic, exact)
        lo_arr = np.full(1, lo, flat.dtype)
        seen = _labels_nb.present(flat, lo_arr, span)
        values = np.flatnonzero(seen).astype(flat.dtype) + lo_arr
    else:
        values = np.unique(flat)
    if vol.dtype == np.bool_:
        values = values.astype(np.bool_)
    return values, flat


def to_ranks(vol, order=None, *, absent="drop", present=None):
    """Map ``vol`` to a C-contiguous rank volume.

    Parameters
    ----------
    vol : 3D integer or bool array
    order : sequence of label values, most important first, or None for sorted values.
    absent : "drop" or "error", what to do with labels of ``order`` absent from ``vol``
        (see :func:`order_values`).
    present : ``label_values(vol)`` if the caller has it already (saves two passes).

    Returns
    -------
    ranks : 3D array of rank_dtype(k)
    values : 1D array of the input dtype, ``values[r]`` is the label of rank r
    """
    values, flat = label_values(vol) if present is None else present
    if order is not None:
        values = order_values(values, order, vol.dtype, absent=absent)
    dtype = rank_dtype(len(values))
    ranks = np.empty(vol.shape, dtype)
    if flat.size == 0:
        return ranks, values
    keys = values.view(np.uint8) if values.dtype == np.bool_ else values
    keys = keys.astype(flat.dtype)
    lo_arr = keys.min(keepdims=True)
    span = int(keys.max()) - int(lo_arr[0]) + 1
    out = ranks.reshape(-1)
    if len(keys) <= _labels_nb._FEW:
        few = np.concatenate([keys, np.repeat(keys[:1], _labels_nb._FEW - len(keys))])
        rank_of = np.concatenate([np.arange(len(keys)), np.zeros(_labels_nb._FEW - len(keys),
                                                                  np.int64)]).astype(dtype)
        _labels_nb.apply_few(flat, few, rank_of, out)
    elif span <= _LUT_RANGE:
        lut = np.zeros(span, dtype)
        # offsets in the keys' own dtype (exact: they are below span), then as indices
        offsets = keys - lo_arr  # modulo 2**bits; read unsigned, they are exact (< span)
        offsets = offsets.view(offsets.dtype.str.replace("i", "u")).astype(np.int64)
        lut[offsets] = np.arange(len(keys), dtype=dtype)
        _labels_nb.apply_lut(flat, lo_arr, lut, out)
    else:
        position = np.argsort(keys, kind="stable")
        sorted_keys = keys[position]
        _labels_nb.apply_sorted(flat, sorted_keys, position.astype(dtype), out)
    return ranks, values


def order_values(present, order, dtype, *, absent="drop"):
    """The importance order used: ``order``'s labels first, then the other labels present in the
    default order (non-zero ascending, then 0), as an array. Labels of ``order`` absent from
    ``present`` are dropped (``absent="drop"``) or a ValueError naming them (``"error"``)."""
    try:
        order_list = [_to_python(v) for v in order]
    except TypeError:
        raise TypeError(
            f"order must be a sequence of label values, most important first; received "
            f"{type(order).__name__}."
        ) from None
    seen = set()
    dupes = [v for v in order_list if v in seen or seen.add(v)]
    if dupes:
        raise ValueError(
            f"order lists label {dupes[0]} more than once; give each label once, most "
            f"important first."
        )
    present_list = [_to_python(v) for v in present]
    if absent == "error":
        _refuse_absent(order_list, present_list)
    # a partial order: the listed labels first, then the others in the default order
    # (non-zero labels ascending, then 0; ``present`` is sorted)
    rest = [v for v in present_list if v not in seen]
    rest = [v for v in rest if v != 0] + [v for v in rest if v == 0]
    kept = [v for v in order_list if v in set(present_list)]  # labels absent from the image
    return np.array(kept + rest, dtype=dtype)                # have no voxel to rank


def _refuse_absent(order_list, present_list):
    message = absent_labels_message(order_list, present_list)
    if message is not None:
        raise ValueError(message)


def absent_labels_message(listed, present, *, what="order", where="the image"):
    """The one message for labels of an order or lock list that the image does not hold.

    Used by :func:`order_values` (``absent="error"``), the CLI (``--order``, ``--lock``) and
    :func:`wellcomposed.io_slicer.resolve_order`; None when every listed label is present.

    >>> absent_labels_message([3, 9], [0, 1, 3], what="--order", where="seg.nii.gz")
    '--order lists label 9, not in seg.nii.gz (its labels: 0, 1, 3); drop it: the order may be partial.'
    >>> absent_labels_message([7, 8], [0, 1], what="--lock")
    '--lock lists labels 7, 8, not in the image (its labels: 0, 1); drop them.'
    """
    present_list = [_to_python(v) for v in present]
    known = set(present_list)
    missing = [v for v in (_to_python(v) for v in listed) if v not in known]
    if not missing:
        return None
    one = len(missing) == 1
    note = ": the order may be partial" if what.endswith("order") else ""
    return (f"{what} lists {'label' if one else 'labels'} {some(missing, 5)}, not in {where} "
            f"(its labels: {some(present_list, 8)}); drop {'it' if one else 'them'}{note}.")


def some(items, n=8):
    """``items`` as text, at most ``n`` of them (a one-line error stays short).

    >>> some(range(20), 4)
    '0, 1, 2, ... (20 in all)'
    """
    items = [str(v) for v in items]
    if len(items) <= n:
        return ", ".join(items)
    return ", ".join(items[:n - 1]) + f", ... ({len(items)} in all)"


def splits_summary(breaks, unchecked=(), *, title=str, n=4, by_count=True):
    """One line on the labels ``keep_topology`` could not keep whole (CLI, widget, reports).

    ``breaks``: ``stats.topology_breaks``; ``unchecked``: ``stats.topology_unchecked``, the
    labels of ``breaks`` too big to check (they *may* be split; the others were checked and
    are split or have a new cavity). "not fixed": the repair and its fix-up found no change
    that keeps them whole; the line never says a split is unavoidable (the fix-up's search is
    local, not exhaustive). ``title(v)`` names a label; the labels with the most recorded
    voxels come first (``by_count``), else in order of value.

    >>> splits_summary({})
    'every label kept in one piece'
    >>> splits_summary({1077: [(34, 92, 68)], 2: [(1, 1, 1)], 3: [(2, 2, 2)]}, (2, 3))
    '1 label split (not fixed): 1077; 2 labels may be split (too big to check): 2, 3'
    >>> splits_summary({4: [1], 7: [1, 2]}, title=lambda v: f"L{v}")
    '2 labels split (not fixed): L7, L4'
    """
    if not breaks:
        return "every label kept in one piece"
    unchecked = set(_to_python(v) for v in unchecked)
    order = sorted(breaks, key=lambda v: ((-len(breaks[v]) if by_count else 0), _to_python(v)))
    split = [v for v in order if _to_python(v) not in unchecked]
    maybe = [v for v in order if _to_python(v) in unchecked]
    parts = []
    for what, group in (("split (not fixed)", split), ("may be split (too big to check)", maybe)):
        if group:
            names = ", ".join(title(v) for v in group[:n])
            more = f", {len(group) - n} more" if len(group) > n else ""
            parts.append(f"{len(group)} label{'s' if len(group) != 1 else ''} {what}: "
                         f"{names}{more}")
    return "; ".join(parts)


def from_ranks(ranks, values, dtype):
    """Inverse of to_ranks: a C-contiguous array of ``dtype``."""
    out = np.empty(ranks.shape, dtype)
    if ranks.size:
        flat_out = out.reshape(-1)
        vals = values.astype(dtype)
        if flat_out.dtype == np.bool_:
            _labels_nb.take(vals.view(np.uint8), ranks.reshape(-1), flat_out.view(np.uint8))
        elif not flat_out.dtype.isnative:
            native = np.empty(ranks.shape, dtype.newbyteorder("="))
            _labels_nb.take(vals.astype(native.dtype), ranks.reshape(-1), native.reshape(-1))
            out[...] = native
        else:
            _labels_nb.take(vals, ranks.reshape(-1), flat_out)
    return out


def _to_python(v):
    return v.item() if hasattr(v, "item") else v
