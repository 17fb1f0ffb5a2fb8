"""The dock widget: find, preview, accept / undo, discard, importance order, cancel, errors."""

import importlib

import numpy as np
import pytest
from qtpy.QtCore import QModelIndex

import wellcomposed as wc
from wellcomposed.napari._widget import RepairWidget


def _find(qtbot, widget, wait_idle):
    """Find runs in the worker: start it, wait for the points."""
    assert widget.find() is not None
    wait_idle(qtbot, widget)
    return widget.session.sites.result.sites


def _move(widget, src, dst):
    """Qt's reordering entry point on the table's model (what a drop does)."""
    return widget.table.model.moveRow(QModelIndex(), src, QModelIndex(), dst)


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
    f = viewer.layers["float image"]
    names = [c for c in widget.layer_combo.choices]
    assert names == [a, b, f]  # the float layer is listed, with the reason
    assert "float" in widget.layer_combo.native.itemText(2)
    viewer.layers.remove(a)
    assert set(widget.layer_combo.choices) == {b, f}
    b.name = "renamed"
    combo = widget.layer_combo.native
    assert "renamed" in [combo.itemText(i) for i in range(combo.count())]


def test_find_binary_one_point_per_configuration(viewer, widget, qtbot, wait_idle, phantom):
    layer = viewer.add_labels(phantom, scale=(2, 1, 0.5), translate=(10, -5, 3))
    widget.layer_combo.value = layer
    sites = _find(qtbot, widget, wait_idle)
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
    _find(qtbot, widget, wait_idle)
    assert [l for l in viewer.layers if l.metadata.get("wellcomposed_role") == "sites"] == [pts]


def test_find_multilabel_merges_shared_configurations(viewer, widget, qtbot, wait_idle):
    labels = np.ones((1, 2, 2), np.uint8)
    labels[0, 0, 0] = labels[0, 1, 1] = 2
    labels = np.pad(labels, 1, constant_values=3)
    layer = viewer.add_labels(labels)
    widget.layer_combo.value = layer
    _find(qtbot, widget, wait_idle)
    feats = widget._points_layer.features
    per_label = {v: wc.count_critical(labels == v) for v in (1, 2, 3)}
    assert per_label[1].c1 == per_label[2].c1 == 1
    c1_shared = feats[(feats["kind"] == "C1") & (feats["labels"] == "1,2")]
    assert len(c1_shared) == 1


def test_previous_next_move_the_slice(viewer, widget, qtbot, wait_idle, phantom):
    layer = viewer.add_labels(phantom)
    widget.layer_combo.value = layer
    _find(qtbot, widget, wait_idle)
    pts = widget._points_layer
    w1 = widget.step(+1)
    assert pts.selected_data == {0}
    cur = widget._current_layer  # the current point, ringed
    assert cur is not None and cur in viewer.layers
    np.testing.assert_allclose(cur.data[0], pts.data[0])
    assert cur.canvas_size_limits[0] > pts.canvas_size_limits[0] >= 5  # visible at any zoom
    assert widget.point_label.text().startswith(f"#1/{len(pts.data)} C")
    assert widget.point_label.toolTip() == widget.point_label.text()  # full text when elided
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
    _find(qtbot, widget, wait_idle)
    widget.preview()
    wait_idle(qtbot, widget)
    np.testing.assert_array_equal(layer.data, before)  # untouched until Accept
    preview = widget._preview_layer
    assert preview is not None and preview.data.dtype == np.uint8
    assert preview.data.astype(bool).sum() == widget._preview.outcome.result.stats.changed > 0
    assert "seed 0" in widget.summary.text() and "order [1, 2, 3, 0]" in widget.summary.text()
    # the one count, and what the default "keep every label in one piece" achieved
    n = wc.count_critical_labels(before).total
    assert f"{n} critical configurations repaired" in widget.summary.text()
    breaks = widget._preview.outcome.result.stats.topology_breaks
    assert ("every label kept in one piece" in widget.summary.text()) == (not breaks)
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
    assert widget._preview.params.binary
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
    assert _move(widget, 2, 0)  # 3 to the top
    assert widget.order() == [3, 1, 2, 0]
    assert layer.metadata["wellcomposed"]["order"] == [3, 1, 2, 0]
    widget.preview()
    wait_idle(qtbot, widget)
    assert seen == [[3, 1, 2, 0]]
    assert widget._preview.outcome.result.stats.order == (3, 1, 2, 0)
    assert "order [3, 1, 2, 0]" in widget.summary.text()


def test_multilabel_preview_yellow_by_default_or_by_new_label(viewer, widget, qtbot, wait_idle,
                                                              small_labels):
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    res = widget._preview.outcome.result
    preview = widget._preview_layer
    assert set(np.unique(preview.data)) == {0, 1}  # every changed voxel: the paper's yellow
    assert preview.data.astype(bool).sum() == res.stats.changed
    assert np.isclose(preview.colormap.map(1), [1.0, 0.9, 0.0, 1.0]).all()
    widget.by_label.value = True  # option: colour by the label each voxel became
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
    job = widget.preview()
    viewer.layers.remove(layer)
    assert job.cancel.is_set() and not widget.busy  # cancelled at once, the worker winds down
    assert job.done.wait(30)
    wait_idle(qtbot, widget)
    # the worker's end is handed to the GUI thread after ``done``: wait for it, not a time
    qtbot.waitUntil(lambda: any("removed" in m for _, m in notes), timeout=30000)
    assert widget._preview is None and len(viewer.layers) == 0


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
    _find(qtbot, widget, wait_idle)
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

    from wellcomposed.napari._label_table import LOCK

    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    model = widget.table.model
    idx = model.index(0, LOCK)
    has = "locked" in inspect.signature(wc.repair_labels).parameters
    assert bool(model.flags(idx) & Qt.ItemFlag.ItemIsUserCheckable) == has
    if has:
        assert model.setData(idx, Qt.CheckState.Checked, Qt.ItemDataRole.CheckStateRole)
        assert widget.locked() == [widget.order()[0]]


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
    tv = widget.order_list  # the label table's view
    qtbot.waitExposed(tv)
    assert widget.order() == [1, 2, 3, 0]
    vp = tv.viewport()
    from wellcomposed.napari._label_table import NAME

    src = tv.visualRect(tv.model().index(2, NAME)).center()
    top = tv.visualRect(tv.model().index(0, NAME))
    dst = QPoint(top.center().x(), top.top() + 2)

    def move_and_drop():  # runs inside the drag's event loop
        for k in range(1, 11):
            QTest.mouseMove(vp, src + (dst - src) * (k / 10), 20)
        QTest.mouseRelease(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, dst,
                           20)

    def unstick():  # never leave a drag loop running if the drop did not happen
        if tv.state() == tv.State.DraggingState:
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
    _move(widget, 1, 0)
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
    widget.session.set_locked(3, True)
    assert widget.locked() == [3]
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget._preview is None
    assert any(sev == "error" and "lock" in m for sev, m in notes)
    np.testing.assert_array_equal(layer.data, small_labels)


def test_topology_and_surfaces_before_after(viewer, widget, qtbot, wait_idle, small_labels):
    viewer.add_labels(small_labels, name="tissue crop")
    # no preview: the button exports the surface of the layer as it is
    assert widget.surface_button.text.startswith("Export surface")
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget.surface_button.enabled and widget.surface_button.text.startswith("Topology")
    label = widget.order()[1]  # the second most important label
    widget.table.select_value(label)
    assert widget.table.selected_value() == label
    layers = widget.show_topology()
    assert [ly.name.split()[1] for ly in layers] == ["before", "after"]
    shown_label, before, after = widget._topology
    assert shown_label == label
    expected = wc.topology(widget._preview.outcome.result.image == label)[True]
    assert after.b0 == expected.b0 and after.closed_manifold and after.well_composed
    assert before == wc.topology(small_labels == label)[True]
    assert "Topology of label" in widget.topology_summary.text()
    again = widget.show_topology()  # replaces, does not pile up
    assert sum(ly.name.startswith("surface") for ly in viewer.layers) == len(again)


def test_preserve_topology_checkbox(viewer, widget, qtbot, wait_idle, small_labels):
    """Enabled only for greedy/minimal; the preview equals the core's repair with the option."""
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.method_combo.value = "paper"
    assert not widget.preserve_topology.enabled
    widget.method_combo.value = "minimal"
    assert widget.preserve_topology.enabled
    widget.preserve_topology.value = True
    # the option on its own (the default "keep every label in one piece" already keeps these)
    widget.keep_labels.value = False
    widget.preview()
    wait_idle(qtbot, widget)
    expected = wc.repair_labels(small_labels, order=[1, 2, 3, 0], seed=0, method="minimal",
                                preserve_topology=True)
    free = wc.repair_labels(small_labels, order=[1, 2, 3, 0], seed=0, method="minimal")
    assert widget._preview.outcome.result.stats.changed == expected.stats.changed
    assert not np.array_equal(expected.image, free.image)
    assert "method minimal, topology preserved" in widget.summary.text()
    assert widget.accept()
    np.testing.assert_array_equal(layer.data, expected.image)


# --- issue 10 -----------------------------------------------------------------------------------


@pytest.mark.parametrize("change", ["move", "lock", "method", "seed", "paint"])
def test_accept_refuses_a_stale_preview(viewer, widget, qtbot, wait_idle, notes, small_labels,
                                        change):
    """Issue 10.1: a change after Preview makes it out of date; Accept never applies it."""
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget.accept_button.enabled
    if change == "move":
        assert _move(widget, 2, 0)
    elif change == "lock":
        if not widget.session.locked_supported:
            pytest.skip("no locked= in this core")
        widget.session.set_locked(2, True)
    elif change == "method":
        widget.method_combo.value = "greedy"
    elif change == "seed":
        widget.seed_spin.value = 5
    elif change == "paint":
        layer.paint((0, 0, 0), 3, refresh=True)
    qtbot.wait(10)
    before = layer.data.copy()
    assert not widget.accept_button.enabled
    assert "out of date: preview again" in widget.summary.text().lower()
    assert "out of date: Preview again" in widget._preview_layer.name
    assert widget.accept() is False
    np.testing.assert_array_equal(layer.data, before)  # nothing written
    assert any("not applied" in m for _, m in notes)
    if change == "move":  # preview again: the new order's result is accepted
        widget.preview()
        wait_idle(qtbot, widget)
        assert widget.accept()
        expected = wc.repair_labels(small_labels, order=[3, 1, 2, 0], seed=0,
                                    keep_topology=True).image
        np.testing.assert_array_equal(layer.data, expected)
        assert layer.metadata["wellcomposed"]["order"] == [3, 1, 2, 0]


def test_find_runs_in_the_worker_with_cancel(viewer, widget, qtbot, wait_idle, notes):
    from wellcomposed.napari import _jobs as _model  # FindJob calls _jobs.label_sites

    labels = np.random.default_rng(2).integers(0, 40, (30, 30, 30)).astype(np.uint8)
    layer = viewer.add_labels(labels)
    widget.layer_combo.value = layer
    gate = __import__("threading").Event()
    real = _model.label_sites

    def slow(*args, progress=None, **kw):  # waits in the worker until the test cancelled
        gate.wait(20)
        return real(*args, progress=progress, **kw)

    _model.label_sites = slow
    try:
        job = widget.find()
        assert widget.busy and widget.cancel_button.enabled and not widget.find_button.enabled
        widget.cancel_button.native.click()
        gate.set()
        wait_idle(qtbot, widget)
    finally:
        _model.label_sites = real
    assert job.cancel.is_set() and widget._points_layer is None
    assert any("cancelled" in m for _, m in notes)
    # and a Find that runs to the end gives every label's counts in the table
    _find(qtbot, widget, wait_idle)
    per = wc.count_critical_labels(labels)
    for e in widget.session.labels:
        assert (e.c1, e.c2) == tuple(per[e.value])


def test_progress_reported_during_find(viewer, widget, qtbot, wait_idle):
    labels = np.random.default_rng(3).integers(0, 30, (24, 24, 24)).astype(np.uint8)
    widget.layer_combo.value = viewer.add_labels(labels)
    seen = []
    widget.progress.changed.connect(seen.append)
    _find(qtbot, widget, wait_idle)
    assert seen and seen[-1] == 1000


def test_closing_the_widget_during_a_run_stops_it(make_napari_viewer, qtbot, monkeypatch):
    """Issue 10.9: no 'wrapped C/C++ object has been deleted', the worker is cancelled."""
    from wellcomposed.data import noisy_phantom

    monkeypatch.setattr(importlib.import_module("wellcomposed.repair"), "_BATCH_POPS", 16)
    viewer = make_napari_viewer()
    dock, widget = viewer.window.add_plugin_dock_widget("wellcomposed", "Well-composed repair")
    vol = noisy_phantom(shape=(64, 64, 64), sigma=0.5, seed=1).astype(np.uint8)
    widget.layer_combo.value = viewer.add_labels(vol)
    job = widget.preview()
    assert widget.busy
    viewer.window.remove_dock_widget(dock)
    widget.close()
    assert job.cancel.is_set() and job.done.wait(30)
    qtbot.wait(50)  # any queued signal would be delivered (and dropped) here
    assert widget.runner.running == []


def test_names_and_colours_from_features_refresh(viewer, widget, small_labels):
    import pandas as pd

    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    assert widget.session.entry(2).name == ""
    layer.features = pd.DataFrame({"index": [0, 1, 2, 3],
                                   "name": ["bg", "CSF", "grey matter", "white matter"]})
    assert widget.session.entry(2).name == "grey matter"
    from wellcomposed.napari._label_table import NAME

    row = widget.order().index(2)
    assert widget.table.model.index(row, NAME).data() == "grey matter"
    assert widget.session.entry(2).color is not None


def test_table_buttons_keyboard_filter_and_sort(viewer, widget, qtbot, small_labels):
    from qtpy.QtCore import Qt

    from wellcomposed.napari._label_table import C1, RANK

    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    t = widget.table
    t.select_value(3)
    t.top_button.click()
    assert widget.order() == [3, 1, 2, 0] and t.selected_value() == 3
    t.down_button.click()
    assert widget.order() == [1, 3, 2, 0]
    t.bottom_button.click()
    assert widget.order() == [1, 2, 0, 3]
    t.up_button.click()
    assert widget.order() == [1, 2, 3, 0]
    t.view.setFocus()
    qtbot.keyClick(t.view, Qt.Key.Key_Home, Qt.KeyboardModifier.ControlModifier)
    assert widget.order() == [3, 1, 2, 0]
    # sorting the view does not change the importance order, and says so
    t.view.sortByColumn(C1, Qt.SortOrder.DescendingOrder)
    assert widget.order() == [3, 1, 2, 0]
    assert "importance order (#) is unchanged" in t.note.text()
    assert not t.view.dragEnabled()
    t.view.sortByColumn(RANK, Qt.SortOrder.AscendingOrder)
    assert t.view.dragEnabled() and not t.note.isVisibleTo(t)
    # filter
    t.filter.setText("2")
    assert t.proxy.rowCount() == 1 and "1 of 4 labels shown" in t.note.text()
    t.filter.setText("")
    assert t.proxy.rowCount() == 4
    from wellcomposed.napari._label_table import compact

    assert [compact(v) for v in (0, 9999, 12507, 1_250_000)] == ["0", "9999", "12.5k", "1.25M"]
    assert compact(12507, "+") == "+12.5k"


def test_float_image_is_listed_with_a_threshold(needs_gl, viewer, widget):
    img = np.zeros((8, 8, 8), np.float32)
    img[2:6, 2:6, 2:6] = 0.9
    f = viewer.add_image(img, name="prob", scale=(2, 2, 2))
    widget.layer_combo.value = f
    assert widget.layer is None and not widget.find_button.enabled
    assert "float" in widget.float_note.text() and widget.float_form.native.isVisibleTo(widget)
    new = widget.threshold()
    assert new in viewer.layers and widget.layer is new
    np.testing.assert_array_equal(new.data, (img > 0.5).astype(np.uint8))
    np.testing.assert_allclose(new.scale, f.scale)


def test_keyboard_shortcuts_step_through_points(viewer, widget, qtbot, wait_idle, phantom):
    from wellcomposed.napari._widget import NEXT_KEY, PREV_KEY

    layer = viewer.add_labels(phantom)
    widget.layer_combo.value = layer
    _find(qtbot, widget, wait_idle)
    keymap = {str(k).replace("+", "-").lower(): f for k, f in viewer.keymap.items()}
    keymap[NEXT_KEY.lower()](viewer)
    assert widget._site_index == 0
    keymap[NEXT_KEY.lower()](viewer)
    keymap[PREV_KEY.lower()](viewer)
    assert widget._site_index == 0


def test_moving_the_slice_keeps_the_preview(viewer, widget, qtbot, wait_idle, small_labels):
    """Slicing (napari's set_data event) is not an edit: the preview stays acceptable."""
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    viewer.dims.set_point(0, 5)
    viewer.dims.set_point(0, 30)
    qtbot.wait(10)
    assert widget.session.preview_stale is None and widget.accept_button.enabled
    assert widget.accept()


def _wait_surface(qtbot, widget):
    qtbot.waitUntil(lambda: widget._surface_job is None, timeout=60000)
    qtbot.wait(10)


def test_export_surface_after_accept(viewer, widget, qtbot, wait_idle, small_labels, tmp_path):
    """Preview + Accept, then the one surface button exports: a Surface layer in the layer's
    world coordinates and a file; an existing file is kept unless replacing is confirmed."""
    layer = viewer.add_labels(small_labels.copy(), name="tissue crop", scale=(2, 1, 0.5),
                              translate=(10, -5, 3))
    widget.layer_combo.value = layer
    assert widget.surface_button.text.startswith("Export surface")
    widget.preview()
    wait_idle(qtbot, widget)
    assert widget.surface_button.text.startswith("Topology")  # with a preview: before / after
    label = widget.order()[1]
    widget.table.select_value(label)
    assert widget.accept()
    assert widget.surface_button.text.startswith("Export surface") and \
        widget.surface_button.enabled
    widget.table.select_value(label)
    out = tmp_path / "label.stl"
    assert widget.export_surface(out) is not None
    assert not widget.surface_button.enabled  # one surface job at a time
    _wait_surface(qtbot, widget)
    surf = widget._surface_layer
    assert surf in viewer.layers and surf.metadata["wellcomposed"]["label"] == label
    expected = wc.surface(layer.data, label, spacing=(2, 1, 0.5))
    verts, faces = surf.data[0], surf.data[1]
    np.testing.assert_allclose(verts, expected.vertices + (10, -5, 3))
    assert len(faces) == len(expected.faces)
    # the vertices span the label's voxels in world coordinates
    idx = np.argwhere(layer.data == label)
    lo = (idx.min(0) - 0.5) * (2, 1, 0.5) + (10, -5, 3)
    hi = (idx.max(0) + 0.5) * (2, 1, 0.5) + (10, -5, 3)
    assert np.all(verts.min(0) >= lo - 1e-6) and np.all(verts.max(0) <= hi + 1e-6)
    assert out.exists() and "saved to" in widget.topology_summary.text()
    import meshio

    assert len(meshio.read(out).cells_dict["triangle"]) == len(faces)
    # again: replaces the Surface layer; the existing file is kept unless confirmed
    before = out.read_bytes()
    out.write_bytes(b"keep me")
    widget.export_surface(out, overwrite=False)
    _wait_surface(qtbot, widget)
    assert out.read_bytes() == b"keep me" and "not replaced" in widget.topology_summary.text()
    assert sum(ly.metadata.get("wellcomposed", {}) == {"label": label, "source": layer.name}
               for ly in viewer.layers) == 1
    widget.export_surface(out, overwrite=True)
    _wait_surface(qtbot, widget)
    assert out.read_bytes() == before
    # the dialog path is injectable: the widget asks it only when no path is given
    asked = []
    widget.surfaces.ask_path = lambda ly, v: asked.append(v) or str(tmp_path / "asked.ply")
    widget.export_surface()
    _wait_surface(qtbot, widget)
    assert asked == [label] and (tmp_path / "asked.ply").exists()


def test_export_surface_not_well_composed(viewer, widget, qtbot, small_labels, notes, tmp_path):
    layer = viewer.add_labels(small_labels.copy(), name="raw")
    widget.layer_combo.value = layer
    label = next(v for v in widget.order() if wc.count_critical(small_labels == v).total)
    widget.table.select_value(label)
    widget.export_surface(tmp_path / "x.stl")
    _wait_surface(qtbot, widget)
    text = widget.topology_summary.text()
    assert "not well-composed" in text and "Preview repair + Accept first" in text
    assert not (tmp_path / "x.stl").exists()
    assert not any(ly.metadata.get("wellcomposed", {}).get("label") == label
                   for ly in viewer.layers if ly is not layer)
    assert [m for sev, m in notes if "not well-composed" in m]


def test_find_again_updates_points_in_one_go(viewer, widget, qtbot, wait_idle, small_labels):
    """The second Find updates the Points layer in place: data, features and colours agree."""
    from wellcomposed.napari._sites import KIND_COLORS

    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    _find(qtbot, widget, wait_idle)
    pts = widget._points_layer
    layer.data = np.ascontiguousarray(small_labels[:, :20])  # fewer configurations
    widget.layer_combo.value = layer
    sites = _find(qtbot, widget, wait_idle)
    assert widget._points_layer is pts and len(pts.data) == len(sites)
    np.testing.assert_array_equal(pts.data, sites.coords)
    assert len(pts.features) == len(sites) and len(pts.face_color) == len(sites)
    is_c1 = np.asarray(pts.features["kind"]) == "C1"
    np.testing.assert_array_equal(is_c1, sites.kind == "C1")
    np.testing.assert_allclose(pts.face_color[is_c1], np.tile(KIND_COLORS["C1"], (is_c1.sum(), 1)))
    np.testing.assert_allclose(pts.face_color[~is_c1],
                               np.tile(KIND_COLORS["C2"], ((~is_c1).sum(), 1)))
    assert list(pts.features["labels"].astype(str)) == list(sites.labels)
    assert len(pts._view_data) <= len(pts.data)  # re-sliced for the new points


def test_table_sorted_by_a_count_follows_find_and_stays_usable(viewer, widget, qtbot,
                                                               wait_idle, small_labels):
    """Not a dynamic sort filter: a view sorted by C1 is sorted again when Find brings the
    counts; the importance order does not move. The table stays enabled while Find runs (a
    Find depends on no order or lock) but not while Preview runs."""
    from qtpy.QtCore import Qt

    from wellcomposed.napari._label_table import C1, VALUE_ROLE

    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    order = widget.order()
    t = widget.table
    t.view.sortByColumn(C1, Qt.SortOrder.DescendingOrder)
    assert widget.find() is not None
    assert widget.busy and t.isEnabled()
    wait_idle(qtbot, widget)
    counts = widget.session.sites.result.sites.per_label
    shown = [t.proxy.index(r, 0).data(VALUE_ROLE) for r in range(t.proxy.rowCount())]
    c1 = [counts[v][0] for v in shown]
    assert c1 == sorted(c1, reverse=True) and c1[0] > 0
    assert widget.order() == order
    assert widget.preview() is not None
    assert widget.busy and not t.isEnabled()
    wait_idle(qtbot, widget)
    assert t.isEnabled()


def test_buttons_updated_once_per_click_and_once_per_result(viewer, widget, qtbot, wait_idle,
                                                            small_labels, monkeypatch):
    """A click that starts a job and a job's end each set the buttons once (the session's
    events during them were four updates per Find), and they are right afterwards."""
    layer = viewer.add_labels(small_labels)
    widget.layer_combo.value = layer
    calls = []
    real = widget.surfaces.button_state  # asked once per real update of the buttons
    monkeypatch.setattr(widget.surfaces, "button_state", lambda *a: calls.append(1) or real(*a))
    assert widget.find() is not None
    assert len(calls) == 1 and not widget.find_button.enabled and widget.cancel_button.enabled
    wait_idle(qtbot, widget)
    assert len(calls) == 2 and widget.find_button.enabled and not widget.cancel_button.enabled
    assert widget.next_button.enabled  # the points are there
