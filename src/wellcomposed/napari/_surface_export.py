"""Surface of one label of a napari Labels layer: show it as a Surface layer, or write a file.

No Qt here: the functions take a viewer and a layer, and use only napari's public layer API
(``layer.data_to_world``, ``viewer.add_surface``). The dock widget calls them (after Accept,
on the repaired layer and its selected label):

* :func:`add_surface_layer` - the surface in the layer's *world* coordinates (napari's: the
  layer's scale, translate, rotate, shear and affine), added as a Surface layer that overlays
  the labels exactly;
* :func:`export_surface` - the surface written to STL / PLY / OBJ / OFF / VTK / VTU, by default
  in the coordinates of the file the layer came from (the NIfTI affine the reader keeps in
  ``layer.metadata["wellcomposed"]["affine"]``, bit for bit; its columns in the layer's axis
  order when the reader transposed the voxels, see ``_io.display_axes``), else in the layer's
  world coordinates.

Both raise :class:`wellcomposed.NotWellComposedError` (a ValueError with a one-line message)
when the label has critical configurations: repair (Accept) first.
"""

from __future__ import annotations

import numpy as np

from ._io import META, file_affine, layer_affine

__all__ = ["layer_affine", "label_surface", "add_surface_layer", "export_surface"]


def _data(layer):
    data = layer.data[0] if getattr(layer, "multiscale", False) else layer.data
    return np.asarray(data)


def _label(layer, label):
    return int(layer.selected_label) if label is None else label


def _name(layer, label):
    """The label's name from the layer's features (``index``/``name`` columns), or None."""
    feats = getattr(layer, "features", None)
    try:
        if feats is not None and "name" in feats and "index" in feats:
            rows = feats[feats["index"] == label]
            if len(rows):
                return str(rows["name"].iloc[0])
    except Exception:  # features of another shape: no name
        pass
    return None


def label_surface(layer, label=None, *, coordinates="layer"):
    """The closed, outward-oriented surface of ``label`` (default: the selected label).

    ``coordinates``: ``"layer"`` (napari world coordinates of the layer) or ``"file"`` (the
    affine of the file the layer was read from, when known, else the layer's). Returns a
    :class:`wellcomposed.Surface`.
    """
    import wellcomposed as wc

    if coordinates not in ("layer", "file"):
        raise ValueError(f"coordinates must be 'layer' or 'file'; received {coordinates!r}.")
    affine = file_affine(layer) if coordinates == "file" else None
    if affine is None:
        affine = layer_affine(layer)
    return wc.surface(_data(layer), _label(layer, label), affine=affine)


def add_surface_layer(viewer, layer, label=None, *, surface=None, name=None, **kwargs):
    """Add the surface of ``label`` of the Labels ``layer`` to ``viewer`` as a Surface layer.

    The vertices are in the layer's world coordinates, so the surface overlays the labels;
    the surface gets the label's colour. ``surface``: a :class:`wellcomposed.Surface` already
    made by ``label_surface(layer, label)`` (e.g. in a worker thread: marching cubes of a large
    label takes about a second); default: made here. Extra keyword arguments go to
    ``viewer.add_surface``. Returns the new Surface layer.
    """
    label = _label(layer, label)
    surf = label_surface(layer, label) if surface is None else surface
    text = _name(layer, label)
    if name is None:
        name = f"{layer.name} surface {label}" + (f" ({text})" if text else "")
    kwargs.setdefault("shading", "smooth")
    try:
        rgba = np.asarray(layer.get_color(label), np.float32).reshape(-1)[:4]
        if rgba.size == 4 and np.isfinite(rgba).all():
            rgba[3] = 1.0
            kwargs.setdefault("vertex_colors", np.tile(rgba, (len(surf.vertices), 1)))
    except Exception:  # no colour for it: napari's default
        pass
    out = viewer.add_surface((surf.vertices, surf.faces), name=name, **kwargs)
    out.metadata[META] = {"label": label, "source": layer.name}
    return out


def export_surface(path, layer, label=None, *, force=False, coordinates="file"):
    """Write the surface of ``label`` of ``layer`` to ``path`` (format by extension).

    ``coordinates="file"`` (default): the source file's affine when the layer came from a file
    (see the module notes), else the layer's world coordinates; ``"layer"``: napari's world
    coordinates. Refuses an existing file unless ``force``; the write is atomic. Returns
    ``path``.
    """
    import wellcomposed as wc

    surf = label_surface(layer, label, coordinates=coordinates)
    wc.write_surface(path, surf, force=force)
    return path


#: Save-dialog filters of the dock widget's "Export surface" (formats of ``wc.write_surface``).
SURFACE_FILTERS = ("STL binary (*.stl);;PLY (*.ply);;Wavefront OBJ (*.obj);;"
                   "VTK legacy (*.vtk);;VTK XML (*.vtu)")


class SurfaceJob:
    """The surface of one label of a layer, made in a worker thread (``JobRunner.start``).

    ``run`` returns ``(shown, saved)``: the surface in the layer's world coordinates (for the
    Surface layer) and the one in the source file's coordinates (for the file; the same object
    when the layer did not come from a file with an affine). Raises
    :class:`wellcomposed.NotWellComposedError` for a label with critical configurations.
    """

    kind = "surface"

    def __init__(self, layer, label):
        import threading
        import time

        self.layer, self.label = layer, label
        self.cancel = threading.Event()
        self.stale = None
        self.t0 = time.perf_counter()
        # read on the GUI thread: the worker touches only arrays
        self.data = np.array(_data(layer))  # a snapshot: painting meanwhile cannot tear it
        self.world = layer_affine(layer)
        self.file = file_affine(layer)  # the file's exact affine, in the layer's voxel axes

    def run(self, progress=None):
        import wellcomposed as wc

        shown = wc.surface(self.data, self.label, affine=self.world)
        if self.file is None or np.array_equal(self.file, self.world):
            return shown, shown
        return shown, wc.surface(self.data, self.label, affine=self.file)
