"""The dock widget's surface button: topology before / after a preview, or a label's surface
made in the worker, shown and saved (after Accept, or of the layer as it is).

:class:`SurfaceController` holds that button's state (the job running, the last Surface layer,
the last topology shown) and its dialogs; the meshes are :mod:`._surface_export`, the texts
:mod:`._text`. The dock widget owns one, and calls :meth:`SurfaceController.on_button`.
"""

from __future__ import annotations

import os

from napari.layers import Labels
from napari.utils.notifications import show_error, show_warning

import wellcomposed as wc

from ._io import META
from ._layers import ROLE, transform_kwargs
from ._surface_export import SURFACE_FILTERS, SurfaceJob, add_surface_layer
from ._text import surface_error_text, topology_text

__all__ = ["SurfaceController", "EXPORT_TEXT", "TOPOLOGY_TEXT", "EXPORT_TIP", "TOPOLOGY_TIP"]

EXPORT_TEXT = "Export surface of the selected label…"
TOPOLOGY_TEXT = "Topology and surfaces of the selected label (before / after)"
EXPORT_TIP = ("The selected label's surface (closed, outward-oriented; marching cubes in the "
              "background) as a Surface layer in the image's world coordinates, then a file "
              "(STL / PLY / OBJ / VTK / VTU). The label must be well-composed: Preview + Accept "
              "first.")
TOPOLOGY_TIP = ("Components, tunnels and cavities before and after the previewed repair, and the "
                "label's surface before and after as two Surface layers. Accept, then this "
                "button exports the repaired label's surface to a file.")


class SurfaceController:
    """The surface button of ``widget`` (a :class:`._widget.RepairWidget`: its viewer,
    session, label table, runner, ``topology_summary`` line and ``_update_buttons``)."""

    def __init__(self, widget):
        self.w = widget
        self.job = None  # SurfaceJob running in the worker
        self.layer = None  # the last Surface layer export_surface added
        self.topology = None  # (label, before, after) last shown by show_topology

    @property
    def busy(self):
        return self.job is not None

    def on_button(self):
        if self.w.session.preview is not None:
            return self.show_topology()
        return self.export_surface()

    def button_state(self, has_preview, has_layer, lazy, busy):
        """(text, tooltip, enabled) of the button."""
        enabled = (has_preview or (has_layer and not lazy and self.layer_ok())) \
            and not busy and self.job is None
        return (TOPOLOGY_TEXT if has_preview else EXPORT_TEXT,
                TOPOLOGY_TIP if has_preview else EXPORT_TIP, enabled)

    # --- topology before / after ---------------------------------------------------------------

    def _selected_label(self, p):
        """The label picked in the table; for a binary layer, the foreground."""
        if p.params.binary:
            return None
        value = self.w.table.selected_value()
        order = list(p.params.order)
        return value if value in order else order[0]

    def show_topology(self):
        """Topology of one label before / after the preview, and its two surfaces."""
        session, viewer = self.w.session, self.w.viewer
        p = session.preview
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
        name = "foreground" if label is None else f"label {session.title(label)}"
        added = []
        for when, mask, colour in (("before", before, "gray"), ("after", after, "yellow")):
            verts, faces = label_surface(mask)
            if len(faces) == 0:
                continue
            title = f"surface {when} [{name} of {layer.name}]"
            for old in [ly for ly in viewer.layers if ly.name == title]:
                viewer.layers.remove(old)
            added.append(viewer.add_surface(
                (verts, faces), name=title, colormap=colour, opacity=0.6, visible=True,
                metadata={ROLE: "surface", "source": layer.name}, **kw))
        self.w.topology_summary.setText(topology_text(name, t_before, t_after))
        self.topology = (label, t_before, t_after)
        return added

    # --- surface export (after Accept, or of the layer as it is) ------------------------------

    def layer_ok(self):
        layer = self.w.layer
        return isinstance(layer, Labels) and layer.ndim == 3

    def _export_label(self):
        """The label picked in the table, else the most important one."""
        value = self.w.table.selected_value()
        order = self.w.session.order()
        if value in order:
            return value
        return order[0] if order else None

    def export_surface(self, path=None, *, overwrite=None):
        """Make the selected label's surface in the worker, show it, then save it.

        ``path``: where to save (default: ask with a save dialog once the surface is made;
        ``False``: only show it). ``overwrite``: whether to replace an existing file (default:
        ask). Returns the job (None if not started).
        """
        w = self.w
        layer = w.layer
        if layer is None or self.job is not None or w.session.busy:
            return None
        if not self.layer_ok():
            show_warning(f"wellcomposed: a surface needs a 3D Labels layer; {layer.name!r} is "
                         "not one.")
            return None
        label = self._export_label()
        if label is None:
            show_warning(f"wellcomposed: {layer.name!r} has no label to make a surface of.")
            return None
        try:
            job = SurfaceJob(layer, label)
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None
        job.path, job.overwrite = path, overwrite
        self.job = job
        w.topology_summary.setText(f"Making the surface of {w.session.title(label)}…")
        w._update_buttons()
        w.runner.start(job, self._on_done)
        return job

    def ask_path(self, layer, label):
        """Where to save the surface (a save dialog); None if cancelled."""
        from qtpy.QtWidgets import QFileDialog

        src = (layer.metadata.get(META) or {}).get("path") if isinstance(
            layer.metadata.get(META), dict) else None
        stem = f"{layer.name}_label{label}.stl"
        if src:
            stem = os.path.join(os.path.dirname(str(src)), stem)
        path, _ = QFileDialog.getSaveFileName(
            self.w, "Save the surface", stem, SURFACE_FILTERS,
            options=QFileDialog.Option.DontConfirmOverwrite)  # asked below, with the reason
        return path or None

    def confirm_overwrite(self, path):
        from qtpy.QtWidgets import QMessageBox

        answer = QMessageBox.question(
            self.w, "Replace the file?", f"{path} exists. Replace it?",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
            QMessageBox.StandardButton.No)
        return answer == QMessageBox.StandardButton.Yes

    def _on_done(self, job, result, error):
        self.job = None
        w = self.w
        if w._closed:
            return
        layer, label = job.layer, job.label
        title = w.session.title(label)
        line = w.topology_summary
        w._update_buttons()
        if error is not None:
            bad = isinstance(error, wc.NotWellComposedError)
            text = surface_error_text(title, layer.name, error, bad)
            (show_warning if bad else show_error)(f"wellcomposed: {text}")
            line.setText(text)
            line.setToolTip(f"{text}\n{error}")
            return
        shown, saved = result
        viewer = w.viewer
        if layer not in viewer.layers:
            line.setText(f"Surface dropped: {layer.name!r} was removed.")
            return
        self.layer = None
        for old in [ly for ly in viewer.layers
                    if ly.metadata.get(META, {}) == {"label": label, "source": layer.name}]:
            viewer.layers.remove(old)
        self.layer = add_surface_layer(viewer, layer, label, surface=shown)
        viewer.layers.selection.active = layer
        text = (f"Surface of {title}: {len(shown.faces):,} triangles, shown as "
                f"{self.layer.name!r} (3D view: Ctrl+Y)")
        path = job.path if job.path is not None else self.ask_path(layer, label)
        line.setText(text + self._save(path, saved, job.overwrite))

    def _save(self, path, saved, overwrite):
        """Save ``saved`` to ``path`` (asking before replacing a file); the summary's tail."""
        if not path:
            return "; not saved."
        path = str(path)
        force = False
        if os.path.exists(path):
            force = overwrite if overwrite is not None else self.confirm_overwrite(path)
        if os.path.exists(path) and not force:
            return f"; not saved: {path} exists (not replaced)."
        try:
            wc.write_surface(path, saved, force=force)
            return f"; saved to {path}."
        except Exception as exc:
            show_error(f"wellcomposed: cannot save the surface: {exc}")
            return f"; not saved: {exc}"
