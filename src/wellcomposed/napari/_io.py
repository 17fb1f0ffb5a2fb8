"""NIfTI reader / writer and sample data for napari (no Qt imports here).

The reader keeps the geometry: voxel spacing -> layer ``scale``, origin (the affine's
translation) -> layer ``translate``; the full affine, the nibabel header and the file's dtype
travel in ``layer.metadata["wellcomposed"]``. The writer restores them: same affine, same
header, same dtype (when the values fit; else an error, never a silent cast).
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


def _layer_for(vol, name):
    data = vol.data
    ndim = data.ndim
    spacing = tuple(float(s) for s in vol.spacing) or (1.0,) * ndim
    affine = np.asarray(vol.affine, float) if vol.affine is not None else np.eye(4)
    origin = affine[:3, 3].tolist()
    translate = (origin + [0.0] * ndim)[:ndim]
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
    kwargs = {"name": name, "scale": list(spacing), "translate": translate,
              "metadata": {META: meta}}
    return data, kwargs, ("labels" if integer else "image")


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
    scale = [float(s) for s in (attributes.get("scale") if attributes.get("scale") is not None
                                else [1.0] * data.ndim)]
    translate = [float(t) for t in (attributes.get("translate")
                                    if attributes.get("translate") is not None
                                    else [0.0] * data.ndim)]
    affine = meta.get("affine")
    if affine is None:
        affine = np.eye(4)
        n = min(3, data.ndim)
        affine[range(n), range(n)] = scale[:n]
        affine[:n, 3] = translate[:n]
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
    translate = np.asarray(affine, float)[:3, 3].tolist()
    meta = {"affine": np.asarray(affine, float).copy(), "header": None, "dtype": "uint8",
            "spacing": tuple(float(s) for s in spacing), "path": None}
    return [(labels, {"name": "tissue (ICBM152)", "scale": [float(s) for s in spacing],
                      "translate": translate, "features": features,
                      "metadata": {META: meta}}, "labels")]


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
