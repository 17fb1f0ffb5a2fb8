"""Big (dask / zarr-backed) layers: Find on the visible slab or the whole volume, repair to zarr."""

import os

import numpy as np
import pytest

import wellcomposed as wc

da = pytest.importorskip("dask.array")
zarr = pytest.importorskip("zarr")

from wellcomposed import chunked  # noqa: E402
from wellcomposed.napari._sites import label_sites  # noqa: E402


@pytest.fixture
def noise():
    return (np.random.default_rng(4).random((40, 40, 40)) < 0.3).astype(np.uint8)


@pytest.fixture
def noise_labels():
    return np.random.default_rng(5).integers(0, 4, (40, 40, 40)).astype(np.uint8)


def _zarr(path, a, chunks=10):
    z = zarr.create_array(store=str(path), shape=a.shape, chunks=(chunks,) * a.ndim,
                          dtype=a.dtype)
    z[:] = a
    return z


class _Recorder:
    """An array-like that records the index ranges read along axis 0 (dask reads through it)."""

    def __init__(self, a):
        self.a, self.shape, self.dtype, self.ndim = a, a.shape, a.dtype, a.ndim
        self.rows = []

    def __getitem__(self, key):
        k0 = key[0] if isinstance(key, tuple) else key
        if isinstance(k0, slice):
            self.rows.append(range(*k0.indices(self.shape[0])))
        return self.a[key]


def _origins_in(sites_coords, axis, lo, hi):
    o = np.floor(sites_coords[:, axis])
    return int(((o >= lo) & (o < hi)).sum())


def _set_slice(viewer, layer, axis, index):
    """Move the dims slider of layer ``axis`` to index ``index`` (world coordinates)."""
    point = list(viewer.dims.point)
    off = viewer.dims.ndim - layer.ndim
    point[off + axis] = float(layer.translate[axis] + index * layer.scale[axis])
    viewer.dims.point = point


def test_picker_offers_dask_and_zarr_layers(viewer, widget, tmp_path, noise):
    x = da.from_array(noise, chunks=10)
    a = viewer.add_labels(x, name="dask")
    b = viewer.add_labels(_zarr(tmp_path / "in.zarr", noise), name="zarr")
    c = viewer.add_labels(noise.copy(), name="numpy")
    assert list(widget.layer_combo.choices) == [a, b, c]
    for layer in (a, b):
        widget.layer_combo.value = layer
        assert widget.big_form.native.isVisibleTo(widget)
        assert widget.preview_button.text == "Repair to zarr…"
        assert widget.order() == [1, 0]  # from the current slice, nothing else read
    widget.layer_combo.value = c
    assert not widget.big_form.native.isVisibleTo(widget)
    assert widget.preview_button.text == "Preview repair"


def test_slab_find_binary_reads_only_the_slab(viewer, widget, qtbot, wait_idle, noise):
    rec = _Recorder(noise)
    layer = viewer.add_labels(da.from_array(rec, chunks=10), scale=(2, 1, 1))
    widget.layer_combo.value = layer
    _set_slice(viewer, layer, 0, 25)
    widget.slab_spin.value = 3
    rec.rows.clear()
    widget.find()
    assert widget.busy
    wait_idle(qtbot, widget)
    # the slab is 22..28 along axis 0; read with one more layer (29): chunks 20..29 only
    assert rec.rows and min(r.start for r in rec.rows) >= 20 and max(r.stop for r in rec.rows) <= 30
    pts = widget._points_layer
    full = wc.find_critical(noise)
    coords = np.concatenate([full.c1, full.c2])
    expected = _origins_in(coords, 0, 22, 29)
    assert len(pts.data) == expected == widget._find_counts[0] + widget._find_counts[1]
    # exactly the configurations of the whole volume there (not those of the cut-out slab)
    got = {tuple(p) for p in np.asarray(pts.data)}
    want = {tuple(p) for p in coords[(np.floor(coords[:, 0]) >= 22) & (np.floor(coords[:, 0]) < 29)]}
    assert got == want
    text = widget.find_summary.text()
    assert "slab 22–28 of axis 0" in text and "slice 25 ± 3" in text and str(expected) in text
    # the points sit on the layer's world positions
    np.testing.assert_allclose(pts.scale, layer.scale)


def test_slab_find_multilabel_zarr(viewer, widget, qtbot, wait_idle, tmp_path, noise_labels):
    z = _zarr(tmp_path / "labels.zarr", noise_labels)
    layer = viewer.add_labels(z)
    widget.layer_combo.value = layer
    _set_slice(viewer, layer, 0, 4)
    widget.slab_spin.value = 5  # clipped: 0..9
    widget.find()
    wait_idle(qtbot, widget)
    full = label_sites(noise_labels)
    expected = _origins_in(full.coords, 0, 0, 10)
    assert len(widget._points_layer.data) == expected
    assert "slab 0–9 of axis 0" in widget.find_summary.text()
    assert widget.order() == [1, 2, 3, 0]


@pytest.mark.parametrize("backing", ["dask", "zarr"])
def test_whole_volume_find_count(viewer, widget, qtbot, wait_idle, tmp_path, noise, backing):
    data = (da.from_array(noise, chunks=10) if backing == "dask"
            else _zarr(tmp_path / "in.zarr", noise))
    layer = viewer.add_labels(data)
    widget.layer_combo.value = layer
    widget.whole_volume.value = True
    widget.find()
    wait_idle(qtbot, widget)
    counts = wc.count_critical(noise)
    assert chunked.count_critical(data) == counts
    assert widget._find_counts == (counts.c1, counts.c2)
    pts = widget._points_layer
    assert len(pts.data) == counts.total
    full = wc.find_critical(noise)
    want = {tuple(p) for p in np.concatenate([full.c1, full.c2])}
    assert {tuple(p) for p in np.asarray(pts.data)} == want
    assert (pts.features["kind"] == "C1").sum() == counts.c1
    text = widget.find_summary.text()
    assert "whole volume (64 blocks of (10, 10, 10))" in text and str(counts.total) in text


def test_whole_volume_find_caps_the_points(viewer, widget, qtbot, wait_idle, noise_labels):
    layer = viewer.add_labels(da.from_array(noise_labels, chunks=(10, 20, 15)))
    widget.layer_combo.value = layer
    widget.whole_volume.value = True
    widget.points_cap = 500
    widget.find()
    wait_idle(qtbot, widget)
    full = label_sites(noise_labels)
    assert widget._find_counts == (full.n_c1, full.n_c2)  # exact, merged over the labels
    assert len(widget._points_layer.data) == 500
    assert "showing the first 500 points" in widget.find_summary.text()


def _wait_new_layer(qtbot, widget, wait_idle, viewer, n_before):
    wait_idle(qtbot, widget, timeout=60000)
    assert len(viewer.layers) == n_before + 1, widget.summary.text()
    return viewer.layers[-1]


def test_repair_to_zarr_binary(viewer, widget, qtbot, wait_idle, tmp_path, noise):
    src = _zarr(tmp_path / "in.zarr", noise)
    layer = viewer.add_labels(src, scale=(2, 1, 0.5), translate=(10, -5, 3), name="mask")
    widget.layer_combo.value = layer
    n = len(viewer.layers)
    out = tmp_path / "out.zarr"
    assert widget.repair_to_zarr(out) is not None
    assert widget.busy and widget.cancel_button.enabled and not widget.find_button.enabled
    new = _wait_new_layer(qtbot, widget, wait_idle, viewer, n)
    assert widget.progress.value == widget.progress.max
    store = zarr.open_array(str(out), mode="r")
    result = np.asarray(store)
    assert wc.is_well_composed(result)
    assert np.all(result[noise != 0] == noise[noise != 0])  # grow-only
    assert (result != 0).sum() > (noise != 0).sum()
    np.testing.assert_array_equal(src[:], noise)  # input untouched
    assert layer.data is src and layer in viewer.layers
    # a new lazy layer over the new store, same geometry
    assert isinstance(new.data, zarr.Array) and os.path.samefile(new.data.store.root, out)
    np.testing.assert_allclose(new.scale, layer.scale)
    np.testing.assert_allclose(new.translate, layer.translate)
    assert new.metadata["wellcomposed"]["store"] == str(out)
    text = widget.summary.text()
    assert "binary" in text and "seed 0" in text and "'mask' is untouched" in text
    assert not widget.accept_button.enabled  # nothing to accept: the result is a new layer
    # the new layer is itself a big layer: a whole-volume Find finds nothing
    widget.layer_combo.value = new
    widget.whole_volume.value = True
    widget.find()
    wait_idle(qtbot, widget)
    assert widget._find_counts == (0, 0)


def test_repair_to_zarr_multilabel_dask(viewer, widget, qtbot, wait_idle, tmp_path,
                                        noise_labels):
    from qtpy.QtCore import QModelIndex

    x = da.from_array(noise_labels, chunks=10)
    layer = viewer.add_labels(x, scale=(1, 2, 3))
    widget.layer_combo.value = layer
    assert widget.table.model.moveRow(QModelIndex(), 2, QModelIndex(), 0)  # 3 on top
    assert widget.order() == [3, 1, 2, 0]
    widget.seed_spin.value = 7
    n = len(viewer.layers)
    widget.repair_to_zarr(tmp_path / "labels_out.zarr")
    new = _wait_new_layer(qtbot, widget, wait_idle, viewer, n)
    result = np.asarray(new.data)
    assert wc.is_well_composed(result)
    rank = {v: i for i, v in enumerate([3, 1, 2, 0])}
    changed = result != noise_labels
    assert changed.any()
    old_rank = np.vectorize(rank.get)(noise_labels[changed])
    new_rank = np.vectorize(rank.get)(result[changed])
    assert np.all(new_rank < old_rank)  # only moves to more important labels
    np.testing.assert_array_equal(np.asarray(layer.data), noise_labels)
    np.testing.assert_allclose(new.scale, layer.scale)
    text = widget.summary.text()
    assert "multi-label" in text and "order [3, 1, 2, 0]" in text and "seed 7" in text


def test_repair_button_asks_for_the_store(viewer, widget, qtbot, wait_idle, tmp_path, noise,
                                          monkeypatch):
    from qtpy.QtWidgets import QFileDialog

    asked = []

    def fake(parent, caption, directory, filter_, **kwargs):
        asked.append(directory)
        return str(tmp_path / "picked"), filter_

    monkeypatch.setattr(QFileDialog, "getSaveFileName", staticmethod(fake))
    src = _zarr(tmp_path / "in.zarr", noise)
    layer = viewer.add_labels(src, name="in")
    widget.layer_combo.value = layer
    n = len(viewer.layers)
    widget.preview_button.native.click()
    _wait_new_layer(qtbot, widget, wait_idle, viewer, n)
    assert asked == [str(tmp_path / "in_wellcomposed.zarr")]  # next to the input store
    assert wc.is_well_composed(np.asarray(zarr.open_array(str(tmp_path / "picked.zarr"))))


@pytest.mark.parametrize("method", ["minimal", "exact"])
def test_unsupported_methods_are_refused(viewer, widget, tmp_path, notes, noise, method):
    layer = viewer.add_labels(da.from_array(noise, chunks=10))
    widget.layer_combo.value = layer
    widget.method_combo.value = method
    out = tmp_path / "out.zarr"
    assert widget.repair_to_zarr(out) is None
    assert not out.exists() and not widget.busy
    assert any(sev == "error" and repr(method) in m and "paper or greedy" in m for sev, m in notes)


def test_never_writes_into_the_input_or_a_used_directory(viewer, widget, tmp_path, notes, noise):
    src = _zarr(tmp_path / "in.zarr", noise)
    layer = viewer.add_labels(src)
    widget.layer_combo.value = layer
    assert widget.repair_to_zarr(tmp_path / "in.zarr") is None
    assert any("never writes into its input" in m for _, m in notes)
    used = tmp_path / "used"
    used.mkdir()
    (used / "file.txt").write_text("keep me")
    assert widget.repair_to_zarr(used) is None
    assert any("not an empty directory" in m for _, m in notes)
    assert (used / "file.txt").read_text() == "keep me"
    np.testing.assert_array_equal(src[:], noise)


@pytest.mark.parametrize("when", ["reading labels", "repairing"])
def test_cancel_removes_the_partial_store(viewer, widget, qtbot, wait_idle, tmp_path, notes,
                                          noise, monkeypatch, when):
    import wellcomposed.napari._lazy as mod

    if when == "reading labels":  # cancelled between two batches of the label pass
        real = mod.lazy_values

        def slow(x, **kw):
            widget.session.job.cancel.wait(10)
            return real(x, **kw)

        monkeypatch.setattr(mod, "lazy_values", slow)
    else:  # cancelled by the dask callback in the middle of phase 1
        real_post = mod._DaskProgress._posttask

        def post(self, *args):
            real_post(self, *args)
            if self.done == 5:
                self.job.cancel.set()

        monkeypatch.setattr(mod._DaskProgress, "_posttask", post)
    layer = viewer.add_labels(da.from_array(noise, chunks=10))
    widget.layer_combo.value = layer
    out = tmp_path / "out.zarr"
    n = len(viewer.layers)
    widget.repair_to_zarr(out)
    if when == "reading labels":
        widget.cancel_button.native.click()
    wait_idle(qtbot, widget, timeout=60000)
    assert not out.exists()
    assert len(viewer.layers) == n
    assert any("cancelled" in m for _, m in notes)
    assert widget.preview_button.enabled


def test_4d_dask_layer_slab_find_at_the_time_point(viewer, widget, qtbot, wait_idle, noise):
    series = da.stack([da.zeros_like(da.from_array(noise, chunks=10)),
                       da.from_array(noise, chunks=10)])
    layer = viewer.add_labels(series)
    widget.layer_combo.value = layer
    viewer.dims.set_point(0, 1)
    _set_slice(viewer, layer, 1, 12)
    widget.slab_spin.value = 2
    widget.find()
    wait_idle(qtbot, widget)
    pts = widget._points_layer
    assert pts.ndim == 4 and np.all(pts.data[:, 0] == 1)
    full = wc.find_critical(noise)
    assert len(pts.data) == _origins_in(np.concatenate([full.c1, full.c2]), 0, 10, 15)
    assert "time point (1,)" in widget.find_summary.text()
