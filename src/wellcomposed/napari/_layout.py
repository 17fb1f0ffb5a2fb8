"""The dock widget's form: every control, and how they are laid out (no behaviour).

:class:`RepairLayout` builds the controls of :class:`._widget.RepairWidget` (which wires them to
the session) top to bottom: the form (layer, method, seed, options), float / big-layer / RAS
extras, Find with Cancel and progress, the one-line Find summary, Previous / Next with the
current point's line beside them, the label table (it takes the free height), Preview / Accept /
Discard / Undo, the preview summary and the surface button. Summary lines are elided to the
dock's width, with the full text in their tooltip.
"""

from __future__ import annotations

from magicgui.widgets import (
    CheckBox,
    ComboBox,
    Container,
    FloatSpinBox,
    ProgressBar,
    PushButton,
    SpinBox,
)
from qtpy.QtCore import QSize
from qtpy.QtWidgets import QHBoxLayout, QLabel, QSizePolicy, QVBoxLayout, QWidget
from superqt import QElidingLabel

import wellcomposed as wc

from ._label_table import LabelTableWidget
from ._lazy import POINTS_CAP
from ._surface_ui import EXPORT_TEXT

__all__ = ["RepairLayout", "NEXT_KEY", "PREV_KEY"]

NEXT_KEY, PREV_KEY = "Alt-Right", "Alt-Left"


class _Line(QElidingLabel):
    """An elided summary line whose tooltip always holds the full text."""

    def setText(self, text):
        super().setText(text)
        self.setToolTip(text)



MIN_WIDTH = 440  # px: the dock can be made this narrow ...
OPEN_WIDTH = 500  # ... and opens this wide


class RepairLayout(QWidget):
    """The controls of the dock widget; ``_build`` needs ``self.session`` (the label table
    shows it) and ``self._layer_choices`` (the layer picker's choices)."""

    def sizeHint(self):
        hint = super().sizeHint()
        return QSize(max(OPEN_WIDTH, hint.width()), hint.height())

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
        # opens 500 px wide but may be dragged down to MIN_WIDTH for a wider canvas (~430 px
        # of 1280 at 500): the table keeps every column in view and ~80 px of name (elided,
        # the full name in the row's tooltip)
        self.setMinimumWidth(MIN_WIDTH)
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

        for lab in (self.status, self.find_summary, self.point_label, self.summary,
                    self.topology_summary):
            # elided lines: never widen the dock (full text in the tooltip)
            lab.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Fixed)
            lab.setMinimumWidth(40)
        for lab in (self.find_summary, self.point_label, self.summary, self.topology_summary):
            lab.setWordWrap(True)  # two lines, the end elided
            # slack for the ellipsis: else the elided last line can wrap again (at a hyphen of
            # "ctx-rh-parcel062") onto a third line that is cut off, with no "…" in view
            lab.setEllipsesWidth(3 * lab.fontMetrics().horizontalAdvance("…"))
            lab.setFixedHeight(2 * lab.fontMetrics().lineSpacing() + 4)
        self.float_note.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        title = QLabel("<b>Label importance</b> (1 = most important; drag or Ctrl+↑/↓; Space: lock)")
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
