"""3D Slicer segmentations (.seg.nrrd) as napari Labels layers (no Qt imports here).

Reading: one Labels layer per layer of the file (``<name>`` for a one-layer file,
``<name> layer K`` otherwise), with

- ``features``: one row per label, columns ``index`` (label value, 0 = background), ``name``
  (the segment name; "background" for 0), ``color`` (``#rrggbb``) and ``id`` (Slicer's
  segment ID) -- the table the repair widget reads its label names from;
- ``colormap``: the segment colours (a ``{value: rgba}`` dict, napari makes it a
  DirectLabelColormap; 0 transparent);
- ``scale`` / ``translate``: voxel size and RAS origin, as the NIfTI reader does;
- ``metadata["wellcomposed"]``: format ``"seg.nrrd"``, the file's geometry (``header``,
  ``affine`` voxel -> RAS), the layer's :class:`~wellcomposed.io_slicer.Segment` list,
  ``layer``, ``dtype``, ``path``.

Writing (``File > Save Selected Layers...`` with a ``.seg.nrrd`` name): the segments of the
layer with the names in ``features`` and the colours of the layer's colormap (a colour left
unchanged keeps its exact value from the file), new labels as new segments, the original
geometry when the layer came from a .seg.nrrd of the same shape (else scale / translate).
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from ._io import META

_TRANSPARENT = (0.0, 0.0, 0.0, 0.0)
_OTHER = (0.5, 0.5, 0.5, 1.0)  # a label without a segment


def _hex(color):
    return "#" + "".join(f"{int(round(float(c) * 255)):02x}" for c in color[:3])


def _layer_name(path, k, n):
    base = os.path.basename(os.fspath(path))
    base = base[: -len(".seg.nrrd")] if base.lower().endswith(".seg.nrrd") else base
    return base if n == 1 else f"{base} layer {k}"


def read_seg_nrrd(path):
    """Read one or several .seg.nrrd files as napari layer data tuples (one per file layer)."""
    from wellcomposed.io import read_volume

    paths = path if isinstance(path, (list, tuple)) else [path]
    out = []
    for p in paths:
        vol = read_volume(p)
        layers = vol.data if vol.data.ndim == 4 else vol.data[None]
        spacing = [float(s) for s in vol.spacing[-3:]]
        translate = np.asarray(vol.affine, float)[:3, 3].tolist()
        for k, data in enumerate(layers):
            segments = [s for s in vol.segments if s.layer == k]
            values = [0] + [int(s.label_value) for s in segments]
            features = {
                "index": values,
                "name": ["background"] + [s.name for s in segments],
                "color": ["#000000"] + [_hex(s.color) for s in segments],
                "id": [""] + [s.id for s in segments],
            }
            colormap = {None: _OTHER, 0: _TRANSPARENT}
            colormap.update({int(s.label_value): tuple(s.color) + (1.0,) for s in segments})
            meta = {
                "format": "seg.nrrd",
                "header": vol.header,
                "affine": np.asarray(vol.affine, float).copy(),
                "segments": segments,
                "layer": k,
                "layers": len(layers),
                "shape": tuple(data.shape),
                "dtype": str(data.dtype),
                "spacing": tuple(spacing),
                "path": vol.path,
            }
            kwargs = {"name": _layer_name(p, k, len(layers)), "scale": spacing,
                      "translate": translate, "features": features, "colormap": colormap,
                      "metadata": {META: meta}}
            out.append((np.ascontiguousarray(data), kwargs, "labels"))
    return out


def _features_table(features):
    """{value: (name, colour or None)} from a layer's features (DataFrame or dict)."""
    if features is None:
        return {}
    try:
        columns = {c: list(features[c]) for c in features}
    except Exception:
        return {}
    if "index" not in columns or "name" not in columns:
        return {}
    out = {}
    for i, value in enumerate(columns["index"]):
        try:
            value = int(value)
        except (TypeError, ValueError):
            continue
        out[value] = str(columns["name"][i])
    return out


def _colormap_colors(colormap, values):
    """{value: (r, g, b)} of the layer's colormap, or {} if it cannot be read."""
    if colormap is None or not values:
        return {}
    if isinstance(colormap, dict):
        return {v: tuple(float(c) for c in colormap[v][:3]) for v in values
                if colormap.get(v) is not None and not isinstance(colormap[v], str)}
    try:
        rgba = np.asarray(colormap.map(np.asarray(values)), float)
    except Exception:
        return {}
    return {v: tuple(float(c) for c in row[:3]) for v, row in zip(values, rgba)
            if len(row) < 4 or row[3] > 0}


def write_seg_nrrd(path, data, attributes):
    """npe2 single-layer writer for Labels layers: a .seg.nrrd with names and colours."""
    from wellcomposed.io import Volume, write_volume
    from wellcomposed.io_slicer import _PALETTE, FORMAT, Segment

    data = np.asarray(data)
    if data.ndim != 3:
        from wellcomposed.io import VolumeError

        raise VolumeError(f"a .seg.nrrd layer is 3D; this Labels layer has shape {data.shape}.")
    meta = (attributes.get("metadata") or {}).get(META) or {}
    if meta.get("format") != FORMAT:
        meta = {k: meta[k] for k in ("affine", "spacing", "dtype") if k in meta}
    names = _features_table(attributes.get("features"))
    present = [int(v) for v in np.unique(data) if v != 0]
    old = list(meta.get("segments") or [])
    values = sorted(set(present) | {int(s.label_value) for s in old})
    colors = _colormap_colors(attributes.get("colormap"), values)
    segments = []
    for s in old:
        v = int(s.label_value)
        color = colors.get(v)
        keep = color is None or np.allclose(color, s.color, atol=0.5 / 255)
        segments.append(replace(s, layer=0, name=names.get(v, s.name),
                                color=tuple(s.color) if keep else color))
    known = {int(s.label_value) for s in segments}
    ids = {s.id for s in segments}
    for v in present:  # labels painted in napari: new segments
        if v in known:
            continue
        name = names.get(v, f"Segment_{v}")
        sid, n = name, 1
        while sid in ids:
            n += 1
            sid = f"{name}_{n}"
        ids.add(sid)
        segments.append(Segment(sid, name, colors.get(v, _PALETTE[(v - 1) % len(_PALETTE)]),
                                v, 0))
    header = meta.get("header") if tuple(meta.get("shape", ())) == data.shape else None
    scale = [float(s) for s in (attributes.get("scale") if attributes.get("scale") is not None
                                else [1.0] * 3)]
    translate = [float(t) for t in (attributes.get("translate")
                                    if attributes.get("translate") is not None else [0.0] * 3)]
    affine = meta.get("affine") if header is not None else None
    if affine is None:
        affine = np.eye(4)
        affine[range(3), range(3)] = scale[-3:]
        affine[:3, 3] = translate[-3:]
    like = Volume(data=data, spacing=tuple(scale[-3:]), format=FORMAT if header else None,
                  affine=np.asarray(affine, float), header=header, segments=tuple(segments))
    dtype = meta.get("dtype")
    if dtype is None:
        dtype = "uint8" if data.size == 0 or (data.min() >= 0 and data.max() <= 255) else (
            "int16" if data.min() >= -2**15 and data.max() < 2**15 else "int32")
    write_volume(path, data, like=like, force=True, dtype=dtype)
    return [os.fspath(path)]
