"""The dock widget's layer picker and the layer it follows (a mixin of
:class:`._widget.RepairWidget`).

The picker lists the usable layers (:mod:`._layer_picker` says which) and keeps its choice when
layers come and go; the layer picked is followed: its data replaced or painted makes the
session's results out of date (new labels painted refresh the table, debounced), its features /
colormap changing refresh the names and colours. A float Image layer picked shows why it cannot
be used, with a threshold that makes a Labels layer of it. The label values of a big layer are
those seen so far (:meth:`._model.Session.add_known_values`).
"""

from __future__ import annotations

import numpy as np
from napari.utils.notifications import show_error

from ._io import META
from ._layer_picker import (
    colors_of,
    float_reason,
    follow,
    is_candidate,
    is_lazy_layer,
    layer_choices,
    lead_index,
    names_of,
    threshold_guess,
)
from ._layers import real, transform_kwargs
from ._sites import label_values
from ._workers import Warmer

__all__ = ["FollowsLayer"]


class FollowsLayer:
    """Methods of the dock widget: the layer picker, the layer followed, its label values."""

    # --- layer picker -------------------------------------------------------------------------

    def _layer_choices(self, _widget=None):
        return layer_choices(self.viewer.layers)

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
        if self.results.forget(layer) == "preview" and self.session.discard():
            self.summary.setText("Preview removed.")
        job = self.session.job
        if job is not None and job.layer is layer:
            self.session.drop_job(f"layer {layer.name!r} was removed")
            self.launcher.start_pending()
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
        follow(layer, on, self._on_layer_edited, self._on_names_changed)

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
            self.session.find_counts = None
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
        return names_of(layer)

    def _colors(self, layer, values):
        return colors_of(layer, values)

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
        self.session.known_values.pop(id(layer), None)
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
        self.threshold_spin.value = threshold_guess(lo, hi)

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

    # --- the volume worked on -----------------------------------------------------------------

    def _lead_index(self, layer):
        """Indices of the leading axes (time...) at the current dims point, for >3D layers."""
        return lead_index(layer, self.viewer.dims.point)

    def _layer_values(self, layer):
        """Label values of the layer: all (numpy), or those seen so far (big layer)."""
        if not is_lazy_layer(layer):
            lead = self._lead_index(layer)
            return label_values(np.asarray(layer.data[lead] if lead else layer.data))
        known = self.session.known_values.get(id(layer))
        if known is None:
            x, _ = self._lazy_volume(layer)
            axis, lo, hi, _ = self._slab(layer, x.shape, margin=0)
            key = tuple(slice(lo, hi) if d == axis else slice(None) for d in range(x.ndim))
            known = set(label_values(np.asarray(x[key])))
            self.session.known_values[id(layer)] = known
        return sorted(known)
