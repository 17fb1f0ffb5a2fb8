"""The layers the dock widget adds to the viewer for its results, and nothing else.

:class:`ResultLayers` holds the three layers derived from the layer worked on: the critical
configurations found (points), the current one (a ring), and the changed voxels of the preview.
It makes them (through :mod:`._layers`), reuses them, knows when one is removed by the user, and
removes them. It uses the viewer model only (no Qt): a test drives it with
``napari.components.ViewerModel``.

The placeholders: Find and Preview add their result layer, empty, before the worker starts, so
that showing the result only sets that layer's data (adding a napari layer costs ~70-150 ms of the
GUI thread). :meth:`ResultLayers.placeholder_points` / :meth:`placeholder_preview` give the steps
of that as generators (make the layer; add it; napari's visuals of it; its layer controls, see
:func:`._layers.add_layer`), run one per event-loop turn by :class:`._launcher.JobLauncher`.
"""

from __future__ import annotations

import numpy as np

from ._layers import (
    add_layer,
    add_pending,
    current_layer,
    finish_add,
    points_layer,
    preview_codes,
    preview_layer,
)

__all__ = ["ResultLayers"]

NAMES = ("points", "current", "preview")


class ResultLayers:
    """The points / current point / changed-voxels layers of one widget in ``viewer``."""

    def __init__(self, viewer):
        self.viewer = viewer
        self.points = None
        self.current = None
        self.preview = None

    def _there(self, layer):
        return layer is not None and layer in self.viewer.layers

    @property
    def n_points(self):
        """How many points are shown (0 if the points layer is gone)."""
        return len(self.points.data) if self._there(self.points) else 0

    # --- points ------------------------------------------------------------------------------

    def show_points(self, layer, coords, features, colors=None):
        """Show ``coords`` (with their features) over ``layer``; the current point goes."""
        self.points = points_layer(self.viewer, layer, coords, features, colors=colors,
                                   existing=self.points)
        if self._there(self.current):
            self.viewer.layers.remove(self.current)
        self.current = None
        return self.points

    def show_current(self, layer, i):
        """Ring the point ``i`` (the one Previous / Next is on)."""
        self.current = current_layer(self.viewer, layer, self.points.data[i],
                                     existing=self.current)
        return self.current

    def placeholder_points(self, layer):
        """Steps (a generator) adding an empty "critical configurations" layer for a running
        Find; it gives the layer (None if the layer of the last Find is there: its points stay
        shown until the new ones come)."""
        pts = self.points
        if self._there(pts) and pts.ndim == layer.ndim:
            return None
        made = points_layer(self.viewer, layer, np.empty((0, layer.ndim)), None,
                            existing=pts, add=False)
        return (yield from self._add_in_turns(layer, made, "points"))

    # --- preview -----------------------------------------------------------------------------

    def show_preview(self, layer, codes, cmap, name):
        self.preview = preview_layer(self.viewer, layer, codes, cmap, name,
                                     existing=self.preview)
        return self.preview

    def rename_preview(self, name):
        if self._there(self.preview):
            self.preview.name = name

    def placeholder_preview(self, layer, shape, name):
        """Steps (a generator) adding an empty changed-voxels layer named ``name`` for a running
        Preview of a volume of ``shape``; it gives the layer (None if one is there)."""
        pl = self.preview
        if self._there(pl) and pl.ndim == len(shape):
            return None
        nothing = tuple(np.empty(0, np.intp) for _ in shape)
        # one voxel: napari slices, uploads and thumbnails a tiny array for the empty layer
        # (the volume-sized codes come with the result, and are sliced then anyway)
        codes, cmap = preview_codes((1,) * len(shape), nothing, np.empty(0, np.uint8), [], {})
        made = preview_layer(self.viewer, layer, codes, cmap, name, existing=pl, add=False)
        return (yield from self._add_in_turns(layer, made, "preview"))

    def _add_in_turns(self, layer, made, attr):
        """Steps adding the layer ``made`` for ``layer`` (kept as ``self.<attr>``) in the next
        turn, then napari's visuals of it and its layer controls, a turn each; gives the layer
        (None if ``layer`` was removed meanwhile)."""
        yield  # the layer is made; it is added in the next turn
        if layer not in self.viewer.layers:
            return None
        setattr(self, attr, add_layer(self.viewer, made, rest="caller"))
        while add_pending(made):  # with a viewer model alone: nothing left
            yield
            finish_add(made)
        return getattr(self, attr)

    # --- removal -----------------------------------------------------------------------------

    def drop(self, layer):
        """Remove ``layer`` (a placeholder whose job gave nothing) if it is one of ours."""
        if layer is None:
            return
        for attr in NAMES:
            if getattr(self, attr) is layer:
                setattr(self, attr, None)
        if layer in self.viewer.layers:
            self.viewer.layers.remove(layer)

    def forget(self, layer):
        """``layer`` left the viewer: which of ours it was ("points", "current", "preview", or
        None); we no longer hold it."""
        for attr in NAMES:
            if getattr(self, attr) is layer:
                setattr(self, attr, None)
                return attr
        return None

    def remove(self, points=True, later=None, done=None):
        """Remove the changed voxels, and with ``points`` the current point and the points.

        ``later(callback)`` (e.g. a zero-delay Qt timer): the first layer goes now, the others
        one per call of ``later`` (one per event-loop turn): under Xvfb's software GL the
        viewer once crashed in vispy's ``glDrawArrays`` when Accept removed the points and
        the current point in one turn and a redraw was forced at once. Either way none of
        them is ours any more when this returns. ``done()``: called once the last is gone."""
        gone = []
        for attr in (("preview", "current", "points") if points else ("preview",)):
            ly = getattr(self, attr)
            setattr(self, attr, None)
            if self._there(ly):
                gone.append(ly)

        def drop(rest):
            if rest and rest[0] in self.viewer.layers:
                self.viewer.layers.remove(rest[0])
            if len(rest) > 1:
                later(lambda: drop(rest[1:]))
            elif done is not None:
                done()

        if later is None:
            for ly in gone:
                self.viewer.layers.remove(ly)
            if done is not None:
                done()
        else:
            drop(gone)
