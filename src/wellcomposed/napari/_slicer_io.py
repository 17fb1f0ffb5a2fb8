"""3D Slicer segmentations (.seg.nrrd) as napari Labels layers (no Qt imports here).

Reading: one Labels layer per layer of the file (``<name>`` for a one-layer file,
``<name> layer K`` otherwise), with

- ``features``: one row per label, columns ``index`` (label value, 0 = background), ``name``
  (the segment name; "background" for 0), ``color`` (``#rrggbb``) and ``id`` (Slicer's
  segment ID) -- the table the repair widget reads its label names from;
- ``colormap``: the segment colours (a ``{value: rgba}`` dict, napari makes it a
  DirectLabelColormap; 0 transparent);
- ``scale`` / ``affine``: voxel size and the rest of the voxel -> RAS matrix (orientation,
  origin), exactly as the NIfTI reader does (``_io.napari_transform``);
- ``metadata["wellcomposed"]``: format ``"seg.nrrd"``, the file's geometry (``header``,
  ``affine`` voxel -> RAS), the layer's :class:`~wellcomposed.io_slicer.Segment` list,
  ``layer``, ``dtype``, ``path``.

Writing (``File > Save Selected Layers...`` with a ``.seg.nrrd`` name): the segments of the
layer with the names in ``features`` and the colours of the layer's colormap (a colour left
unchanged keeps its exact value from the file), new labels as new segments, the original
geometry when the layer came from a .seg.nrrd of the same shape (else the layer's transform).
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from ._io import META, data_to_world_matrix, napari_transform, reoriented, to_file_order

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
        # voxels in an order napari can slice (an axis-permuting direction matrix, e.g. a
        # sagittal acquisition, made napari's 2D slicing raise "Singular matrix"); the
        # writers put the file's order back (see _io.display_axes)
        _, shown_affine, shown_spacing, axes = reoriented(layers[0], vol.affine, spacing)
        scale, affine = napari_transform(shown_affine, shown_spacing, 3)
        for k, data in enumerate(layers):
            file_shape = tuple(data.shape)
            if axes is not None:
                data = np.transpose(data, axes)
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
                "segment_order": [s.id for s in vol.segments],  # the file's, all layers
                "layer": k,
                "layers": len(layers),
                "shape": file_shape,
                "dtype": str(data.dtype),
                "spacing": tuple(spacing),
                "path": vol.path,
            }
            if axes is not None:
                meta["axes"] = list(axes)
            kwargs = {"name": _layer_name(p, k, len(layers)), "scale": scale,
                      "affine": affine, "features": features, "colormap": colormap,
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


def _layer_segments(data, attributes, layer):
    """(segments of one Labels layer as file layer ``layer``, its seg.nrrd metadata or {})."""
    from wellcomposed.io_slicer import _PALETTE, FORMAT, Segment

    meta = (attributes.get("metadata") or {}).get(META) or {}
    if meta.get("format") != FORMAT:
        meta = {k: meta[k] for k in ("affine", "spacing", "dtype", "axes") if k in meta}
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
        segments.append(replace(s, layer=layer, name=names.get(v, s.name),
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
                                v, layer))
    return segments, meta


def _like(data_shape, attributes, meta, segments):
    """The Volume whose geometry the written file takes."""
    from wellcomposed.io import Volume
    from wellcomposed.io_slicer import FORMAT

    header = meta.get("header") if tuple(meta.get("shape", ())) == tuple(data_shape) else None
    scale = [float(s) for s in (attributes.get("scale") if attributes.get("scale") is not None
                                else [1.0] * 3)]
    translate = [float(t) for t in (attributes.get("translate")
                                    if attributes.get("translate") is not None else [0.0] * 3)]
    affine = meta.get("affine") if header is not None else None
    if affine is None and len(scale) == 3:  # the layer's whole transform, in the file's order
        affine = to_file_order(np.empty((0, 0, 0)), meta,
                               data_to_world_matrix(attributes, 3))[1]
    if affine is None:
        affine = np.eye(4)
        affine[range(3), range(3)] = scale[-3:]
        affine[:3, 3] = translate[-3:]
    return Volume(data=np.empty(0), spacing=tuple(scale[-3:]),
                  format=FORMAT if header else None, affine=np.asarray(affine, float),
                  header=header, segments=tuple(segments))


def _dtype_for(data, meta):
    dtype = meta.get("dtype")
    if dtype is None:
        lo, hi = (int(data.min()), int(data.max())) if data.size else (0, 0)
        dtype = "uint8" if lo >= 0 and hi <= 255 else (
            "int16" if lo >= -2**15 and hi < 2**15 else "int32")
    return dtype


def _check_3d(data):
    if data.ndim != 3:
        from wellcomposed.io import VolumeError

        raise VolumeError(f"a .seg.nrrd layer is 3D; this Labels layer has shape {data.shape}.")


def write_seg_nrrd(path, data, attributes):
    """npe2 single-layer writer for Labels layers: a .seg.nrrd with names and colours."""
    from wellcomposed.io import write_volume

    data = np.asarray(data)
    _check_3d(data)
    segments, meta = _layer_segments(data, attributes, 0)
    data = to_file_order(data, meta)[0]
    like = _like(data.shape, attributes, meta, segments)
    write_volume(path, data, like=like, force=True, dtype=_dtype_for(data, meta))
    return [os.fspath(path)]


def write_seg_nrrd_layers(path, layer_data):
    """npe2 writer for several Labels layers: one .seg.nrrd, one file layer per napari layer.

    Layers read from the same .seg.nrrd go back in their original layer order (and with its
    geometry); others in the order given. All must have the same shape.
    """
    from wellcomposed.io import VolumeError, write_volume
    from wellcomposed.io_slicer import _unique_ids

    items = [(to_file_order(d, (a.get("metadata") or {}).get(META) or {})[0], a)
             for d, a, *_ in layer_data]
    for d, _ in items:
        _check_3d(d)
    shapes = {d.shape for d, _ in items}
    if len(shapes) > 1:
        raise VolumeError(f"the Labels layers saved together as {os.fspath(path)!r} must have "
                          f"one shape; received {sorted(shapes)}. Save them one by one.")
    metas = [(a.get("metadata") or {}).get(META) or {} for _, a in items]
    sources = {(m.get("path"), m.get("layers")) for m in metas}
    index = [m.get("layer") for m in metas]
    same_file = len(sources) == 1 and None not in index and len(set(index)) == len(index)
    if same_file:
        items = [it for _, it in sorted(zip(index, items), key=lambda t: t[0])]
    segments, first_meta = [], None
    for k, (d, a) in enumerate(items):
        segs, meta = _layer_segments(d, a, k)
        segments += segs
        first_meta = meta if first_meta is None else first_meta
    if same_file:  # the file's segment order (Slicer lists them so); new segments last
        order = {sid: i for i, sid in enumerate(metas[0].get("segment_order") or [])}
        segments.sort(key=lambda s: order.get(s.id, len(order)))
    unique = _unique_ids(segments)  # IDs must be unique across layers
    data = np.stack([d for d, _ in items])
    like = _like(data.shape[1:], items[0][1], first_meta, unique)
    dtypes = [np.dtype(_dtype_for(d, (a.get("metadata") or {}).get(META) or {}))
              for d, a in items]
    write_volume(path, data, like=like, force=True, dtype=np.result_type(*dtypes))
    return [os.fspath(path)]
