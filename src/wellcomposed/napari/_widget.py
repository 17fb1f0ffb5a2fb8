"""The dock widget "Well-composed repair": layout, and wiring between napari and the session.

The state and every action live in :class:`._model.Session` (no Qt); this module only builds the
form, wires buttons to session methods and session events to widgets, and adds the napari
layers (:mod:`._layers`). Find and Preview run in a thread (:mod:`._workers`) with progress and
Cancel; big (dask / zarr) layers are handled by the mixin :mod:`._lazy_widget` with the jobs of
:mod:`._lazy`. The label table is :mod:`._label_table`.
"""

from __future__ import annotations

import time
import numpy as np
from magicgui.widgets import (
    CheckBox,
    ComboBox,
    Container,
    FloatSpinBox,
    ProgressBar,
    PushButton,
    SpinBox,
)
from napari.layers import Image, Labels
from napari.utils.notifications import show_error, show_info, show_warning
from qtpy.QtCore import QEvent, QObject, QTimer
from qtpy.QtWidgets import QHBoxLayout, QLabel, QVBoxLayout, QWidget
from superqt import QElidingLabel

import wellcomposed as wc

from ._io import META
from ._label_table import VALUE_ROLE, LabelTableWidget
from ._layers import (
    NEXT_TURN_MS,
    ROLE,
    add_layer,
    current_layer,
    finish_add,
    label_color,
    label_names,
    points_layer,
    preview_codes,
    preview_layer,
    real,
    transform_kwargs,
)
from ._lazy import LAZY_METHODS, POINTS_CAP
from ._lazy_widget import BigLayers
from ._model import KEEP_LABELS_METHODS, STALE_HINT, TOPOLOGY_METHODS, Session
from ._sites import is_lazy, label_values, site_features
from ._surface_export import SURFACE_FILTERS, SurfaceJob, add_surface_layer
from ._workers import JobRunner, Warmer

EXPORT_TEXT = "Export surface of the selected label…"
TOPOLOGY_TEXT = "Topology and surfaces of the selected label (before / after)"
EXPORT_TIP = ("The selected label's surface (closed, outward-oriented; marching cubes in the "
              "background) as a Surface layer in the image's world coordinates, then a file "
              "(STL / PLY / OBJ / VTK / VTU). The label must be well-composed: Preview + Accept "
              "first.")
TOPOLOGY_TIP = ("Components, tunnels and cavities before and after the previewed repair, and the "
                "label's surface before and after as two Surface layers. Accept, then this "
                "button exports the repaired label's surface to a file.")

__all__ = ["RepairWidget", "is_candidate", "float_reason", "VALUE_ROLE"]

NEXT_KEY, PREV_KEY = "Alt-Right", "Alt-Left"


def float_reason(layer):
    """Why an Image layer of floats cannot be repaired as is (None for other layers)."""
    if isinstance(layer, Image) and not layer.metadata.get(ROLE) and \
            not getattr(layer, "rgb", False) and not getattr(layer, "multiscale", False) and \
            np.dtype(layer.data.dtype).kind == "f":
        return "float values: threshold it into a Labels layer first"
    return None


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


def _is_lazy_layer(layer):
    return layer is not None and is_lazy(layer.data)


class _Line(QElidingLabel):
    """An elided summary line whose tooltip always holds the full text."""

    def setText(self, text):
        super().setText(text)
        self.setToolTip(text)


class _CloseWatcher(QObject):
    """Calls ``callback`` when the viewer's main window closes."""

    def __init__(self, callback, parent=None):
        super().__init__(parent)
        self.callback = callback

    def eventFilter(self, obj, event):
        if event.type() == QEvent.Type.Close:
            self.callback()
        return False


class RepairWidget(BigLayers, QWidget):
    """Find critical configurations, preview the repair, reorder label importance, accept."""

    def __init__(self, napari_viewer, parent=None):
        super().__init__(parent)
        self.viewer = napari_viewer
        self.session = Session()
        self.runner = JobRunner(self)
        self._closed = False
        self._pending = None  # a job whose placeholder layer is being added (not started yet)
        self._layer_obj = None  # layer whose events we follow
        self._points_layer = None
        self._current_layer = None
        self._preview_layer = None
        self._site_index = -1
        self._topology = None  # (label, before, after) last shown by show_topology
        self._surface_job = None  # SurfaceJob running in the worker
        self._surface_layer = None  # the last Surface layer export_surface added
        self._repaired_layer = None  # last layer added by a repair to zarr
        self._find_counts = None  # (C1, C2) of the last Find
        self._known_values = {}  # big layers: id(layer) -> label values seen so far
        self.points_cap = POINTS_CAP
        self._connections = []  # (emitter, callback) to disconnect on close

        self._build()
        self._wire()
        self._refresh_choices()
        self._on_layer_changed(self.layer_combo.value)

        self.warmer = Warmer(self)
        self.warmer.ready.connect(self._on_ready)
        dtypes = [real(ly).data.dtype for ly in self.viewer.layers if is_candidate(real(ly))]
        if self.warmer.start(dtypes):
            self.status.setText("preparing… loading / compiling the kernels in the background "
                                "(the first time takes a few seconds)")
        else:
            self.status.setText("ready")

    # --- layout -----------------------------------------------------------------------------

    def _build(self):
        self.layer_combo = ComboBox(label="Layer", choices=self._layer_choices)
        self.method_combo = ComboBox(label="Method", choices=list(wc.METHODS))
        self.seed_spin = SpinBox(label="Seed", min=0, max=2**31 - 1, value=0)
        self.random_seed = CheckBox(text="new random seed each run", value=False)
        self.preserve_topology = CheckBox(text="preserve topology", value=False)
        self.preserve_topology.tooltip = (
            "greedy / minimal: flip only voxels whose change keeps every component, tunnel and "
            "cavity, next to the input, so thin structures are not cut (costs some savings)")
        self.keep_labels = CheckBox(text="keep every label in one piece", value=True)
        self.keep_labels.tooltip = ("Multi-label: the core's topology-keeping repair (no label "
                                    "split, no new cavity, where some repair achieves it)")
        self.keep_labels.visible = self.session.multilabel_option is not None
        self.form = Container(widgets=[self.layer_combo, self.method_combo, self.seed_spin,
                                       self.random_seed, self.preserve_topology,
                                       self.keep_labels])
        # float Image layers: why not usable, and a threshold
        self.float_note = QLabel("")
        self.float_note.setWordWrap(True)
        self.threshold_spin = FloatSpinBox(label="Threshold (>)", value=0.5, step=0.1,
                                           min=-1e12, max=1e12)
        self.threshold_button = PushButton(text="Make a Labels layer (values > threshold)")
        self.float_form = Container(widgets=[self.threshold_spin, self.threshold_button])
        # big (dask / zarr) layers only: what Find searches
        self.whole_volume = CheckBox(text="whole volume (block by block)", value=False)
        self.whole_volume.tooltip = (
            "Big layer: search every chunk in the worker (exact counts; at most "
            f"{POINTS_CAP:,} points shown). Unticked: only the slab around the current slice.")
        self.slab_spin = SpinBox(label="Slab ± (voxels)", min=0, max=100_000, value=8)
        self.slab_spin.tooltip = ("Big layer: Find reads the current slice ± this many voxels "
                                  "along the sliced axis (whole extent along the others).")
        self.big_form = Container(widgets=[self.whole_volume, self.slab_spin])

        # RAS layers (NIfTI): clinical planes
        self.axial_button = PushButton(text="Axial")
        self.coronal_button = PushButton(text="Coronal")
        self.sagittal_button = PushButton(text="Sagittal")
        for b in (self.axial_button, self.coronal_button, self.sagittal_button):
            b.tooltip = ("Show this plane of the scanner's RAS space, superior / anterior up, "
                         "the patient's right on the right (neurological convention)")
        self.view_row = Container(widgets=[self.axial_button, self.coronal_button,
                                           self.sagittal_button], layout="horizontal",
                                  labels=False)
        self.view_row.native.layout().setContentsMargins(0, 0, 0, 0)
        self.status = _Line("")
        self.find_button = PushButton(text="Find critical configurations")
        self.setMinimumWidth(520)
        self.cancel_button = PushButton(text="Cancel")
        self.progress = ProgressBar(min=0, max=1000, value=0, label="")
        self.find_summary = _Line("")
        self.prev_button = PushButton(text="◀ Previous")
        self.next_button = PushButton(text="Next ▶")
        self.prev_button.tooltip = f"Previous configuration ({PREV_KEY.replace('-', '+')})"
        self.next_button.tooltip = f"Next configuration ({NEXT_KEY.replace('-', '+')})"
        self.point_label = _Line("")
        self.point_label.setMinimumWidth(120)

        self.table = LabelTableWidget(self.session, self)
        self.order_view = self.table.view

        self.preview_button = PushButton(text="Preview repair")
        self.accept_button = PushButton(text="Accept")
        self.discard_button = PushButton(text="Discard")
        self.undo_button = PushButton(text="Undo accept")
        self.by_label = CheckBox(text="colour changed voxels by their new label", value=False)
        self.by_label.tooltip = ("Unticked: every changed voxel is yellow (the paper's colour), "
                                 "visible against any label colour.")
        self.summary = _Line("")
        # one button, two jobs: with a preview, topology and surfaces before / after; without
        # (after Accept, or on a layer as it is), the label's surface shown and saved to a file
        self.surface_button = PushButton(text=EXPORT_TEXT)
        self.topology_summary = _Line("")

        from qtpy.QtWidgets import QSizePolicy

        for lab in (self.status, self.find_summary, self.point_label, self.summary,
                    self.topology_summary):
            # elided lines: never widen the dock (full text in the tooltip)
            lab.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Fixed)
            lab.setMinimumWidth(40)
        for lab in (self.find_summary, self.summary, self.topology_summary):
            lab.setWordWrap(True)  # two lines, the end elided
            lab.setFixedHeight(2 * lab.fontMetrics().lineSpacing() + 4)
        self.float_note.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        title = QLabel("<b>Label importance</b> (1 = most important; drag or Ctrl+↑/↓)")
        title.setWordWrap(True)
        title.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        layout = QVBoxLayout(self)
        layout.setSpacing(3)
        layout.addWidget(self.form.native)
        layout.addWidget(self.float_note)
        layout.addWidget(self.float_form.native)
        layout.addWidget(self.big_form.native)
        layout.addWidget(self.view_row.native)
        layout.addWidget(self.status)
        row = QHBoxLayout()
        row.addWidget(self.find_button.native, 1)
        row.addWidget(self.cancel_button.native)
        layout.addLayout(row)
        layout.addWidget(self.progress.native)
        layout.addWidget(self.find_summary)
        row = QHBoxLayout()
        row.addWidget(self.prev_button.native)
        row.addWidget(self.next_button.native)
        row.addWidget(self.point_label, 1)
        layout.addLayout(row)
        layout.addWidget(title)
        layout.addWidget(self.table, 1)
        row = QHBoxLayout()
        for b in (self.preview_button, self.accept_button, self.discard_button,
                  self.undo_button):
            row.addWidget(b.native)
        layout.addLayout(row)
        layout.addWidget(self.by_label.native)
        layout.addWidget(self.summary)
        layout.addWidget(self.surface_button.native)
        layout.addWidget(self.topology_summary)

    def _wire(self):
        self.find_button.changed.connect(self.find)
        self.prev_button.changed.connect(lambda: self.step(-1))
        self.next_button.changed.connect(lambda: self.step(+1))
        self.preview_button.changed.connect(self.preview)
        self.cancel_button.changed.connect(self.cancel)
        self.accept_button.changed.connect(self.accept)
        self.discard_button.changed.connect(self.discard)
        self.undo_button.changed.connect(self.undo)
        self.surface_button.changed.connect(self._on_surface_button)
        self.threshold_button.changed.connect(self.threshold)
        self.axial_button.changed.connect(lambda: self.orient("axial"))
        self.coronal_button.changed.connect(lambda: self.orient("coronal"))
        self.sagittal_button.changed.connect(lambda: self.orient("sagittal"))
        self.layer_combo.changed.connect(self._on_layer_changed)
        self.method_combo.changed.connect(lambda v: self._set(method=v))
        self.seed_spin.changed.connect(lambda v: self._set(seed=int(v)))
        self.random_seed.changed.connect(lambda v: self._set(random_seed=bool(v)))
        self.preserve_topology.changed.connect(lambda v: self._set(preserve_topology=bool(v)))
        self.keep_labels.changed.connect(lambda v: self._set(keep_labels=bool(v)))
        self.by_label.changed.connect(self._redraw_preview)
        self.session.changed.connect(self._on_session)

        layers = self.viewer.layers
        self._connect(layers.events.inserted, self._on_layers_inserted)
        self._connect(layers.events.removed, self._on_layers_removed)
        self._connect(layers.events.reordered, self._refresh_choices)
        for layer in layers:
            self._connect(layer.events.name, self._refresh_choices)
        self.viewer.bind_key(NEXT_KEY, lambda v: self.step(+1), overwrite=True)
        self.viewer.bind_key(PREV_KEY, lambda v: self.step(-1), overwrite=True)
        self._values_timer = QTimer(self)
        self._values_timer.setSingleShot(True)
        self._values_timer.setInterval(150)
        self._values_timer.timeout.connect(self._refresh_values)
        self._watcher = _CloseWatcher(self.close_session, self)
        self._watched = None
        runner, conns = self.runner, self._connections
        self.destroyed.connect(lambda *a: _teardown(runner, conns))

    def _connect(self, emitter, callback):
        emitter.connect(callback)
        self._connections.append((emitter, callback))

    def _set(self, **changes):
        self.session.set_settings(**changes)
        self._update_buttons()

    # --- closing ------------------------------------------------------------------------------

    def close_session(self):
        """Cancel and wait for running jobs, disconnect from the viewer (closing / removal)."""
        if self._closed:
            return
        self._closed = True
        job, self._pending = self._pending, None
        if job is not None:  # never started: nothing will set it done
            job.cancel.set()
            job.done.set()
        job = self.session.job
        if job is not None and job.stale is None:
            job.stale = "the widget was closed"
        self.runner.shutdown()
        _teardown(self.runner, self._connections)
        for key in (NEXT_KEY, PREV_KEY):
            try:
                self.viewer.bind_key(key, None)
            except Exception:
                pass
        self.table.model.disconnect_session()
        try:
            self.session.changed.disconnect(self._on_session)
        except Exception:
            pass
        if self._layer_obj is not None:
            self._follow(self._layer_obj, False)
            self._layer_obj = None

    def closeEvent(self, event):
        self.close_session()
        super().closeEvent(event)

    def event(self, event):
        # napari's remove_dock_widget takes the widget out of its dock (parent None) first
        if event.type() == QEvent.Type.ParentChange and self.parent() is None \
                and getattr(self, "_docked", False):
            self.close_session()
        if event.type() == QEvent.Type.ParentChange and self.parent() is not None:
            self._docked = True
            top = self.window()  # the viewer's main window: close_session when it closes
            if top is not self and top is not self._watched:
                top.installEventFilter(self._watcher)
                self._watched = top
        return super().event(event)

    # --- warm-up ------------------------------------------------------------------------------

    def _on_ready(self, seconds, error):
        if self._closed:
            return
        if error:
            self.status.setText(f"kernels not prepared ({error}); they load on first use")
        else:
            self.status.setText(f"ready (kernels prepared in {seconds:.1f} s)")
        import os

        where = os.environ.get("NUMBA_CACHE_DIR") or "__pycache__ next to the package"
        self.status.setToolTip(f"{self.status.text()}; numba cache: {where}")

    @property
    def ready(self):
        return Warmer.is_ready()

    # --- layer picker -------------------------------------------------------------------------

    def _layer_choices(self, _widget=None):
        out = []
        for layer in self.viewer.layers:
            layer = real(layer)
            if is_candidate(layer):
                out.append((layer.name, layer))
            elif float_reason(layer):
                out.append((f"{layer.name}  (float: threshold first)", layer))
        return out

    def _refresh_choices(self, event=None):
        self.layer_combo.reset_choices()
        if self.layer_combo.value is None:
            usable = [c for c in self._layer_choices() if is_candidate(c[1])]
            if usable:
                self.layer_combo.value = usable[-1][1]

    def _on_layers_inserted(self, event):
        self._connect(event.value.events.name, self._refresh_choices)
        self._refresh_choices()

    def _on_layers_removed(self, event):
        layer = real(event.value)
        try:
            layer.events.name.disconnect(self._refresh_choices)
        except (TypeError, ValueError, RuntimeError):
            pass
        if layer is self._points_layer:
            self._points_layer = None
        if layer is self._current_layer:
            self._current_layer = None
        if layer is self._preview_layer:
            self._preview_layer = None
            if self.session.discard():
                self.summary.setText("Preview removed.")
        job = self.session.job
        if job is not None and job.layer is layer:
            self.session.drop_job(f"layer {layer.name!r} was removed")
            self._start_pending()
        if layer is self.session.layer or layer is self._layer_obj:
            self._follow(layer, False)
            self._layer_obj = None
            self.session.layer_removed(layer)
            self._remove_derived()
        else:
            self.session.layer_removed(layer)
        self._refresh_choices()
        self._update_buttons()

    @property
    def layer(self):
        """The layer being worked on (None if none, or a float layer)."""
        layer = real(self.layer_combo.value)
        return layer if layer is not None and is_candidate(layer) else None

    def _follow(self, layer, on):
        # "data": replaced; "paint": painted / data_setitem (NOT "set_data": that is slicing)
        for name in ("data", "paint", "features", "colormap"):
            emitter = getattr(layer.events, name, None)
            if emitter is None:
                continue
            cb = (self._on_layer_edited if name in ("data", "paint")
                  else self._on_names_changed)
            try:
                emitter.connect(cb) if on else emitter.disconnect(cb)
            except (TypeError, ValueError, RuntimeError):
                pass

    def _on_layer_changed(self, layer=None):
        if self._closed:
            return
        layer = real(layer)
        old = self._layer_obj
        if old is not None and old is not layer:
            self._follow(old, False)
        usable = layer if layer is not None and is_candidate(layer) else None
        reason = float_reason(layer) if layer is not None else None
        self.float_note.setText(f"{layer.name!r} cannot be used as is: {reason}."
                                if reason else "")
        self.float_note.setVisible(bool(reason))
        self.float_form.native.setVisible(bool(reason))
        if reason:
            self._suggest_threshold(layer)
        if usable is not old:
            self._layer_obj = usable
            if usable is not None:
                self._follow(usable, True)
                Warmer.want(usable.data.dtype)  # its kernels next, if still warming up
            self._remove_derived()
            self._find_counts = None
            self.find_summary.setText("")
            self.summary.setText("")
            self.point_label.setText("")
        try:
            values = self._layer_values(usable) if usable is not None else []
        except Exception as exc:  # not something the core can read
            show_error(f"wellcomposed: cannot read the labels of {usable.name!r}: {exc}")
            values = []
        self.session.set_layer(usable, values, names=self._names(usable),
                               colors=self._colors(usable, values))
        self._update_buttons()

    def _names(self, layer):
        if layer is None:
            return {}
        names = label_names(layer)
        return names

    def _colors(self, layer, values):
        if layer is None:
            return {}
        out = {}
        for v in values:
            c = label_color(layer, v)
            if c is not None:
                out[v] = c
        return out

    def _on_names_changed(self, event=None):
        layer = self._layer_obj
        if layer is None or self._closed:
            return
        self.session.set_names(self._names(layer), self._colors(layer, self.session.order()))

    def _on_layer_edited(self, event=None):
        if self._closed:
            return
        layer = self._layer_obj
        if layer is None:
            return
        self.session.data_changed(f"the data of {layer.name!r} changed")
        self._known_values.pop(id(layer), None)
        self._values_timer.start()  # new labels painted: refresh the list (debounced)

    def _refresh_values(self):
        layer = self._layer_obj
        if layer is None or self._closed or self.session.busy:
            return
        try:
            values = self._layer_values(layer)
        except Exception:
            return
        self.session.set_values(values, names=self._names(layer),
                                colors=self._colors(layer, values))

    def _suggest_threshold(self, layer):
        try:
            data = np.asarray(layer.data)
            lo, hi = float(np.nanmin(data)), float(np.nanmax(data))
        except Exception:
            return
        self.threshold_spin.value = 0.5 if 0.0 <= lo and hi <= 1.0 else (lo + hi) / 2

    def threshold(self):
        """Add ``layer > threshold`` of the selected float Image layer as a Labels layer."""
        layer = real(self.layer_combo.value)
        if layer is None or not float_reason(layer):
            return None
        t = float(self.threshold_spin.value)
        mask = (np.asarray(layer.data) > t).astype(np.uint8)
        new = real(self.viewer.add_labels(
            mask, name=f"{layer.name} > {t:g}",
            metadata={META: dict(layer.metadata.get(META) or {})}, **transform_kwargs(layer)))
        self.layer_combo.value = new
        return new

    # --- clinical planes -----------------------------------------------------------------------

    def _camera(self):
        scene = getattr(self.viewer, "scene", None)  # napari >= 0.9: viewer.scene.camera
        return scene.camera if scene is not None and hasattr(scene, "camera") \
            else self.viewer.camera

    def orient(self, plane):
        """Show the axial / coronal / sagittal plane of RAS world coordinates (world axes
        x = R, y = A, z = S are the last three viewer axes), superior / anterior up."""
        dims = self.viewer.dims
        n = dims.ndim
        if n < 3:
            return None
        off = n - 3
        x, y, z = off, off + 1, off + 2
        sliced, rows, cols = {"axial": (z, y, x), "coronal": (y, z, x),
                              "sagittal": (x, z, y)}[plane]
        dims.order = tuple(range(off)) + (sliced, rows, cols)
        if dims.ndisplay != 2:
            dims.ndisplay = 2
        cam = self._camera()
        try:
            cam.orientation2d = ("up", "right")
        except Exception:  # older napari: no orientation
            pass
        self.viewer.reset_view()
        return dims.order

    # --- the volume worked on -----------------------------------------------------------------

    def _lead_index(self, layer):
        """Indices of the leading axes (time...) at the current dims point, for >3D layers."""
        n_lead = layer.ndim - 3
        if n_lead <= 0:
            return ()
        world = np.asarray(self.viewer.dims.point, float)[-layer.ndim:]
        data = np.asarray(layer.world_to_data(world), float)
        idx = []
        for d in range(n_lead):
            i = int(np.round(data[d]))
            idx.append(int(np.clip(i, 0, layer.data.shape[d] - 1)))
        return tuple(idx)

    def _layer_values(self, layer):
        """Label values of the layer: all (numpy), or those seen so far (big layer)."""
        if not _is_lazy_layer(layer):
            lead = self._lead_index(layer)
            return label_values(np.asarray(layer.data[lead] if lead else layer.data))
        known = self._known_values.get(id(layer))
        if known is None:
            x, _ = self._lazy_volume(layer)
            axis, lo, hi, _ = self._slab(layer, x.shape, margin=0)
            key = tuple(slice(lo, hi) if d == axis else slice(None) for d in range(x.ndim))
            known = set(label_values(np.asarray(x[key])))
            self._known_values[id(layer)] = known
        return sorted(known)

    # --- label order (kept for scripts and tests) ---------------------------------------------

    def order(self):
        """The label order, most important first."""
        return self.session.order()

    def locked(self):
        return self.session.locked()

    @property
    def order_list(self):
        """The label table's view (rows in importance order unless sorted)."""
        return self.order_view

    # --- jobs ---------------------------------------------------------------------------------

    @property
    def busy(self):
        return self.session.busy

    @property
    def _job(self):
        return self.session.job

    @property
    def _preview(self):
        return self.session.preview

    def _start(self, job, text, line, placeholder=None):
        """Run ``job`` in the worker. First ``placeholder()`` may add the layer its result
        goes to (empty), so that showing the result only sets that layer's data: adding a
        napari layer costs ~70-150 ms of the GUI thread, which at the end of a job came on
        top of showing the result. It is added before the worker starts: while the worker
        runs, the same work took 3-5× longer (the worker's threads hold the cores and, between
        kernels, the GIL).

        ``placeholder()`` gives the steps of that (a generator): the layer is made in one
        event-loop turn, added to the viewer in the next one, napari's visuals and layer
        controls of it made in the two after (:func:`._layers.add_layer`), then the worker starts,
        so that no single turn holds the event loop for all of it (the first Find / Preview of
        a layer blocked it 120-270 ms in one go)."""
        self.progress.value = 0
        line.setText(text)
        self._update_buttons()
        job.placeholder = None
        steps = None
        if placeholder is not None:
            try:
                steps = placeholder()
            except Exception:  # pragma: no cover - the result adds its layer anyway
                steps = None
        self._step_placeholder(job, steps)
        return job

    def _step_placeholder(self, job, steps):
        """One step of the placeholder layer's steps per event-loop turn, then the worker."""
        if self._closed:  # closed between two turns: the job never runs
            job.cancel.set()
            job.done.set()
            return
        if steps is not None and self.session.job is job and not job.cancel.is_set():
            try:
                next(steps)
            except StopIteration as done:
                job.placeholder = done.value
            except Exception:  # pragma: no cover - the result adds its layer anyway
                pass
            else:
                self._pending = job
                # 1 ms, not 0: Qt runs zero-delay timers back to back, before timers already
                # due (a heartbeat, repaints), so the steps were one block of the event loop
                QTimer.singleShot(NEXT_TURN_MS, lambda: self._pending is job
                                  and self._step_placeholder(job, steps))
                return
        self._pending = None
        # a job cancelled meanwhile (its layer removed...) runs too: it stops at once and its
        # end goes the usual way (the session drops it, the placeholder goes)
        self.runner.start(job, self._on_job_done, self._on_job_progress)

    def _start_pending(self):
        """Start at once a job still adding its placeholder (it was cancelled or dropped)."""
        job, self._pending = self._pending, None
        if job is not None and not self._closed:
            self.runner.start(job, self._on_job_done, self._on_job_progress)

    def _placeholder_points(self, layer):
        """Steps (a generator) adding an empty "critical configurations" layer for the
        running Find; it gives the layer (None if the layer of the last Find is there: its
        points stay shown until the new ones come)."""
        pts = self._points_layer
        if pts is not None and pts in self.viewer.layers and pts.ndim == layer.ndim:
            return None
        made = points_layer(self.viewer, layer, np.empty((0, layer.ndim)), None,
                            existing=pts, add=False)
        yield  # the layer is made; it is added in the next turn
        if layer not in self.viewer.layers:
            return None
        self._points_layer = add_layer(self.viewer, made, rest="caller")
        yield  # napari's visuals of it, then its layer controls, one turn each
        while finish_add(made):
            yield
        return self._points_layer

    def _placeholder_preview(self, layer, job):
        """Steps (a generator) adding an empty changed-voxels layer for the running Preview;
        it gives the layer (None if one is there)."""
        pl = self._preview_layer
        if pl is not None and pl in self.viewer.layers and pl.ndim == job.volume.ndim:
            return None
        nothing = tuple(np.empty(0, np.intp) for _ in job.volume.shape)
        # one voxel: napari slices, uploads and thumbnails a tiny array for the empty layer
        # (the volume-sized codes come with the result, and are sliced then anyway)
        codes, cmap = preview_codes((1,) * job.volume.ndim, nothing, np.empty(0, np.uint8),
                                    [], {})
        made = preview_layer(self.viewer, layer, codes, cmap,
                             f"{self._preview_name(layer)} (repairing…)", existing=pl,
                             add=False)
        yield  # the layer is made; it is added in the next turn
        if layer not in self.viewer.layers:
            return None
        self._preview_layer = add_layer(self.viewer, made, rest="caller")
        yield  # napari's visuals of it, then its layer controls, one turn each
        while finish_add(made):
            yield
        return self._preview_layer

    def _drop_placeholder(self, job):
        """A job that gave nothing: remove the empty layer added for it."""
        ly = getattr(job, "placeholder", None)
        job.placeholder = None
        if ly is None:
            return
        for attr in ("_points_layer", "_preview_layer"):
            if getattr(self, attr) is ly:
                setattr(self, attr, None)
        if ly in self.viewer.layers:
            self.viewer.layers.remove(ly)

    def _on_job_progress(self, job, done, total):
        if self.session.job is job:
            self.progress.value = int(1000 * min(1.0, done / max(total, 1)))

    def cancel(self):
        """Ask the running job to stop (between two batches)."""
        job = self.session.job
        if job is not None:
            job.cancel.set()
            self._start_pending()
            (self.find_summary if "find" in job.kind else self.summary).setText("Cancelling…")

    def _ready_layer(self):
        """The layer a run may start on: None (and a warning) if none is picked, None while a
        run goes."""
        layer = self.layer
        if layer is None:
            show_warning("wellcomposed: pick a Labels layer first.")
            return None
        return None if self.session.busy else layer

    def _begin(self, start, lazy):
        """What Find and Preview share: the layer picked, not busy, big layers to ``lazy``;
        else ``start(lead)`` makes the session's job. Returns the job (None if not)."""
        layer = self._ready_layer()
        if layer is None:
            return None
        if _is_lazy_layer(layer):
            return lazy(layer)
        try:
            return start(self._lead_index(layer))
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None

    def find(self):
        """Start Find on the current layer in the worker; returns the job (None if not)."""
        job = self._begin(self.session.start_find, self._find_lazy)
        if job is None or job.kind != "find":
            return job
        n = len(self.session.labels)
        return self._start(job, f"Finding the critical configurations of {n} labels…",
                           self.find_summary, lambda: self._placeholder_points(job.layer))

    def _preview_lazy(self, layer):
        path = self._ask_store_path(layer)
        return self.repair_to_zarr(path) if path else None

    def preview(self):
        """Start the repair of the current layer in the worker; returns the job."""
        job = self._begin(self.session.start_preview, self._preview_lazy)
        if job is None or job.kind != "preview":
            return job
        job.display = (bool(self.by_label.value), self._colors_now())
        return self._start(job, "Repairing…", self.summary,
                           lambda: self._placeholder_preview(job.layer, job))

    def _on_job_done(self, job, result, error):
        if self._closed:
            return
        status, detail = self.session.finish(job, result, error)
        what = {"find": "Find", "preview": "repair", "lazy-find": "Find",
                "lazy-repair": "repair to zarr"}[job.kind]
        line = self.find_summary if "find" in job.kind else self.summary
        if status == "ok":
            if job.kind == "find":
                self._show_find(job, detail)
            elif job.kind == "preview":
                self._show_preview()
            elif job.kind == "lazy-find":
                self._show_lazy_find(job, detail)
            else:
                self._show_lazy_repair(job, detail)
            self.progress.value = 1000
        else:
            self._drop_placeholder(job)
            if job.kind == "lazy-repair":
                job.remove_store()
            tail = (" nothing was kept (the partial store is removed)"
                    if job.kind == "lazy-repair" else "")
            if status == "dropped":
                show_warning(f"wellcomposed: {what} result dropped: {detail};{tail}.")
                line.setText(f"Result dropped: {detail}.")
            elif status == "cancelled":
                show_info(f"wellcomposed: {what} cancelled;"
                          f"{tail or ' the layer is unchanged'}.")
                line.setText(f"{what[0].upper() + what[1:]} cancelled; the layer is unchanged.")
            else:
                show_error(f"wellcomposed: {what} failed: {detail}")
                line.setText(f"{what} failed: {detail}")
            self.progress.value = 0
        self._update_buttons()

    # --- find: points -------------------------------------------------------------------------

    def _features(self, sites):
        return site_features(sites)

    def _show_points(self, layer, coords, sites, features=None, colors=None):
        if features is None:
            features = self._features(sites)
        self._points_layer = points_layer(self.viewer, layer, coords, features, colors=colors,
                                          existing=self._points_layer)
        self._site_index = -1
        self.point_label.setText("")
        if self._current_layer is not None and self._current_layer in self.viewer.layers:
            self.viewer.layers.remove(self._current_layer)
        self._current_layer = None
        self.viewer.layers.selection.active = layer  # keep the picker's layer selected

    def _show_find(self, job, sites_record):
        r = sites_record.result
        sites = r.sites
        coords = sites.coords
        if job.lead:
            coords = np.concatenate([np.tile(np.asarray(job.lead, float), (len(coords), 1)),
                                     coords], axis=1)
        self._show_points(job.layer, coords, sites, r.features, r.colors)
        self._find_counts = (sites.n_c1, sites.n_c2)
        with_sites = sum(1 for c in sites.per_label.values() if c[0] + c[1])
        when = f" (time point {job.lead})" if job.lead else ""
        self.find_summary.setText(
            f"{len(sites)} critical configurations{when}: {sites.n_c1} C1, {sites.n_c2} C2 "
            f"(magenta C1, cyan C2); {with_sites} of {len(r.values)} labels have some "
            f"(per label: C1 / C2 columns). [{time.perf_counter() - job.t0:.2f} s]")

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
        camera = self._camera()
        camera.center = tuple(point[d] for d in dims.displayed)
        pts.selected_data = {i}
        layer = self.session.layer or self.layer
        if layer is not None:
            self._current_layer = current_layer(self.viewer, layer, pts.data[i],
                                                existing=self._current_layer)
            self.viewer.layers.selection.active = layer
        f = pts.features.iloc[i]
        labels = [v for v in str(f["labels"]).split(",") if v != ""]
        names = self.session.describe_labels([_parse(v) for v in labels])
        index = tuple(int(x) if float(x).is_integer() else float(x) for x in pts.data[i])
        where = ", ".join(f"{w:.1f}" for w in world[-3:])
        text = (f"#{i + 1}/{len(pts.data)} {f['kind']}"
                + (f" (axis {int(f['axis'])})" if f["kind"] == "C1" else "")
                + f" of {names} at voxel {index}, world ({where})")
        self.point_label.setText(text)
        self.point_label.setToolTip(text)
        return world

    # --- preview ------------------------------------------------------------------------------

    def _colors_now(self):
        return {e.value: e.color for e in self.session.labels if e.color is not None}

    def _preview_name(self, layer, stale=None):
        name = f"changed voxels [{layer.name}]"
        return f"{name} ({STALE_HINT})" if stale else name

    def _redraw_preview(self, *args):
        if self.session.preview is not None:
            self._show_preview(summary=False)

    def _show_preview(self, summary=True):
        p = self.session.preview
        job, out = p.job, p.outcome
        layer = job.layer
        by_label = bool(self.by_label.value) and not p.params.binary
        colors = self._colors_now()
        if out.codes is not None and out.by_label == by_label and (
                not by_label or job.display[1] == colors):
            # made by the worker with the same colouring (on the GUI thread: 40-90 ms)
            codes, cmap = out.codes, out.cmap
        else:  # the colouring was changed since the click (or a job without display)
            values = sorted(set(self.session.order()) | set(np.unique(out.new_values).tolist()))
            codes, cmap = preview_codes(job.volume.shape, out.changed_index, out.new_values,
                                        values, colors, by_label=by_label)
        self._preview_layer = preview_layer(self.viewer, layer, codes, cmap,
                                            self._preview_name(layer, self.session.preview_stale),
                                            existing=self._preview_layer)
        self.viewer.layers.selection.active = layer
        if summary:
            self.summary.setText(self._preview_text())
            self.summary.setToolTip(self.summary.text())

    def _preview_text(self):
        p = self.session.preview
        s, params, job = p.outcome.result.stats, p.params, p.job
        mode = (("binary (foreground grows)" if s.method in LAZY_METHODS else "binary")
                if params.binary else "multi-label")
        kept = ", topology preserved" if params.preserve_topology else ""
        order = "" if params.binary else f", order {list(s.order or params.order)}"
        lock = f", locked {list(params.locked)}" if params.locked else ""
        when = f" Time point {job.lead} only (4D layer)." if job.lead else ""
        g, lo = p.outcome.gained, p.outcome.lost
        most = sorted(set(g) | set(lo), key=lambda v: -(g.get(v, 0) + lo.get(v, 0)))[:3]
        top = "; ".join(f"{self.session.title(v)} +{g.get(v, 0)}/−{lo.get(v, 0)}" for v in most)
        return (f"Preview ({mode}): {p.outcome.critical} critical configurations repaired, "
                f"{s.changed} voxels changed"
                + self._splits_text(s, params)  # first: the summary line may be cut off
                + (f"; most changed: {top}" if top and not params.binary else "")
                + f"; method {s.method}{kept}, seed {s.seed}{order}{lock}; "
                f"{s.seconds:.2f} s.{when} Accept writes it into {job.layer.name!r}.")

    def _splits_text(self, stats, params):
        """Where the topology-keeping repair could not keep a label whole (issue 14)."""
        if not params.keep_labels:
            return ""
        breaks = getattr(stats, "topology_breaks", None) or {}
        if not breaks:
            return "; every label kept in one piece"
        names = [self.session.title(v) for v in sorted(breaks, key=lambda v: -len(breaks[v]))]
        more = f", {len(names) - 3} more" if len(names) > 3 else ""
        return (f"; {len(names)} label{'s' if len(names) != 1 else ''} may be split: "
                + ", ".join(names[:3]) + more)

    # --- session events -----------------------------------------------------------------------

    def _on_session(self, what):
        if self._closed:
            return
        if what == "stale":
            self._show_staleness()
        elif what == "sites" and self.session.sites is not None and self.session.sites.invalid:
            text = self.find_summary.text()
            if text and "out of date" not in text:
                self.find_summary.setText(f"(out of date: {self.session.sites.invalid}; Find "
                                          f"again) {text}")
        if what in ("busy", "stale", "labels", "settings", "preview", "layer"):
            self._update_buttons()

    def _show_staleness(self):
        p = self.session.preview
        if p is None:
            return
        reason = self.session.preview_stale
        pl = self._preview_layer
        if pl is not None and pl in self.viewer.layers:
            pl.name = self._preview_name(p.job.layer, reason)
        if reason:
            self.summary.setText(f"{STALE_HINT[0].upper()}{STALE_HINT[1:]} ({reason}); Accept "
                                 "is disabled.")
        else:
            self.summary.setText(self._preview_text())
        self.summary.setToolTip(self.summary.text())
        self._update_buttons()

    # --- topology before / after --------------------------------------------------------------

    def _selected_label(self, p):
        """The label picked in the table; for a binary layer, the foreground."""
        if p.params.binary:
            return None
        value = self.table.selected_value()
        order = list(p.params.order)
        return value if value in order else order[0]

    def show_topology(self):
        """Topology of one label before / after the preview, and its two surfaces."""
        p = self.session.preview
        if p is None:
            show_warning("wellcomposed: preview a repair first.")
            return None
        from wellcomposed.topology import label_surface

        label = self._selected_label(p)
        vol, image = p.job.volume, p.outcome.result.image
        before = vol != 0 if label is None else vol == label
        after = image != 0 if label is None else image == label
        t_before = wc.topology(before)[True]
        t_after = wc.topology(after)[True]
        layer = p.job.layer
        kw = transform_kwargs(layer, before.ndim)
        name = "foreground" if label is None else f"label {self.session.title(label)}"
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
        self.topology_summary.setToolTip(self.topology_summary.text())
        self._topology = (label, t_before, t_after)
        return added

    # --- surface export (after Accept, or of the layer as it is) ------------------------------

    def _on_surface_button(self):
        if self.session.preview is not None:
            return self.show_topology()
        return self.export_surface()

    def _surface_layer_ok(self):
        layer = self.layer
        return isinstance(layer, Labels) and layer.ndim == 3

    def _export_label(self, layer):
        """The label picked in the table, else the most important one."""
        value = self.table.selected_value()
        order = self.order()
        if value in order:
            return value
        return order[0] if order else None

    def export_surface(self, path=None, *, overwrite=None):
        """Make the selected label's surface in the worker, show it, then save it.

        ``path``: where to save (default: ask with a save dialog once the surface is made;
        ``False``: only show it). ``overwrite``: whether to replace an existing file (default:
        ask). Returns the job (None if not started).
        """
        layer = self.layer
        if layer is None or self._surface_job is not None or self.session.busy:
            return None
        if not self._surface_layer_ok():
            show_warning(f"wellcomposed: a surface needs a 3D Labels layer; {layer.name!r} is "
                         "not one.")
            return None
        label = self._export_label(layer)
        if label is None:
            show_warning(f"wellcomposed: {layer.name!r} has no label to make a surface of.")
            return None
        try:
            job = SurfaceJob(layer, label)
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None
        job.path, job.overwrite = path, overwrite
        self._surface_job = job
        self.topology_summary.setText(f"Making the surface of {self.session.title(label)}…")
        self._update_buttons()
        self.runner.start(job, self._on_surface_done)
        return job

    def _ask_surface_path(self, layer, label):
        from qtpy.QtWidgets import QFileDialog

        src = (layer.metadata.get(META) or {}).get("path") if isinstance(
            layer.metadata.get(META), dict) else None
        stem = f"{layer.name}_label{label}.stl"
        if src:
            import os

            stem = os.path.join(os.path.dirname(str(src)), stem)
        path, _ = QFileDialog.getSaveFileName(
            self, "Save the surface", stem, SURFACE_FILTERS,
            options=QFileDialog.Option.DontConfirmOverwrite)  # asked below, with the reason
        return path or None

    def _confirm_overwrite(self, path):
        from qtpy.QtWidgets import QMessageBox

        answer = QMessageBox.question(
            self, "Replace the file?", f"{path} exists. Replace it?",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
            QMessageBox.StandardButton.No)
        return answer == QMessageBox.StandardButton.Yes

    def _on_surface_done(self, job, result, error):
        self._surface_job = None
        if self._closed:
            return
        layer, label = job.layer, job.label
        title = self.session.title(label)
        line = self.topology_summary
        self._update_buttons()
        if error is not None:
            if isinstance(error, wc.NotWellComposedError):
                text = (f"No surface: label {title} of {layer.name!r} is not well-composed "
                        f"(critical configurations: its surface would not be a closed manifold)."
                        " Preview repair + Accept first, then export.")
                show_warning(f"wellcomposed: {text}")
            else:
                text = f"Surface failed: {error}"
                show_error(f"wellcomposed: {text}")
            line.setText(text)
            line.setToolTip(f"{text}\n{error}")
            return
        shown, saved = result
        if layer not in self.viewer.layers:
            line.setText(f"Surface dropped: {layer.name!r} was removed.")
            return
        self._surface_layer = None
        for old in [ly for ly in self.viewer.layers
                    if ly.metadata.get(META, {}) == {"label": label, "source": layer.name}]:
            self.viewer.layers.remove(old)
        self._surface_layer = add_surface_layer(self.viewer, layer, label, surface=shown)
        self.viewer.layers.selection.active = layer
        text = (f"Surface of {title}: {len(shown.faces):,} triangles, shown as "
                f"{self._surface_layer.name!r} (3D view: Ctrl+Y)")
        path = job.path if job.path is not None else self._ask_surface_path(layer, label)
        if path:
            import os

            path = str(path)
            force = False
            if os.path.exists(path):
                force = job.overwrite if job.overwrite is not None \
                    else self._confirm_overwrite(path)
            if os.path.exists(path) and not force:
                text += f"; not saved: {path} exists (not replaced)."
            else:
                try:
                    wc.write_surface(path, saved, force=force)
                    text += f"; saved to {path}."
                except Exception as exc:
                    show_error(f"wellcomposed: cannot save the surface: {exc}")
                    text += f"; not saved: {exc}"
        else:
            text += "; not saved."
        line.setText(text)
        line.setToolTip(text)

    # --- accept / discard / undo --------------------------------------------------------------

    def _remove_derived(self, points=True):
        for attr in (("_preview_layer", "_points_layer", "_current_layer") if points
                     else ("_preview_layer",)):
            ly = getattr(self, attr)
            setattr(self, attr, None)
            if ly is not None and ly in self.viewer.layers:
                self.viewer.layers.remove(ly)

    def discard(self):
        """Drop the preview; the layer is untouched."""
        had = self.session.discard()
        self._remove_derived(points=False)
        if had:
            self.summary.setText("Preview discarded.")
        self._update_buttons()

    def accept(self):
        """Write the previewed repair into the layer as one undoable step (refused, with the
        reason, if the preview is out of date)."""
        p = self.session.preview
        if p is None:
            return False
        reason = self.session.check_accept()
        if reason:
            show_warning(f"wellcomposed: preview not applied: {reason}.")
            self.summary.setText(f"Not applied: {reason}.")
            self._update_buttons()
            return False
        layer = p.job.layer
        try:
            n = self.session.accept()
        except Exception as exc:
            show_error(f"wellcomposed: cannot write into {layer.name!r}: {exc}")
            return False
        self._remove_derived()
        self.summary.setText(
            f"Accepted: {n} voxels written into {layer.name!r} (seed {p.params.seed}). Ctrl+Z "
            "on the layer or 'Undo accept' restores it.")
        self.find_summary.setText("")
        self.point_label.setText("")
        self._find_counts = None
        self._update_buttons()
        return True

    def undo(self):
        """Undo the last Accept."""
        layer = self.session.undo()
        if layer is None:
            return
        self.summary.setText(f"Accept undone: {layer.name!r} restored.")
        self._update_buttons()

    # --- state --------------------------------------------------------------------------------

    def _update_buttons(self):
        if self._closed:
            return
        s = self.session
        busy = s.busy
        has_layer = self.layer is not None
        has_pts = self._points_layer is not None and self._points_layer in self.viewer.layers \
            and len(self._points_layer.data) > 0
        lazy = _is_lazy_layer(self.layer)
        self.find_button.enabled = has_layer and not busy
        self.preview_button.enabled = has_layer and not busy
        self.big_form.native.setVisible(lazy)
        ras = self.layer is not None and isinstance(self.layer.metadata.get(META), dict) and \
            self.layer.metadata[META].get("world") == "RAS mm"
        self.view_row.native.setVisible(ras)
        self.whole_volume.enabled = self.slab_spin.enabled = not busy
        self.preview_button.text = "Repair to zarr…" if lazy else "Preview repair"
        self.preview_button.tooltip = (
            "Big layer: repair block by block (chunked repair, method paper or greedy) into a "
            "new zarr store, added as a new layer; this layer is never written." if lazy
            else "Repair a copy in the background; the layer is untouched until Accept")
        self.layer_combo.enabled = not busy
        self.method_combo.enabled = not busy
        self.seed_spin.enabled = not busy and not self.random_seed.value
        self.preserve_topology.enabled = (not busy and not lazy
                                          and self.method_combo.value in TOPOLOGY_METHODS)
        self.keep_labels.enabled = (not busy and not lazy
                                    and self.method_combo.value in KEEP_LABELS_METHODS)
        self.table.setEnabled(not busy)
        self.cancel_button.enabled = busy
        self.prev_button.enabled = has_pts
        self.next_button.enabled = has_pts
        has_preview = s.preview is not None
        self.accept_button.enabled = s.can_accept
        stale = s.preview_stale
        self.accept_button.tooltip = (f"Disabled: {stale} ({STALE_HINT})" if stale else
                                      "Write the preview into the layer (one undoable step)")
        self.discard_button.enabled = has_preview and not busy
        self.undo_button.enabled = s.can_undo and not busy
        surfacing = self._surface_job is not None
        self.surface_button.text = TOPOLOGY_TEXT if has_preview else EXPORT_TEXT
        self.surface_button.tooltip = TOPOLOGY_TIP if has_preview else EXPORT_TIP
        self.surface_button.enabled = (has_preview or (has_layer and not lazy
                                                       and self._surface_layer_ok())) \
            and not busy and not surfacing
        self.by_label.enabled = has_preview and not s.preview.params.binary if has_preview \
            else True

def _parse(text):
    try:
        return int(text)
    except ValueError:
        return text


def _teardown(runner, connections):
    """Disconnect the widget from the viewer's events and stop its jobs (safe to repeat)."""
    try:
        runner._closed = True
        for job in list(runner._threads):
            job.cancel.set()
    except RuntimeError:
        pass
    while connections:
        emitter, callback = connections.pop()
        try:
            emitter.disconnect(callback)
        except Exception:
            pass
