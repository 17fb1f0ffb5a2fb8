"""napari/_surface_export: the label surface as a Surface layer in the layer's world
coordinates, and as a file in the source file's coordinates."""

import subprocess
import sys

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.data import noisy_phantom
from wellcomposed.napari._io import META
from wellcomposed.napari._surface_export import (add_surface_layer, export_surface,
                                                  label_surface, layer_affine)

pytest.importorskip("skimage")


@pytest.fixture
def repaired():
    x = noisy_phantom((20, 20, 20), sigma=0.3, seed=3).astype(np.uint8) * 2
    return wc.repair(x, seed=0).image


def test_module_imports_no_qt():
    code = ("import sys, wellcomposed.napari._surface_export\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('qtpy', 'PyQt5', 'PyQt6', 'PySide2', 'PySide6', 'napari', 'vispy', 'magicgui')]\n"
            "print(' '.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == []


def test_surface_layer_overlays_the_labels(make_napari_viewer, repaired):
    viewer = make_napari_viewer()
    layer = viewer.add_labels(repaired, scale=(2.0, 0.5, 1.0), translate=(10.0, -4.0, 3.0),
                              rotate=30.0, name="seg")
    layer.selected_label = 2
    expect = np.eye(4)
    expect[:3, :3] = np.asarray(layer.rotate) @ np.diag([2.0, 0.5, 1.0])
    expect[:3, 3] = [10.0, -4.0, 3.0]
    np.testing.assert_allclose(layer_affine(layer), expect, atol=1e-12)
    surf_layer = add_surface_layer(viewer, layer)
    assert surf_layer in viewer.layers and surf_layer.name == "seg surface 2"
    verts, faces = surf_layer.data[0], surf_layer.data[1]
    want = wc.surface(repaired, 2, affine=expect)
    np.testing.assert_allclose(verts, want.vertices, atol=1e-6)
    assert np.array_equal(faces, want.faces)
    # the same world coordinates: back through the labels layer, the vertices sit half a voxel
    # outside the label's voxel bounding box, and every vertex is half-way between a label
    # voxel and a non-label voxel
    back = np.array([layer.world_to_data(v) for v in verts[:: max(1, len(verts) // 200)]])
    idx = np.argwhere(repaired == 2)
    assert (back.min(axis=0) >= idx.min(axis=0) - 0.5 - 1e-6).all()
    assert (back.max(axis=0) <= idx.max(axis=0) + 0.5 + 1e-6).all()
    frac = np.abs(back - np.round(back))
    assert np.allclose(np.sort(frac, axis=1)[:, :2], 0, atol=1e-6)  # on a grid edge ...
    assert np.allclose(frac.max(axis=1), 0.5, atol=1e-6)  # ... at its midpoint
    assert surf_layer.ndim == 3
    # the Surface layer has no transform of its own
    np.testing.assert_allclose(layer_affine(surf_layer), np.eye(4), atol=1e-12)


def test_name_from_features_and_colour(make_napari_viewer, repaired):
    import pandas as pd

    viewer = make_napari_viewer()
    layer = viewer.add_labels(repaired, features=pd.DataFrame({"index": [0, 2],
                                                               "name": ["bg", "ball"]}))
    made = label_surface(layer, 2)  # e.g. in a worker thread
    s = add_surface_layer(viewer, layer, 2, surface=made, opacity=0.5)
    assert s.data[0] is made.vertices or np.array_equal(s.data[0], made.vertices)
    assert s.name.endswith("surface 2 (ball)")
    assert s.opacity == 0.5
    colour = np.asarray(layer.get_color(2))[:3]
    np.testing.assert_allclose(np.asarray(s.vertex_colors)[0, :3], colour, atol=1e-6)


def test_export_uses_the_file_affine(make_napari_viewer, repaired, tmp_path):
    meshio = pytest.importorskip("meshio")
    viewer = make_napari_viewer()
    affine = np.array([[-1.0, 0.0, 0.0, 90.0], [0.0, 1.0, 0.0, -126.0],
                       [0.0, 0.0, 1.0, -72.0], [0.0, 0.0, 0.0, 1.0]])  # a mirror (det < 0)
    layer = viewer.add_labels(repaired, scale=(1.0, 1.0, 1.0), translate=(90.0, -126.0, -72.0),
                              metadata={META: {"affine": affine}})
    path = tmp_path / "ball.ply"
    assert export_surface(path, layer, 2) == path
    back = meshio.read(path)
    want = wc.surface(repaired, 2, affine=affine)
    np.testing.assert_allclose(back.points, want.vertices, atol=1e-9)
    assert np.array_equal(back.cells[0].data, want.faces)
    # refuses to overwrite unless force; layer coordinates on request
    with pytest.raises(ValueError, match="exists"):
        export_surface(path, layer, 2)
    export_surface(path, layer, 2, force=True, coordinates="layer")
    np.testing.assert_allclose(meshio.read(path).points,
                               wc.surface(repaired, 2, affine=layer_affine(layer)).vertices,
                               atol=1e-9)


def test_unrepaired_label_is_refused(make_napari_viewer):
    viewer = make_napari_viewer()
    x = noisy_phantom((16, 16, 16), sigma=0.3, seed=1).astype(np.uint8)
    layer = viewer.add_labels(x)
    n = len(viewer.layers)
    with pytest.raises(wc.NotWellComposedError, match="label 1 is not well-composed"):
        add_surface_layer(viewer, layer, 1)
    assert len(viewer.layers) == n
    with pytest.raises(ValueError, match="not in the volume"):
        label_surface(layer, 7)
    flat = viewer.add_labels(np.zeros((4, 5), np.uint8))
    with pytest.raises(ValueError, match="3D Labels layer"):
        label_surface(flat, 1)
