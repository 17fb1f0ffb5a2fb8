"""The dock widget's one-line texts, as pure functions (no Qt, no napari).

Every summary the widget shows (Find, the current point, Preview, out of date, the end of a job,
topology before / after, a surface made) is built here from plain values, so it can be read and
tested without a window. ``title`` arguments are callables giving a label's ``"17 Name"``
(:meth:`._model.Session.title`).
"""

from __future__ import annotations

from ._lazy import LAZY_METHODS
from ._model import STALE_HINT

__all__ = ["find_text", "point_text", "preview_name", "preview_text", "splits_text",
           "stale_text", "job_end", "topology_text", "describe_topology", "parse_label",
           "surface_error_text", "accepted_text", "STALE_HINT"]

#: what each job kind is called in messages
JOB_NAMES = {"find": "Find", "preview": "repair", "lazy-find": "Find",
             "lazy-repair": "repair to zarr"}


def _when(lead):
    return f" (time point {lead})" if lead else ""


def find_text(n_c1, n_c2, with_sites, n_labels, seconds, lead=()):
    """The Find summary.

    Examples
    --------
    >>> find_text(3, 1, 2, 5, 0.25)
    '4 critical configurations: 3 C1, 1 C2 (magenta C1, cyan C2); 2 of 5 labels have some (per label: C1 / C2 columns). [0.25 s]'
    """
    return (f"{n_c1 + n_c2} critical configurations{_when(lead)}: {n_c1} C1, {n_c2} C2 "
            f"(magenta C1, cyan C2); {with_sites} of {n_labels} labels have some "
            f"(per label: C1 / C2 columns). [{seconds:.2f} s]")


def parse_label(text):
    """A label value from its text in the points' ``labels`` feature (int when it is one)."""
    try:
        return int(text)
    except ValueError:
        return text


def point_labels(text):
    """Label values of a point's ``labels`` feature (``"2,41"``)."""
    return [parse_label(v) for v in str(text).split(",") if v != ""]


def point_text(i, n, kind, axis, names, index, world):
    """The lines beside Previous / Next: which point, what, where, then of which labels (with
    long names the line wraps and the end is elided: where it is stays in view; the tooltip
    has it all).

    Examples
    --------
    >>> point_text(0, 12, "C1", 2, "2 Left-WM, 41 Right-WM", (3, 4, 5.5), (1.0, -2.25, 30.0))
    '#1/12 C1 (axis 2) at voxel (3, 4, 5.5), world (1.0, -2.2, 30.0): 2 Left-WM, 41 Right-WM'
    """
    idx = tuple(int(x) if float(x).is_integer() else float(x) for x in index)
    where = ", ".join(f"{w:.1f}" for w in list(world)[-3:])
    return (f"#{i + 1}/{n} {kind}" + (f" (axis {int(axis)})" if kind == "C1" else "")
            + f" at voxel {idx}, world ({where}): {names}")


#: at most this many label values listed in a summary's order (the table shows them all)
ORDER_SHOWN = 12


def order_text(order, n=ORDER_SHOWN):
    """The importance order in a summary: every value for a few labels, else the first ones
    and how many there are (the table lists them all).

    Examples
    --------
    >>> order_text([3, 1, 2, 0])
    '[3, 1, 2, 0]'
    >>> order_text(range(1, 201), n=4)
    '[1, 2, 3, 4, … 200 labels: see the table]'
    """
    order = list(order)
    if len(order) <= n:
        return str(order)
    return "[" + ", ".join(map(str, order[:n])) + f", … {len(order)} labels: see the table]"


def preview_name(layer_name, stale=None):
    """The changed-voxels layer's name; out of date, it says so first (the layer list elides
    long names in the middle: the start and the end stay readable).

    Examples
    --------
    >>> preview_name("atlas"), preview_name("atlas", "the order changed")
    ('changed voxels [atlas]', '(out of date: Preview again) changed voxels [atlas]')
    """
    name = f"changed voxels [{layer_name}]"
    return f"({STALE_HINT}) {name}" if stale else name


def lock_warning(entries):
    """The label table's note on locked labels that have critical configurations of their own
    (a lock cannot hold there: the repair refuses it); "" if none.

    ``entries``: :class:`._state.LabelEntry` records (``locked``, ``c1``, ``c2``, ``title``).
    """
    bad = [e for e in entries if e.locked and (e.c1 or 0) + (e.c2 or 0) > 0]
    if not bad:
        return ""
    first = bad[0]
    more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
    return (f"Locked {first.title} (C1 {first.c1:,}, C2 {first.c2:,}){more} "
            f"{'have' if more else 'has'} critical configurations of {'their' if more else 'its'}"
            " own: Preview will fail. A lock holds on labels with 0 in C1 and C2.")


def stale_text(reason):
    """The summary line of an out-of-date preview.

    Examples
    --------
    >>> stale_text("label 3 was moved")
    'Out of date: Preview again (label 3 was moved); Accept is disabled.'
    """
    return f"{STALE_HINT[0].upper()}{STALE_HINT[1:]} ({reason}); Accept is disabled."


def splits_text(stats, params, title=str):
    """Where the topology-keeping repair could not keep a label whole (issue 14)."""
    if not params.keep_labels:
        return ""
    from .._labels import splits_summary

    breaks = getattr(stats, "topology_breaks", None) or {}
    unchecked = getattr(stats, "topology_unchecked", None) or ()
    return "; " + splits_summary(breaks, unchecked, title=title, n=3)


def most_changed(gained, lost, title=str, n=3):
    """``"4 Name +12/−3; ..."``: the ``n`` labels with the most voxels gained + lost."""
    most = sorted(set(gained) | set(lost), key=lambda v: -(gained.get(v, 0) + lost.get(v, 0)))
    return "; ".join(f"{title(v)} +{gained.get(v, 0)}/−{lost.get(v, 0)}" for v in most[:n])


def preview_text(stats, params, critical, gained, lost, layer_name, lead=(), title=str):
    """The Preview summary: what was repaired, how, and what Accept will do."""
    s = stats
    mode = (("binary (foreground grows)" if s.method in LAZY_METHODS else "binary")
            if params.binary else "multi-label")
    kept = ", topology preserved" if params.preserve_topology else ""
    order = "" if params.binary else f", order {order_text(s.order or params.order)}"
    lock = f", locked {order_text(params.locked)}" if params.locked else ""
    when = f" Time point {lead} only (4D layer)." if lead else ""
    top = most_changed(gained, lost, title)
    return (f"Preview ({mode}): {critical} critical configurations repaired, "
            f"{s.changed} voxels changed"
            + splits_text(s, params, title)  # first: the summary line may be cut off
            + (f"; most changed: {top}" if top and not params.binary else "")
            + f"; method {s.method}{kept}, seed {s.seed}{order}{lock}; "
            f"{s.seconds:.2f} s.{when} Accept writes it into {layer_name!r}.")


def job_end(kind, status, detail):
    """How a job that gave no result ended: ``(level, notification, line)``, level one of
    ``"warning"``, ``"info"``, ``"error"``.

    Examples
    --------
    >>> job_end("find", "cancelled", None)
    ('info', 'wellcomposed: Find cancelled; the layer is unchanged.', 'Find cancelled; the layer is unchanged.')
    >>> job_end("preview", "dropped", "the order changed")[2]
    'Result dropped: the order changed.'
    """
    what = JOB_NAMES[kind]
    tail = (" nothing was kept (the partial store is removed)"
            if kind == "lazy-repair" else "")
    if status == "dropped":
        return ("warning", f"wellcomposed: {what} result dropped: {detail};{tail}.",
                f"Result dropped: {detail}.")
    if status == "cancelled":
        return ("info", f"wellcomposed: {what} cancelled;{tail or ' the layer is unchanged'}.",
                f"{what[0].upper() + what[1:]} cancelled; the layer is unchanged.")
    return ("error", f"wellcomposed: {what} failed: {detail}", f"{what} failed: {detail}")


def accepted_text(n, layer_name, seed):
    return (f"Accepted: {n} voxels written into {layer_name!r} (seed {seed}). Ctrl+Z on the "
            "layer or 'Undo accept' restores it.")


def describe_topology(t):
    """One label's topology (a :class:`wellcomposed.topology` record) in words."""
    return (f"{t.b0} components, {t.b1} tunnels, {t.b2} cavities, Euler {t.euler}; "
            f"surface {'a closed 2-manifold' if t.closed_manifold else 'NOT a manifold'}"
            f" of genus {t.genus}")


def topology_text(name, before, after):
    return (f"Topology of {name}: before — {describe_topology(before)}. After — "
            f"{describe_topology(after)}. Surfaces added as layers (3D view: Ctrl+Y).")


def surface_error_text(title, layer_name, error, not_well_composed):
    """Why no surface was made."""
    if not_well_composed:
        return (f"No surface: label {title} of {layer_name!r} is not well-composed "
                f"(critical configurations: its surface would not be a closed manifold)."
                " Preview repair + Accept first, then export.")
    return f"Surface failed: {error}"
