"""The pieces split out of the dock widget, tested without Qt: the summary texts (pure
functions), the current point in the session, Previous / Next on a ``ViewerModel``, the result
layers and their placeholders, the layer picker's rules."""

import doctest
import subprocess
import sys

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.napari import _layer_picker, _navigation, _text
from wellcomposed.napari._model import STALE_HINT, RunParams, Session


@pytest.mark.parametrize("module", [_text, _navigation, _layer_picker])
def test_doctests(module):
    """The Examples of the extracted modules (also run by a full ``make test``)."""
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_text_and_navigation_load_no_qt():
    code = ("import wellcomposed.napari._text, wellcomposed.napari._jobs, "
            "wellcomposed.napari._warmup\nimport sys\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('qtpy', 'PyQt5', 'PyQt6', 'PySide2', 'PySide6', 'napari', 'magicgui')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
    code = ("import wellcomposed.napari._navigation, wellcomposed.napari._result_layers, "
            "wellcomposed.napari._layer_picker\nimport sys\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('qtpy', 'PyQt5', 'PyQt6', 'PySide2', 'PySide6')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


@pytest.fixture(scope="module")
def tissue():
    from wellcomposed.data import load_tissue

    return np.ascontiguousarray(load_tissue()[20:60, 90:130, 70:110])


def test_preview_text_from_a_real_repair(tissue):
    res = wc.repair_labels(tissue, order=[3, 1, 2, 0], seed=4, keep_topology=True)
    params = RunParams(method="paper", seed=4, preserve_topology=False, order=(3, 1, 2, 0),
                       locked=(2,), binary=False, keep_labels=True)
    names = {1: "CSF", 2: "grey", 3: "white"}
    title = lambda v: f"{v} {names[v]}" if v in names else str(v)  # noqa: E731
    text = _text.preview_text(res.stats, params, 17, {1: 5, 3: 9}, {2: 14}, "seg",
                              title=title)
    assert text.startswith(f"Preview (multi-label): 17 critical configurations repaired, "
                           f"{res.stats.changed} voxels changed")
    breaks = getattr(res.stats, "topology_breaks", None) or {}
    assert ("every label kept in one piece" in text) == (not breaks)
    # the most changed first, with names, and the whole story of the run
    assert "most changed: 2 grey +0/−14; 3 white +9/−0; 1 CSF +5/−0" in text
    assert f"seed {res.stats.seed}" in text and "locked [2]" in text
    assert text.endswith("Accept writes it into 'seg'.")
    binary = RunParams(method="greedy", seed=0, preserve_topology=True, order=(1, 0),
                       locked=(), binary=True, keep_labels=False)
    stats = wc.repair(tissue == 1, seed=0, method="greedy").stats
    text = _text.preview_text(stats, binary, 3, {1: 2}, {0: 2}, "mask", lead=(4,))
    assert text.startswith("Preview (binary (foreground grows)): 3 critical")
    assert "most changed" not in text and "order" not in text and "one piece" not in text
    assert ", topology preserved" in text and "Time point (4,) only (4D layer)." in text


def test_splits_text_names_the_labels_split():
    class Stats:
        topology_breaks = {4: [1], 7: [1, 2, 3], 9: [1, 2], 11: [5, 6, 7, 8]}
        topology_unchecked = ()

    params = RunParams("paper", 0, False, (4, 7, 9, 11, 0), (), False, keep_labels=True)
    text = _text.splits_text(Stats(), params, title=lambda v: f"L{v}")
    assert text == "; 4 labels split (not fixed): L11, L7, L9, 1 more"
    Stats.topology_unchecked = (11,)  # too big to check: said apart from the checked ones
    assert (_text.splits_text(Stats(), params, title=lambda v: f"L{v}")
            == "; 3 labels split (not fixed): L7, L9, L4; 1 label may be split (too big to check): L11")
    off = RunParams("paper", 0, False, (4, 0), (), False, keep_labels=False)
    assert _text.splits_text(Stats(), off) == ""


def test_job_end_texts():
    assert _text.job_end("lazy-repair", "cancelled", None) == (
        "info", "wellcomposed: repair to zarr cancelled; nothing was kept (the partial store "
        "is removed).", "Repair to zarr cancelled; the layer is unchanged.")
    level, note, line = _text.job_end("preview", "failed", "boom")
    assert (level, line) == ("error", "repair failed: boom") and note.endswith("boom")
    assert _text.stale_text("x") == f"O{STALE_HINT[1:]} (x); Accept is disabled."
    assert _text.preview_name("seg", "x").startswith(f"({STALE_HINT})")


def test_topology_text(tissue):
    t = wc.topology(tissue == 3)[True]
    text = _text.topology_text("label 3 white", t, t)
    assert text.startswith(f"Topology of label 3 white: before — {t.b0} components, "
                           f"{t.b1} tunnels, {t.b2} cavities, Euler {t.euler}")
    assert text.endswith("Surfaces added as layers (3D view: Ctrl+Y).")


class Layer:
    def __init__(self, data, name="seg"):
        self.data, self.name, self.metadata = data, name, {}


def test_session_owns_the_current_point(tissue):
    """Which point Previous / Next is on, and the counts of the points shown, live in the
    session: a new Find, another layer or an Accept starts again from none."""
    s = Session()
    layer = Layer(tissue.copy())
    s.set_layer(layer, [0, 1, 2, 3])
    assert s.step_site(+1, 0) is None and s.site_index == -1
    s.points_shown(5, 2)
    assert s.find_counts == (5, 2)
    assert [s.step_site(+1, 7) for _ in range(3)] == [0, 1, 2]
    assert s.step_site(-1, 7) == 1
    s.points_shown(1, 1)
    assert s.step_site(-1, 2) == 1  # from none, Previous goes to the last one
    s.set_layer(Layer(tissue.copy(), "other"), [0, 1, 2, 3])
    assert (s.site_index, s.find_counts) == (-1, None)
    assert s.add_known_values(layer, [1, 2]) and not s.add_known_values(layer, [2])
    assert s.known_values[id(layer)] == {1, 2}


def test_result_layers_and_navigation_on_a_viewer_model(tissue):
    """Points, the current point and the changed voxels are made, reused and removed on a
    ViewerModel (no Qt); Previous / Next moves the slice to the point and describes it."""
    from napari.components import ViewerModel

    from wellcomposed.napari._result_layers import ResultLayers
    from wellcomposed.napari._sites import label_sites, site_features

    viewer = ViewerModel()
    layer = viewer.add_labels(tissue, scale=(2.0, 1.0, 1.0))
    results = ResultLayers(viewer)
    # the placeholder: made in one step, added in the next
    steps = results.placeholder_points(layer)
    next(steps)
    assert results.points is None and len(viewer.layers) == 1
    with pytest.raises(StopIteration) as done:
        next(steps)
    assert done.value.value is results.points and results.points in viewer.layers
    assert results.n_points == 0
    with pytest.raises(StopIteration) as again:  # there already: nothing to add
        next(results.placeholder_points(layer))
    assert again.value.value is None and len(viewer.layers) == 2
    sites = label_sites(tissue)
    pts = results.show_points(layer, sites.coords, site_features(sites))
    assert pts is done.value.value and results.n_points == len(sites) > 2
    i = len(sites) - 1
    world = _navigation.go_to_point(viewer, pts, i)
    np.testing.assert_allclose(world, np.asarray(sites.coords[i]) * (2.0, 1.0, 1.0))
    assert viewer.dims.point[0] == pytest.approx(world[0]) and pts.selected_data == {i}
    results.show_current(layer, i)
    assert results.current in viewer.layers
    text = _navigation.describe_point(pts, i, world, lambda vs: "+".join(map(str, vs)))
    kind = "C1" if sites.kind[i] == 1 else "C2"
    assert text.startswith(f"#{i + 1}/{len(sites)} {kind}") and f"world ({world[0]:.1f}" in text
    # new points: the current one goes
    results.show_points(layer, sites.coords[:2], site_features(sites)[:2])
    assert results.current is None and len(viewer.layers) == 2
    # the preview placeholder, then removal
    for _ in results.placeholder_preview(layer, tissue.shape, "changed voxels [seg]"):
        pass
    assert results.preview in viewer.layers and results.preview.name == "changed voxels [seg]"
    results.rename_preview("x")
    assert results.preview.name == "x"
    assert results.forget(results.preview) == "preview" and results.preview is None
    viewer.layers.remove("x")
    results.remove()
    assert [ly.name for ly in viewer.layers] == [layer.name]
    assert results.points is None and results.n_points == 0


def test_layer_picker_rules():
    from napari.components import ViewerModel

    viewer = ViewerModel()
    lab = viewer.add_labels(np.zeros((4, 4, 4), np.uint8), name="lab")
    ints = viewer.add_image(np.zeros((4, 4, 4), np.int16), name="ints")
    prob = viewer.add_image(np.zeros((4, 4, 4), np.float32), name="prob")
    rgb = viewer.add_image(np.zeros((4, 4, 3), np.uint8), name="rgb", rgb=True)
    assert [c[0] for c in _layer_picker.layer_choices(viewer.layers)] == [
        "lab", "ints", "prob  (float: threshold first)"]
    assert _layer_picker.float_reason(prob) and not _layer_picker.float_reason(ints)
    assert not _layer_picker.is_candidate(rgb) and not _layer_picker.is_candidate(prob)
    t = viewer.add_labels(np.zeros((3, 4, 4, 4), np.uint8), name="4d")
    viewer.dims.set_point(0, 2)
    assert _layer_picker.lead_index(t, viewer.dims.point) == (2,)
    assert _layer_picker.lead_index(lab, viewer.dims.point) == ()
