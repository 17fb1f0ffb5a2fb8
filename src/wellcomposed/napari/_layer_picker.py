"""Which layers the dock widget can work on, and what it reads from them (no Qt).

The layer picker lists Labels layers and integer Image layers (not the widget's own outputs),
and float Image layers with the reason they cannot be used as is (a threshold makes a Labels
layer of them). :func:`follow` connects the layer's events the session must hear about
(data replaced or painted: results out of date; features / colormap: names and colours).
"""

from __future__ import annotations

import numpy as np
from napari.layers import Image, Labels

from ._layers import ROLE, label_color, label_names, real
from ._sites import is_lazy

__all__ = ["float_reason", "is_candidate", "is_lazy_layer", "layer_choices", "follow",
           "names_of", "colors_of", "lead_index", "threshold_guess"]


def float_reason(layer):
    """Why an Image layer of floats cannot be repaired as is (None for other layers)."""
    if isinstance(layer, Image) and not layer.metadata.get(ROLE) and \
            not getattr(layer, "rgb", False) and not getattr(layer, "multiscale", False) and \
            np.dtype(layer.data.dtype).kind == "f":
        return "float values: threshold it into a Labels layer first"
    return None


def is_candidate(layer):
    """Labels layers, and Image layers holding integer/bool values (not our own outputs)."""
    if layer.metadata.get(ROLE):
        return False
    if getattr(layer, "multiscale", False) or getattr(layer, "rgb", False):
        return False
    if isinstance(layer, Labels):
        return True
    if isinstance(layer, Image):
        return np.dtype(layer.data.dtype).kind in "biu"
    return False


def is_lazy_layer(layer):
    """A layer whose data is not a numpy array (dask, zarr): read block by block."""
    return layer is not None and is_lazy(layer.data)


def layer_choices(layers):
    """``(text, layer)`` of the picker: usable layers, and float ones saying why not."""
    out = []
    for layer in layers:
        layer = real(layer)
        if is_candidate(layer):
            out.append((layer.name, layer))
        elif float_reason(layer):
            out.append((f"{layer.name}  (float: threshold first)", layer))
    return out


def follow(layer, on, on_edited, on_names):
    """Connect (``on``) or disconnect ``layer``'s events: data replaced / painted ->
    ``on_edited``; features / colormap changed -> ``on_names``."""
    # "data": replaced; "paint": painted / data_setitem (NOT "set_data": that is slicing)
    for name in ("data", "paint", "features", "colormap"):
        emitter = getattr(layer.events, name, None)
        if emitter is None:
            continue
        cb = on_edited if name in ("data", "paint") else on_names
        try:
            emitter.connect(cb) if on else emitter.disconnect(cb)
        except (TypeError, ValueError, RuntimeError):
            pass


def names_of(layer):
    """``{value: name}`` of the layer's labels (features, or the label table beside it)."""
    return {} if layer is None else label_names(layer)


def colors_of(layer, values):
    """``{value: RGBA}`` of the layer's colours for ``values`` (where it has one)."""
    if layer is None:
        return {}
    out = {}
    for v in values:
        c = label_color(layer, v)
        if c is not None:
            out[v] = c
    return out


def lead_index(layer, dims_point):
    """Indices of the leading axes (time...) at the viewer's ``dims_point``, for >3D layers."""
    n_lead = layer.ndim - 3
    if n_lead <= 0:
        return ()
    world = np.asarray(dims_point, float)[-layer.ndim:]
    data = np.asarray(layer.world_to_data(world), float)
    idx = []
    for d in range(n_lead):
        i = int(np.round(data[d]))
        idx.append(int(np.clip(i, 0, layer.data.shape[d] - 1)))
    return tuple(idx)


def threshold_guess(lo, hi):
    """A first threshold for float values in [lo, hi]: 0.5 for probabilities, else the middle.

    Examples
    --------
    >>> threshold_guess(0.0, 1.0), threshold_guess(-100.0, 300.0)
    (0.5, 100.0)
    """
    return 0.5 if 0.0 <= lo and hi <= 1.0 else (lo + hi) / 2
