"""The result layers' insert: split over event-loop turns, nothing lost on the way (issue 10)."""

import numpy as np
import pytest
from napari.layers import Points

from wellcomposed.napari._layers import EDIT_OVERLAYS, add_layer, finish_add


def _controls(viewer):
    return viewer.window._qt_viewer.controls


def _visuals(viewer):
    return viewer.window._qt_viewer.canvas.layer_to_visual


def _made(viewer, layer):
    return layer in _visuals(viewer), layer in _controls(viewer).widgets


def test_visuals_and_controls_are_made_in_later_turns(viewer, qtbot):
    base = viewer.add_labels(np.zeros((4, 4, 4), np.uint8), name="base")
    pts = add_layer(viewer, Points(np.zeros((2, 3)), name="sites"))
    assert pts in viewer.layers and viewer.layers.selection.active is base  # not selected
    assert _made(viewer, pts) == (False, False)  # napari's parts: not in the insert's turn
    qtbot.waitUntil(lambda: _made(viewer, pts) == (True, True), timeout=5000)
    assert _visuals(viewer)[pts].node.parent is not None  # in the scene
    viewer.layers.selection.active = pts  # napari shows its controls: made once, as usual
    assert _controls(viewer).currentWidget() is _controls(viewer).widgets[pts]
    assert len(_controls(viewer).widgets) == len(viewer.layers) == len(_visuals(viewer))


@pytest.mark.parametrize("then", ["select", "remove", "reorder", "finish", "backstop"])
def test_parts_left_to_the_caller_are_made_when_needed(viewer, qtbot, then, monkeypatch):
    from wellcomposed.napari import _layers

    monkeypatch.setattr(_layers, "CALLER_BACKSTOP_MS", 300)
    viewer.add_labels(np.zeros((4, 4, 4), np.uint8), name="base")
    pts = add_layer(viewer, Points(np.zeros((2, 3)), name="sites"), rest="caller")
    qtbot.wait(20)
    assert _made(viewer, pts) == (False, False)  # no timer: the caller's next steps make them
    if then == "select":  # selected before the caller's steps: made at once, then shown
        viewer.layers.selection.active = pts
        assert _controls(viewer).currentWidget() is _controls(viewer).widgets[pts]
        assert _made(viewer, pts) == (True, True)
    elif then == "remove":  # removed before: napari's removal finds them (no KeyError)
        viewer.layers.remove(pts)
        assert pts not in _controls(viewer).widgets and pts not in _visuals(viewer)
    elif then == "reorder":
        viewer.layers.move(len(viewer.layers) - 1, 0)
        assert finish_add(pts) and _made(viewer, pts) == (True, False)
        assert not finish_add(pts) and _made(viewer, pts) == (True, True)
        assert [_visuals(viewer)[ly].order for ly in viewer.layers] == [0, 1]
    elif then == "finish":
        assert finish_add(pts) and _made(viewer, pts) == (True, False)  # visuals first
        assert not finish_add(pts) and _made(viewer, pts) == (True, True)  # then controls
        assert not finish_add(pts)  # nothing left
    else:  # a caller that stopped calling
        qtbot.waitUntil(lambda: _made(viewer, pts) == (True, True), timeout=5000)
    assert len(_controls(viewer).widgets) == len(viewer.layers) == len(_visuals(viewer))


def test_changed_voxels_layer_paint_overlays_come_with_a_paint_mode(viewer, widget, qtbot,
                                                                    wait_idle, small_labels):
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    pl = widget._preview_layer
    canvas = viewer.window._qt_viewer.canvas
    made = canvas._layer_overlay_to_visual[pl]
    overlays = [pl._overlays[k] for k in EDIT_OVERLAYS]
    assert not any(o.visible for o in overlays) and not any(o in made for o in overlays)
    assert layer in _controls(viewer).widgets and pl in _controls(viewer).widgets
    pl.mode = "polygon"  # the user paints on it after all: napari builds them then
    assert all(o.visible for o in overlays)
    assert all(o in canvas._layer_overlay_to_visual[pl] for o in overlays)
    assert pl._overlays["polygon"].enabled


def test_preview_layer_shows_the_codes_made_in_the_worker(viewer, widget, qtbot, wait_idle,
                                                          small_labels):
    layer = viewer.add_labels(small_labels.copy())
    widget.layer_combo.value = layer
    widget.preview()
    wait_idle(qtbot, widget)
    out = widget._preview.outcome
    assert out.codes is not None and widget._preview_layer.data is out.codes  # not remade
    widget.by_label.value = True  # another colouring: made here, from the same result
    data = widget._preview_layer.data
    assert data is not out.codes and len(np.unique(data)) > 2  # one code per label joined
    np.testing.assert_array_equal(data != 0, out.result.changed)
    widget.by_label.value = False
    assert set(np.unique(widget._preview_layer.data)) == {0, 1}


def test_parts_left_for_later_after_the_viewer_closed_raise_nothing(make_napari_viewer, qtbot,
                                                                    monkeypatch):
    """The viewer closes between the insert and its later parts (timer, backstop)."""
    from wellcomposed.napari import _layers

    monkeypatch.setattr(_layers, "CALLER_BACKSTOP_MS", 50)
    viewer = make_napari_viewer()
    viewer.add_labels(np.zeros((4, 4, 4), np.uint8), name="base")
    add_layer(viewer, Points(np.zeros((2, 3)), name="timer"))
    add_layer(viewer, Points(np.zeros((2, 3)), name="caller"), rest="caller")
    viewer.close()
    qtbot.wait(200)  # both fire on a closed viewer: pytest-qt fails the test on any exception


def test_points_update_keeps_extent_colours_and_sizes_right():
    """An update in place (the second Find) skips the extent event only when the bounds are
    the same: the layer's and the viewer's extents always follow the points; colours (set
    without napari's properties detour) and sizes are those of the new points."""
    from napari.components import ViewerModel

    from wellcomposed.napari._layers import points_layer
    from wellcomposed.napari._sites import KIND_COLORS, site_colors

    viewer = ViewerModel()
    layer = viewer.add_labels(np.zeros((20, 30, 40), np.uint8))
    rng = np.random.default_rng(0)
    coords = rng.uniform(0, 19, (200, 3)) * (1, 1.5, 2)
    kind = np.where(rng.random(200) < 0.6, "C1", "C2")

    def feats(k):
        return {"kind": k, "labels": np.full(len(k), "0,1"), "axis": np.zeros(len(k), int)}

    pts = points_layer(viewer, layer, coords, feats(kind))
    for new in (coords[:50] * 0.5,  # smaller bounds: the extent must shrink
                coords[:50][::-1] * 0.5,  # the same bounds, other points
                coords):  # more points again
        k = kind[:len(new)]
        again = points_layer(viewer, layer, new, feats(k), colors=site_colors(k == "C1"),
                             existing=pts)
        assert again is pts
        np.testing.assert_array_equal(pts.data, new)
        np.testing.assert_allclose(pts.extent.data, [new.min(axis=0), new.max(axis=0)])
        world = viewer.layers.extent.world
        assert (world[1] >= new.max(axis=0)).all()  # the viewer spans the points too
        is_c1 = k == "C1"
        np.testing.assert_allclose(pts.face_color[is_c1], np.tile(KIND_COLORS["C1"],
                                                                  (is_c1.sum(), 1)))
        np.testing.assert_allclose(pts.face_color[~is_c1], np.tile(KIND_COLORS["C2"],
                                                                   ((~is_c1).sum(), 1)))
        assert len(pts.size) == len(new) and np.all(pts.size == pts.size[0])
        assert list(pts.features["kind"]) == list(k)
    assert pts.data.flags.f_contiguous  # napari's axis-0 min / max read contiguous columns
