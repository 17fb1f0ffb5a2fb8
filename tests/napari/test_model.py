"""The Qt-free session model: stale previews are refused, the order is an evented list."""

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.napari._model import STALE_HINT, Session


class Layer:
    """The least a layer needs: data, name, metadata (no napari, no Qt)."""

    def __init__(self, data, name="seg"):
        self.data, self.name, self.metadata = data, name, {}


@pytest.fixture
def labels():
    from wellcomposed.data import load_tissue

    return np.ascontiguousarray(load_tissue()[20:60, 90:130, 70:110])


def _session(data):
    s = Session()
    layer = Layer(data.copy())
    s.set_layer(layer, sorted(np.unique(data).tolist()))
    return s, layer


def _run(s, job):
    return s.finish(job, job.run())


def _preview(s):
    job = s.start_preview()
    status, p = _run(s, job)
    assert status == "ok"
    return p


def test_default_order_moves_and_metadata(labels):
    s, layer = _session(labels)
    assert s.order() == [1, 2, 3, 0]
    assert s.to_top(3) == 0 and s.order() == [3, 1, 2, 0]
    assert s.move_by(3, +1) == 1 and s.order() == [1, 3, 2, 0]
    assert s.to_bottom(1) == 3 and s.order() == [3, 2, 0, 1]
    s.move(0, 0)
    assert s.order() == [0, 3, 2, 1]
    assert layer.metadata["wellcomposed"]["order"] == [0, 3, 2, 1]
    s.set_order([1, 2, 3, 0])
    assert s.order() == [1, 2, 3, 0]
    with pytest.raises(ValueError, match="must list the labels"):
        s.set_order([1, 2, 3])
    # a new session on the same layer restores the stored order
    s.to_top(2)
    t = Session()
    t.set_layer(layer, [0, 1, 2, 3])
    assert t.order() == [2, 1, 3, 0]


def test_preview_matches_the_core_and_accept_writes_it(labels):
    s, layer = _session(labels)
    p = _preview(s)
    expected = wc.repair_labels(labels, order=[1, 2, 3, 0], seed=0, keep_topology=True)
    np.testing.assert_array_equal(p.outcome.result.image, expected.image)
    np.testing.assert_array_equal(layer.data, labels)  # untouched until accept
    assert s.preview_stale is None and s.can_accept
    assert s.entry(1).gained == int(((expected.image == 1) & (labels != 1)).sum())
    n = s.accept()
    assert n == expected.stats.changed > 0
    np.testing.assert_array_equal(layer.data, expected.image)
    assert s.preview is None and s.can_undo
    s.undo()
    np.testing.assert_array_equal(layer.data, labels)


@pytest.mark.parametrize("change", ["move", "lock", "method", "seed", "topology", "paint",
                                    "replace"])
def test_any_change_after_preview_makes_it_stale(labels, change):
    s, layer = _session(labels)
    _preview(s)
    if change == "move":
        s.to_top(3)
    elif change == "lock":
        if not s.locked_supported:
            pytest.skip("no locked= in this core")
        s.set_locked(2, True)
    elif change == "method":
        s.set_settings(method="greedy")
    elif change == "seed":
        s.set_settings(seed=7)
    elif change == "topology":
        s.set_settings(method="greedy")
        _preview(s)
        s.set_settings(preserve_topology=True)
    elif change == "paint":
        layer.data[0, 0, 0] = 2
        s.data_changed()
    elif change == "replace":
        layer.data = layer.data.copy()
    reason = s.preview_stale
    assert reason and "changed" in reason
    assert not s.can_accept
    before = layer.data.copy()
    with pytest.raises(ValueError, match=STALE_HINT):
        s.accept()
    np.testing.assert_array_equal(layer.data, before)  # nothing written


def test_stale_reason_names_what_changed(labels):
    s, _ = _session(labels)
    _preview(s)
    s.to_top(3)
    assert s.preview_stale == "the importance order changed"
    s.set_settings(method="greedy")
    assert s.preview_stale == "the importance order and the method changed"


def test_preview_after_reorder_uses_the_new_order_and_accepts(labels):
    """The bug of issue 10: the order moved after a preview; a new preview is the new order's."""
    s, layer = _session(labels)
    _preview(s)
    s.to_top(3)
    assert s.preview_stale
    p = _preview(s)
    assert p.params.order == (3, 1, 2, 0) and s.can_accept
    s.accept()
    expected = wc.repair_labels(labels, order=[3, 1, 2, 0], seed=0, keep_topology=True).image
    np.testing.assert_array_equal(layer.data, expected)
    assert layer.metadata["wellcomposed"]["order"] == [3, 1, 2, 0]


def test_edit_without_an_event_is_caught_by_the_voxel_check(labels):
    s, layer = _session(labels)
    _preview(s)
    layer.data[5, 5, 5] = 3 if layer.data[5, 5, 5] != 3 else 1  # no data_changed() call
    assert s.check_accept() and "changed" in s.check_accept()
    with pytest.raises(ValueError):
        s.accept()


def test_data_change_during_a_run_drops_the_result(labels):
    s, layer = _session(labels)
    job = s.start_preview()
    assert s.busy and s.start_find() is None  # one job at a time
    s.data_changed()
    assert job.cancel.is_set()
    try:
        result = job.run()
    except wc.RepairCancelled as exc:
        status, detail = s.finish(job, error=exc)
    else:
        status, detail = s.finish(job, result)
    assert status == "dropped" and "changed" in detail
    assert s.preview is None and not s.busy


def test_find_counts_per_label(labels):
    s, _ = _session(labels)
    status, sites = _run(s, s.start_find())
    assert status == "ok"
    per = wc.count_critical_labels(labels)
    for v in (0, 1, 2, 3):
        assert (s.entry(v).c1, s.entry(v).c2) == tuple(per[v])
    s.data_changed()
    assert s.sites.invalid


def test_random_seed_is_not_a_change(labels):
    s, _ = _session(labels)
    s.set_settings(random_seed=True)
    p = _preview(s)
    assert p.params.seed is not None and s.preview_stale is None
    s.set_settings(random_seed=False, seed=p.params.seed)
    assert s.preview_stale is None
    s.set_settings(seed=p.params.seed + 1)
    assert s.preview_stale == "the seed changed"


def test_cancel_between_batches(labels, monkeypatch):
    import importlib

    monkeypatch.setattr(importlib.import_module("wellcomposed.repair"), "_BATCH_POPS", 4)
    s, _ = _session(labels)
    job = s.start_preview()
    calls = []

    def progress(done, total):
        calls.append(done)
        job.cancel.set()

    with pytest.raises(wc.RepairCancelled):
        job.run(progress)
    assert calls and job.done.is_set()
    assert s.finish(job, error=wc.RepairCancelled("x")) == ("cancelled", None)


def test_find_cancel_between_labels(labels):
    s, _ = _session(labels)
    job = s.start_find()
    job.cancel.set()
    with pytest.raises(wc.RepairCancelled):
        job.run()


def test_binary_layer_is_binary(labels):
    s, layer = _session((labels == 2).astype(np.uint8))
    p = _preview(s)
    assert p.params.binary
    s.to_top(0)
    assert s.preview_stale


def test_layer_removed_forgets_everything(labels):
    s, layer = _session(labels)
    _preview(s)
    job = s.start_find()
    s.layer_removed(layer)
    assert job.cancel.is_set() and s.layer is None and s.preview is None and not s.busy
    assert list(s.labels) == []


def test_preview_counts_distinct_configurations_and_keep_labels_follows_the_method(labels):
    """The preview's count is the one count (not the per-label queue sum), and the
    topology-keeping option is passed only to the methods that have it (not exact)."""
    s, _ = _session(labels)
    p = _preview(s)
    counts = wc.count_critical_labels(labels)
    assert p.outcome.critical == counts.total
    assert p.outcome.critical < sum(c.total for c in counts.values())  # shared configurations
    assert p.params.keep_labels is True
    s.set_settings(method="exact")
    assert s.run_params(values=[0, 1, 2, 3]).keep_labels is None
    s.set_settings(method="greedy")
    assert s.run_params(values=[0, 1, 2, 3]).keep_labels is True


@pytest.mark.parametrize("by_label", [False, True])
def test_preview_codes_are_made_in_the_worker(labels, by_label):
    """The changed-voxels layer's codes come with the result (the GUI thread only sets them):
    yellow code 1 at every changed voxel, or the code of the label each voxel became."""
    s, layer = _session(labels)
    job = s.start_preview()
    colors = {1: (1.0, 0.0, 0.0, 1.0), 2: (0.0, 1.0, 0.0, 1.0)}
    job.display = (by_label, colors)
    status, p = _run(s, job)
    out = p.outcome
    assert status == "ok" and out.by_label is by_label
    changed = out.result.image != labels
    assert changed.any()
    np.testing.assert_array_equal(out.codes != 0, changed)
    if not by_label:
        assert set(np.unique(out.codes)) == {0, 1} and out.cmap[1] == (1.0, 0.9, 0.0, 1.0)
    else:
        values = sorted(set(s.order()))  # every new value is a label of the order
        np.testing.assert_array_equal(
            out.codes[changed], np.searchsorted(values, out.result.image[changed]) + 1)
        assert out.cmap[values.index(1) + 1] == (1.0, 0.0, 0.0, 1.0)


def test_find_works_on_the_layer_data_and_drops_an_edited_result(labels):
    """Find reads the layer's data without a copy; an edit during the run drops the result."""
    s, layer = _session(labels)
    job = s.start_find()
    assert np.shares_memory(job.volume, layer.data)
    result = job.run()
    s.data_changed("painted")
    status, reason = s.finish(job, result)
    assert status == "dropped" and "painted" in reason


def test_warm_up_order_follows_the_layers(monkeypatch):
    """The warm-up compiles the open layers' dtypes first, then napari's display kernels, and
    moves a dtype asked for meanwhile (a layer picked) to the front; pause() between steps."""
    from wellcomposed.napari import _warmup as _model

    ran, paused = [], []
    real = _model.warm_up_steps

    def spy(dtypes=(), display=()):
        return [(what, lambda what=what: ran.append(what)) for what, _ in real(dtypes, display)]

    monkeypatch.setattr(_model, "warm_up_steps", spy)
    asked = iter([[], [], ["int32"]])
    _model.warm_up(pause=lambda: paused.append(1), dtypes=[np.uint16],
                   wanted=lambda: next(asked, ["int32"]), display=[print, print])
    assert ran[:2] == ["find uint16", "count uint16"]
    assert ran[2:5] == ["find int32", "count int32", "preview int32"]  # asked for: next
    assert ran[5:8] == ["preview uint16", "display 0", "display 1"]
    assert ran.count("find int32") == 1 and "find uint8" in ran and len(paused) == len(ran)
