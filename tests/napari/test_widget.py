"""The dock widget: find, preview, accept / undo, discard, importance order, cancel, errors."""

import importlib

import numpy as np
import pytest
from qtpy.QtCore import QModelIndex

import wellcomposed as wc
from wellcomposed.napari._widget import RepairWidget


def test_widget_opens_from_manifest(viewer):
    import npe2

    manifest = npe2.PluginManager.instance().get_manifest("wellcomposed")
    assert [w.display_name for w in manifest.contributions.widgets] == ["Well-composed repair"]
    dock, w = viewer.window.add_plugin_dock_widget("wellcomposed", "Well-composed repair")
    assert isinstance(w, RepairWidget)
    assert w.layer is None
    assert not w.find_button.enabled


def test_layer_picker_follows_the_viewer(needs_gl, viewer, widget):
    a = viewer.add_labels(np.zeros((4, 4, 4), np.uint8), name="a")
    b = viewer.add_image(np.zeros((4, 4, 4), np.int16), name="int image")
    viewer.add_image(np.zeros((4, 4, 4), np.float32), name="float image")
    viewer.add_points(np.zeros((1, 3)), name="pts")
    names = [c for c in widget.layer_combo.choices]
    assert names == [a, b]
    viewer.layers.remove(a)
    assert list(widget.layer_combo.choices) == [b]
    b.name = "renamed"
    assert widget.layer_combo.native.itemText(0) == "renamed"


def test_find_binary_one_point_per_configuration(viewer, widget, phantom):
    layer = viewer.add_labels(phantom, scale=(2, 1, 0.5), translate=(10, -5, 3))
    widget.layer_combo.value = layer
    sites = widget.find()
    pts = widget._points_layer
    counts = wc.count_critical(phantom)
    assert len(pts.data) == len(sites) == counts.c1 + counts.c2
    assert (pts.features["kind"] == "C1").sum() == counts.c1
    assert set(pts.features.columns) >= {"kind", "labels", "axis"}
    assert set(pts.features["labels"]) == {"0,1"}  # foreground and background alike
    # world coordinates: the points sit where the layer's transform puts the index position
    found = wc.find_critical(phantom)
    i = int(np.flatnonzero(pts.features["kind"] == "C1")[0])
    np.testing.assert_allclose(pts.data_to_world(pts.data[i]), layer.data_to_world(found.c1[0]))
    assert str(counts.c1) in widget.find_summary.text()
    assert layer.metadata  # order stored
    # find again updates the same layer
    widget.find()
    assert [l for l in viewer.layers if l.metadata.get("wellcomposed_role") == "sites"] == [pts]


def test_find_multilabel_merges_shared_configurations(viewer, widget):
    labels = np.ones((1, 2, 2), np.uint8)
    labels[0, 0, 0] = labels[0, 1, 1] = 2
    labels = np.pad(labels, 1, constant_values=3)
    layer = viewer.add_labels(labels)
    widget.layer_combo.value = layer
    widget.find()
    feats = widget._points_layer.features
    per_label = {v: wc.count_critical(labels == v) for v in (1, 2, 3)}
    assert per_label[1].c1 == per_label[2].c1 == 1
    c1_shared = feats[(feats["kind"] == "C1") & (feats["labels"] == "1,2")]
    assert len(c1_shared) == 1


def test_previous_next_move_the_slice(viewer, widget, phantom):
    layer = viewer.add_labels(phantom)
    widget.layer_combo.value = layer
    widget.find()
    pts = widget._points_layer
    w1 = widget.step(+1)
    assert pts.selected_data == {0}
    np.testing.assert_allclose(viewer.dims.point[0], w1[0], atol=0.5)
    widget.step(+1)
    widget.step(-1)
    assert pts.selected_data == {0}
    widget.step(-1)
    assert pts.selected_data == {len(pts.data) - 1}


def test_preview_accept_undo(viewer, widget, qtbot, wait_idle, small_labels):
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    before = layer.data.copy()
    assert not wc.is_well_composed(before)
    widget.find()
    widget.preview()
    wait_idle(qtbot, widget)
    np.testing.assert_array_equal(layer.data, before)  # untouched until Accept
    preview = widget._preview_layer
    assert preview is not None and preview.data.dtype == np.uint8
    assert preview.data.astype(bool).sum() == widget._preview.result.stats.changed > 0
    assert "seed 0" in widget.summary.text() and "order [1, 2, 3, 0]" in widget.summary.text()
    assert widget.progress.value == widget.progress.max
    assert widget.accept()
    assert wc.is_well_composed(layer.data)
    assert preview not in viewer.layers and widget._points_layer is None
    assert layer.metadata["wellcomposed"]["order"] == [1, 2, 3, 0]
    layer.undo()  # what Ctrl+Z does on a Labels layer: one step restores everything
    np.testing.assert_array_equal(layer.data, before)
    layer.redo()
    assert wc.is_well_composed(layer.data)
    widget.undo()  # the Undo button does the same
    np.testing.assert_array_equal(layer.data, before)


def test_ctrl_z_restores(viewer, widget, qtbot, wait_idle, small_labels):
    from qtpy.QtCore import Qt

    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    before = layer.data.copy()
    widget.preview()
    wait_idle(qtbot, widget)
    widget.accept()
    assert not np.array_equal(layer.data, before)
    viewer.layers.selection.active = layer
    canvas = viewer.window._qt_viewer.canvas.native
    qtbot.keyClick(canvas, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    qtbot.wait(50)
    np.testing.assert_array_equal(layer.data, before)


def test_accept_on_integer_image_layer_and_undo_button(needs_gl, viewer, widget, qtbot, wait_idle,
                                                       phantom):
    layer = viewer.add_image(phantom.astype(np.int16))
    widget.layer_combo.value = layer
    before = layer.data.copy()
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget._preview.binary
    np.testing.assert_array_equal(layer.data, before)
    widget.accept()
    assert wc.is_well_composed(layer.data.astype(bool))
    assert widget.undo_button.enabled
    widget.undo_button.native.click()
    np.testing.assert_array_equal(layer.data, before)


def test_discard(viewer, widget, qtbot, wait_idle, phantom):
    layer = viewer.add_labels(phantom.copy())
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    preview = widget._preview_layer
    assert preview in viewer.layers
    assert np.isclose(preview.colormap.map(1), [1.0, 0.9, 0.0, 1.0]).all()  # yellow
    widget.discard_button.native.click()
    assert preview not in viewer.layers
    assert widget._preview is None and not widget.accept_button.enabled
    np.testing.assert_array_equal(layer.data, phantom)


def _spy_order(monkeypatch):
    seen = []
    real = wc.repair_labels

    def spy(labels, **kwargs):
        seen.append(list(kwargs["order"]))
        return real(labels, **kwargs)

    monkeypatch.setattr(wc, "repair_labels", spy)
    return seen


def test_reorder_via_model_changes_the_order(viewer, widget, qtbot, wait_idle, small_labels,
                                             monkeypatch):
    seen = _spy_order(monkeypatch)
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    assert widget.order() == [1, 2, 3, 0]
    model = widget.order_list.model()
    assert model.moveRow(QModelIndex(), 2, QModelIndex(), 0)  # 3 to the top
    assert widget.order() == [3, 1, 2, 0]
    assert layer.metadata["wellcomposed"]["order"] == [3, 1, 2, 0]
    widget.preview()
    wait_idle(qtbot, widget)
    assert seen == [[3, 1, 2, 0]]
    assert widget._preview.result.stats.order == (3, 1, 2, 0)
    assert "order [3, 1, 2, 0]" in widget.summary.text()


def test_multilabel_preview_colours_are_the_new_labels(viewer, widget, qtbot, wait_idle,
                                                       small_labels):
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    res = widget._preview.result
    preview = widget._preview_layer
    idx = np.argwhere(res.changed)[0]
    became = res.image[tuple(idx)]
    code = preview.data[tuple(idx)]
    np.testing.assert_allclose(preview.colormap.map(code)[:3], layer.get_color(became)[:3],
                               atol=1e-6)


def test_cancel_stops_a_long_run(viewer, widget, qtbot, wait_idle, notes, monkeypatch):
    from wellcomposed.data import noisy_phantom

    monkeypatch.setattr(importlib.import_module("wellcomposed.repair"), "_BATCH_POPS", 16)
    vol = noisy_phantom(shape=(64, 64, 64), sigma=0.5, seed=1).astype(np.uint8)
    layer = viewer.add_labels(vol.copy())
    widget.layer_combo.value = layer
    widget.preview()
    assert widget.busy and widget.cancel_button.enabled and not widget.preview_button.enabled
    assert not widget.find_button.enabled  # no second run while one runs
    widget.cancel_button.native.click()  # honoured at the end of the first 16-pop batch
    wait_idle(qtbot, widget)
    assert widget._preview is None and widget._preview_layer is None
    np.testing.assert_array_equal(layer.data, vol)
    assert any("cancelled" in m for _, m in notes)
    assert widget.preview_button.enabled


def test_data_replaced_during_run_drops_the_result(viewer, widget, qtbot, wait_idle, notes,
                                                   monkeypatch):
    from wellcomposed.data import noisy_phantom

    monkeypatch.setattr(importlib.import_module("wellcomposed.repair"), "_BATCH_POPS", 16)
    vol = noisy_phantom(shape=(64, 64, 64), sigma=0.5, seed=1).astype(np.uint8)
    layer = viewer.add_labels(vol.copy())
    widget.layer_combo.value = layer
    widget.preview()
    layer.data = np.zeros_like(vol)
    wait_idle(qtbot, widget)
    assert widget._preview is None
    assert any("dropped" in m for _, m in notes)
    assert not layer.data.any()


def test_layer_removed_during_run(viewer, widget, qtbot, wait_idle, notes, monkeypatch):
    from wellcomposed.data import noisy_phantom

    monkeypatch.setattr(importlib.import_module("wellcomposed.repair"), "_BATCH_POPS", 16)
    vol = noisy_phantom(shape=(64, 64, 64), sigma=0.5, seed=1).astype(np.uint8)
    layer = viewer.add_labels(vol)
    widget.layer_combo.value = layer
    widget.preview()
    viewer.layers.remove(layer)
    wait_idle(qtbot, widget)
    assert widget._preview is None and len(viewer.layers) == 0
    assert any("removed" in m for _, m in notes)


def test_core_errors_become_notifications(viewer, widget, qtbot, wait_idle, notes, monkeypatch,
                                          small_labels):
    def boom(*args, **kwargs):
        raise ValueError("order must list every label")

    monkeypatch.setattr(wc, "repair_labels", boom)
    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    assert any(sev == "error" and "order must list every label" in m for sev, m in notes)
    assert widget._preview is None and widget.preview_button.enabled


def test_4d_layer_works_on_the_current_time_point(viewer, widget, qtbot, wait_idle, phantom):
    series = np.stack([phantom, np.zeros_like(phantom), phantom[::-1].copy()])
    layer = viewer.add_labels(series)
    widget.layer_combo.value = layer
    viewer.dims.set_point(0, 2)
    widget.find()
    pts = widget._points_layer
    assert pts.ndim == 4 and np.all(pts.data[:, 0] == 2)
    assert len(pts.data) == wc.count_critical(series[2]).total
    assert "time point (2,)" in widget.find_summary.text()
    widget.preview()
    wait_idle(qtbot, widget)
    assert "Time point (2,)" in widget.summary.text()
    widget.accept()
    assert wc.is_well_composed(layer.data[2].astype(bool))
    np.testing.assert_array_equal(layer.data[0], phantom)
    np.testing.assert_array_equal(layer.data[1], 0)


def test_lock_control_only_if_the_core_offers_it(viewer, widget, small_labels):
    import inspect

    from qtpy.QtCore import Qt

    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    item = widget.order_list.item(0)
    has = "locked" in inspect.signature(wc.repair_labels).parameters
    assert bool(item.flags() & Qt.ItemFlag.ItemIsUserCheckable) == has
    if has:
        item.setCheckState(Qt.CheckState.Checked)
        assert widget.locked() == [item.data(Qt.ItemDataRole.UserRole)]


def test_reorder_by_real_drag_and_drop(make_napari_viewer, qtbot, wait_idle, small_labels,
                                       monkeypatch):
    """A real mouse drag (QTest events through the platform's drag manager) under Xvfb."""
    from qtpy.QtCore import QPoint, Qt, QTimer
    from qtpy.QtGui import QGuiApplication
    from qtpy.QtTest import QTest
    from qtpy.QtWidgets import QApplication

    if QGuiApplication.platformName() != "xcb":
        pytest.skip("real drag and drop needs an X server (run under xvfb-run)")
    viewer = make_napari_viewer(show=True)
    _, widget = viewer.window.add_plugin_dock_widget("wellcomposed", "Well-composed repair")
    seen = _spy_order(monkeypatch)
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    qtbot.waitExposed(widget.order_list)
    assert widget.order() == [1, 2, 3, 0]
    lw = widget.order_list
    vp = lw.viewport()
    src = lw.visualItemRect(lw.item(2)).center()
    top = lw.visualItemRect(lw.item(0))
    dst = QPoint(top.center().x(), top.top() + 2)

    def move_and_drop():  # runs inside the drag's event loop
        for k in range(1, 11):
            QTest.mouseMove(vp, src + (dst - src) * (k / 10), 20)
        QTest.mouseRelease(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, dst,
                           20)

    def unstick():  # never leave a drag loop running if the drop did not happen
        if lw.state() == lw.State.DraggingState:
            QTest.keyClick(vp, Qt.Key.Key_Escape)
            QTest.mouseRelease(vp, Qt.MouseButton.LeftButton)

    viewer.window._qt_window.activateWindow()
    qtbot.wait(200)
    QTest.mousePress(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, src)
    QTimer.singleShot(150, move_and_drop)
    guard = QTimer()
    guard.setSingleShot(True)
    guard.timeout.connect(unstick)
    guard.start(3000)
    try:
        QTest.mouseMove(vp, src + QPoint(0, -QApplication.startDragDistance() - 5), 20)
        qtbot.waitUntil(lambda: widget.order() == [3, 1, 2, 0], timeout=5000)
    finally:
        guard.stop()
    widget.preview()
    wait_idle(qtbot, widget)
    assert seen == [[3, 1, 2, 0]]


def test_order_is_per_layer_and_kept_in_metadata(viewer, widget, phantom, small_labels):
    a = viewer.add_labels(small_labels, name="a")
    widget.layer_combo.value = a
    model = widget.order_list.model()
    model.moveRow(QModelIndex(), 1, QModelIndex(), 0)
    assert widget.order() == [2, 1, 3, 0]
    b = viewer.add_labels(phantom, name="b")
    widget.layer_combo.value = b
    assert widget.order() == [1, 0]  # b's own default, not a's order
    widget.layer_combo.value = a
    assert widget.order() == [2, 1, 3, 0]  # back from a's metadata
    assert a.metadata["wellcomposed"]["order"] == [2, 1, 3, 0]


def test_locked_label_is_passed_to_the_core(viewer, widget, qtbot, wait_idle, notes,
                                            small_labels):
    import inspect

    from qtpy.QtCore import Qt

    if "locked" not in inspect.signature(wc.repair_labels).parameters:
        pytest.skip("this core has no locked= keyword")
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    # label 3 has critical configurations of its own: locking it cannot hold -> an error note
    assert wc.count_critical(small_labels == 3).total > 0
    widget.order_list.item(2).setCheckState(Qt.CheckState.Checked)
    assert widget.locked() == [3]
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget._preview is None
    assert any(sev == "error" and "lock" in m for sev, m in notes)
    np.testing.assert_array_equal(layer.data, small_labels)


def test_topology_and_surfaces_before_after(viewer, widget, qtbot, wait_idle, small_labels):
    viewer.add_labels(small_labels, name="tissue crop")
    assert not widget.surface_button.enabled
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget.surface_button.enabled
    widget.order_list.setCurrentRow(1)  # the second most important label
    label = widget.order_list.item(1).data(wc_value_role())
    layers = widget.show_topology()
    assert [ly.name.split()[1] for ly in layers] == ["before", "after"]
    shown_label, before, after = widget._topology
    assert shown_label == label
    expected = wc.topology(widget._preview.result.image == label)[True]
    assert after.b0 == expected.b0 and after.closed_manifold and after.well_composed
    assert before == wc.topology(small_labels == label)[True]
    assert "Topology of label" in widget.topology_summary.text()
    again = widget.show_topology()  # replaces, does not pile up
    assert sum(ly.name.startswith("surface") for ly in viewer.layers) == len(again)


def wc_value_role():
    from wellcomposed.napari._widget import VALUE_ROLE

    return VALUE_ROLE


def test_preserve_topology_checkbox(viewer, widget, qtbot, wait_idle, small_labels):
    """Enabled only for greedy/minimal; the preview equals the core's repair with the option."""
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.method_combo.value = "paper"
    assert not widget.preserve_topology.enabled
    widget.method_combo.value = "minimal"
    assert widget.preserve_topology.enabled
    widget.preserve_topology.value = True
    widget.preview()
    wait_idle(qtbot, widget)
    expected = wc.repair_labels(small_labels, order=[1, 2, 3, 0], seed=0, method="minimal",
                                preserve_topology=True)
    free = wc.repair_labels(small_labels, order=[1, 2, 3, 0], seed=0, method="minimal")
    assert widget._preview.result.stats.changed == expected.stats.changed
    assert not np.array_equal(expected.image, free.image)
    assert "method minimal, topology preserved" in widget.summary.text()
    assert widget.accept()
    np.testing.assert_array_equal(layer.data, expected.image)
