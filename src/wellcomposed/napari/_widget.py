"""The dock widget "Well-composed repair": layout, and wiring between napari and the session.

The state and every action live in :class:`._model.Session` (no Qt); this module only builds the
form, wires buttons to session methods and session events to widgets. The pieces:

- :mod:`._model` the session (layer, data token, parameters, label order, sites, preview, the
  current point), :mod:`._jobs` its Find / Preview jobs, :mod:`._warmup` the kernel warm-up;
- :mod:`._label_table` the label table; :mod:`._text` every summary line (pure functions);
- :mod:`._layer_picker` which layers can be used and what is read from them;
- :mod:`._result_layers` the points / current point / changed-voxels layers, with the
  placeholders; :mod:`._launcher` starts a job after its placeholder; :mod:`._workers` the
  threads; :mod:`._navigation` Previous / Next;
- :mod:`._surface_ui` the surface / topology button; :mod:`._lazy_widget` (a mixin) and
  :mod:`._lazy` big (dask / zarr) layers.

Where the results are shown (``_show_find``, ``_show_points``, ``_show_preview``) and where a job
starts (``_start``) stay here, in the "jobs" and "find" / "preview" sections below.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager

import numpy as np
from napari.utils.notifications import show_error, show_info, show_warning
from qtpy.QtCore import QEvent, QObject, Qt, QTimer
from qtpy.QtGui import QKeySequence

try:
    from qtpy.QtGui import QShortcut
except ImportError:  # pragma: no cover - Qt5
    from qtpy.QtWidgets import QShortcut


from ._io import META
from ._label_table import VALUE_ROLE
from ._launcher import JobLauncher
from ._layer_follow import FollowsLayer
from ._layout import NEXT_KEY, PREV_KEY, RepairLayout
from ._layer_picker import float_reason, is_candidate, is_lazy_layer  # noqa: F401
from ._layers import NEXT_TURN_MS, preview_codes, real
from ._lazy import POINTS_CAP
from ._lazy_widget import BigLayers
from ._model import KEEP_LABELS_METHODS, STALE_HINT, TOPOLOGY_METHODS, Session
from ._navigation import camera, describe_point, go_to_point, plane_order
from ._result_layers import ResultLayers
from ._sites import site_features
from ._surface_ui import SurfaceController
from ._text import accepted_text, find_text, job_end, preview_name, preview_text, stale_text
from ._workers import JobRunner, Warmer

__all__ = ["RepairWidget", "is_candidate", "float_reason", "VALUE_ROLE"]

_is_lazy_layer = is_lazy_layer  # the old name


class _CloseWatcher(QObject):
    """Calls ``callback`` when the viewer's main window closes."""

    def __init__(self, callback, parent=None):
        super().__init__(parent)
        self.callback = callback

    def eventFilter(self, obj, event):
        if event.type() == QEvent.Type.Close:
            self.callback()
        return False


def _holder(obj, attr, doc):
    """A property of the widget forwarding to ``getattr(self, obj).attr`` (the old names)."""
    def get(self):
        return getattr(getattr(self, obj), attr)

    def put(self, value):
        setattr(getattr(self, obj), attr, value)

    return property(get, put, doc=doc)


class RepairWidget(FollowsLayer, BigLayers, RepairLayout):
    """Find critical configurations, preview the repair, reorder label importance, accept."""

    # the state lives in the session and the helpers; these names are kept for scripts / tests
    _points_layer = _holder("results", "points", "the critical configurations layer")
    _current_layer = _holder("results", "current", "the current configuration layer")
    _preview_layer = _holder("results", "preview", "the changed-voxels layer")
    _site_index = _holder("session", "site_index", "the point Previous / Next is on")
    _find_counts = _holder("session", "find_counts", "(C1, C2) of the last Find")
    _known_values = _holder("session", "known_values", "big layers: label values seen")
    _surface_job = _holder("surfaces", "job", "the surface job running")
    _surface_layer = _holder("surfaces", "layer", "the last Surface layer added")
    _topology = _holder("surfaces", "topology", "(label, before, after) last shown")
    _pending = _holder("launcher", "pending", "a job still adding its placeholder")

    def __init__(self, napari_viewer, parent=None):
        super().__init__(parent)
        self.viewer = napari_viewer
        self.session = Session()
        self.runner = JobRunner(self)
        self.launcher = JobLauncher(self.runner, self._on_job_done, self._on_job_progress,
                                    lambda job: self.session.job is job)
        self.results = ResultLayers(napari_viewer)
        self.surfaces = SurfaceController(self)
        self._closed = False
        self._layer_obj = None  # layer whose events we follow
        self._repaired_layer = None  # last layer added by a repair to zarr
        self.points_cap = POINTS_CAP
        self._connections = []  # (emitter, callback) to disconnect on close
        self._buttons_held = 0  # > 0: _update_buttons waits for the end of the step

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

    def _wire(self):
        self.find_button.changed.connect(self.find)
        self.prev_button.changed.connect(lambda: self.step(-1))
        self.next_button.changed.connect(lambda: self.step(+1))
        self.preview_button.changed.connect(self.preview)
        self.cancel_button.changed.connect(self.cancel)
        self.accept_button.changed.connect(self.accept)
        self.discard_button.changed.connect(self.discard)
        self.undo_button.changed.connect(self.undo)
        self.surface_button.changed.connect(self.surfaces.on_button)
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
        # the same keys with the focus in the dock (the table, a button): napari's bindings
        # act only when the canvas or the layer list has it
        self._shortcuts = []
        for key, delta in ((NEXT_KEY, +1), (PREV_KEY, -1)):
            sc = QShortcut(QKeySequence(key.replace("-", "+")), self)
            sc.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            sc.activated.connect(lambda d=delta: self.step(d))
            self._shortcuts.append(sc)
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
        self.launcher.close()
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
        where = os.environ.get("NUMBA_CACHE_DIR") or "__pycache__ next to the package"
        self.status.setToolTip(f"{self.status.text()}; numba cache: {where}")

    @property
    def ready(self):
        return Warmer.is_ready()

    # --- clinical planes -----------------------------------------------------------------------

    def _camera(self):
        return camera(self.viewer)

    def orient(self, plane):
        """Show the axial / coronal / sagittal plane of RAS world coordinates (world axes
        x = R, y = A, z = S are the last three viewer axes), superior / anterior up."""
        dims = self.viewer.dims
        order = plane_order(plane, dims.ndim)
        if order is None:
            return None
        dims.order = order
        if dims.ndisplay != 2:
            dims.ndisplay = 2
        try:
            self._camera().orientation2d = ("up", "right")
        except Exception:  # older napari: no orientation
            pass
        self.viewer.reset_view()
        return dims.order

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
        """Run ``job`` in the worker, after ``placeholder()``'s steps (if given) added the
        empty layer its result goes to (:class:`._launcher.JobLauncher`)."""
        self.progress.value = 0
        line.setText(text)
        self._update_buttons()
        return self.launcher.launch(job, placeholder)

    def _start_pending(self):
        self.launcher.start_pending()

    def _drop_placeholder(self, job):
        """A job that gave nothing: remove the empty layer added for it."""
        ly = getattr(job, "placeholder", None)
        job.placeholder = None
        self.results.drop(ly)

    def _on_job_progress(self, job, done, total):
        if self.session.job is job:
            self.progress.value = int(1000 * min(1.0, done / max(total, 1)))

    def cancel(self):
        """Ask the running job to stop (between two batches)."""
        job = self.session.job
        if job is not None:
            job.cancel.set()
            self.launcher.start_pending()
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
        with self._buttons_once():
            job = self._begin(self.session.start_find, self._find_lazy)
            if job is None or job.kind != "find":
                return job
            n = len(self.session.labels)
            return self._start(job, f"Finding the critical configurations of {n} labels…",
                               self.find_summary,
                               lambda: self.results.placeholder_points(job.layer))

    def _preview_lazy(self, layer):
        path = self._ask_store_path(layer)
        return self.repair_to_zarr(path) if path else None

    def preview(self):
        """Start the repair of the current layer in the worker; returns the job."""
        with self._buttons_once():
            job = self._begin(self.session.start_preview, self._preview_lazy)
            if job is None or job.kind != "preview":
                return job
            job.display = (bool(self.by_label.value), self._colors_now())
            name = f"{preview_name(job.layer.name)} (repairing…)"
            return self._start(job, "Repairing…", self.summary,
                               lambda: self.results.placeholder_preview(job.layer,
                                                                        job.volume.shape, name))

    def _on_job_done(self, job, result, error):
        if self._closed:
            return
        with self._buttons_once():
            self._job_done(job, result, error)

    def _job_done(self, job, result, error):
        status, detail = self.session.finish(job, result, error)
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
            level, note, text = job_end(job.kind, status, detail)
            {"warning": show_warning, "info": show_info, "error": show_error}[level](note)
            (self.find_summary if "find" in job.kind else self.summary).setText(text)
            self.progress.value = 0
        self._update_buttons()

    # --- find: points -------------------------------------------------------------------------

    def _features(self, sites):
        return site_features(sites)

    def _show_points(self, layer, coords, sites, features=None, colors=None):
        if features is None:
            features = self._features(sites)
        self.results.show_points(layer, coords, features, colors)
        self.point_label.setText("")
        self.viewer.layers.selection.active = layer  # keep the picker's layer selected

    def _show_find(self, job, sites_record):
        r = sites_record.result
        sites = r.sites
        coords = sites.coords
        if job.lead:
            coords = np.concatenate([np.tile(np.asarray(job.lead, float), (len(coords), 1)),
                                     coords], axis=1)
        self._show_points(job.layer, coords, sites, r.features, r.colors)
        self.session.points_shown(sites.n_c1, sites.n_c2)
        with_sites = sum(1 for c in sites.per_label.values() if c[0] + c[1])
        self.find_summary.setText(find_text(sites.n_c1, sites.n_c2, with_sites, len(r.values),
                                            time.perf_counter() - job.t0, job.lead))

    def step(self, delta):
        """Centre the view on the next (+1) / previous (-1) configuration, moving the slice."""
        n = self.results.n_points
        if not n or self._closed:
            return None
        i = self.session.step_site(delta, n)
        pts = self.results.points
        world = go_to_point(self.viewer, pts, i)
        layer = self.session.layer or self.layer
        if layer is not None:
            self.results.show_current(layer, i)
            self.viewer.layers.selection.active = layer
        self.point_label.setText(describe_point(pts, i, world, self.session.describe_labels))
        return world

    # --- preview ------------------------------------------------------------------------------

    def _colors_now(self):
        return {e.value: e.color for e in self.session.labels if e.color is not None}

    def _preview_name(self, layer, stale=None):
        return preview_name(layer.name, stale)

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
        self.results.show_preview(layer, codes, cmap,
                                  self._preview_name(layer, self.session.preview_stale))
        self.viewer.layers.selection.active = layer
        if summary:
            self.summary.setText(self._preview_text())

    def _preview_text(self):
        p = self.session.preview
        return preview_text(p.outcome.result.stats, p.params, p.outcome.critical,
                            p.outcome.gained, p.outcome.lost, p.job.layer.name, p.job.lead,
                            self.session.title)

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
        self.results.rename_preview(self._preview_name(p.job.layer, reason))
        self.summary.setText(stale_text(reason) if reason else self._preview_text())
        self._update_buttons()

    # --- the surface button (:mod:`._surface_ui`) ------------------------------------------

    def show_topology(self):
        """Topology of the selected label before / after the preview, and its two surfaces."""
        return self.surfaces.show_topology()

    def export_surface(self, path=None, *, overwrite=None):
        """Make the selected label's surface in the worker, show it, then save it (see
        :meth:`._surface_ui.SurfaceController.export_surface`)."""
        return self.surfaces.export_surface(path, overwrite=overwrite)

    # --- accept / discard / undo --------------------------------------------------------------

    def _remove_derived(self, points=True):
        self.results.remove(points)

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
        navigated = self.session.site_index >= 0  # Previous / Next moved the view
        try:
            n = self.session.accept()
        except Exception as exc:
            show_error(f"wellcomposed: cannot write into {layer.name!r}: {exc}")
            return False
        # the changed voxels now, the current point and the points in the next turns; the
        # view was centred on a point that is gone: then show the whole volume
        self.results.remove(later=lambda f: QTimer.singleShot(NEXT_TURN_MS, f),
                            done=self._show_whole_volume if navigated else None)
        self.summary.setText(accepted_text(n, layer.name, p.params.seed))
        self.find_summary.setText("The points went with the Accept: Find again to see what is "
                                  "left.")
        self.point_label.setText("")
        self._update_buttons()
        return True

    def _show_whole_volume(self):
        if not self._closed:
            self.viewer.reset_view()

    def undo(self):
        """Undo the last Accept."""
        layer = self.session.undo()
        if layer is None:
            return
        self.summary.setText(f"Accept undone: {layer.name!r} restored.")
        self._update_buttons()

    # --- state --------------------------------------------------------------------------------

    @contextmanager
    def _buttons_once(self):
        """The buttons' states updated once, at the end of a step in which the session emits
        several events (a click that starts a job, a job's end): each update reads every
        button's state (~0.3 ms), and was made 4 times per Find."""
        self._buttons_held += 1
        try:
            yield
        finally:
            self._buttons_held -= 1
            if not self._buttons_held:
                self._update_buttons()

    def _update_buttons(self):
        if self._closed or self._buttons_held:
            return
        s = self.session
        busy = s.busy
        has_layer = self.layer is not None
        has_pts = self.results.n_points > 0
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
        # a Find does not depend on the importance order or the locks: the table stays usable
        # (and is not repainted greyed out and back for every Find)
        self.table.setEnabled(not busy or "find" in getattr(s.job, "kind", ""))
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
        (self.surface_button.text, self.surface_button.tooltip,
         self.surface_button.enabled) = self.surfaces.button_state(has_preview, has_layer, lazy,
                                                                   busy)
        self.by_label.enabled = has_preview and not s.preview.params.binary if has_preview \
            else True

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
