"""The big-layer (dask / zarr) half of the dock widget: the slab, Find in blocks, repair to zarr.

A mixin of :class:`._widget.RepairWidget`: it builds :class:`._lazy.LazyJob` objects from the
widget's state (current slice, slab margin, whole volume, method, seed, order) and shows their
results (points, the new lazy layer); the jobs themselves (Qt-free) are in :mod:`._lazy`.
"""

from __future__ import annotations

import os
import time

import numpy as np
from napari.utils.notifications import show_error
from qtpy.QtWidgets import QFileDialog

from ._io import META
from ._layers import real, transform_kwargs
from ._lazy import LAZY_METHODS, LazyJob, check_store_target, default_store_path
from ._model import _quiet
from ._sites import as_dask

__all__ = ["BigLayers"]


class BigLayers:
    """Methods of the dock widget for layers whose data is not a numpy array."""

    def _lazy_volume(self, layer):
        """A dask array over the 2D / 3D volume worked on (current time point), nothing read."""
        lead = self._lead_index(layer)
        x = as_dask(layer.data)
        return (x[lead] if lead else x), lead

    def _slab(self, layer, shape, margin=None):
        """(axis, lo, hi, index): the slab Find reads on a big layer (the sliced axis, the
        current slice ± a margin, clipped)."""
        nd = len(shape)
        k = layer.ndim - nd  # leading (time) axes
        dims = self.viewer.dims
        offset = dims.ndim - layer.ndim  # layer axis a is viewer axis offset + a
        sliced = [a - offset - k for a in dims.not_displayed if a - offset - k >= 0]
        axis = sliced[-1] if sliced else 0
        world = np.asarray(dims.point, float)[offset:]
        i = int(np.clip(np.round(np.asarray(layer.world_to_data(world), float)[k + axis]),
                        0, shape[axis] - 1))
        m = int(self.slab_spin.value if margin is None else margin)
        return axis, max(0, i - m), min(shape[axis], i + m + 1), i

    def _add_known_values(self, layer, values):
        if self.session.add_known_values(layer, values) and layer is self.layer:
            vals = sorted(self.session.known_values[id(layer)])
            self.session.set_values(vals, names=self._names(layer),
                                    colors=self._colors(layer, vals))

    def _find_lazy(self, layer):
        try:
            x, lead = self._lazy_volume(layer)
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None
        whole = bool(self.whole_volume.value)
        job = LazyJob(layer=layer, data_ref=layer.data, kind="lazy-find", x=x, lead=lead,
                      whole=whole, cap=int(self.points_cap), margin=int(self.slab_spin.value))
        if not whole:
            job.region = self._slab(layer, x.shape)
        if self.session.start_job(job) is None:
            return None
        return self._start(job, "Searching the whole volume…" if whole
                           else "Searching the slab…", self.find_summary)

    def _ask_store_path(self, layer):
        """Ask where to write the repaired zarr store (a new directory); None if cancelled."""
        path, _ = QFileDialog.getSaveFileName(
            self, "Repair to a new zarr store", default_store_path(layer),
            "zarr store (*.zarr)", options=QFileDialog.Option.DontConfirmOverwrite)
        if not path:
            return None
        if not os.path.splitext(path)[1]:
            path += ".zarr"
        return path

    def repair_to_zarr(self, path):
        """Repair the big layer block by block into a new zarr store at ``path`` (in the
        worker), then add it as a new Labels layer. The layer itself is never written."""
        layer = self._ready_layer()
        if layer is None:
            return None
        method = self.method_combo.value
        if method not in LAZY_METHODS:
            show_error(
                f"wellcomposed: method {method!r} cannot repair a big layer block by block: the "
                f"chunked repair needs monotone changes; choose {' or '.join(LAZY_METHODS)}.")
            return None
        try:
            from wellcomposed import chunked

            chunked._dask(), chunked._zarr()  # chunked imports them lazily: check them here
        except ImportError as exc:
            show_error(f"wellcomposed: the repair to zarr needs dask and zarr: {exc}")
            return None
        path = os.path.abspath(os.path.expanduser(str(path)))
        problem = check_store_target(path, layer)
        if problem:
            show_error(f"wellcomposed: {problem}")
            return None
        existed = os.path.exists(path)
        try:
            x, lead = self._lazy_volume(layer)
        except Exception as exc:
            show_error(f"wellcomposed: cannot read {layer.name!r}: {exc}")
            return None
        job = LazyJob(layer=layer, data_ref=layer.data, kind="lazy-repair", x=x, lead=lead,
                      seed=None if self.random_seed.value else int(self.seed_spin.value),
                      method=method, order=self.order(), locked=self.locked(), path=path,
                      existed=existed)
        if self.session.start_job(job) is None:
            return None
        return self._start(job, f"Repairing block by block into {path}…", self.summary)

    def _show_lazy_find(self, job, result):
        layer = job.layer
        if job.whole:
            sites, values = result.sites, result.values
            n1, n2 = result.n_c1, result.n_c2
            chunks = tuple(int(c[0]) for c in job.x.chunks)
            where = f"in the whole volume ({result.blocks} blocks of {chunks})"
            if result.capped:
                where += (f"; showing the first {len(sites):,} points (in block order, cap "
                          f"{job.cap:,})")
        else:
            sites, values = result
            n1, n2 = sites.n_c1, sites.n_c2
            axis, lo, hi, i = job.region
            where = (f"in the slab {lo}–{hi - 1} of axis {axis} (slice {i} ± {job.margin}; "
                     "tick 'whole volume' to search everything)")
        coords = np.asarray(sites.coords, float).reshape(-1, job.x.ndim)
        if job.lead:
            coords = np.concatenate([np.tile(np.asarray(job.lead, float), (len(coords), 1)),
                                     coords], axis=1)
        self._show_points(layer, coords, sites)
        self.session.points_shown(n1, n2)
        self._add_known_values(layer, values)
        per = sites.per_label or getattr(result, "per_label", {}) or {}
        for e in self.session.labels:
            c = per.get(e.value)
            _quiet(e, c1=c[0] if c else None, c2=c[1] if c else None)
        self.session.changed.emit("sites")
        when = f" (time point {job.lead})" if job.lead else ""
        self.find_summary.setText(
            f"{n1 + n2} critical configurations {where}{when}: {n1} C1, {n2} C2 (magenta C1, "
            f"cyan C2). [{time.perf_counter() - job.t0:.2f} s]")

    def _show_lazy_repair(self, job, result):
        import zarr

        layer, info = job.layer, result["info"]
        self._add_known_values(layer, result["values"])
        store = zarr.open_array(job.path, mode="r+")
        k = layer.ndim - job.x.ndim
        meta = {"order": list(result["order"]), "locked": list(result["locked"]),
                "source": layer.name, "store": job.path,
                "last_repair": {"seed": info.seed, "method": job.method,
                                "chunks": list(info.chunks), "halo": info.halo,
                                "changed": info.changed_phase1 + info.changed_seams}}
        name = f"{layer.name} (well-composed)"
        new = real(self.viewer.add_labels(store, name=name, metadata={META: meta},
                                          **transform_kwargs(layer, layer.ndim - k)))
        self.viewer.layers.selection.active = layer
        self._repaired_layer = new
        mode = "binary (foreground grows)" if result["binary"] else "multi-label"
        order = "" if result["binary"] else f", order {list(result['order'])}"
        lock = f", locked {result['locked']}" if result["locked"] else ""
        when = f" Time point {job.lead} only (4D layer)." if job.lead else ""
        self.summary.setText(
            f"Repaired to {job.path} ({mode}): {info.changed_phase1 + info.changed_seams} voxels "
            f"changed ({info.changed_phase1} in the blocks, {info.changed_seams} at the seams, "
            f"{info.found_seams} seam configurations, {info.rounds} seam rounds); method "
            f"{job.method}, seed {info.seed}, chunks {tuple(info.chunks)}{order}{lock}; "
            f"{result['seconds']:.2f} s.{when} Added as layer {name!r}; {layer.name!r} is "
            "untouched.")
