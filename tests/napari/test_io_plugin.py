"""NIfTI reader / writer contributions and sample data."""

import numpy as np
import pytest

nib = pytest.importorskip("nibabel")

from wellcomposed.napari._io import (  # noqa: E402
    META,
    data_to_world_matrix,
    napari_get_reader,
    write_nifti,
)

AFFINE = np.array([[2.0, 0, 0, -10.0], [0, 1.5, 0, 20.0], [0, 0, 3.0, 5.0], [0, 0, 0, 1]])


@pytest.mark.parametrize("ext", [".nii", ".nii.gz"])
@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.uint16, np.int32])
def test_reader_writer_round_trip(tmp_path, ext, dtype):
    data = np.random.default_rng(0).integers(0, 4, (6, 7, 8)).astype(dtype)
    src = tmp_path / f"in{ext}"
    img = nib.Nifti1Image(data, AFFINE)
    img.header["descrip"] = b"wellcomposed test"
    nib.save(img, src)
    reader = napari_get_reader(str(src))
    assert reader is not None
    [(layer_data, kwargs, kind)] = reader(str(src))
    assert kind == "labels"
    assert layer_data.dtype == np.dtype(dtype)
    np.testing.assert_allclose(kwargs["scale"], [2.0, 1.5, 3.0])
    np.testing.assert_allclose(data_to_world_matrix(kwargs, 3), AFFINE)  # world = RAS mm
    meta = kwargs["metadata"][META]
    np.testing.assert_array_equal(meta["affine"], AFFINE)
    # a napari-side change of dtype (e.g. int64 after editing) is undone by the writer
    out = tmp_path / f"out{ext}"
    attributes = dict(kwargs, data=None)
    assert write_nifti(str(out), layer_data.astype(np.int64), attributes) == [str(out)]
    back = nib.load(out)
    np.testing.assert_array_equal(back.affine, AFFINE)  # exactly
    assert back.get_data_dtype() == np.dtype(dtype)
    assert bytes(back.header["descrip"]).rstrip(b"\0") == b"wellcomposed test"
    np.testing.assert_array_equal(np.asarray(back.dataobj), data)


def test_reader_declines_other_files():
    assert napari_get_reader("x.tif") is None
    assert napari_get_reader(["a.nii", "b.npy"]) is None


def test_writer_without_metadata_uses_scale_translate(tmp_path):
    data = np.zeros((3, 4, 5), np.uint8)
    out = tmp_path / "plain.nii.gz"
    write_nifti(str(out), data, {"scale": [2, 3, 4], "translate": [1, 2, 3], "metadata": {}})
    back = nib.load(out)
    np.testing.assert_allclose(back.affine[:3, :3], np.diag([2, 3, 4]))
    np.testing.assert_allclose(back.affine[:3, 3], [1, 2, 3])
    assert back.get_data_dtype() == np.uint8


def test_viewer_open_and_save_round_trip(viewer, tmp_path):
    data = np.random.default_rng(1).integers(0, 3, (5, 6, 7)).astype(np.int16)
    src = tmp_path / "seg.nii.gz"
    nib.save(nib.Nifti1Image(data, AFFINE), src)
    [layer] = viewer.open(str(src), plugin="wellcomposed")
    assert type(layer).__name__ == "Labels"
    np.testing.assert_allclose(layer.scale, [2.0, 1.5, 3.0])
    np.testing.assert_allclose(layer.data_to_world([1, 2, 3]), (AFFINE @ [1, 2, 3, 1])[:3])
    out = tmp_path / "saved.nii.gz"
    viewer.layers.save(str(out), selected=False, plugin="wellcomposed")
    back = nib.load(out)
    np.testing.assert_array_equal(back.affine, AFFINE)
    assert back.get_data_dtype() == np.int16
    np.testing.assert_array_equal(np.asarray(back.dataobj), data)


@pytest.mark.parametrize("key", ["tissue", "phantom", "parcellation84"])
def test_sample_data_loads(viewer, key):
    layers = viewer.open_sample("wellcomposed", key)
    assert len(layers) == 1
    layer = layers[0]
    assert type(layer).__name__ == "Labels"
    assert layer.data.ndim == 3 and layer.data.size > 0
    if key == "tissue":
        assert set(np.unique(layer.data).tolist()) == {0, 1, 2, 3}
        assert layer.metadata[META]["affine"].shape == (4, 4)


def _oblique():
    """A usual scanner affine: negative x axis (LPI-stored), rotated 20° about z, 1x1.2x2 mm."""
    a = np.deg2rad(20)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    aff = np.eye(4)
    aff[:3, :3] = rot @ np.diag([-1.0, 1.2, 2.0])
    aff[:3, 3] = [90.0, -126.0, -72.0]
    return aff


def test_world_coordinates_are_ras_mm_oblique_and_flipped(viewer, tmp_path):
    """Issue 10.8: the status bar's world coordinates are those of the NIfTI affine."""
    aff = _oblique()
    data = np.zeros((20, 21, 22), np.uint8)
    data[5:9, 6:10, 7:12] = 1
    src = tmp_path / "oblique.nii.gz"
    nib.save(nib.Nifti1Image(data, aff), src)
    [layer] = viewer.open(str(src), plugin="wellcomposed")
    for ijk in ([0, 0, 0], [3, 4, 5], [19, 20, 21]):
        np.testing.assert_allclose(layer.data_to_world(ijk), (aff @ [*ijk, 1])[:3], atol=1e-9)
    # x = 54 voxels from the origin along the flipped axis: RAS x = 90 - 54·cos(20°)...
    np.testing.assert_allclose(layer.world_to_data((aff @ [7, 8, 9, 1])[:3]), [7, 8, 9],
                               atol=1e-9)
    out = tmp_path / "back.nii.gz"
    viewer.layers.save(str(out), selected=False, plugin="wellcomposed")
    # bit for bit what the file holds (NIfTI stores the matrix in float32)
    np.testing.assert_array_equal(nib.load(out).affine, nib.load(src).affine)
    # a layer moved in napari is written where it is now
    layer.translate = (1.0, 0.0, 0.0)
    out2 = tmp_path / "moved.nii.gz"
    viewer.layers.save(str(out2), selected=False, plugin="wellcomposed")
    moved = nib.load(out2).affine
    np.testing.assert_allclose(moved[:3, 3], aff[:3, 3] + aff[:3, :3] @ [1.0, 0, 0] / 1.0,
                               atol=1e-9)


def _open_and_find(viewer, widget, qtbot, src, data, aff):
    """Save ``data`` with ``aff`` to ``src``, open it with the reader, Find: (layer, points)."""
    nib.save(nib.Nifti1Image(data, aff), src)
    [layer] = viewer.open(str(src), plugin="wellcomposed")
    widget.layer_combo.value = layer
    widget.find()
    qtbot.waitUntil(lambda: not widget.busy, timeout=60000)
    return layer, widget._points_layer


def test_points_and_preview_share_the_affine(viewer, widget, qtbot, tmp_path):
    aff = _oblique()
    rng = np.random.default_rng(0)
    data = (rng.random((16, 16, 16)) < 0.3).astype(np.uint8)
    layer, pts = _open_and_find(viewer, widget, qtbot, tmp_path / "noise.nii.gz", data, aff)
    import wellcomposed as wc

    first = wc.find_critical(data).c1[0]
    np.testing.assert_allclose(pts.data_to_world(pts.data[0]), (aff @ [*first, 1])[:3],
                               atol=1e-9)
    widget.preview()
    qtbot.waitUntil(lambda: not widget.busy, timeout=60000)
    pl = widget._preview_layer
    np.testing.assert_allclose(pl.data_to_world([1, 2, 3]), layer.data_to_world([1, 2, 3]))


def _permuting(kind):
    """Affines whose voxel axes are permuted against RAS: FreeSurfer's LIA (conformed mgz ->
    NIfTI), and an oblique ASR with anisotropic voxels."""
    if kind == "LIA":
        return np.array([[-1.0, 0, 0, 128.0], [0, 0, 1.0, -128.0], [0, -1.0, 0, 128.0],
                         [0, 0, 0, 1]])
    c, s = np.cos(np.deg2rad(15)), np.sin(np.deg2rad(15))
    return np.array([[0.0, 0.1, -1.2, 10.3], [1.1 * c, -0.9 * s, 0, -12.7],
                     [1.1 * s, 0.9 * c, 0.05, 14.1], [0, 0, 0, 1]])


@pytest.mark.parametrize("kind", ["LIA", "ASR-oblique"])
def test_axis_permuting_affine_slices_and_round_trips(viewer, tmp_path, kind):
    """Issue 10.8: an affine that permutes the voxel axes (napari's 2D slicing raised
    "Singular matrix") is shown in RAS mm, sliced along each axis, and written back with the
    file's affine and voxel order exactly."""
    from wellcomposed.napari._io import display_axes, file_affine, layer_affine

    aff = _permuting(kind)
    rng = np.random.default_rng(1)
    data = rng.integers(0, 3, (9, 10, 11)).astype(np.uint8)
    src = tmp_path / f"{kind}.nii.gz"
    nib.save(nib.Nifti1Image(data, aff), src)
    file_aff = nib.load(src).affine  # float32-rounded as stored
    [layer] = viewer.open(str(src), plugin="wellcomposed")
    axes = display_axes(file_aff)
    assert axes != (0, 1, 2)
    assert layer.metadata[META]["axes"] == list(axes)
    assert layer.data.shape == tuple(data.shape[a] for a in axes)
    # every voxel where the file puts it, in RAS mm
    for ijk in ([0, 0, 0], [3, 4, 5], [8, 9, 10]):
        lidx = [ijk[a] for a in axes]
        assert layer.data[tuple(lidx)] == data[tuple(ijk)]
        np.testing.assert_allclose(layer.data_to_world(lidx), (file_aff @ [*ijk, 1])[:3],
                                   atol=1e-6)
    # the file's exact affine for the layer's axes (surface export "file" coordinates)
    np.testing.assert_allclose(file_affine(layer), layer_affine(layer), atol=1e-6)
    # 2D slicing along each axis, 3D too (napari raised LinAlgError before)
    viewer.dims.ndisplay = 2
    for sliced in range(3):
        viewer.dims.order = (sliced,) + tuple(a for a in range(3) if a != sliced)
        viewer.dims.set_point(sliced, float(np.mean(viewer.dims.range[sliced][:2])))
        assert layer._slice.image.view.ndim == 2
    viewer.dims.ndisplay = 3
    viewer.dims.ndisplay = 2
    out = tmp_path / "back.nii.gz"
    viewer.layers.save(str(out), selected=False, plugin="wellcomposed")
    back = nib.load(out)
    np.testing.assert_array_equal(back.affine, file_aff)  # bit for bit
    np.testing.assert_array_equal(np.asarray(back.dataobj), data)  # the file's voxel order


def test_permuted_layer_points_and_preview_share_the_affine(viewer, widget, qtbot, tmp_path):
    aff = _permuting("LIA")
    data = (np.random.default_rng(2).random((12, 13, 14)) < 0.3).astype(np.uint8)
    src = tmp_path / "lia.nii.gz"
    layer, pts = _open_and_find(viewer, widget, qtbot, src, data, aff)
    import wellcomposed as wc

    assert len(pts.data) == wc.count_critical(data.astype(bool)).total
    first = wc.find_critical(np.asarray(layer.data, bool)).c1[0]
    np.testing.assert_allclose(pts.data_to_world(first), layer.data_to_world(first), atol=1e-9)
    widget.preview()
    qtbot.waitUntil(lambda: not widget.busy, timeout=60000)
    pl = widget._preview_layer
    np.testing.assert_allclose(pl.data_to_world([1, 2, 3]), layer.data_to_world([1, 2, 3]))
    assert widget.accept()
    out = tmp_path / "repaired.nii.gz"
    viewer.layers.selection.active = layer
    viewer.layers.save(str(out), selected=True, plugin="wellcomposed")
    back = nib.load(out)
    np.testing.assert_array_equal(back.affine, nib.load(src).affine)
    repaired = np.asarray(back.dataobj)
    assert repaired.shape == data.shape and wc.count_critical(repaired.astype(bool)).total == 0


TSV = "index\tname\tcolor\n0\tbackground\t#000000\n1\tLeft-Hippocampus\t#dcd814\n" \
      "2\tRight-Hippocampus\t#dcd816\n"
FS = "# FreeSurfer colour LUT\n0  Unknown  0 0 0 0\n1  Left-Hippocampus  220 216 20 0\n" \
     "2  Right-Hippocampus 220 216 22 0\n"
ITK = ('################################################\n'
       '    0     0    0    0        0  0  0    "Clear Label"\n'
       '    1   220  216   20        1  1  1    "Left-Hippocampus"\n'
       '    2   220  216   22        1  1  1    "Right-Hippocampus"\n')


@pytest.mark.parametrize("suffix,text", [(".tsv", TSV), ("_LUT.txt", FS), (".txt", ITK)])
def test_reader_picks_up_the_label_table(viewer, widget, tmp_path, suffix, text):
    data = np.zeros((6, 6, 6), np.int16)
    data[1:3] = 1
    data[3:5] = 2
    nib.save(nib.Nifti1Image(data, np.eye(4)), tmp_path / "atlas.nii.gz")
    (tmp_path / f"atlas{suffix}").write_text(text)
    [layer] = viewer.open(str(tmp_path / "atlas.nii.gz"), plugin="wellcomposed")
    assert list(layer.features["name"])[1:] == ["Left-Hippocampus", "Right-Hippocampus"]
    np.testing.assert_allclose(layer.get_color(1)[:3], [220 / 255, 216 / 255, 20 / 255],
                               atol=1e-3)
    widget.layer_combo.value = layer
    assert widget.session.entry(1).name == "Left-Hippocampus"
    assert widget.session.title(2) == "2 Right-Hippocampus"


def test_clinical_planes_on_a_ras_layer(viewer, widget):
    [layer] = viewer.open_sample("wellcomposed", "tissue")
    widget.layer_combo.value = layer
    assert widget.view_row.native.isVisibleTo(widget)
    assert widget.orient("axial") == (2, 1, 0)  # slice S; rows A (up), columns R
    cam = widget._camera()
    assert tuple(str(getattr(o, "value", o)) for o in cam.orientation2d) == ("up", "right")
    assert widget.orient("coronal") == (1, 2, 0)
    assert widget.orient("sagittal") == (0, 2, 1)
