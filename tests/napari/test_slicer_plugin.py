"""The plugin's .seg.nrrd reader and writer through the viewer (File > Open / Save)."""

import numpy as np
import pytest

slicerio = pytest.importorskip("slicerio")


def _oblique():
    """ijk -> LPS: 1.25 x 0.75 x 2.5 mm, rotated 20 degrees about z (the layer carries the
    orientation, as a NIfTI layer does; for an affine that swaps array axes see
    test_axis_permuting_seg_nrrd_round_trips)."""
    a = np.deg2rad(20.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = rot @ np.diag([1.25, 0.75, 2.5])
    m[:3, 3] = [12.5, -30.125, 41.0]
    return m


def test_viewer_opens_and_saves_seg_nrrd(viewer, tmp_path):
    ijk_to_lps = _oblique()
    seg = slicerio.create_segmentation((6, 7, 8), ijk_to_lps)
    a = np.zeros((6, 7, 8), bool)
    a[1:4, 1:5, 2:6] = True
    b = np.zeros_like(a)
    b[3:6, 4:7, 5:8] = True  # overlaps a: second layer
    slicerio.add_segment(seg, a, {"id": "s1", "name": "left kidney", "color": [0.8, 0.2, 0.1]})
    slicerio.add_segment(seg, b, {"id": "s2", "name": "cyst", "color": [0.1, 0.3, 0.9]})
    src = tmp_path / "kidney.seg.nrrd"
    slicerio.write_segmentation(str(src), seg)
    layers = viewer.open(str(src), plugin="wellcomposed")
    assert [layer.name for layer in layers] == ["kidney layer 0", "kidney layer 1"]
    first = layers[0]
    assert type(first).__name__ == "Labels"
    assert list(first.features["name"]) == ["background", "left kidney"]
    np.testing.assert_allclose(first.get_color(1), [0.8, 0.2, 0.1, 1.0], atol=1e-6)
    np.testing.assert_allclose(first.scale, [1.25, 0.75, 2.5])
    viewer.layers.selection = {layers[1]}
    out = tmp_path / "saved.seg.nrrd"
    viewer.layers.save(str(out), selected=True, plugin="wellcomposed")
    back = slicerio.read_segmentation(str(out))
    assert [(s["id"], s["name"], s["color"], s["labelValue"], s["layer"])
            for s in back["segments"]] == [("s2", "cyst", [0.1, 0.3, 0.9], 1, 0)]
    np.testing.assert_array_equal(back["voxels"], seg["voxels"][1])
    np.testing.assert_array_equal(back["ijkToLPS"], ijk_to_lps)


def test_axis_permuting_seg_nrrd_round_trips(viewer, tmp_path):
    """A sagittal-style direction matrix (array axes permuted against LPS) opens in a voxel
    order napari can slice (it raised "Singular matrix" in 2D), and saving the file's layers
    back gives the file's voxels and ijkToLPS exactly."""
    ijk_to_lps = np.array([[0.0, 0.0, -1.1, 12.0], [0.9, 0.0, 0.0, -3.5],
                           [0.0, -1.3, 0.0, 7.25], [0, 0, 0, 1]])
    seg = slicerio.create_segmentation((6, 7, 8), ijk_to_lps)
    a = np.zeros((6, 7, 8), bool)
    a[1:4, 1:5, 2:6] = True
    b = np.zeros_like(a)
    b[3:6, 4:7, 5:8] = True
    slicerio.add_segment(seg, a, {"id": "s1", "name": "liver", "color": [0.8, 0.2, 0.1]})
    slicerio.add_segment(seg, b, {"id": "s2", "name": "lesion", "color": [0.1, 0.3, 0.9]})
    src = tmp_path / "sagittal.seg.nrrd"
    slicerio.write_segmentation(str(src), seg)
    layers = viewer.open(str(src), plugin="wellcomposed")
    first = layers[0]
    axes = first.metadata["wellcomposed"]["axes"]
    assert axes != [0, 1, 2] and first.data.shape == tuple((6, 7, 8)[k] for k in axes)
    ijk = [2, 3, 4]  # a voxel of segment s1, at the same world point in the layer
    assert first.data[tuple(ijk[k] for k in axes)] == 1
    viewer.dims.ndisplay = 2
    for sliced in range(3):
        viewer.dims.order = (sliced,) + tuple(d for d in range(3) if d != sliced)
        assert first._slice.image.view.ndim == 2
    viewer.layers.selection = set(layers)
    out = tmp_path / "back.seg.nrrd"
    viewer.layers.save(str(out), selected=True, plugin="wellcomposed")
    back = slicerio.read_segmentation(str(out))
    np.testing.assert_array_equal(back["voxels"], seg["voxels"])
    np.testing.assert_array_equal(back["ijkToLPS"], ijk_to_lps)
    viewer.layers.selection = {first}
    one = tmp_path / "one.seg.nrrd"
    viewer.layers.save(str(one), selected=True, plugin="wellcomposed")
    np.testing.assert_array_equal(slicerio.read_segmentation(str(one))["ijkToLPS"], ijk_to_lps)


def test_viewer_saves_several_layers_as_one_file(viewer, tmp_path):
    ijk_to_lps = np.diag([-0.5, -0.5, 2.0, 1.0])
    ijk_to_lps[:3, 3] = [3.0, -4.0, 5.5]
    seg = slicerio.create_segmentation((5, 6, 7), ijk_to_lps)
    a = np.zeros((5, 6, 7), bool)
    a[0:3, 0:4, 0:5] = True
    b = np.zeros_like(a)
    b[2:5, 3:6, 4:7] = True
    c = np.zeros_like(a)
    c[4, 0, 0] = True
    for mask, sid, name in ((a, "a", "vessel"), (b, "b", "vessel wall"), (c, "c", "dot")):
        slicerio.add_segment(seg, mask, {"id": sid, "name": name, "color": [0.25, 0.5, 0.75]})
    src = tmp_path / "two.seg.nrrd"
    slicerio.write_segmentation(str(src), seg)
    layers = viewer.open(str(src), plugin="wellcomposed")
    assert len(layers) == 2
    viewer.layers.selection = set(layers)
    out = tmp_path / "both.seg.nrrd"
    viewer.layers.save(str(out), selected=True, plugin="wellcomposed")
    back = slicerio.read_segmentation(str(out))
    np.testing.assert_array_equal(back["voxels"], seg["voxels"])
    np.testing.assert_array_equal(back["ijkToLPS"], ijk_to_lps)
    assert [(s["id"], s["name"], s["labelValue"], s["layer"]) for s in back["segments"]] == [
        (s["id"], s["name"], s["labelValue"], s["layer"]) for s in seg["segments"]]


def test_seg_nrrd_layer_has_the_nifti_layer_geometry(viewer, tmp_path):
    """The same oblique geometry as .seg.nrrd and as NIfTI: the two layers' data-to-world maps
    are equal (orientation included, as docs/napari.md says), and equal the voxel -> RAS map."""
    nib = pytest.importorskip("nibabel")
    ijk_to_lps = _oblique()
    ras = np.diag([-1.0, -1.0, 1.0, 1.0]) @ ijk_to_lps
    seg = slicerio.create_segmentation((6, 7, 8), ijk_to_lps)
    a = np.zeros((6, 7, 8), bool)
    a[1:4, 1:5, 2:6] = True
    slicerio.add_segment(seg, a, {"id": "s1", "name": "kidney", "color": [0.8, 0.2, 0.1]})
    slicerio.write_segmentation(str(tmp_path / "k.seg.nrrd"), seg)
    nib.save(nib.Nifti1Image(a.astype(np.uint8), ras), str(tmp_path / "k.nii.gz"))
    [s] = viewer.open(str(tmp_path / "k.seg.nrrd"), plugin="wellcomposed")
    [n] = viewer.open(str(tmp_path / "k.nii.gz"), plugin="wellcomposed")
    np.testing.assert_allclose(s.scale, n.scale)
    np.testing.assert_allclose(s.affine.affine_matrix, n.affine.affine_matrix, atol=1e-12)
    for layer in (s, n):
        for ijk in ([0, 0, 0], [5, 6, 7], [1, 2, 3]):
            np.testing.assert_allclose(layer.data_to_world(ijk), (ras @ (ijk + [1]))[:3],
                                       atol=1e-9)
