"""Jobs on big (dask / zarr) layers: Find on a slab or the whole volume, repair into a new zarr
store. No Qt here: the widget runs ``job.run(progress)`` in a thread (:mod:`._workers`).

Find searches the visible slab (current slice ± a margin) or, with "whole volume", every chunk
(:func:`._sites.lazy_sites`); the repair runs :func:`wellcomposed.chunked.repair_chunked` /
:func:`~wellcomposed.chunked.repair_labels_chunked` into a new store. Nothing is ever written
into the input.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Optional

import wellcomposed as wc

from ._model import default_order, is_binary
from ._sites import lazy_sites, lazy_values, region_sites

__all__ = ["LazyJob", "LAZY_METHODS", "POINTS_CAP", "store_root", "default_store_path",
           "check_store_target"]

POINTS_CAP = 200_000  # points shown at most by a whole-volume Find of a big layer
LAZY_METHODS = ("paper", "greedy")  # what the chunked repair accepts (monotone changes)


class _Cancelled(wc.RepairCancelled):
    pass


def store_root(data):
    """Local directory of a zarr array's store (None if unknown / not local)."""
    store = getattr(data, "store", None)
    root = getattr(store, "root", None)
    if root is None:
        return None
    path = os.path.join(str(root), str(getattr(data, "path", "") or ""))
    return os.path.realpath(path)


def default_store_path(layer):
    root = store_root(layer.data)
    folder = os.path.dirname(root) if root else os.getcwd()
    stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in layer.name) or "labels"
    return os.path.join(folder, f"{stem}_wellcomposed.zarr")


def check_store_target(path, layer):
    """None if ``path`` may receive the repaired store of ``layer``, else why not."""
    real = os.path.realpath(path)
    root = store_root(layer.data)
    if root is not None and (real == root or real.startswith(root + os.sep)
                             or root.startswith(real + os.sep)):
        return (f"{path} is (or holds) the store of {layer.name!r}; the repair never writes "
                "into its input: choose a new directory.")
    if os.path.exists(path) and (not os.path.isdir(path) or os.listdir(path)):
        return (f"{path} exists and is not an empty directory; choose a new path for the "
                "repaired store.")
    return None


class _DaskProgress:
    """dask scheduler callbacks (passed per compute, never registered globally): count
    finished tasks, map them onto the progress bar, and stop the run when cancelled.

    The first compute fills [first[0], first[1]) of the bar; later ones creep towards ``tail``
    (the seam loop of the chunked repair is many small computes of unknown number).
    """

    def __init__(self, job, emit, first=(0.05, 0.85), tail=0.99):
        self.job, self.emit = job, emit
        self.first, self.tail = first, tail
        self.computes = 0
        self.done = self.total = 0
        self.last = -1

    def _start_state(self, dsk, state):
        self.computes += 1
        self.done = 0
        self.total = max(1, len(state.get("ready", ())) + len(state.get("waiting", ())))

    def _pretask(self, key, dsk, state):
        if self.job.cancel.is_set():
            raise _Cancelled("cancelled")

    def _posttask(self, key, result, dsk, state, worker_id):
        self.done += 1
        lo, hi = self.first
        if self.computes <= 1:
            f = lo + (hi - lo) * self.done / self.total
        else:  # seam steps: each compute closes part of the remaining gap
            k = self.computes - 1
            f = hi + (self.tail - hi) * (1 - 0.9 ** k) * (1 if self.done >= self.total else 0.5)
        permille = int(1000 * f)
        if self.emit is not None and permille != self.last:
            self.last = permille
            self.emit(permille, 1000)

    @property
    def callbacks(self):
        return [(None, self._start_state, self._pretask, self._posttask, None)]


@dataclass(eq=False)
class LazyJob:
    """A Find or a repair to zarr on a big (dask / zarr) layer."""

    layer: Any
    data_ref: Any
    kind: str  # "lazy-find" or "lazy-repair"
    x: Any  # dask array over the 2D / 3D volume worked on
    lead: tuple
    token: Any = None
    seed: Optional[int] = None
    method: str = "paper"
    order: list = field(default_factory=list)  # the list's order when started
    locked: list = field(default_factory=list)
    whole: bool = False
    region: Optional[tuple] = None  # (axis, lo, hi, index) of the slab
    margin: int = 0
    path: Optional[str] = None
    existed: bool = False  # the target directory existed (empty) before the run
    cap: int = POINTS_CAP
    cancel: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    stale: Optional[str] = None
    t0: float = field(default_factory=time.perf_counter)

    def run(self, progress=None):
        try:
            if self.kind == "lazy-find":
                return self._find(progress)
            return self._repair(progress)
        finally:
            self.done.set()

    def _kwargs(self, pool, emit=None):
        """dask.compute keywords: local threads on our own pool (so that a cancelled run can
        wait for its running tasks), and per-compute callbacks (cancel; progress)."""
        return dict(scheduler="threads", pool=pool, callbacks=_DaskProgress(self, emit).callbacks)

    def _find(self, progress):
        with ThreadPoolExecutor(os.cpu_count() or 1) as pool:
            kw = self._kwargs(pool)  # progress: per batch
            if self.whole:
                return lazy_sites(self.x, cap=self.cap, cancelled=self.cancel.is_set,
                                  progress=progress, **kw)
            axis, lo, hi, _ = self.region
            x = self.x
            blo = tuple(lo if d == axis else 0 for d in range(x.ndim))
            bhi = tuple(hi if d == axis else x.shape[d] for d in range(x.ndim))
            return region_sites(x, blo, bhi, **kw)

    def remove_store(self):
        if self.path and os.path.isdir(self.path):
            shutil.rmtree(self.path, ignore_errors=True)
            if self.existed:
                os.makedirs(self.path, exist_ok=True)

    def _repair(self, progress):
        from wellcomposed import chunked

        pool = ThreadPoolExecutor(os.cpu_count() or 1)
        emit = progress or (lambda d, t: None)
        try:
            # every label present (the order must list them all; binary or not): one read
            values = lazy_values(self.x, cancelled=self.cancel.is_set,
                                 progress=lambda i, n: emit(int(50 * i / max(n, 1)), 1000),
                                 scheduler="threads", pool=pool)
            order = [v for v in self.order if v in values]
            order += [v for v in default_order(values) if v not in order]
            locked = [v for v in self.locked if v in values]
            binary = is_binary(values) and order == default_order(values) and not locked
            kw = self._kwargs(pool, emit)
            t0 = time.perf_counter()
            if binary:
                z, info = chunked.repair_chunked(self.x, seed=self.seed, method=self.method,
                                                 store=self.path, return_info=True, **kw)
            else:
                z, info = chunked.repair_labels_chunked(
                    self.x, order=order, locked=locked, seed=self.seed, method=self.method,
                    store=self.path, return_info=True, **kw)
            return dict(store=z, info=info, values=values, order=order, locked=locked,
                        binary=binary, seconds=time.perf_counter() - t0)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)  # no task still writing
            self.remove_store()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
