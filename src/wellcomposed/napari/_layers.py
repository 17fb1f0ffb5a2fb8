"""The napari layers the widget adds: critical configurations, the current one, the preview.

Every layer gets the transform of the labels layer it belongs to (scale, translate, rotate,
shear and the affine, e.g. a NIfTI's voxel-to-RAS matrix), so points and changed voxels sit
where the labels are in world coordinates, oblique affines included.
"""

from __future__ import annotations

from contextlib import ExitStack

import numpy as np
from napari.layers import Labels, Points
from napari.utils.colormaps import DirectLabelColormap

ROLE = "wellcomposed_role"  # metadata key marking the layers this widget creates
from ._sites import (  # noqa: E402,F401  (re-exported)
    KIND_COLORS,
    YELLOW,
    preview_codes,
    site_colors,
)
MIN_POINT_PX = 7  # points never drawn smaller than this on screen (visible at any zoom)
BORDER = "#0d0d0d"  # the points' rim (a hex string: napari reads a tuple as per-point colours)
CURRENT_PX = 22
# the delay of a step deferred to a later event-loop turn: 1 ms, not 0 (Qt runs zero-delay
# timers back to back, before the timers already due, so a chain of them is one long block)
NEXT_TURN_MS = 1


def real(obj):
    """The object behind napari's plugin proxy (``PublicOnlyProxy``), so that identity
    comparisons with layers from events and the layer list hold."""
    return getattr(obj, "__wrapped__", obj)


def add_layer(viewer, layer, *, rest="timer"):
    """Add ``layer`` without making it the active (selected) layer, napari's visuals of it and
    its layer controls (the Qt widgets shown when it is selected) made in later event-loop
    turns, one turn each.

    napari selects a layer it inserts, and the selection change alone (layer controls
    swapped, the viewer's buttons restyled, keymaps) was ~30-80 ms of the GUI thread; the
    widget then selected the picker's labels layer again, as much once more. The result
    layers are shown, never selected: the labels layer the user works on stays active.

    napari does everything else on the ``inserted`` event, in one turn: the layer model's
    hookup, the vispy visuals and the layer controls (profiled: about half and a quarter of the
    changed-voxels layer's insert once its paint overlays are deferred, 60% and 15% of the
    points layer's). The visuals and the controls are made later: ``rest="timer"``
    (1 ms timers), or ``"caller"``: the caller calls :func:`finish_add` once per later turn
    while :func:`add_pending` (what it leaves is made after 2 s). Either way whatever is left is
    made at once if the layer is removed or the selection changes first (napari looks them up
    then). Until its visuals are made the layer is not drawn."""
    layers = real(real(viewer).layers)  # not the plugin proxy (it warns on private names)
    flag = getattr(layers, "_activate_on_insert", None)
    if flag is None:  # pragma: no cover - a napari without the switch
        return real(viewer.add_layer(layer))
    qt_viewer, container = _qt_parts(viewer)
    held = [cb for cb in (getattr(qt_viewer, "_on_add_layer_change", None),
                          getattr(container, "_add", None)) if cb is not None]
    layers._activate_on_insert = False
    try:
        with ExitStack() as stack:
            for cb in held:
                stack.enter_context(layers.events.inserted.blocker(cb))
            added = real(viewer.add_layer(layer))
    finally:
        layers._activate_on_insert = flag
    steps = []
    if qt_viewer is not None:
        steps.append(lambda: qt_viewer._add_layer(added))
    if container is not None:
        steps.append(lambda: _make_controls(container, added))
    if steps:
        _finish_later(layers, added, steps, timer=rest != "caller")
    return added


def _qt_parts(viewer):
    """(QtViewer, layer-controls container) of the viewer's window, each None if absent or
    without the methods :func:`add_layer` relies on (then napari does it in the insert)."""
    qt_viewer = getattr(getattr(real(viewer), "window", None), "_qt_viewer", None)
    if not all(callable(getattr(qt_viewer, k, None))
               for k in ("_on_add_layer_change", "_add_layer")):
        qt_viewer = None
    container = getattr(qt_viewer, "controls", None)
    if not (all(callable(getattr(container, k, None)) for k in ("_add", "_remove", "_populate"))
            and isinstance(getattr(container, "widgets", None), dict)):
        container = None
    return qt_viewer, container


def _make_controls(container, layer):
    if layer not in container.widgets:
        class _Inserted:  # what napari's ``inserted`` event carries
            value = layer
        container._add(_Inserted)


_PENDING = {}  # id(layer) -> its next-step runner, while napari's parts of it are left to make


def _finish_later(layers, layer, steps, timer=True):
    """Run ``steps`` (the rest of napari's insert of ``layer``) one per later turn (``timer``:
    1 ms timers; else :func:`finish_add`), or all at once when the layer is removed or the
    selection changes, whichever comes first."""
    from qtpy.QtCore import QTimer

    steps = list(steps)
    emitters = (layers.selection.events.changed, layers.events.removed)

    def done():
        _PENDING.pop(id(layer), None)
        for em in emitters:
            em.disconnect(finish_all)

    def one():
        """Run the next step; True if more are left."""
        if steps:
            step = steps.pop(0)
            if not steps:
                done()
            try:
                step()
            except RuntimeError:  # the viewer's Qt objects went away meanwhile
                steps.clear()
                done()
        return bool(steps)

    def finish_all(event=None):
        while one():
            pass

    def tick():
        if one():
            QTimer.singleShot(NEXT_TURN_MS, tick)

    for em in emitters:
        em.connect(finish_all, position="first")
    _PENDING[id(layer)] = one
    if timer:
        QTimer.singleShot(NEXT_TURN_MS, tick)
    else:  # a caller that stops calling (its job cancelled between two turns...): a backstop
        QTimer.singleShot(CALLER_BACKSTOP_MS, finish_all)


CALLER_BACKSTOP_MS = 2000


def add_pending(layer):
    """Whether :func:`add_layer` left parts of ``layer`` to make (see :func:`finish_add`)."""
    return id(layer) in _PENDING


def finish_add(layer):
    """Make the next part :func:`add_layer` left for later (if any); True if more are left."""
    one = _PENDING.get(id(layer))
    return bool(one is not None and one())


def transform_kwargs(layer, ndim=None):
    """The transform of ``layer`` restricted to its last ``ndim`` axes, as layer keywords."""
    n = layer.ndim
    ndim = n if ndim is None else ndim
    k = n - ndim
    if k == 0:
        return dict(scale=layer.scale, translate=layer.translate, rotate=layer.rotate,
                    shear=layer.shear, affine=layer.affine.affine_matrix)
    axes = list(range(k, n))
    rotate = np.asarray(layer.rotate, float)[k:, k:]
    return dict(scale=layer.scale[k:], translate=layer.translate[k:], rotate=rotate,
                affine=layer.affine.set_slice(axes).affine_matrix)


def _voxel_size(layer):
    """A world length of about one voxel (largest spacing, affine included)."""
    lin = np.asarray(layer.affine.affine_matrix, float)[:-1, :-1] @ np.diag(
        np.asarray(layer.scale, float))
    cols = np.linalg.norm(lin, axis=0)
    return float(cols[-3:].max()) if cols.size else 1.0


def _set_transform(target, layer):
    """Copy the transform, touching only what differs (each change re-slices the layer)."""
    for key, value in transform_kwargs(layer, target.ndim).items():
        current = getattr(target, key)
        current = getattr(current, "affine_matrix", current)
        if np.shape(current) != np.shape(value) or not np.array_equal(current, value):
            setattr(target, key, value)


def points_layer(viewer, layer, coords, features, *, colors=None, existing=None, add=True):
    """Add (or update) the Points layer of the critical configurations of ``layer``.

    ``colors``: the (P, 4) face colours (default: from ``features["kind"]``; the widget makes
    them in the worker). An existing layer is updated in one go: data, features and colours
    are set with the layer's events held, then the layer is refreshed once. ``coords`` empty
    and ``features`` None: an empty layer (the widget adds it while Find runs, so that showing
    the result only sets data). ``add=False``: a new layer is made but not added (the caller
    adds it with :func:`add_layer`, in another event-loop turn)."""
    n = len(coords)
    ndim = layer.ndim
    # column-major: napari takes the layer's extent (np.min / np.max along axis 0) two or
    # three times per update (extent, thumbnail), ~0.8 ms each on 20,000 C-ordered points
    # and 0.03 ms on contiguous columns; the values are the same
    coords = np.asfortranarray(np.asarray(coords, float).reshape(n, ndim))
    if colors is None and n:
        colors = site_colors(np.asarray(features["kind"]))
    size = _voxel_size(layer) * (1.0 if n < 20000 else 0.7)
    name = f"critical configurations [{layer.name}]"
    pts = existing
    if pts is None or pts not in viewer.layers or pts.ndim != ndim:
        if pts is not None and pts in viewer.layers:
            viewer.layers.remove(pts)
        pts = Points(
            coords, ndim=ndim, name=name, features=features if features is not None else {},
            face_color=colors if n else "magenta",  # no points: napari wants one colour
            # a thin dark rim: a magenta C1 stays visible on a magenta label (the CSF of the
            # parcellation's colours), a cyan C2 on a cyan one
            border_width=0.2, border_width_is_relative=True, border_color=BORDER,
            size=size, symbol="disc", projection_mode="none",
            canvas_size_limits=(MIN_POINT_PX, 10000), blending="translucent_no_depth",
            metadata={ROLE: "sites", "source": layer.name}, **transform_kwargs(layer))
        if add:
            pts = add_layer(viewer, pts)
    else:  # update in place, touching only what changed (each setter re-slices)
        if pts.name != name:
            pts.name = name
        _set_transform(pts, layer)
        _set_points(pts, coords, features, colors if n else None, size if n else None)
    return pts


def _set_points(pts, coords, features, colors, size):
    """data + features + colours (+ size) of a Points layer with one refresh.

    Each of napari's setters re-slices the layer, redraws its thumbnail, updates the viewer's
    dims and the GL visual; with ~20,000 points that was most of the GUI thread's share of
    Find. Here the setters run with the layer's events and refresh held, then the layer is
    refreshed once (extent, slice, GL data, thumbnail).

    No ``events.data`` is emitted: its listeners are the viewer's dims (the sites lie inside
    the labels layer they were found in, whose extent the viewer already spans) and the layer
    list's ndim check (unchanged: :func:`points_layer` replaces a layer of another ndim), and
    its payload is a tuple of every point's index, built even when the event is blocked
    (``Points.data``'s setter builds four of them; ``_set_data`` is the same without events).

    What the refresh would redo for nothing is left out: the extent (the layer list's extent
    cache and the viewer's dims, ~1 ms) when the points' bounds and size are those already
    shown, and the highlight (~0.3 ms) when no point is selected or hovered (it is empty
    and stays so).
    """
    hold = hasattr(pts, "_refresh_blocked")
    set_data = getattr(pts, "_set_data", None)
    old_bounds = _bounds(pts)
    with ExitStack() as stack:
        # the layer's and its colour managers' events (napari's own _set_data does the same)
        for owner in (pts, getattr(pts, "_face", None), getattr(pts, "_border", None)):
            if owner is not None and hasattr(getattr(owner, "events", None), "blocker_all"):
                stack.enter_context(owner.events.blocker_all())
        if hold:
            pts._refresh_blocked = True
        try:
            if callable(set_data):
                set_data(coords)
            else:  # pragma: no cover - a napari without Points._set_data
                pts.data = coords
            if features is not None:
                pts.features = features
            if colors is not None:
                _set_face_colors(pts, colors)
            if size is not None:
                if np.ndim(pts.current_size) == 0 and pts.current_size != size:
                    pts.current_size = size  # the points napari adds get it too
                sizes = np.asarray(pts.size)
                if sizes.size and not (sizes == size).all():
                    pts.size = size
        finally:
            if hold:
                pts._refresh_blocked = False
    try:
        same = old_bounds is not None and np.array_equal(old_bounds, _bounds(pts),
                                                         equal_nan=True)
        highlight = bool(len(pts.selected_data)) or getattr(pts, "_value", None) is not None
        pts.refresh(extent=not same, highlight=highlight)
    except TypeError:  # pragma: no cover - a napari whose refresh takes no such keywords
        pts.refresh()
    pts.events.features()


def _set_face_colors(pts, colors):
    """``pts.face_color = colors`` (one RGBA per point) without what the setter adds for
    colours mapped from a feature: it converts the whole features table to the deprecated
    ``properties`` dict first (~0.4 ms on 20,000 points), unused for direct colours."""
    face = getattr(pts, "_face", None)
    set_color = getattr(face, "_set_color", None)
    if callable(set_color):
        try:
            set_color(color=colors, n_colors=len(pts.data), properties={},
                      current_properties={})
            return
        except TypeError:  # pragma: no cover - another napari signature
            pass
    pts.face_color = colors  # pragma: no cover


def _bounds(pts):
    """(lowest corner, highest corner, largest size) of a Points layer's data (what its
    extent is made of); None if unknown."""
    try:
        data = np.asarray(pts.data)
        sizes = np.asarray(pts.size)
        if not len(data):
            return np.full((3, pts.ndim), np.nan)
        big = sizes.max() if sizes.size else 0.0
        cols = [data[:, c] for c in range(data.shape[1])]  # 1-D reductions: ~5x faster
        return np.array([[c.min() for c in cols], [c.max() for c in cols], [big] * len(cols)])
    except Exception:  # pragma: no cover
        return None


def current_layer(viewer, layer, point, *, existing=None):
    """A one-point layer ringing the current configuration (white ring, larger)."""
    ndim = layer.ndim
    data = np.asarray(point, float).reshape(1, ndim)
    name = f"current configuration [{layer.name}]"
    cur = existing
    if cur is None or cur not in viewer.layers or cur.ndim != ndim:
        if cur is not None and cur in viewer.layers:
            viewer.layers.remove(cur)
        cur = add_layer(viewer, Points(
            data, ndim=ndim, name=name, symbol="disc", face_color="transparent",
            border_color="white", border_width=0.18, border_width_is_relative=True,
            size=_voxel_size(layer) * 4, projection_mode="none",
            canvas_size_limits=(CURRENT_PX, 10000), blending="translucent_no_depth",
            metadata={ROLE: "current", "source": layer.name}, **transform_kwargs(layer)))
    else:
        cur.name = name
        _set_transform(cur, layer)
        cur.data = data
    return cur


def preview_layer(viewer, layer, codes, cmap, name, *, existing=None, add=True):
    """Add (or update) the changed-voxels Labels layer; ``add=False``: a new layer is made
    but not added (as :func:`points_layer`)."""
    colormap = DirectLabelColormap(color_dict=cmap)
    pl = existing
    if pl is not None and pl in viewer.layers and pl.ndim == codes.ndim:
        pl.data = codes
        old = getattr(pl.colormap, "color_dict", None)
        if old is None or set(old) != set(cmap) or any(
                not np.allclose(np.asarray(old[k], float), np.asarray(cmap[k], float))
                for k in cmap):
            pl.colormap = colormap
        if pl.name != name:
            pl.name = name
        if not pl.visible:  # napari's setter refreshes the layer even when it was visible
            pl.visible = True
        return pl
    if pl is not None and pl in viewer.layers:
        viewer.layers.remove(pl)
    made = Labels(codes, name=name, colormap=colormap, opacity=1.0,
                  metadata={ROLE: "preview", "source": layer.name},
                  **transform_kwargs(layer, codes.ndim))
    defer_edit_overlays(made)
    return add_layer(viewer, made) if add else made


EDIT_OVERLAYS = ("polygon", "brush_stroke")  # a Labels layer's painting overlays


def defer_edit_overlays(layer):
    """Have napari build the painting overlays of the Labels ``layer`` only when its mode
    leaves pan / zoom (the changed-voxels layer is looked at, not painted on, as a rule).

    napari makes the visuals of a layer's visible overlays when the layer is inserted; a
    Labels layer's polygon and brush-stroke overlays are always visible (``enabled`` says
    whether they draw) and were ~40% of the changed-voxels layer's insert, the longest
    event-loop turn of the first Preview. They are hidden until the layer's mode changes;
    napari builds a hidden overlay's visual when it is shown, so painting and the polygon
    tool then work as on any Labels layer. Returns the overlays hidden."""
    overlays = getattr(layer, "_overlays", None)
    if overlays is None:  # pragma: no cover - another napari
        return []
    hidden = [overlays[k] for k in EDIT_OVERLAYS
              if k in overlays and getattr(overlays[k], "visible", False)]
    if not hidden:
        return []
    for ov in hidden:
        ov.visible = False

    def restore(event=None):
        if str(getattr(layer, "mode", "pan_zoom")) == "pan_zoom":
            return
        layer.events.mode.disconnect(restore)
        for ov in hidden:
            ov.visible = True

    layer.events.mode.connect(restore)
    return hidden


def label_color(layer, value):
    """RGBA of ``value`` in a Labels layer (None for other layers / transparent)."""
    if isinstance(layer, Labels):
        try:
            c = np.asarray(layer.get_color(value), float)
            if c.size >= 3 and (c.size < 4 or c[3] > 0):
                return tuple(float(x) for x in c)
        except Exception:
            pass
    return None


def label_names(layer):
    """{value: name} from ``layer.features`` (columns ``index``/``label``/``value`` and
    ``name``)."""
    feats = getattr(layer, "features", None)
    if feats is None or not len(feats) or "name" not in feats:
        return {}
    key = next((k for k in ("index", "label", "value") if k in feats), None)
    if key is None:
        return {}
    out = {}
    for i, n in zip(feats[key], feats["name"]):
        try:
            i = i.item() if hasattr(i, "item") else i
            out[int(i)] = str(n)
        except (TypeError, ValueError):
            continue
    return out


def display_steps(dtypes=("uint8", "uint16", "int16", "int32")):
    """napari's own numba kernels that map labels to textures, as warm-up steps (callables) on
    tiny arrays: the changed-voxels layer's (uint8 codes, direct colormap; napari compiles it,
    uncached, on the first such layer of a process: the first Preview blocked the event loop
    1-2.8 s for it), then the default cyclic colours of images of each of ``dtypes`` (cached,
    ~1 s each on a cold cache). 2D slices, the 3D view and the 1D arrays of the thumbnail's
    colour lookup (``Colormap.map``; warmed only in 2D/3D, the first Preview of a process
    compiled it on the GUI thread, 3-4 s, or loaded it from the numba cache, ~0.3 s) are
    separate compilations. Empty
    with a napari without those kernels."""
    try:
        from napari.utils.colormaps import _accelerated_cmap as accel
    except ImportError:  # pragma: no cover - another napari
        return []
    cmap = DirectLabelColormap(color_dict={None: (0, 0, 0, 0), 0: (0, 0, 0, 0), 1: YELLOW})
    steps = [lambda shape=shape: accel.labels_raw_to_texture_direct(np.zeros(shape, np.uint8),
                                                                    cmap)
             for shape in ((2,), (2, 2), (2, 2, 2))]
    steps += [lambda shape=shape, d=d: accel.zero_preserving_modulo(np.zeros(shape, d), 49,
                                                                     np.uint8)
              for d in dtypes for shape in ((2,), (2, 2), (2, 2, 2))]
    return steps


def warm_display(dtypes=("uint8", "uint16", "int16", "int32"), pause=None):
    """Run :func:`display_steps` (``pause()`` between them); False if there are none."""
    steps = display_steps(dtypes)
    for step in steps:
        if pause is not None:
            pause()
        step()
    return bool(steps)
