"""What a user driving the dock widget with many labels in a 1280×1024 window ran into, one
test per fix: the current point's line cut before where it is, a preview summary whose tooltip
listed 200 label values, count columns sorting smallest first, lock boxes that took a click only
on their left edge."""

import numpy as np
import pandas as pd
from qtpy.QtCore import QPoint, QRect, Qt
from qtpy.QtTest import QTest
from qtpy.QtWidgets import QApplication, QLabel

from wellcomposed.napari._label_table import C1, LOCK, NAME
from wellcomposed.napari._text import order_text

LONG = {0: "Unknown", 1: "Left-Cerebral-Cortex-Superior-Frontal", 2: "Left-Cerebral-White-Matter",
        3: "Right-Lateral-Ventricle-Temporal-Horn"}


def _labels_with_long_names(viewer, data):
    layer = viewer.add_labels(data)
    layer.features = pd.DataFrame({"index": list(LONG), "name": list(LONG.values())})
    return layer


def _dock(viewer, widget, qtbot):
    viewer.window._qt_window.resize(1280, 1024)
    viewer.window._qt_window.show()
    qtbot.waitExposed(viewer.window._qt_window)
    qtbot.wait(50)


def test_point_line_shows_where_the_point_is(viewer, widget, qtbot, wait_idle, small_labels):
    """With long label names the line beside Previous / Next wraps onto a second line, so
    the voxel and world coordinates are shown, not elided away."""
    layer = _labels_with_long_names(viewer, small_labels)
    widget.layer_combo.value = layer
    _dock(viewer, widget, qtbot)
    widget.find()
    wait_idle(qtbot, widget)
    pts = widget._points_layer
    two = [i for i in range(len(pts.data)) if "," in str(pts.features["labels"].iloc[i])]
    widget.session.site_index = two[0] - 1  # a configuration between two named labels
    widget.step(+1)
    qtbot.wait(20)
    full = widget.point_label.text()
    assert "Left-" in full and "world (" in full
    shown = QLabel.text(widget.point_label)  # what the label draws (elided to its size)
    assert widget.point_label.width() < widget.point_label.fontMetrics().horizontalAdvance(full)
    assert "world (" in shown and "…" not in shown.split("world (")[0], shown
    # what is drawn fits the label's two lines, and ends in "…" when cut (it wrapped onto a
    # third line, cut off with no "…" in view, when the elided line broke at a hyphen)
    assert shown != full and shown.endswith("…")
    fm = widget.point_label.fontMetrics()
    box = fm.boundingRect(QRect(0, 0, widget.point_label.contentsRect().width(), 10_000),
                          int(Qt.TextFlag.TextWordWrap), shown)
    assert box.height() < 3 * fm.lineSpacing(), (shown, box.height(), fm.lineSpacing())


def test_previous_from_no_point_goes_to_the_last(viewer, widget, qtbot, wait_idle, phantom):
    layer = viewer.add_labels(phantom)
    widget.layer_combo.value = layer
    widget.find()
    wait_idle(qtbot, widget)
    n = len(widget._points_layer.data)
    widget.step(-1)
    assert widget._site_index == n - 1
    assert widget.point_label.text().startswith(f"#{n}/{n} ")


def test_summary_order_is_short_with_many_labels():
    many = list(range(1001, 1201)) + [0]
    text = order_text(many)
    assert text.startswith("[1001, 1002,") and text.endswith("201 labels: see the table]")
    assert len(text) < 120
    assert order_text([3, 1, 2, 0]) == "[3, 1, 2, 0]"


def test_count_columns_sort_largest_first(viewer, widget, qtbot, wait_idle, small_labels):
    """One click on C1 puts the label with the most C1 configurations on top (and the note
    says the importance order is unchanged)."""
    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    _dock(viewer, widget, qtbot)
    widget.find()
    wait_idle(qtbot, widget)
    order = widget.order()
    table = widget.table
    header = table.view.horizontalHeader()
    x = header.sectionViewportPosition(C1) + header.sectionSize(C1) // 2
    QTest.mouseClick(header.viewport(), Qt.MouseButton.LeftButton, Qt.KeyboardModifier(0),
                     QPoint(x, header.height() // 2))
    qtbot.wait(20)
    shown = [table.proxy.index(r, C1).data() for r in range(table.proxy.rowCount())]
    counts = [e.c1 for e in widget.session.labels]
    assert int(shown[0]) == max(counts) and header.sortIndicatorSection() == C1
    assert header.sortIndicatorOrder() == Qt.SortOrder.DescendingOrder
    assert widget.order() == order and "importance order (#) is unchanged" in table.note.text()
    x = header.sectionViewportPosition(NAME) + 5  # text columns: A to Z first
    QTest.mouseClick(header.viewport(), Qt.MouseButton.LeftButton, Qt.KeyboardModifier(0),
                     QPoint(x, header.height() // 2))
    assert header.sortIndicatorOrder() == Qt.SortOrder.AscendingOrder


def test_lock_cell_toggles_on_a_click_anywhere_and_space(viewer, widget, qtbot, small_labels):
    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    _dock(viewer, widget, qtbot)
    table = widget.table
    view = table.view
    value = table.proxy.index(1, 0).data(Qt.ItemDataRole.UserRole)
    rect = view.visualRect(table.proxy.index(1, LOCK))
    for where in (rect.center(), QPoint(rect.right() - 3, rect.center().y())):
        QTest.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, Qt.KeyboardModifier(0),
                         where)
        qtbot.wait(10)
        assert widget.locked() == [value]
        QTest.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, Qt.KeyboardModifier(0),
                         where)
        qtbot.wait(10)
        assert widget.locked() == []
    table.select_value(value)
    view.setFocus()
    QTest.keyClick(view, Qt.Key.Key_Space)
    assert widget.locked() == [value]
    QTest.keyClick(view, Qt.Key.Key_Space)
    assert widget.locked() == []
    assert widget.order()[1] == value  # locking never moved the row


def test_preview_summary_with_200_labels_is_readable(viewer, widget, qtbot, wait_idle):
    """The preview summary (and its tooltip) of a 200-label parcellation names the order's
    first labels and how many there are, instead of 200 values."""
    from wellcomposed.data import load_parcellation

    labels, _, table = load_parcellation(200)
    crop = np.ascontiguousarray(labels[60:100, 60:120, 60:100])
    layer = viewer.add_labels(crop)
    widget.layer_combo.value = layer
    assert len(widget.order()) > 20
    widget.preview()
    wait_idle(qtbot, widget)
    text = widget.summary.toolTip()
    assert "labels: see the table]" in text and len(text) < 700, text


def test_locking_a_label_with_its_own_configurations_warns(viewer, widget, qtbot, wait_idle,
                                                           small_labels):
    """After Find, a lock ticked on a label with critical configurations of its own says at
    once that Preview will fail (the core refuses such a lock), instead of only after it."""
    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    widget.find()
    wait_idle(qtbot, widget)
    worst = max(widget.session.labels, key=lambda e: e.c1 + e.c2)
    assert worst.c1 + worst.c2 > 0
    widget.session.set_locked(worst.value, True)
    note = widget.table.note
    assert not note.isHidden() and "Preview will fail" in note.text()
    assert f"Locked {worst.title} (C1 {worst.c1:,}" in note.text()
    widget.session.set_locked(worst.value, False)
    assert "Preview will fail" not in note.text() and note.isHidden()


def test_elided_two_line_text_never_spills_onto_a_third_line(qtbot):
    """At any width, a summary line's elided text fits its two lines and ends in "…" (without
    slack for the ellipsis the elided line could wrap again at a hyphen and lose its end)."""
    from wellcomposed.napari._layout import _Line

    text = ("#7250/18555 C1 (axis 2) at voxel (105.5, 122.5, 122), world (7.5, -11.5, 50.0): "
            "2062 ctx-rh-parcel062, 2063 ctx-rh-parcel063, 2064 ctx-rh-parcel064")
    lab = _Line("")
    qtbot.addWidget(lab)
    lab.setWordWrap(True)
    lab.setEllipsesWidth(3 * lab.fontMetrics().horizontalAdvance("…"))  # as _layout does
    lab.setFixedHeight(2 * lab.fontMetrics().lineSpacing() + 4)
    fm = lab.fontMetrics()
    bad = []
    for width in range(200, 460, 3):
        lab.setFixedWidth(width)
        lab.setText(text)
        shown = QLabel.text(lab)
        box = fm.boundingRect(QRect(0, 0, lab.contentsRect().width(), 10_000),
                              int(Qt.TextFlag.TextWordWrap), shown)
        if box.height() >= 3 * fm.lineSpacing() or (shown != text and not shown.endswith("…")):
            bad.append((width, shown))
    assert not bad, bad[:3]


def test_previous_next_keys_work_from_the_dock(viewer, widget, qtbot, wait_idle, phantom):
    """Alt+→ / Alt+← step through the configurations with the focus in the dock widget too
    (e.g. right after clicking a row of the table), not only on the canvas."""
    layer = viewer.add_labels(phantom)
    widget.layer_combo.value = layer
    _dock(viewer, widget, qtbot)
    widget.find()
    wait_idle(qtbot, widget)
    view = widget.table.view
    win = viewer.window._qt_window
    win.activateWindow()
    view.setFocus()
    qtbot.waitUntil(lambda: QApplication.focusWidget() is view, timeout=5000)
    QTest.keyClick(view, Qt.Key.Key_Right, Qt.KeyboardModifier.AltModifier)
    QTest.keyClick(view, Qt.Key.Key_Right, Qt.KeyboardModifier.AltModifier)
    assert widget._site_index == 1
    QTest.keyClick(view, Qt.Key.Key_Left, Qt.KeyboardModifier.AltModifier)
    assert widget._site_index == 0
    assert widget.point_label.text().startswith("#1/")


def test_after_accept_the_find_line_says_what_to_do(viewer, widget, qtbot, wait_idle, phantom):
    """After Accept the points are removed; the Find line says so instead of going blank."""
    layer = viewer.add_labels(phantom)
    widget.layer_combo.value = layer
    widget.find()
    wait_idle(qtbot, widget)
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget.accept()
    assert widget._points_layer is None
    assert "Find again" in widget.find_summary.text()


def test_accept_shows_the_whole_volume_and_removes_the_points_over_turns(viewer, widget, qtbot,
                                                                         wait_idle, phantom):
    """After Previous / Next centred the view on a point, Accept (the points go) shows the
    whole volume again; the changed voxels go at once, the current point and the points in
    the next event-loop turns (not every layer in one turn: see ResultLayers.remove)."""
    from wellcomposed.napari._navigation import camera

    layer = viewer.add_labels(phantom)
    widget.layer_combo.value = layer
    widget.find()
    wait_idle(qtbot, widget)
    pts = widget._points_layer
    far = int(np.argmax(np.abs(pts.data - np.asarray(phantom.shape) / 2).sum(axis=1)))
    widget.session.site_index = far - 1
    widget.step(+1)  # centred on the point farthest from the middle
    there = np.asarray(camera(viewer).center, float)
    widget.preview()
    wait_idle(qtbot, widget)
    preview, current = widget._preview_layer, widget.results.current
    assert current in viewer.layers
    assert widget.accept()
    assert preview not in viewer.layers and widget._points_layer is None
    assert pts in viewer.layers  # not all in one turn
    qtbot.waitUntil(lambda: pts not in viewer.layers and current not in viewer.layers,
                    timeout=5000)
    assert [ly for ly in viewer.layers] == [layer]
    qtbot.wait(20)
    shown = np.asarray(camera(viewer).center, float)
    viewer.reset_view()  # what napari's "home" gives for the volume alone
    np.testing.assert_allclose(shown, camera(viewer).center)
    assert np.abs(shown - there).max() > 3


def test_dock_opens_500_wide_and_narrows_to_440_with_every_column(viewer, widget, qtbot):
    """The dock opens 500 px wide but can be dragged down to 440 px (a wider canvas in a
    1280 px window): every column of the table still fits, with room for a name, elided in
    the middle so that "ctx-lh-parcel062" keeps its number."""
    from wellcomposed.data import load_parcellation
    from wellcomposed.napari._layout import MIN_WIDTH, OPEN_WIDTH

    labels, _, table = load_parcellation(200)
    viewer.add_labels(labels, features=table.features())
    assert widget.minimumWidth() == MIN_WIDTH <= 440 and widget.sizeHint().width() >= OPEN_WIDTH
    view = widget.table.view
    assert view.textElideMode() == Qt.TextElideMode.ElideMiddle
    from qtpy.QtWidgets import QDockWidget

    win = viewer.window._qt_window
    win.resize(1280, 1000)
    win.show()
    dock = widget.parent()
    while not isinstance(dock, QDockWidget):
        dock = dock.parent()
    qtbot.waitUntil(lambda: widget.width() >= OPEN_WIDTH - 1, timeout=5000)
    win.resizeDocks([dock], [MIN_WIDTH], Qt.Orientation.Horizontal)
    qtbot.waitUntil(lambda: widget.width() <= MIN_WIDTH + 1, timeout=5000)
    qtbot.wait(50)
    header = view.horizontalHeader()
    assert header.length() <= view.viewport().width() + 1  # no sideways scrolling
    assert not view.horizontalScrollBar().isVisible()
    assert header.sectionSize(NAME) >= 60
    numbers = {C1: "4712", LOCK: ""}
    fm = view.fontMetrics()
    for col, text in numbers.items():
        assert header.sectionSize(col) >= fm.horizontalAdvance(text) + 8
