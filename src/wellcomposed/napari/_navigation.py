"""Previous / Next: move the view to one critical configuration and say what it is.

Functions of the viewer model and a Points layer only (no Qt): the dock widget calls
:func:`go_to_point` and :func:`describe_point`; which point is current lives in the session
(:meth:`._model.Session.step_site`). The texts are :func:`._text.point_text`.
"""

from __future__ import annotations

import numpy as np

from ._text import point_labels, point_text

__all__ = ["camera", "go_to_point", "describe_point", "plane_order"]


def camera(viewer):
    """The viewer's camera (napari >= 0.9: ``viewer.scene.camera``)."""
    scene = getattr(viewer, "scene", None)
    return scene.camera if scene is not None and hasattr(scene, "camera") else viewer.camera


def go_to_point(viewer, pts, i):
    """Move the slice through point ``i`` of ``pts`` and centre the view on it; select it.
    Returns its world coordinates."""
    world = np.asarray(pts.data_to_world(pts.data[i]), float)
    dims = viewer.dims
    point = list(dims.point)
    offset = len(point) - len(world)
    for d, w in enumerate(world):
        point[offset + d] = float(w)
    dims.point = point
    camera(viewer).center = tuple(point[d] for d in dims.displayed)
    pts.selected_data = {i}
    return world


def describe_point(pts, i, world, describe_labels=lambda values: ", ".join(map(str, values))):
    """The line beside Previous / Next for point ``i`` of ``pts`` (its ``kind``, ``axis`` and
    ``labels`` features); ``describe_labels(values)`` names the labels."""
    f = pts.features.iloc[i]
    return point_text(i, len(pts.data), f["kind"], f["axis"],
                      describe_labels(point_labels(f["labels"])), pts.data[i], world)


def plane_order(plane, ndim):
    """``dims.order`` showing the axial / coronal / sagittal plane of RAS world coordinates
    (world axes x = R, y = A, z = S are the last three viewer axes), superior / anterior up;
    None for fewer than 3 dimensions.

    Examples
    --------
    >>> plane_order("axial", 3), plane_order("coronal", 4), plane_order("sagittal", 2)
    ((2, 1, 0), (0, 2, 3, 1), None)
    """
    if ndim < 3:
        return None
    off = ndim - 3
    x, y, z = off, off + 1, off + 2
    sliced, rows, cols = {"axial": (z, y, x), "coronal": (y, z, x),
                          "sagittal": (x, z, y)}[plane]
    return tuple(range(off)) + (sliced, rows, cols)
