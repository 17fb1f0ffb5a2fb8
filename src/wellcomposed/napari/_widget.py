"""The dock widget "Well-composed repair".

A thin front end over the public API (the same calls as the CLI):
:func:`wellcomposed.find_critical` (through :func:`._sites.label_sites`) to show the critical
configurations, :func:`wellcomposed.repair` / :func:`wellcomposed.repair_labels` to preview the
repair in a worker thread, then Accept (one undoable step in the layer's history) or Discard.

Big layers (dask or zarr data, not numpy): Find searches the visible slab (current slice ± a
margin) or, with "whole volume", every chunk in the worker (:func:`._sites.lazy_sites`); the
Preview button becomes "Repair to zarr…", which runs :func:`wellcomposed.chunked.repair_chunked`
/ :func:`~wellcomposed.chunked.repair_labels_chunked` in the worker into a new zarr store and adds
the result as a new (lazy) Labels layer. Nothing is ever written into the input.
"""

from __future__ import annotations

import inspect
import os
import weakref
import shutil
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
from magicgui.widgets import CheckBox, ComboBox, Container, ProgressBar, PushButton, SpinBox
from napari.layers import Image, Labels, Points
from napari.qt.threading import create_worker
from napari.utils.colormaps import DirectLabelColormap
from napari.utils.notifications import show_error, show_info, show_warning
from qtpy.QtCore import QObject, Qt, Signal
from qtpy.QtGui import QColor, QIcon, QPixmap
from qtpy.QtWidgets import (
    QAbstractItemView,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QFileDialog,
    QListWidgetItem,
    QVBoxLayout,
    QWidget,
)

import wellcomposed as wc

from ._io import META
from ._sites import (
    as_dask,
    is_lazy,
    label_sites,
    label_values,
    lazy_sites,
    lazy_values,
    region_sites,
)

ROLE = "wellcomposed_role"  # metadata key marking the layers this widget creates
YELLOW = (1.0, 0.9, 0.0, 1.0)
KIND_COLORS = {"C1": (1.0, 0.0, 1.0, 1.0), "C2": (0.0, 1.0, 1.0, 1.0)}  # magenta / cyan
VALUE_ROLE = Qt.ItemDataRole.UserRole
POINTS_CAP = 200_000  # points shown at most by a whole-volume Find of a big layer
LAZY_METHODS = ("paper", "greedy")  # what the chunked repair accepts (monotone changes)
TOPOLOGY_METHODS = ("greedy", "minimal")  # the methods with a preserve_topology option


def _supports_locked():
    try:
        return "locked" in inspect.signature(wc.repair_labels).parameters
    except (TypeError, ValueError):
        return False


def is_candidate(layer):
    """Labels layers, and Image layers holding integer/bool values (not our own outputs)."""
    if layer.metadata.get(ROLE):
        return False
    if getattr(layer, "multiscale", False) or getattr(layer, "rgb", False):
        return False
    if isinstance(layer, Labels):
        return True
    if isinstance(layer, Image):
        return np.dtype(layer.data.dtype).kind in "biu"
    return False


def _is_binary(values):
    # as the CLI: bool, or values {0, v} (or a single value)
    return len(values) <= 1 or (len(values) == 2 and values[0] == 0)


def _default_order(values):
    return [v for v in values if v != 0] + [v for v in values if v == 0]


def _is_lazy_layer(layer):
    return layer is not None and is_lazy(layer.data)


def _store_root(data):
    """Local directory of a zarr array's store (None if unknown / not local)."""
    store = getattr(data, "store", None)
    root = getattr(store, "root", None)
    if root is None:
        return None
    path = os.path.join(str(root), str(getattr(data, "path", "") or ""))
    return os.path.realpath(path)


class _Relay(QObject):
    """Carries progress from the worker thread to the GUI thread (queued connection)."""

    progressed = Signal(int, int)


class _Cancelled(wc.RepairCancelled):
    pass


class _DaskProgress:
    """dask scheduler callbacks (passed per compute, never registered globally): count
    finished tasks, map them onto the progress bar, and stop the run when cancelled.

    ``stages``: the first ``len(stages)`` computes fill [stages[i][0], stages[i][1]) of the
    bar; later ones creep towards ``tail`` (the seam loop of the chunked repair is many small
    computes of unknown number).
    """

    def __init__(self, job, emit, base=0.0, first=(0.05, 0.85), tail=0.99):
        self.job, self.emit = job, emit
        self.base, self.first, self.tail = base, first, tail
        self.computes = 0
        self.done = self.total = 0
        self.last = -1

    def _start_state(self, dsk, state):
        self.computes += 1
        self.done = 0
        self.total = max(1, len(state.get("ready", ())) + len(state.get("waiting", ())))

    def _pretask(self, key, dsk, state):
        if self.job.cancel.is_set():
            raise _Cancelled("cancelled")

    def _posttask(self, key, result, dsk, state, worker_id):
        self.done += 1
        lo, hi = self.first
        if self.computes <= 1:
            f = lo + (hi - lo) * self.done / self.total
        else:  # seam steps: each compute closes part of the remaining gap
            k = self.computes - 1
            f = hi + (self.tail - hi) * (1 - 0.9 ** k) * (1 if self.done >= self.total else 0.5)
        permille = int(1000 * f)
        if self.emit is not None and permille != self.last:
            self.last = permille
            self.emit(permille, 1000)

    @property
    def callbacks(self):
        return [(None, self._start_state, self._pretask, self._posttask, None)]


@dataclass
class _LazyJob:
    """A Find or a repair to zarr on a big (dask / zarr) layer, run in the worker."""

    layer: Any
    data_ref: Any
    kind: str  # "find" or "repair"
    x: Any  # dask array over the 2D / 3D volume worked on
    lead: tuple
    seed: Optional[int] = None
    method: str = "paper"
    order: list = field(default_factory=list)  # the list's order when started
    locked: list = field(default_factory=list)
    whole: bool = False
    region: Optional[tuple] = None  # (axis, lo, hi, index) of the slab
    path: Optional[str] = None
    existed: bool = False  # the target directory existed (empty) before the run
    cap: int = POINTS_CAP
    cancel: threading.Event = field(default_factory=threading.Event)
    stale: Optional[str] = None
    t0: float = field(default_factory=time.perf_counter)


@dataclass
class _Job:
    layer: Any
    data_ref: Any
    volume: np.ndarray  # the 3D (or 2D) input, a copy
    lead: tuple  # indices of the leading (time) axes
    values: list
    order: list
    locked: list
    binary: bool
    method: str
    seed: Optional[int]
    preserve_topology: bool = False
    cancel: threading.Event = field(default_factory=threading.Event)
    result: Any = None
    stale: Optional[str] = None


class RepairWidget(QWidget):
    """Find critical configurations, preview the repair, reorder label importance, accept."""

    def __init__(self, napari_viewer, parent=None):
        super().__init__(parent)
        self.viewer = napari_viewer
        self._layer_obj = None  # layer whose events we follow
        self._points_layer: Optional[Points] = None
        self._preview_layer: Optional[Labels] = None
        self._sites = None
        self._site_index = -1
        self._job: Optional[_Job] = None  # running
        self._preview: Optional[_Job] = None  # finished, waiting for Accept / Discard
        self._undo: Optional[tuple] = None  # (layer, kind, payload) of the last Accept
        self._topology = None  # (label, before, after) last shown by show_topology
        self._worker = None
        self._list_layer = None  # layer the importance list was built for
        self._locked_supported = _supports_locked()
        self._known_values = weakref.WeakKeyDictionary()  # big layers: label values seen
        self.points_cap = POINTS_CAP
        self._repaired_layer = None  # last layer added by a repair to zarr
        self._find_counts = None  # (C1, C2) of the last Find on a big layer
        self._relay = _Relay()
        self._relay.progressed.connect(self._on_progress)

        # --- form (magicgui) ---
        self.layer_combo = ComboBox(label="Layer", choices=self._layer_choices)
        self.method_combo = ComboBox(label="Method", choices=list(wc.METHODS))
        self.seed_spin = SpinBox(label="Seed", min=0, max=2**31 - 1, value=0)
        self.random_seed = CheckBox(text="new random seed each run", value=False)
        self.preserve_topology = CheckBox(text="preserve topology", value=False)
        self.preserve_topology.tooltip = (
            "greedy / minimal: flip only voxels whose change keeps every component, tunnel and "
            "cavity, next to the input, so thin structures are not cut (costs some savings)")
        self.form = Container(widgets=[self.layer_combo, self.method_combo, self.seed_spin,
                                       self.random_seed, self.preserve_topology])
        # big (dask / zarr) layers only: what Find searches
        self.whole_volume = CheckBox(text="whole volume (block by block)", value=False)
        self.whole_volume.tooltip = (
            "Big layer: search every chunk in the worker (exact counts; at most "
            f"{POINTS_CAP:,} points shown). Unticked: only the slab around the current slice.")
        self.slab_spin = SpinBox(label="Slab ± (voxels)", min=0, max=100_000, value=8)
        self.slab_spin.tooltip = ("Big layer: Find reads the current slice ± this many voxels "
                                  "along the sliced axis (whole extent along the others).")
        self.big_form = Container(widgets=[self.whole_volume, self.slab_spin])
        self.find_button = PushButton(text="Find critical configurations")
        self.prev_button = PushButton(text="◀ Previous")
        self.next_button = PushButton(text="Next ▶")
        self.preview_button = PushButton(text="Preview repair")
        self.cancel_button = PushButton(text="Cancel")
        self.progress = ProgressBar(min=0, max=1000, value=0, label="")
        self.accept_button = PushButton(text="Accept")
        self.discard_button = PushButton(text="Discard")
        self.undo_button = PushButton(text="Undo accept")
        self.surface_button = PushButton(text="Topology and surfaces of the selected label")
        self.surface_button.tooltip = (
            "Components, tunnels and cavities before and after the previewed repair, and the "
            "label's surface before and after as two Surface layers")
        self.topology_summary = QLabel("")
        self.topology_summary.setWordWrap(True)

        self.find_summary = QLabel("")
        self.find_summary.setWordWrap(True)
        self.summary = QLabel("")
        self.summary.setWordWrap(True)
        self.summary.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)

        self.order_list = QListWidget()
        self.order_list.setDragDropMode(QAbstractItemView.DragDropMode.InternalMove)
        self.order_list.setDefaultDropAction(Qt.DropAction.MoveAction)
        self.order_list.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.order_list.setMaximumHeight(180)
        self.order_list.setToolTip(
            "Label importance, most important on top (it only grows; the last only shrinks). "
            "Drag to reorder." + (" Tick a label to lock it (never changed)."
                                  if self._locked_supported else ""))
        self.order_list.model().rowsMoved.connect(self._on_order_changed)
        self.order_list.itemChanged.connect(self._on_order_changed)

        layout = QVBoxLayout(self)
        layout.addWidget(self.form.native)
        layout.addWidget(self.big_form.native)
        layout.addWidget(self.find_button.native)
        row = QHBoxLayout()
        row.addWidget(self.prev_button.native)
        row.addWidget(self.next_button.native)
        layout.addLayout(row)
        layout.addWidget(self.find_summary)
        layout.addWidget(QLabel("Label importance (most important on top; drag to reorder):"))
        layout.addWidget(self.order_list)
        row = QHBoxLayout()
        row.addWidget(self.preview_button.native)
        row.addWidget(self.cancel_button.native)
        layout.addLayout(row)
        layout.addWidget(self.progress.native)
        row = QHBoxLayout()
        row.addWidget(self.accept_button.native)
        row.addWidget(self.discard_button.native)
        row.addWidget(self.undo_button.native)
        layout.addLayout(row)
        layout.addWidget(self.summary)
        layout.addWidget(self.surface_button.native)
        layout.addWidget(self.topology_summary)
        layout.addStretch(1)

        self.find_button.changed.connect(self.find)
        self.prev_button.changed.connect(lambda: self.step(-1))
        self.next_button.changed.connect(lambda: self.step(+1))
        self.preview_button.changed.connect(self.preview)
        self.cancel_button.changed.connect(self.cancel)
        self.accept_button.changed.connect(self.accept)
        self.discard_button.changed.connect(self.discard)
        self.undo_button.changed.connect(self.undo)
        self.surface_button.changed.connect(self.show_topology)
        self.layer_combo.changed.connect(self._on_layer_changed)
        self.method_combo.changed.connect(self._update_buttons)

        layers = self.viewer.layers
        layers.events.inserted.connect(self._on_layers_inserted)
        layers.events.removed.connect(self._on_layers_removed)
        layers.events.reordered.connect(self._refresh_choices)
        for layer in layers:
            layer.events.name.connect(self._refresh_choices)
        self._refresh_choices()
        self._on_layer_changed(self.layer_combo.value)

    # --- layer picker -------------------------------------------------------------------------

    def _layer_choices(self, _widget=None):
        return [(layer.name, layer) for layer in self.viewer.layers if is_candidate(layer)]

    def _refresh_choices(self, event=None):
        self.layer_combo.reset_choices()
        if self.layer_combo.value is None:
            choices = self._layer_choices()
            if choices:
                self.layer_combo.value = choices[-1][1]

    def _on_layers_inserted(self, event):
        event.value.events.name.connect(self._refresh_choices)
        self._refresh_choices()

    def _on_layers_removed(self, event):
        layer = event.value
        try:
            layer.events.name.disconnect(self._refresh_choices)
        except (TypeError, ValueError, RuntimeError):
            pass
        if layer is self._points_layer:
            self._points_layer = None
            self._sites = None
        if layer is self._preview_layer:
            self._preview_layer = None
            if self._preview is not None:
                self._preview = None
                self.summary.setText("Preview removed.")
        if self._job is not None and layer is self._job.layer:
            self._job.stale = f"layer {layer.name!r} was removed"
            self._job.cancel.set()
        if self._preview is not None and layer is self._preview.layer:
            self._drop_preview()
        if self._undo is not None and layer is self._undo[0]:
            self._undo = None
        self._refresh_choices()
        self._update_buttons()

    @property
    def layer(self):
        """The layer being worked on (None if none)."""
        return self.layer_combo.value

    def _on_layer_changed(self, layer=None):
        old = self._layer_obj
        if old is not None:
            for name in ("data", "paint"):
                if hasattr(old.events, name):
                    getattr(old.events, name).disconnect(self._on_layer_edited)
        self._layer_obj = layer
        if layer is not None:
            for name in ("data", "paint"):
                if hasattr(layer.events, name):
                    getattr(layer.events, name).connect(self._on_layer_edited)
        self._refresh_labels()
        self._update_buttons()

    def _on_layer_edited(self, event=None):
        job = self._job
        if job is not None and self._layer_obj is job.layer and job.stale is None:
            job.stale = f"the data of {job.layer.name!r} changed during the run"
            job.cancel.set()
        if self._layer_obj is not None:
            self._known_values.pop(self._layer_obj, None)
        self._refresh_labels()

    # --- the volume worked on -----------------------------------------------------------------

    def _lead_index(self, layer):
        """Indices of the leading axes (time...) at the current dims point, for >3D layers."""
        n_lead = layer.ndim - 3
        if n_lead <= 0:
            return ()
        point = np.asarray(self.viewer.dims.point, float)[-layer.ndim:]
        scale = np.asarray(layer.scale, float)
        translate = np.asarray(layer.translate, float)
        idx = []
        for d in range(n_lead):
            i = int(np.round((point[d] - translate[d]) / scale[d]))
            idx.append(int(np.clip(i, 0, layer.data.shape[d] - 1)))
        return tuple(idx)

    def _volume(self, layer, copy=False):
        lead = self._lead_index(layer)
        data = layer.data
        vol = np.asarray(data[lead] if lead else data)
        if copy:
            vol = np.array(vol, copy=True)
        return vol, lead

    # --- big (dask / zarr) layers: the volume, the slab ----------------------------------------

    def _lazy_volume(self, layer):
        """A dask array over the 2D / 3D volume worked on (current time point), nothing read."""
        lead = self._lead_index(layer)
        x = as_dask(layer.data)
        return (x[lead] if lead else x), lead

    def _slab(self, layer, shape, margin=None):
        """(axis, lo, hi, index): the slab Find reads on a big layer.

        The axis is the sliced one (the last non-displayed spatial axis; in the 3D view, the
        first spatial axis), ``index`` the current slice, [lo, hi) = index ± margin, clipped.
        """
        nd = len(shape)
        k = layer.ndim - nd  # leading (time) axes
        dims = self.viewer.dims
        offset = dims.ndim - layer.ndim  # layer axis a is viewer axis offset + a
        sliced = [a - offset - k for a in dims.not_displayed if a - offset - k >= 0]
        axis = sliced[-1] if sliced else 0
        va = offset + k + axis
        w = float(np.asarray(dims.point, float)[va])
        scale = float(np.asarray(layer.scale, float)[k + axis])
        translate = float(np.asarray(layer.translate, float)[k + axis])
        i = int(np.clip(np.round((w - translate) / scale), 0, shape[axis] - 1))
        m = int(self.slab_spin.value if margin is None else margin)
        return axis, max(0, i - m), min(shape[axis], i + m + 1), i

    def _layer_values(self, layer):
        """Label values of the layer: all of them (numpy), or those seen so far (big layer:
        the current slice at first, then what Find / repair read)."""
        if not _is_lazy_layer(layer):
            vol, _ = self._volume(layer)
            return label_values(vol)
        known = self._known_values.get(layer)
        if known is None:
            x, _ = self._lazy_volume(layer)
            axis, lo, hi, _ = self._slab(layer, x.shape, margin=0)
            key = tuple(slice(lo, hi) if d == axis else slice(None) for d in range(x.ndim))
            known = set(label_values(np.asarray(x[key])))
            self._known_values[layer] = known
        return sorted(known)

    def _add_known_values(self, layer, values):
        known = self._known_values.setdefault(layer, set())
        before = len(known)
        known.update(values)
        if len(known) != before and layer is self.layer:
            self._refresh_labels()

    # --- label importance list ----------------------------------------------------------------

    def order(self):
        """The label order in the list, most important first."""
        return [self.order_list.item(i).data(VALUE_ROLE) for i in range(self.order_list.count())]

    def locked(self):
        if not self._locked_supported:
            return []
        return [self.order_list.item(i).data(VALUE_ROLE) for i in range(self.order_list.count())
                if self.order_list.item(i).checkState() == Qt.CheckState.Checked]

    def _label_names(self, layer):
        names = {}
        feats = getattr(layer, "features", None)
        if feats is not None and len(feats) and "index" in feats and "name" in feats:
            for i, n in zip(feats["index"], feats["name"]):
                names[i.item() if hasattr(i, "item") else i] = str(n)
        return names

    def _label_color(self, layer, value):
        if isinstance(layer, Labels):
            try:
                c = np.asarray(layer.get_color(value), float)
                if c.size >= 3 and (c.size < 4 or c[3] > 0):
                    return c
            except Exception:
                pass
            return None
        return None

    def _refresh_labels(self):
        layer = self.layer
        self.order_list.blockSignals(True)
        try:
            same = layer is not None and layer is self._list_layer
            previous = self.order() if same else []
            locked = set(self.locked()) if same else set()
            self._list_layer = layer
            self.order_list.clear()
            if layer is None:
                return
            try:
                values = self._layer_values(layer)
            except Exception as exc:  # not something the core can read
                show_error(f"wellcomposed: cannot read the labels of {layer.name!r}: {exc}")
                return
            stored = layer.metadata.get(META, {}).get("order") if isinstance(
                layer.metadata.get(META), dict) else None
            base = [v for v in (previous or stored or []) if v in values]
            order = base + [v for v in _default_order(values) if v not in base]
            if not base:
                order = _default_order(values)
            stored_locked = (layer.metadata.get(META) or {}).get("locked") or []
            locked = (locked | set(stored_locked)) & set(values)
            names = self._label_names(layer)
            for v in order:
                text = f"{v}" + (f"  {names[v]}" if v in names else
                                 ("  background" if v == 0 else ""))
                item = QListWidgetItem(text)
                item.setData(VALUE_ROLE, v)
                flags = (Qt.ItemFlag.ItemIsEnabled | Qt.ItemFlag.ItemIsSelectable
                         | Qt.ItemFlag.ItemIsDragEnabled)
                if self._locked_supported:
                    flags |= Qt.ItemFlag.ItemIsUserCheckable
                item.setFlags(flags)
                if self._locked_supported:
                    item.setCheckState(Qt.CheckState.Checked if v in locked
                                       else Qt.CheckState.Unchecked)
                color = self._label_color(layer, v)
                pix = QPixmap(14, 14)
                if color is None:
                    pix.fill(QColor(0, 0, 0, 0))
                else:
                    pix.fill(QColor.fromRgbF(*[float(x) for x in color[:3]], 1.0))
                item.setIcon(QIcon(pix))
                self.order_list.addItem(item)
        finally:
            self.order_list.blockSignals(False)
        self._store_order()

    def _on_order_changed(self, *args):
        self._store_order()

    def _store_order(self):
        layer = self.layer
        if layer is None or not self.order_list.count():
            return
        meta = layer.metadata.get(META)
        if not isinstance(meta, dict):
            meta = {}
            layer.metadata[META] = meta
        meta["order"] = self.order()
        if self._locked_supported:
            meta["locked"] = self.locked()

    # --- find ---------------------------------------------------------------------------------

    def find(self):
        """Find the critical configurations and show them as a Points layer."""
        layer = self.layer
        if layer is None:
            show_warning("wellcomposed: pick a Labels layer first.")
            return None
        if _is_lazy_layer(layer):
            return self._find_lazy(layer)
        t0 = time.perf_counter()
        try:
            vol, lead = self._volume(layer)
            values = label_values(vol)
            sites = label_sites(vol, values, binary=_is_binary(values))
        except Exception as exc:
            show_error(f"wellcomposed: cannot find the critical configurations: {exc}")
            return None
        coords = sites.coords
        if lead:
            coords = np.concatenate([np.tile(np.asarray(lead, float), (len(coords), 1)),
                                     coords], axis=1)
        self._show_points(layer, coords, sites)
        self._sites = sites
        self._site_index = -1
        per_label = ", ".join(f"{v}: {c1}+{c2}" for v, (c1, c2) in sites.per_label.items())
        when = f" (time point {lead})" if lead else ""
        self.find_summary.setText(
            f"{len(sites)} critical configurations{when}: {sites.n_c1} C1, {sites.n_c2} C2 "
            f"(magenta C1, cyan C2). Per label (C1+C2): {per_label}. "
            f"[{time.perf_counter() - t0:.2f} s]")
        self._update_buttons()
        return sites

    def _show_points(self, layer, coords, sites):
        import pandas as pd

        n = len(coords)
        ndim = layer.ndim
        coords = coords.reshape(n, ndim)
        features = pd.DataFrame({
            "kind": pd.Categorical(sites.kind, categories=["C1", "C2"]),
            "labels": sites.labels.astype(str) if n else np.empty(0, str),
            "axis": sites.axis,
        })
        colors = np.empty((n, 4), np.float32)
        is_c1 = sites.kind == "C1"
        colors[is_c1] = KIND_COLORS["C1"]
        colors[~is_c1] = KIND_COLORS["C2"]
        size = 1.0 if n < 20000 else 0.6
        name = f"critical configurations [{layer.name}]"
        pts = self._points_layer
        if pts is None or pts not in self.viewer.layers or pts.ndim != ndim:
            if pts is not None and pts in self.viewer.layers:
                self.viewer.layers.remove(pts)
            pts = Points(
                coords, ndim=ndim, name=name, features=features,
                face_color=colors if n else "magenta",  # no points: napari wants one colour
                border_width=0, size=size, symbol="disc", scale=layer.scale,
                translate=layer.translate, rotate=layer.rotate, shear=layer.shear,
                affine=layer.affine, projection_mode="none", blending="translucent_no_depth",
                metadata={ROLE: "sites", "source": layer.name},
            )
            self._points_layer = self.viewer.add_layer(pts)
            # keep the picker on the labels layer (adding a layer selects it)
            self.viewer.layers.selection.active = layer
        else:
            pts.name = name
            pts.scale, pts.translate = layer.scale, layer.translate
            pts.data = coords
            pts.features = features
            if n:
                pts.face_color = colors
            pts.size = size
            pts.refresh()

    def step(self, delta):
        """Centre the view on the next (+1) / previous (-1) configuration, moving the slice."""
        pts = self._points_layer
        if pts is None or pts not in self.viewer.layers or not len(pts.data):
            return None
        self._site_index = (self._site_index + delta) % len(pts.data)
        i = self._site_index
        world = np.asarray(pts.data_to_world(pts.data[i]), float)
        dims = self.viewer.dims
        point = list(dims.point)
        offset = len(point) - len(world)
        for d, w in enumerate(world):
            point[offset + d] = float(w)
        dims.point = point
        # the slice snaps to the dims grid; the camera centres on the exact position
        exact = list(point)
        for d, w in enumerate(world):
            exact[offset + d] = float(w)
        scene = getattr(self.viewer, "scene", None)  # napari >= 0.9: viewer.scene.camera
        camera = scene.camera if scene is not None and hasattr(scene, "camera") \
            else self.viewer.camera
        camera.center = tuple(exact[d] for d in dims.displayed)
        pts.selected_data = {i}
        f = pts.features.iloc[i]
        self.find_summary.setText(
            self.find_summary.text().split("  ▸")[0]
            + f"  ▸ #{i + 1}/{len(pts.data)}: {f['kind']} of labels {f['labels']}"
            + (f", axis {int(f['axis'])}" if f["kind"] == "C1" else "")
            + f" at index {tuple(float(x) for x in pts.data[i])}")
        return world

    # --- preview (worker thread) --------------------------------------------------------------

    @property
    def busy(self):
        return self._job is not None

    def _layer_to_start(self):
        """The current layer if a run may start on it: None (with a warning) without a layer,
        None while a run is going."""
        if self.layer is None:
            show_warning("wellcomposed: pick a Labels layer first.")
            return None
        return None if self._job is not None else self.layer

    def preview(self):
        """Start the repair of the current layer in a worker thread; returns the worker."""
        layer = self._layer_to_start()
        if layer is None:
            return None
        if _is_lazy_layer(layer):
            path = self._ask_store_path(layer)
            return self.repair_to_zarr(path) if path else None
        try:
            vol, lead = self._volume(layer, copy=True)
            values = label_values(vol)
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None
        order = [v for v in self.order() if v in values]
        order += [v for v in _default_order(values) if v not in order]
        locked = [v for v in self.locked() if v in values]
        binary = _is_binary(values) and order == _default_order(values) and not locked
        self._drop_preview()
        job = _Job(layer=layer, data_ref=layer.data, volume=vol, lead=lead, values=values,
                   order=order, locked=locked, binary=binary,
                   method=self.method_combo.value,
                   seed=None if self.random_seed.value else int(self.seed_spin.value),
                   preserve_topology=self._preserve_topology())
        self._job = job
        self._store_order()
        self.progress.value = 0
        self.summary.setText("Repairing…")
        return self._start_worker(job, self._compute, self._on_result, self._on_error)

    def _preserve_topology(self):
        """The option as it applies to the chosen method (ignored by paper and exact)."""
        return bool(self.preserve_topology.value) and self.method_combo.value in TOPOLOGY_METHODS

    def _compute(self, job):
        relay = self._relay

        def progress(done, total):
            relay.progressed.emit(int(done), int(max(total, 1)))
            return not job.cancel.is_set()

        kwargs = {"preserve_topology": True} if job.preserve_topology else {}
        if job.binary:
            return wc.repair(job.volume, seed=job.seed, method=job.method, progress=progress,
                             **kwargs)
        if job.locked:
            kwargs["locked"] = job.locked
        return wc.repair_labels(job.volume, order=job.order, seed=job.seed, method=job.method,
                                progress=progress, **kwargs)

    def _on_progress(self, done, total):
        if self._job is not None:
            self.progress.value = int(1000 * min(1.0, done / max(total, 1)))

    def cancel(self):
        """Ask the running repair to stop (between two batches)."""
        if self._job is not None:
            self._job.cancel.set()
            self.summary.setText("Cancelling…")

    def _check_stale(self, job):
        """None if ``job``'s input is still what the layer holds, else the reason."""
        layer = job.layer
        if job.stale:
            return job.stale
        if layer not in self.viewer.layers:
            return f"layer {layer.name!r} was removed"
        if layer.data is not job.data_ref:
            return f"the data of {layer.name!r} were replaced"
        try:
            current = np.asarray(layer.data[job.lead] if job.lead else layer.data)
        except Exception:
            return f"the data of {layer.name!r} cannot be read any more"
        if current.shape != job.volume.shape or not np.array_equal(current, job.volume):
            return f"the data of {layer.name!r} changed"
        return None

    def _on_error(self, job, exc):
        if self._job is job:
            self._job = None
        if isinstance(exc, wc.RepairCancelled):
            if job.stale:
                show_warning(f"wellcomposed: repair result dropped: {job.stale}.")
                self.summary.setText(f"Result dropped: {job.stale}.")
            else:
                show_info("wellcomposed: repair cancelled; the layer is unchanged.")
                self.summary.setText("Cancelled; the layer is unchanged.")
        else:
            show_error(f"wellcomposed: repair failed: {exc}")
            self.summary.setText(f"Repair failed: {exc}")
        self.progress.value = 0
        self._update_buttons()

    def _on_result(self, job, result):
        if self._job is job:
            self._job = None
        job.result = result
        reason = self._check_stale(job)
        if reason:
            show_warning(f"wellcomposed: repair result dropped: {reason}.")
            self.summary.setText(f"Result dropped: {reason}.")
            self._update_buttons()
            return
        self._preview = job
        self._show_preview(job)
        self.progress.value = 1000
        self._update_buttons()

    def _on_finished(self, job):
        if self._job is job:  # neither returned nor errored (should not happen)
            self._job = None
        self._worker = None
        self._update_buttons()

    def _show_preview(self, job):
        result, layer = job.result, job.layer
        changed = result.changed
        idx = np.nonzero(changed)
        new = result.image[idx]
        old = job.volume[idx]
        values = sorted(set(job.values) | set(np.unique(new).tolist()))
        if job.binary or len(values) <= 2 or len(values) > 255:
            codes = changed.astype(np.uint8)
            cmap = {None: (0, 0, 0, 0), 0: (0, 0, 0, 0), 1: YELLOW}
        else:
            codes = np.zeros(changed.shape, np.uint8)
            pos = np.searchsorted(np.asarray(values), new)
            codes[idx] = (pos + 1).astype(np.uint8)
            cmap = {None: (0, 0, 0, 0), 0: (0, 0, 0, 0)}
            for k, v in enumerate(values):
                c = self._label_color(layer, v)
                cmap[k + 1] = tuple(c[:3]) + (1.0,) if c is not None else (0.85, 0.85, 0.85, 1.0)
        n = layer.ndim
        k = n - changed.ndim  # a 4D layer: the preview is 3D, on the spatial axes
        kw = dict(scale=layer.scale[k:], translate=layer.translate[k:])
        name = f"changed voxels [{layer.name}]"
        colormap = DirectLabelColormap(color_dict=cmap)
        if self._preview_layer is not None and self._preview_layer in self.viewer.layers:
            self._preview_layer.data = codes
            self._preview_layer.colormap = colormap
            self._preview_layer.name = name
        else:
            self._preview_layer = self.viewer.add_labels(
                codes, name=name, colormap=colormap, opacity=1.0,
                metadata={ROLE: "preview", "source": layer.name}, **kw)
            self.viewer.layers.selection.active = layer
        # voxels changed per label: gained / lost
        gained = {v: int(c) for v, c in zip(*np.unique(new, return_counts=True))}
        lost = {v: int(c) for v, c in zip(*np.unique(old, return_counts=True))}
        per = ", ".join(
            f"{v}: +{gained.get(v, 0)}/−{lost.get(v, 0)}" for v in job.order
            if gained.get(v, 0) or lost.get(v, 0))
        s = result.stats
        mode = (("binary (foreground grows)" if s.method in LAZY_METHODS else "binary")
                if job.binary else "multi-label")
        kept = ", topology preserved" if job.preserve_topology else ""
        order = "" if job.binary else f", order {list(s.order or job.order)}"
        lock = f", locked {job.locked}" if job.locked else ""
        when = f" Time point {job.lead} only (4D layer)." if job.lead else ""
        self.summary.setText(
            f"Preview ({mode}): {s.changed} voxels changed ({per or 'none'}); "
            f"{s.found} configurations found, {s.created} created and eliminated; "
            f"method {s.method}{kept}, seed {s.seed}{order}{lock}; {s.seconds:.2f} s.{when} "
            f"Accept to write into {layer.name!r}, Discard to drop.")

    # --- big (dask / zarr) layers: Find and repair to zarr, in the worker -----------------------

    def _compute_kwargs(self, job, pool, progress=True):
        """dask.compute keywords of a job: local threads on our own pool (so that a cancelled
        run can wait for its running tasks), and per-compute callbacks (cancel; progress)."""
        relay = self._relay
        emit = (lambda d, t: relay.progressed.emit(d, t)) if progress else None
        return dict(scheduler="threads", pool=pool, callbacks=_DaskProgress(job, emit).callbacks)

    def _start_lazy(self, job, func, text):
        self._job = job
        self.progress.value = 0
        (self.find_summary if job.kind == "find" else self.summary).setText(text)
        return self._start_worker(job, func, self._on_lazy_result, self._on_lazy_error)

    def _start_worker(self, job, func, on_result, on_error):
        """Run ``func(job)`` in a napari worker; results and errors come back tagged with job."""
        worker = create_worker(func, job, _start_thread=False,
                               _connect={"errored": lambda exc, job=job: on_error(job, exc)})
        worker.returned.connect(lambda result, job=job: on_result(job, result))
        worker.finished.connect(lambda job=job: self._on_finished(job))
        self._worker = worker
        self._update_buttons()
        worker.start()
        return worker

    def _find_lazy(self, layer):
        """Find on a big layer: the slab around the current slice, or the whole volume."""
        if self._job is not None:
            return None
        try:
            x, lead = self._lazy_volume(layer)
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None
        whole = bool(self.whole_volume.value)
        job = _LazyJob(layer=layer, data_ref=layer.data, kind="find", x=x, lead=lead,
                       whole=whole, cap=int(self.points_cap))
        if not whole:
            job.region = self._slab(layer, x.shape)
        return self._start_lazy(job, self._compute_find, "Searching the whole volume…" if whole
                                else "Searching the slab…")

    def _compute_find(self, job):
        relay = self._relay
        with ThreadPoolExecutor(os.cpu_count() or 1) as pool:
            kw = self._compute_kwargs(job, pool, progress=False)  # progress: per batch
            if job.whole:
                return lazy_sites(job.x, cap=job.cap, cancelled=job.cancel.is_set,
                                  progress=lambda i, n: relay.progressed.emit(i, n), **kw)
            axis, lo, hi, _ = job.region
            x = job.x
            blo = tuple(lo if d == axis else 0 for d in range(x.ndim))
            bhi = tuple(hi if d == axis else x.shape[d] for d in range(x.ndim))
            return region_sites(x, blo, bhi, **kw)

    def _default_store_path(self, layer):
        root = _store_root(layer.data)
        folder = os.path.dirname(root) if root else os.getcwd()
        stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in layer.name) or "labels"
        return os.path.join(folder, f"{stem}_wellcomposed.zarr")

    def _ask_store_path(self, layer):
        """Ask where to write the repaired zarr store (a new directory); None if cancelled."""
        path, _ = QFileDialog.getSaveFileName(
            self, "Repair to a new zarr store", self._default_store_path(layer),
            "zarr store (*.zarr)", options=QFileDialog.Option.DontConfirmOverwrite)
        if not path:
            return None
        if not os.path.splitext(path)[1]:
            path += ".zarr"
        return path

    def repair_to_zarr(self, path):
        """Repair the big layer block by block into a new zarr store at ``path`` (in the
        worker), then add it as a new Labels layer. The layer itself is never written."""
        layer = self._layer_to_start()
        if layer is None:
            return None
        method = self.method_combo.value
        if method not in LAZY_METHODS:
            show_error(
                f"wellcomposed: method {method!r} cannot repair a big layer block by block: the "
                f"chunked repair needs monotone changes; choose {' or '.join(LAZY_METHODS)}.")
            return None
        try:
            from wellcomposed import chunked  # noqa: F401  (needs dask and zarr)
            import zarr  # noqa: F401
        except ImportError as exc:
            show_error(f"wellcomposed: the repair to zarr needs dask and zarr: {exc}")
            return None
        path = os.path.abspath(os.path.expanduser(str(path)))
        real = os.path.realpath(path)
        root = _store_root(layer.data)
        if root is not None and (real == root or real.startswith(root + os.sep)
                                 or root.startswith(real + os.sep)):
            show_error(f"wellcomposed: {path} is (or holds) the store of {layer.name!r}; the "
                       "repair never writes into its input: choose a new directory.")
            return None
        existed = os.path.exists(path)
        if existed and (not os.path.isdir(path) or os.listdir(path)):
            show_error(f"wellcomposed: {path} exists and is not an empty directory; choose a new "
                       "path for the repaired store.")
            return None
        try:
            x, lead = self._lazy_volume(layer)
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None
        self._store_order()
        job = _LazyJob(layer=layer, data_ref=layer.data, kind="repair", x=x, lead=lead,
                       seed=None if self.random_seed.value else int(self.seed_spin.value),
                       method=method, order=self.order(), locked=self.locked(), path=path,
                       existed=existed)
        return self._start_lazy(job, self._compute_repair,
                                f"Repairing block by block into {path}…")

    def _remove_store(self, job):
        if job.path and os.path.isdir(job.path):
            shutil.rmtree(job.path, ignore_errors=True)
            if job.existed:
                os.makedirs(job.path, exist_ok=True)

    def _compute_repair(self, job):
        from wellcomposed import chunked

        relay = self._relay
        pool = ThreadPoolExecutor(os.cpu_count() or 1)
        try:
            # every label present (the order must list them all; binary or not): one read
            values = lazy_values(job.x, cancelled=job.cancel.is_set,
                                 progress=lambda i, n: relay.progressed.emit(
                                     int(50 * i / max(n, 1)), 1000),
                                 scheduler="threads", pool=pool)
            order = [v for v in job.order if v in values]
            order += [v for v in _default_order(values) if v not in order]
            locked = [v for v in job.locked if v in values]
            binary = _is_binary(values) and order == _default_order(values) and not locked
            kw = self._compute_kwargs(job, pool)
            t0 = time.perf_counter()
            if binary:
                z, info = chunked.repair_chunked(job.x, seed=job.seed, method=job.method,
                                                 store=job.path, return_info=True, **kw)
            else:
                z, info = chunked.repair_labels_chunked(
                    job.x, order=order, locked=locked, seed=job.seed, method=job.method,
                    store=job.path, return_info=True, **kw)
            return dict(store=z, info=info, values=values, order=order, locked=locked,
                        binary=binary, seconds=time.perf_counter() - t0)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)  # no task still writing
            self._remove_store(job)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _lazy_stale(self, job):
        if job.stale:
            return job.stale
        if job.layer not in self.viewer.layers:
            return f"layer {job.layer.name!r} was removed"
        if job.layer.data is not job.data_ref:
            return f"the data of {job.layer.name!r} were replaced"
        return None

    def _on_lazy_error(self, job, exc):
        if self._job is job:
            self._job = None
        what = "Find" if job.kind == "find" else "repair to zarr"
        line = self.find_summary if job.kind == "find" else self.summary
        if isinstance(exc, wc.RepairCancelled):
            tail = "" if job.kind == "find" else " nothing was kept (the partial store is removed)"
            if job.stale:
                show_warning(f"wellcomposed: {what} dropped: {job.stale};{tail}.")
                line.setText(f"{what} dropped: {job.stale}.")
            else:
                show_info(f"wellcomposed: {what} cancelled;{tail or ' nothing shown'}.")
                line.setText(f"{what} cancelled.")
        else:
            show_error(f"wellcomposed: {what} failed: {exc}")
            line.setText(f"{what} failed: {exc}")
        self.progress.value = 0
        self._update_buttons()

    def _on_lazy_result(self, job, result):
        if self._job is job:
            self._job = None
        reason = self._lazy_stale(job)
        if reason:
            if job.kind == "repair":
                self._remove_store(job)
            show_warning(f"wellcomposed: result dropped: {reason}.")
            (self.find_summary if job.kind == "find" else self.summary).setText(
                f"Result dropped: {reason}.")
            self._update_buttons()
            return
        if job.kind == "find":
            self._show_lazy_find(job, result)
        else:
            self._show_lazy_repair(job, result)
        self.progress.value = 1000
        self._update_buttons()

    def _show_lazy_find(self, job, result):
        layer = job.layer
        if job.whole:
            sites, values = result.sites, result.values
            n1, n2, per = result.n_c1, result.n_c2, result.per_label
            chunks = tuple(int(c[0]) for c in job.x.chunks)
            where = f"in the whole volume ({result.blocks} blocks of {chunks})"
            if result.capped:
                where += (f"; showing the first {len(sites):,} points (in block order, cap "
                          f"{job.cap:,})")
        else:
            sites, values = result
            n1, n2, per = sites.n_c1, sites.n_c2, sites.per_label
            axis, lo, hi, i = job.region
            m = int(self.slab_spin.value)
            where = (f"in the slab {lo}–{hi - 1} of axis {axis} (slice {i} ± {m}; tick 'whole "
                     "volume' to search everything)")
        coords = np.asarray(sites.coords, float).reshape(-1, job.x.ndim)
        if job.lead:
            coords = np.concatenate([np.tile(np.asarray(job.lead, float), (len(coords), 1)),
                                     coords], axis=1)
        self._show_points(layer, coords, sites)
        self._sites = sites
        self._site_index = -1
        self._add_known_values(layer, values)
        per_label = ", ".join(f"{v}: {c1}+{c2}" for v, (c1, c2) in per.items())
        when = f" (time point {job.lead})" if job.lead else ""
        self.find_summary.setText(
            f"{n1 + n2} critical configurations {where}{when}: {n1} C1, {n2} C2 (magenta C1, "
            f"cyan C2). Per label (C1+C2): {per_label}. "
            f"[{time.perf_counter() - job.t0:.2f} s]")
        self._find_counts = (n1, n2)

    def _show_lazy_repair(self, job, result):
        import zarr

        layer, info = job.layer, result["info"]
        self._add_known_values(layer, result["values"])
        store = zarr.open_array(job.path, mode="r+")
        k = layer.ndim - job.x.ndim
        meta = {"order": list(result["order"]), "locked": list(result["locked"]),
                "source": layer.name, "store": job.path,
                "last_repair": {"seed": info.seed, "method": job.method,
                                "chunks": list(info.chunks), "halo": info.halo,
                                "changed": info.changed_phase1 + info.changed_seams}}
        name = f"{layer.name} (well-composed)"
        new = self.viewer.add_labels(store, name=name, scale=layer.scale[k:],
                                     translate=layer.translate[k:], metadata={META: meta})
        self.viewer.layers.selection.active = layer
        self._repaired_layer = new
        mode = "binary (foreground grows)" if result["binary"] else "multi-label"
        order = "" if result["binary"] else f", order {list(result['order'])}"
        lock = f", locked {result['locked']}" if result["locked"] else ""
        when = f" Time point {job.lead} only (4D layer)." if job.lead else ""
        self.summary.setText(
            f"Repaired to {job.path} ({mode}): {info.changed_phase1 + info.changed_seams} voxels "
            f"changed ({info.changed_phase1} in the blocks, {info.changed_seams} at the seams, "
            f"{info.found_seams} seam configurations, {info.rounds} seam rounds); method "
            f"{job.method}, seed {info.seed}, chunks {tuple(info.chunks)}{order}{lock}; "
            f"{result['seconds']:.2f} s.{when} Added as layer {name!r}; {layer.name!r} is "
            "untouched.")

    # --- topology before / after ------------------------------------------------------------

    def _selected_label(self, job):
        """The label picked in the importance list; for a binary layer, the foreground."""
        if job.binary:
            return None
        item = self.order_list.currentItem()
        value = item.data(VALUE_ROLE) if item is not None else job.order[0]
        return value if value in job.values else job.order[0]

    def show_topology(self):
        """Topology of one label before / after the preview, and its two surfaces."""
        job = self._preview
        if job is None:
            show_warning("wellcomposed: preview a repair first.")
            return None
        from wellcomposed.topology import label_surface

        label = self._selected_label(job)
        before = job.volume != 0 if label is None else job.volume == label
        after = job.result.image != 0 if label is None else job.result.image == label
        t_before = wc.topology(before)[True]
        t_after = wc.topology(after)[True]
        layer = job.layer
        k = layer.ndim - before.ndim
        kw = dict(scale=layer.scale[k:], translate=layer.translate[k:])
        name = "foreground" if label is None else f"label {label}"
        added = []
        for when, mask, colour in (("before", before, "gray"), ("after", after, "yellow")):
            verts, faces = label_surface(mask)
            if len(faces) == 0:
                continue
            title = f"surface {when} [{name} of {layer.name}]"
            for old in [ly for ly in self.viewer.layers if ly.name == title]:
                self.viewer.layers.remove(old)
            added.append(self.viewer.add_surface(
                (verts, faces), name=title, colormap=colour, opacity=0.6, visible=True,
                metadata={ROLE: "surface", "source": layer.name}, **kw))

        def describe(t):
            return (f"{t.b0} components, {t.b1} tunnels, {t.b2} cavities, Euler {t.euler}; "
                    f"surface {'a closed 2-manifold' if t.closed_manifold else 'NOT a manifold'}"
                    f" of genus {t.genus}")

        self.topology_summary.setText(
            f"Topology of {name}: before — {describe(t_before)}. After — {describe(t_after)}. "
            "Surfaces added as layers (3D view: Ctrl+Y).")
        self._topology = (label, t_before, t_after)
        return added

    # --- accept / discard / undo --------------------------------------------------------------

    def _drop_preview(self):
        self._preview = None
        pl = self._preview_layer
        self._preview_layer = None
        if pl is not None and pl in self.viewer.layers:
            self.viewer.layers.remove(pl)

    def discard(self):
        """Drop the preview; the layer is untouched."""
        had = self._preview is not None
        self._drop_preview()
        if had:
            self.summary.setText("Preview discarded.")
        self._update_buttons()

    def accept(self):
        """Write the previewed repair into the layer as one undoable step."""
        job = self._preview
        if job is None:
            return False
        reason = self._check_stale(job)
        if reason:
            show_warning(f"wellcomposed: preview not applied: {reason}.")
            self.discard()
            return False
        layer = job.layer
        idx = np.nonzero(job.result.changed)
        values = job.result.image[idx]
        lead = tuple(np.full(len(idx[0]), i, np.intp) for i in job.lead)
        full = lead + idx
        try:
            if isinstance(layer, Labels):
                with layer.block_history():
                    layer.data_setitem(full, values)
                self._undo = (layer, "history", None)
            else:  # Image layers have no history: keep the previous values
                old = np.array(layer.data[full], copy=True)
                layer.data[full] = values
                layer.refresh()
                self._undo = (layer, "values", (full, old))
        except Exception as exc:
            show_error(f"wellcomposed: cannot write into {layer.name!r}: {exc}")
            return False
        meta = layer.metadata.get(META)
        if not isinstance(meta, dict):
            meta = layer.metadata[META] = {}
        meta["order"] = list(job.result.stats.order or job.order)
        meta["last_repair"] = {"seed": job.result.stats.seed, "method": job.result.stats.method,
                               "changed": job.result.stats.changed}
        self._drop_preview()
        pts = self._points_layer
        if pts is not None and pts in self.viewer.layers:
            self.viewer.layers.remove(pts)
        self._points_layer = None
        self.summary.setText(
            f"Accepted: {job.result.stats.changed} voxels written into {layer.name!r} "
            f"(seed {job.result.stats.seed}). Ctrl+Z on the layer or 'Undo accept' restores it.")
        self.find_summary.setText("")
        self._refresh_labels()
        self._update_buttons()
        return True

    def undo(self):
        """Undo the last Accept."""
        if self._undo is None:
            return
        layer, kind, payload = self._undo
        self._undo = None
        if kind == "history":
            layer.undo()
        else:
            full, old = payload
            layer.data[full] = old
            layer.refresh()
        self.summary.setText(f"Accept undone: {layer.name!r} restored.")
        self._refresh_labels()
        self._update_buttons()

    # --- state --------------------------------------------------------------------------------

    def _update_buttons(self):
        busy = self._job is not None
        has_layer = self.layer is not None
        has_pts = self._points_layer is not None and self._points_layer in self.viewer.layers \
            and len(self._points_layer.data) > 0
        for w in (self.find_button, self.preview_button, self.layer_combo):
            w.enabled = has_layer and not busy
        lazy = _is_lazy_layer(self.layer)
        self.big_form.native.setVisible(lazy)
        self.whole_volume.enabled = self.slab_spin.enabled = not busy
        self.preview_button.text = "Repair to zarr…" if lazy else "Preview repair"
        self.preview_button.tooltip = (
            "Big layer: repair block by block (chunked repair, method paper or greedy) into a "
            "new zarr store, added as a new layer; this layer is never written." if lazy
            else "")
        self.layer_combo.enabled = not busy
        self.method_combo.enabled = not busy
        self.preserve_topology.enabled = (not busy and not lazy
                                          and self.method_combo.value in TOPOLOGY_METHODS)
        self.order_list.setEnabled(not busy)
        self.cancel_button.enabled = busy
        self.prev_button.enabled = has_pts
        self.next_button.enabled = has_pts
        self.accept_button.enabled = self._preview is not None and not busy
        self.discard_button.enabled = self._preview is not None and not busy
        self.undo_button.enabled = self._undo is not None and not busy
        self.surface_button.enabled = self._preview is not None and not busy
