"""NIfTI reader / writer and sample data for napari (no Qt imports here).

The reader puts the image's voxel-to-world matrix on the layer: ``scale`` = the voxel spacing
and ``affine`` = the rest (rotation, flips, shear, origin), so that napari's world coordinates
are the scanner's RAS millimetres (status bar, points, oblique images included). The exact
affine, the nibabel header and the file's dtype also travel in
``layer.metadata["wellcomposed"]``; the writer restores them: the same affine bit for bit (if
the layer was not moved since; else the layer's current transform), header and dtype (when the
values fit; else an error, never a silent cast).

A label table beside the image (``atlas.tsv``, ``atlas.txt``, ``atlas_LUT.txt``…; FreeSurfer
LUT, ITK-SNAP label description or BIDS-style TSV, see :mod:`wellcomposed.labeltable`) gives
the layer its label names (``features``) and colours.
"""

from __future__ import annotations

import os

import numpy as np

META = "wellcomposed"  # key in layer.metadata
_EXTS = (".nii", ".nii.gz")


def _is_nifti(path):
    return isinstance(path, (str, os.PathLike)) and os.fspath(path).lower().endswith(_EXTS)


def napari_get_reader(path):
    """npe2 reader: a function for a NIfTI or 3D Slicer .seg.nrrd path (or a list), else None."""
    from wellcomposed.io_slicer import is_seg_nrrd

    paths = list(path) if isinstance(path, (list, tuple)) else [path]
    if paths and all(is_seg_nrrd(p) for p in paths):
        return read_seg_nrrd  # 3D Slicer segmentations: see _slicer_io.py
    if isinstance(path, (list, tuple)):
        return read_nifti if path and all(_is_nifti(p) for p in path) else None
    return read_nifti if _is_nifti(path) else None


def display_axes(affine):
    """The order of the 3 voxel axes of a file that napari can slice: ``order[w]`` is the
    file's voxel axis that runs closest to world axis ``w`` (x = R, y = A, z = S).

    napari slices a layer along its own axes, taking layer axis ``d`` for world axis ``d``: an
    affine that permutes axes (FreeSurfer's LIA, an ASR scan...) leaves a singular block for
    the displayed axes ("Singular matrix" in 2D). The reader transposes the voxels into this
    order and permutes the affine's columns alike (exact: no arithmetic), so the layer's
    affine is near-diagonal; flips and obliquity stay in it. nibabel's ``io_orientation``
    without the flips (greedy on the normalised columns, largest component first).

    >>> import numpy as np
    >>> display_axes(np.array([[-1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1.]]))
    (0, 2, 1)
    """
    lin = np.abs(np.asarray(affine, float)[:3, :3])
    norms = np.linalg.norm(lin, axis=0)
    lin = lin / np.where(norms > 0, norms, 1.0)
    order = [0, 1, 2]
    free = np.ones((3, 3), bool)  # (world row, file column) still available
    for _ in range(3):
        w, i = np.unravel_index(np.argmax(np.where(free, lin, -1.0)), lin.shape)
        order[int(w)] = int(i)
        free[w, :] = False
        free[:, i] = False
    return tuple(order)


def axes_of(meta, ndim):
    """The layer-to-file axis order kept by the reader (``meta["axes"]``), over ``ndim`` axes
    (identity when absent: the layer's axes are the file's)."""
    axes = list((meta or {}).get("axes") or range(min(3, ndim)))
    return tuple(axes + list(range(len(axes), ndim)))


def to_file_order(data, meta, matrix=None):
    """A layer's ``data`` (and its 4x4 data-to-world ``matrix``) back in the voxel order of
    the file it was read from (``meta["axes"]``, see :func:`display_axes`); as they are when
    the reader kept the file's order."""
    data = np.asarray(data)
    axes = axes_of(meta, data.ndim)
    if axes == tuple(range(data.ndim)):
        return data, matrix
    inverse = tuple(int(a) for a in np.argsort(axes))
    data = np.transpose(data, inverse)
    if matrix is not None:
        matrix = np.asarray(matrix, float).copy()
        matrix[:3, :3] = matrix[:3, list(inverse[:3])]
    return data, matrix


def file_affine(layer_or_meta, ndim=3):
    """The exact affine of the file a layer was read from, for the layer's voxel axes (the
    file's affine with its columns in the layer's axis order), or None if not known."""
    meta = layer_or_meta
    if hasattr(meta, "metadata"):
        meta = meta.metadata
    meta = (meta or {}).get(META) if isinstance(meta, dict) and META in meta else meta
    if not isinstance(meta, dict) or meta.get("affine") is None:
        return None
    affine = np.asarray(meta["affine"], np.float64).copy()
    axes = axes_of(meta, 3)
    affine[:3, :3] = affine[:3, list(axes)]
    return affine


def layer_affine(layer):
    """The 4x4 data-to-world matrix of a 3D napari layer (its scale, translate, rotate, shear
    and affine composed as napari does): ``matrix @ (i, j, k, 1)`` = world."""
    if layer.ndim != 3:
        raise ValueError(f"layer {layer.name!r} has {layer.ndim} dimensions; a surface needs a 3D "
                         f"Labels layer (for a time series, make one 3D layer first).")
    return data_to_world_matrix(layer_attributes(layer), 3)


def layer_attributes(layer):
    """The transform attributes of a layer, as napari hands them to a writer."""
    return dict(scale=layer.scale, translate=layer.translate, rotate=layer.rotate,
                shear=layer.shear, affine=layer.affine.affine_matrix)


def napari_transform(affine, spacing, ndim):
    """(scale, affine) layer keywords whose data-to-world map is the 4x4 ``affine``:
    ``affine @ index = world`` for the first 3 axes, other axes (time) unscaled."""
    affine = np.asarray(affine, float)
    n = min(3, ndim)
    scale = [1.0] * ndim
    spacing = list(spacing) + [1.0] * ndim
    for d in range(n):
        scale[d] = float(spacing[d]) if spacing[d] else 1.0
    m = np.eye(ndim + 1)
    lin = affine[:3, :3] @ np.diag(1.0 / np.asarray(scale[:3] + [1.0] * (3 - len(scale[:3]))))
    m[:n, :n] = lin[:n, :n]
    m[:n, ndim] = affine[:n, 3]
    return scale, m


def reoriented(data, affine, spacing):
    """(data, affine, spacing, axes) in the order of :func:`display_axes` (data transposed,
    a contiguous copy only when the order is not the file's)."""
    if data.ndim < 3:
        return data, affine, spacing, None
    axes = display_axes(affine)
    if axes == (0, 1, 2):
        return data, affine, spacing, None
    full = axes + tuple(range(3, data.ndim))
    data = np.ascontiguousarray(np.transpose(data, full))
    affine = np.asarray(affine, float).copy()
    affine[:3, :3] = affine[:3, list(axes)]
    spacing = tuple(spacing[a] for a in axes) + tuple(spacing[3:])
    return data, affine, spacing, axes


def data_to_world_matrix(attributes, ndim):
    """The (ndim+1)² data-to-world matrix of layer ``attributes`` (affine ∘ translate ∘
    rotate ∘ shear ∘ scale, as napari composes them)."""
    from_attr = attributes.get
    scale = np.asarray(from_attr("scale") if from_attr("scale") is not None else [1.0] * ndim,
                       float)
    translate = np.asarray(from_attr("translate") if from_attr("translate") is not None
                           else [0.0] * ndim, float)
    rotate = np.asarray(from_attr("rotate") if from_attr("rotate") is not None else np.eye(ndim),
                        float)
    shear = from_attr("shear")
    lin = rotate
    if shear is not None:
        shear = np.asarray(shear, float)
        if shear.ndim == 2:
            lin = lin @ shear
        elif shear.size:
            up = np.eye(ndim)
            up[np.triu_indices(ndim, 1)] = shear
            lin = lin @ up
    lin = lin @ np.diag(scale)
    inner = np.eye(ndim + 1)
    inner[:ndim, :ndim] = lin
    inner[:ndim, ndim] = translate
    outer = from_attr("affine")
    outer = np.eye(ndim + 1) if outer is None else np.asarray(
        getattr(outer, "affine_matrix", outer), float)
    return outer @ inner


def _layer_for(vol, name):
    data = vol.data
    ndim = data.ndim
    spacing = tuple(float(s) for s in vol.spacing) or (1.0,) * ndim
    affine = np.asarray(vol.affine, float) if vol.affine is not None else np.eye(4)
    meta = {
        "affine": affine.copy(),
        "header": vol.header,
        "dtype": str(data.dtype),
        "spacing": spacing,
        "path": vol.path,
    }
    integer = data.dtype.kind in "biu"
    if data.dtype.kind == "f" and data.size and np.isfinite(data).all() and \
            bool(np.all(data == np.round(data))) and np.abs(data).max() < 2**31:
        integer = True  # integral floats: a label map stored as float
        data = data.astype(np.int32)
    kwargs = {"name": name, "metadata": {META: meta}}
    if ndim >= 3:
        # voxel axes in the order napari can slice (see display_axes); meta keeps the file's
        data, shown_affine, shown_spacing, axes = reoriented(data, affine, spacing)
        if axes is not None:
            meta["axes"] = list(axes)
        scale, m = napari_transform(shown_affine, shown_spacing, ndim)
        kwargs.update(scale=scale, affine=m)
        meta["world"] = "RAS mm"
    else:  # 2D: spacing and origin only
        kwargs.update(scale=list(spacing),
                      translate=(affine[:3, 3].tolist() + [0.0] * ndim)[:ndim])
    if integer and vol.path:
        _add_label_table(kwargs, meta, vol.path)
    return data, kwargs, ("labels" if integer else "image")


def _add_label_table(kwargs, meta, path):
    """Names (features) and colours from a label table file beside ``path``, if any."""
    from wellcomposed.labeltable import find_label_table, read_label_table

    table_path = find_label_table(path)
    if table_path is None:
        return
    try:
        table = read_label_table(table_path)
    except (OSError, ValueError) as exc:
        import warnings

        warnings.warn(f"wellcomposed: label table {table_path} not used: {exc}", stacklevel=3)
        return
    kwargs["features"] = table.features()
    if table.colors:
        kwargs["colormap"] = table.colormap()
    meta["label_table"] = table_path


def read_nifti(path):
    """Read one or several NIfTI files as napari layer data tuples."""
    from wellcomposed.io import read_volume

    paths = path if isinstance(path, (list, tuple)) else [path]
    layers = []
    for p in paths:
        vol = read_volume(p)
        base = os.path.basename(os.fspath(p))
        name = base[:-7] if base.lower().endswith(".nii.gz") else os.path.splitext(base)[0]
        layers.append(_layer_for(vol, name))
    return layers


def write_nifti(path, data, attributes):
    """npe2 single-layer writer for Labels/Image layers: NIfTI with the original geometry."""
    from wellcomposed.io import Volume, write_volume

    data = np.asarray(data)
    meta = (attributes.get("metadata") or {}).get(META) or {}
    ndim = data.ndim
    scale = [float(s) for s in (attributes.get("scale") if attributes.get("scale") is not None
                                else [1.0] * ndim)]
    m = data_to_world_matrix(attributes, ndim)  # the layer's transform now
    n = min(3, ndim)
    current = np.eye(4)
    current[:n, :n] = m[:n, :n]
    current[:n, 3] = m[:n, ndim]
    axes = axes_of(meta, ndim)
    if axes != tuple(range(ndim)):  # the reader transposed the voxels: back to the file's
        data, current = to_file_order(data, meta, current)
        scale = [scale[a] for a in np.argsort(axes)]
    stored = meta.get("affine")
    if stored is not None and np.allclose(np.asarray(stored, float), current, rtol=1e-9,
                                          atol=1e-6):
        affine = np.asarray(stored, float)  # not moved since it was read: the file's bits
    else:
        affine = current
    like = Volume(data=data, spacing=tuple(meta.get("spacing") or scale), format="nifti",
                  affine=np.asarray(affine, float), header=meta.get("header"))
    dtype = meta.get("dtype")
    if dtype is None and data.dtype == np.bool_:
        dtype = "uint8"
    write_volume(path, data, like=like, force=True, dtype=dtype)
    return [os.fspath(path)]


# --- sample data ------------------------------------------------------------------------------

TISSUE_NAMES = {0: "background", 1: "CSF", 2: "grey matter", 3: "white matter"}


def sample_tissue():
    """The bundled ICBM152 tissue segmentation (CSF / GM / WM), with its geometry."""
    from wellcomposed.data import load_tissue_with_geometry

    labels, affine, spacing = load_tissue_with_geometry()
    labels = np.array(labels)  # writable copy
    features = {"index": list(TISSUE_NAMES), "name": list(TISSUE_NAMES.values())}
    meta = {"affine": np.asarray(affine, float).copy(), "header": None, "dtype": "uint8",
            "spacing": tuple(float(s) for s in spacing), "path": None, "world": "RAS mm"}
    scale, m = napari_transform(affine, spacing, 3)
    return [(labels, {"name": "tissue (ICBM152)", "scale": scale, "affine": m,
                      "features": features, "metadata": {META: meta}}, "labels")]


def sample_parcellation(n_labels=200):
    """An atlas-like parcellation of the bundled brain (``n_labels`` labels, names and
    colours from its label table), in RAS millimetres."""
    from wellcomposed.data import load_parcellation

    labels, affine, table = load_parcellation(n_labels)
    spacing = np.linalg.norm(np.asarray(affine, float)[:3, :3], axis=0)
    meta = {"affine": np.asarray(affine, float).copy(), "header": None,
            "dtype": str(labels.dtype), "spacing": tuple(float(s) for s in spacing),
            "path": None, "world": "RAS mm"}
    scale, m = napari_transform(affine, spacing, 3)
    return [(labels, {"name": f"parcellation ({n_labels} labels)", "scale": scale,
                      "affine": m, "features": table.features(),
                      "colormap": table.colormap(), "metadata": {META: meta}}, "labels")]


def sample_parcellation_84():
    return sample_parcellation(84)


def sample_phantom():
    """Two overlapping balls with G3 noise (binary, 64^3)."""
    from wellcomposed.data import noisy_phantom

    mask = noisy_phantom(shape=(64, 64, 64), sigma=0.3, seed=0)
    return [(mask.astype(np.uint8), {"name": "noisy phantom"}, "labels")]


# --- 3D Slicer .seg.nrrd (implementation in _slicer_io.py) ----------------------------------


def read_seg_nrrd(path):
    from ._slicer_io import read_seg_nrrd as read

    return read(path)


def write_seg_nrrd(path, data, attributes):
    from ._slicer_io import write_seg_nrrd as write

    return write(path, data, attributes)


def write_seg_nrrd_layers(path, layer_data):
    from ._slicer_io import write_seg_nrrd_layers as write

    return write(path, layer_data)
