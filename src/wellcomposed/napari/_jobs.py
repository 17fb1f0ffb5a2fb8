"""The long work of the repair widget as Qt-free jobs: Find and Preview.

:class:`._model.Session` makes a job from its current state (the volume, the data token, the
frozen parameters); a thread runs ``job.run(progress)`` (:mod:`._workers` in the widget, or a
plain call in a script or test); the session takes the result back with
:meth:`._model.Session.finish`. A job's ``cancel`` event stops it between two bounded batches.
No Qt, no napari.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

import wellcomposed as wc

from ._sites import LabelSites, is_binary, label_sites, label_values, preview_codes, \
    site_colors, site_features

__all__ = ["FindJob", "FindResult", "PreviewJob", "PreviewResult"]


def _py(v):
    return v.item() if hasattr(v, "item") else v


class _Job:
    kind = "job"

    def __init__(self, session, volume, lead, token, data_ref):
        self.layer = session.layer
        # the 2D / 3D volume worked on: a private copy (Preview), or a view of the layer's data
        # (Find: its result is only shown, and any edit during the run drops it)
        self.volume = volume
        self.lead = tuple(lead)
        self.token = token
        self.data_ref = data_ref  # keeps ``layer.data`` alive: its id cannot be reused
        self.cancel = threading.Event()
        self.done = threading.Event()  # set when ``run`` returns or raises
        self.stale: Optional[str] = None  # why the result must be dropped (set by the session)
        self.t0 = time.perf_counter()

    def _progress(self, progress):
        def report(done, total):
            if progress is not None:
                progress(int(done), int(max(total, 1)))
            return not self.cancel.is_set()

        return report

    def run(self, progress=None):
        try:
            return self._run(self._progress(progress))
        finally:
            self.done.set()


@dataclass
class FindResult:
    sites: LabelSites
    values: list
    binary: bool
    seconds: float
    features: Any = None  # the Points layer's features table (made in the worker)
    colors: Any = None  # (P, 4) float32 face colours (made in the worker)


class FindJob(_Job):
    """Critical configurations of the volume, every label in one job (runs in a worker)."""

    kind = "find"

    def _run(self, report):
        t0 = time.perf_counter()
        # one pass: the sites know every label present (per_label lists them all)
        sites = label_sites(self.volume, progress=report)
        values = sorted(sites.per_label) if sites.per_label else label_values(self.volume)
        binary = is_binary(values)
        if self.cancel.is_set():
            raise wc.RepairCancelled("cancelled")
        # what the GUI thread would otherwise build: it only hands these to napari
        features, colors = site_features(sites), site_colors(sites.is_c1)
        return FindResult(sites, values, binary, time.perf_counter() - t0, features, colors)


@dataclass
class PreviewResult:
    result: Any  # wc.RepairResult
    changed_index: tuple  # np.nonzero(result.changed)
    new_values: np.ndarray  # result.image at those voxels
    gained: dict
    lost: dict
    seconds: float
    critical: int = 0  # distinct critical configurations of the input (the one count)
    codes: Any = None  # the changed-voxels layer's uint8 codes (made in the worker) ...
    cmap: Any = None  # ... its {code: RGBA}
    by_label: Optional[bool] = None  # ... and which colouring they are (None: not made)


class PreviewJob(_Job):
    """The repair of the volume with frozen parameters (runs in a worker)."""

    kind = "preview"

    def __init__(self, session, volume, lead, token, data_ref, params, multilabel_topology=None):
        super().__init__(session, volume, lead, token, data_ref)
        self.params = params
        self.multilabel_topology = multilabel_topology
        self.volume_is_copy = False  # ``volume`` is a view of the layer's data until ``run``
        # (by_label, {value: RGBA}): the changed-voxels layer's codes are made in the worker
        # too (set by the widget before the job starts; None: not made)
        self.display = None

    def _run(self, report):
        t0 = time.perf_counter()
        if not self.volume_is_copy:  # the private copy, made here rather than on the GUI
            self.volume = np.array(self.volume, copy=True)  # thread (an edit since the click
            self.volume_is_copy = True  # bumps the token: the result is dropped)
        p = self.params
        kwargs = {"preserve_topology": True} if p.preserve_topology else {}
        if p.binary:
            result = wc.repair(self.volume, seed=p.seed, method=p.method, progress=report,
                               **kwargs)
        else:
            if p.locked:
                kwargs["locked"] = list(p.locked)
            if self.multilabel_topology is not None:
                kwargs.update(self.multilabel_topology)
            result = wc.repair_labels(self.volume, order=list(p.order), seed=p.seed,
                                      method=p.method, progress=report, **kwargs)
        idx = np.nonzero(result.changed)
        new = result.image[idx]
        old = self.volume[idx]
        new_values, new_counts = np.unique(new, return_counts=True)
        gained = {_py(v): int(c) for v, c in zip(new_values, new_counts)}
        lost = {_py(v): int(c) for v, c in zip(*np.unique(old, return_counts=True))}
        # the one count (squares / cubes critical for at least one label, each once); the
        # repair's own `found` is a per-label queue statistic
        critical = (wc.count_critical(self.volume) if p.binary
                    else wc.count_critical_labels(self.volume)).total
        out = PreviewResult(result, idx, new, gained, lost, time.perf_counter() - t0, critical)
        if self.display is not None:
            by_label = bool(self.display[0]) and not p.binary
            values = sorted(set(p.order) | set(new_values.tolist()))
            out.codes, out.cmap = preview_codes(self.volume.shape, idx, new, values,
                                                self.display[1], by_label=by_label)
            out.by_label = by_label
        return out
