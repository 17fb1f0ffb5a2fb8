"""The state of the repair widget, without Qt or napari (the napari-animation pattern).

A :class:`Session` holds everything the dock widget shows and does:

- the layer worked on (any object with ``data``, ``name`` and ``metadata``; a napari layer in the
  widget, a plain object in tests) and a **data token**: the identity of ``layer.data`` plus a
  version counter that :meth:`Session.data_changed` bumps (painting, data replaced);
- the **parameters** (:class:`Settings`: method, seed, new seed each run, preserve topology);
- the **label importance order** as an evented list of :class:`LabelEntry` (value, name,
  colour, locked, counts), most important first; the session observes the list, so a move, an
  insertion or a lock change is seen in one place;
- the **sites** found by the last Find, and the **preview** together with the exact parameters
  (:class:`RunParams`) and data token it was computed from.

Any change after a preview (order, a lock, method, seed, preserve topology, the data) makes
:attr:`Session.preview_stale` say why; :meth:`Session.accept` refuses a stale preview and
never writes a result into data it was not computed from (it also compares the voxels).

Long work is done by jobs (:class:`FindJob`, :class:`PreviewJob`): the session creates them
from the current state, a thread runs ``job.run(progress)``, and the session takes the result
back with :meth:`Session.finish`. A job's ``cancel`` event stops it between two bounded
batches. Everything here can be driven from a script or a test without a window.

The records (:class:`LabelEntry`, :class:`Settings`, :class:`RunParams`, ...) are in
:mod:`._state`, the jobs in :mod:`._jobs`, the kernel warm-up in :mod:`._warmup`; all are
importable from here too.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np
from psygnal import Signal
from psygnal.containers import EventedList

import wellcomposed as wc

from ._jobs import FindJob, FindResult, PreviewJob, PreviewResult, _Job, _py  # noqa: F401
from ._sites import is_binary, label_values  # noqa: F401
from ._state import (  # noqa: F401  (the records; importable from here)
    KEEP_LABELS_METHODS,
    MULTILABEL_TOPOLOGY_OPTIONS,
    STALE_HINT,
    TOPOLOGY_METHODS,
    DataToken,
    LabelEntry,
    Preview,
    RunParams,
    Settings,
    Sites,
    _core_accepts,
    _quiet,
    _Undo,
    default_order,
)
# kept importable from here (the warm-up moved to ._warmup)
from ._warmup import COMMON_DTYPES, warm_up, warm_up_steps  # noqa: F401

__all__ = ["LabelEntry", "Settings", "RunParams", "Session", "FindJob", "PreviewJob",
           "Preview", "is_binary", "default_order", "STALE_HINT", "warm_up"]

class Session:
    """State and actions of the repair widget (no Qt); see the module docstring.

    Signals (psygnal): ``changed(str)`` with what changed: ``"layer"``, ``"labels"``,
    ``"settings"``, ``"sites"``, ``"preview"``, ``"stale"``, ``"busy"``, ``"accepted"``,
    ``"undone"``, ``"locks"``.
    """

    changed = Signal(str)

    def __init__(self):
        self.layer = None
        self.labels: EventedList = EventedList()
        self.settings = Settings()
        self.sites: Optional[Sites] = None
        self.preview: Optional[Preview] = None
        self.job: Optional[_Job] = None
        self.last_seed: Optional[int] = None
        # what the points shown say: (C1, C2) of the last Find, the point Previous / Next is
        # on (-1: none yet), and for big layers the label values seen so far (id(layer) -> set)
        self.find_counts: Optional[tuple] = None
        self.site_index = -1
        self.known_values: dict = {}
        self._undo: Optional[_Undo] = None
        self._version = 0
        self._lead: tuple = ()
        self.locked_supported = _core_accepts("locked")
        # issue 14 hook: a topology-keeping multi-label repair, used when the core has it
        self.multilabel_option = next(
            (n for n in MULTILABEL_TOPOLOGY_OPTIONS if _core_accepts(n)), None)
        self.labels.events.moved.connect(self._on_labels_edited)
        self.labels.events.inserted.connect(self._on_label_inserted)
        self.labels.events.removed.connect(self._on_labels_edited)
        self.labels.events.changed.connect(self._on_labels_edited)
        self.labels.events.reordered.connect(self._on_labels_edited)

    # --- the layer and its data ------------------------------------------------------------

    def set_layer(self, layer, values=(), *, names=None, colors=None):
        """Work on ``layer`` (or None); build the label list from ``values`` present.

        The stored order / locks in ``layer.metadata["wellcomposed"]`` are restored.
        """
        if self.job is not None and layer is not self.layer:
            self.drop_job("another layer was picked")
        same = layer is not None and layer is self.layer
        self.layer = layer
        if not same:
            self._version += 1
            self._invalidate_sites("another layer was picked")
            self.find_counts, self.site_index = None, -1
            self.preview = None
            self.changed.emit("preview")
        self.set_values(values, names=names, colors=colors, keep=same)
        self.changed.emit("layer")

    def set_values(self, values, *, names=None, colors=None, keep=True):
        """Rebuild the label list for the values present, keeping order and locks."""
        names = names or {}
        colors = colors or {}
        values = list(values)
        previous = {e.value: e for e in self.labels} if keep else {}
        meta = self._meta(create=False) or {}
        stored = [v for v in (meta.get("order") or []) if v in values]
        current = [e.value for e in self.labels if e.value in values] if keep else []
        base = current or stored
        order = base + [v for v in default_order(values) if v not in base]
        stored_locked = set(meta.get("locked") or [])
        entries = []
        for v in order:
            old = previous.get(v)
            entry = LabelEntry(
                value=v,
                name=names.get(v, old.name if old else ("background" if v == 0 else "")),
                color=colors.get(v, old.color if old else None),
                locked=(old.locked if old else v in stored_locked) and self.locked_supported,
                c1=old.c1 if old else None, c2=old.c2 if old else None,
                gained=old.gained if old else None, lost=old.lost if old else None)
            entries.append(entry)
        if [e.value for e in self.labels] == order and all(
                (a.name, a.color, a.locked) == (b.name, b.color, b.locked)
                for a, b in zip(self.labels, entries)):
            return  # nothing new: keep the entries (and the preview) as they are
        with self.labels.events.blocked():
            self.labels.clear()
            self.labels.extend(entries)
        for e in entries:
            e.events.locked.connect(self._on_lock_changed)
        self._store_order()
        self._invalidate_preview("the labels changed")
        self.changed.emit("labels")

    def set_names(self, names=None, colors=None):
        """Update label names / colours (e.g. ``layer.features`` changed); never invalidates."""
        for e in self.labels:
            if names and e.value in names:
                e.name = names[e.value]
            if colors and e.value in colors:
                e.color = colors[e.value]
        self.changed.emit("labels")

    def data_changed(self, reason=None):
        """The layer's data changed (painted, replaced): a running job, the sites and the
        preview are out of date."""
        self._version += 1
        layer = self.layer
        name = repr(getattr(layer, "name", "the layer"))
        reason = reason or f"the data of {name} changed"
        if self.job is not None and self.job.stale is None:
            self.job.stale = reason
            self.job.cancel.set()
        self._invalidate_sites(reason)
        self._invalidate_preview(reason)

    def layer_removed(self, layer):
        """``layer`` left the viewer: stop its job, forget its preview, sites and undo."""
        if self.job is not None and self.job.layer is layer:
            self.drop_job(f"layer {getattr(layer, 'name', '')!r} was removed")
        if self._undo is not None and self._undo.layer is layer:
            self._undo = None
        if layer is self.layer:
            self.layer = None
            self.sites = None
            self.preview = None
            with self.labels.events.blocked():
                self.labels.clear()
            self.changed.emit("layer")

    def token(self, lead=None):
        layer = self.layer
        return DataToken(id(layer), id(getattr(layer, "data", None)), self._version,
                         tuple(self._lead if lead is None else lead))

    # --- settings --------------------------------------------------------------------------

    def set_settings(self, **changes):
        """Change method / seed / random_seed / preserve_topology (invalidates the preview)."""
        new = replace(self.settings, **changes)
        if new == self.settings:
            return
        self.settings = new
        self.changed.emit("settings")
        self._refresh_stale()

    # --- the importance order ----------------------------------------------------------------

    def order(self):
        """Label values, most important first."""
        return [e.value for e in self.labels]

    def locked(self):
        return [e.value for e in self.labels if e.locked] if self.locked_supported else []

    def entry(self, value):
        for e in self.labels:
            if e.value == value:
                return e
        raise KeyError(value)

    def index_of(self, value):
        return self.order().index(value)

    def move(self, value, to):
        """Move label ``value`` to position ``to`` (0 = top), clipped."""
        i = self.index_of(value)
        to = int(np.clip(to, 0, len(self.labels) - 1))
        if to != i:
            # EventedList.move(src, dest): dest is the index before which it is inserted
            self.labels.move(i, to + 1 if to > i else to)
        return to

    def move_by(self, value, step):
        return self.move(value, self.index_of(value) + step)

    def to_top(self, value):
        return self.move(value, 0)

    def to_bottom(self, value):
        return self.move(value, len(self.labels) - 1)

    def set_order(self, order):
        """Set the whole order (must be a permutation of the values listed)."""
        order = list(order)
        if sorted(map(repr, order)) != sorted(map(repr, self.order())):
            raise ValueError(f"the order must list the labels {self.order()}, got {order}")
        by_value = {e.value: e for e in self.labels}
        with self.labels.events.blocked():
            self.labels[:] = [by_value[v] for v in order]
        self._on_labels_edited()
        self.changed.emit("labels")

    def set_locked(self, value, locked=True):
        if not self.locked_supported:
            raise ValueError("this version of the core has no locked= option")
        self.entry(value).locked = bool(locked)

    def _on_label_inserted(self, index, entry):
        entry.events.locked.connect(self._on_lock_changed)
        self._on_labels_edited()

    def _on_labels_edited(self, *args):
        self._store_order()
        self._refresh_stale()

    def _on_lock_changed(self, *args):
        self._on_labels_edited()
        self.changed.emit("locks")  # the table redraws its lock boxes (set from a script too)

    def _meta(self, create=True):
        layer = self.layer
        if layer is None:
            return None
        md = getattr(layer, "metadata", None)
        if md is None:
            return None
        meta = md.get("wellcomposed")
        if not isinstance(meta, dict):
            if not create:
                return None
            meta = md["wellcomposed"] = {}
        return meta

    def _store_order(self):
        if self.layer is None or not len(self.labels):
            return
        meta = self._meta()
        if meta is not None:
            meta["order"] = self.order()
            if self.locked_supported:
                meta["locked"] = self.locked()

    # --- parameters and staleness ------------------------------------------------------------

    def run_params(self, values=None, lead=None, seed=None):
        """The parameters a Preview started now would use."""
        s = self.settings
        order = self.order()
        if values is not None:
            order = [v for v in order if v in values]
            order += [v for v in default_order(values) if v not in order]
        locked = [v for v in self.locked() if v in order]
        binary = is_binary(sorted(order)) and order == default_order(sorted(order)) \
            and not locked
        return RunParams(
            method=s.method,
            seed=seed,
            preserve_topology=bool(s.preserve_topology) and s.method in TOPOLOGY_METHODS,
            order=tuple(order), locked=tuple(locked), binary=binary,
            lead=tuple(self._lead if lead is None else lead),
            keep_labels=(bool(s.keep_labels) if self.multilabel_option and not binary
                         and s.method in KEEP_LABELS_METHODS else None))

    def _current_params_like(self, params):
        """The current parameters, in the form of ``params`` (same seed rule)."""
        seed = params.seed if self.settings.random_seed else int(self.settings.seed)
        return self.run_params(values=sorted(params.order), lead=params.lead, seed=seed)

    @property
    def preview_stale(self):
        """None if the preview matches the current parameters and data, else why not."""
        p = self.preview
        if p is None:
            return None
        if p.invalid:
            return p.invalid
        if self.layer is not p.job.layer:
            return "another layer is selected"
        cur = self._current_params_like(p.params)
        if cur != p.params:
            return self._describe_change(p.params, cur)
        tok = self.token(p.token.lead)
        if tok != p.token:
            return "the data changed"
        return None

    @staticmethod
    def _describe_change(old, new):
        what = []
        if old.order != new.order:
            what.append("the importance order")
        if old.locked != new.locked:
            what.append("the locks")
        if old.method != new.method:
            what.append("the method")
        if old.seed != new.seed:
            what.append("the seed")
        if old.preserve_topology != new.preserve_topology:
            what.append("preserve topology")
        if old.keep_labels != new.keep_labels:
            what.append("keep every label in one piece")
        if old.binary != new.binary and not what:
            what.append("the mode")
        return " and ".join(what or ["the parameters"]) + " changed"

    def _invalidate_preview(self, reason):
        if self.preview is not None and self.preview.invalid is None:
            self.preview.invalid = reason
            self.changed.emit("stale")

    def _invalidate_sites(self, reason):
        if self.sites is not None and self.sites.invalid is None:
            self.sites.invalid = reason
            self.changed.emit("sites")

    def _refresh_stale(self):
        if self.preview is not None:
            self.changed.emit("stale")

    @property
    def can_accept(self):
        return self.preview is not None and self.job is None and self.preview_stale is None

    # --- jobs ---------------------------------------------------------------------------------

    @property
    def busy(self):
        return self.job is not None

    def _volume(self, lead, copy=True):
        data = self.layer.data
        vol = np.asarray(data[tuple(lead)] if lead else data)
        return np.array(vol, copy=True) if copy else vol

    def start_find(self, lead=()):
        """A :class:`FindJob` over the current volume (None while busy).

        No copy (a copy of a 200-label atlas took ~6 ms of the GUI thread): the sites are
        only shown, and an edit during the run (``data_changed``, the data replaced) drops
        the result, as for Preview."""
        if self.layer is None or self.job is not None:
            return None
        self._lead = tuple(lead)
        vol = self._volume(lead, copy=False)
        job = FindJob(self, vol, lead, self.token(lead), self.layer.data)
        self.job = job
        self.changed.emit("busy")
        return job

    def start_preview(self, lead=()):
        """A :class:`PreviewJob` with the current parameters frozen (None while busy)."""
        if self.layer is None or self.job is not None:
            return None
        self._lead = tuple(lead)
        vol = self._volume(lead, copy=False)  # copied in the worker (PreviewJob.run)
        # the values listed (kept current by data_changed / set_values): no scan on the caller's
        # thread; if they were wrong the core says so, and Accept compares the voxels anyway
        values = sorted(self.order())
        seed = None if self.settings.random_seed else int(self.settings.seed)
        if seed is None:
            from wellcomposed.repair import _resolve_seed

            seed = _resolve_seed(None)
        params = self.run_params(values=values, lead=lead, seed=seed)
        extra = None
        if params.keep_labels is not None:
            extra = {self.multilabel_option: params.keep_labels}
        job = PreviewJob(self, vol, lead, self.token(lead), self.layer.data, params, extra)
        self.job = job
        self.changed.emit("busy")
        return job

    def start_job(self, job):
        """Make ``job`` (e.g. a big-layer job of :mod:`._lazy`) the running one; None while
        busy. Its ``token`` is set to the current data token of its time point."""
        if self.layer is None or self.job is not None:
            return None
        self._lead = tuple(job.lead)
        job.token = self.token(job.lead)
        self.job = job
        self.changed.emit("busy")
        return job

    def cancel(self):
        if self.job is not None:
            self.job.cancel.set()

    def drop_job(self, reason):
        """Stop the running job; its result will be dropped with ``reason``."""
        job = self.job
        if job is None:
            return None
        if job.stale is None:
            job.stale = reason
        job.cancel.set()
        self.job = None
        self.changed.emit("busy")
        return job

    def _job_stale(self, job):
        if job.stale:
            return job.stale
        if job.layer is not self.layer:
            return f"layer {getattr(job.layer, 'name', '')!r} is no longer selected"
        if self.layer is None or self.layer.data is not job.data_ref:
            return f"the data of {getattr(job.layer, 'name', '')!r} were replaced"
        if self.token(job.lead) != job.token:
            return f"the data of {getattr(job.layer, 'name', '')!r} changed during the run"
        return None

    def finish(self, job, result=None, error=None):
        """Take a job's outcome back. Returns ``(status, detail)``: ``("ok", obj)``,
        ``("dropped", reason)``, ``("cancelled", None)`` or ``("error", exc)``."""
        if self.job is job:
            self.job = None
            self.changed.emit("busy")
        if error is not None:
            if isinstance(error, wc.RepairCancelled):
                reason = job.stale
                return ("dropped", reason) if reason else ("cancelled", None)
            return "error", error
        reason = self._job_stale(job)
        if reason:
            return "dropped", reason
        if job.kind.startswith("lazy"):
            return "ok", result
        if job.kind == "find":
            self.sites = Sites(job, result, job.token)
            counts = result.sites.per_label
            for e in self.labels:
                c = counts.get(e.value)
                _quiet(e, c1=c[0] if c else None, c2=c[1] if c else None)
            self.changed.emit("sites")
            return "ok", self.sites
        self.last_seed = result.result.stats.seed
        self.preview = Preview(job, result, job.params, job.token)
        for e in self.labels:
            _quiet(e, gained=result.gained.get(e.value, 0), lost=result.lost.get(e.value, 0))
        self.changed.emit("preview")
        return "ok", self.preview

    # --- accept / discard / undo ----------------------------------------------------------------

    def discard(self):
        had = self.preview is not None
        self.preview = None
        for e in self.labels:
            _quiet(e, gained=None, lost=None)
        if had:
            self.changed.emit("preview")
        return had

    def check_accept(self):
        """None if the preview may be written into the layer, else the reason it may not."""
        p = self.preview
        if p is None:
            return "there is no preview"
        if self.job is not None:
            return "a run is going"
        reason = self.preview_stale
        if reason:
            return f"{reason} ({STALE_HINT})"
        layer = p.job.layer
        if layer.data is not p.job.data_ref:
            return f"the data of {getattr(layer, 'name', '')!r} were replaced"
        try:
            current = np.asarray(layer.data[p.job.lead] if p.job.lead else layer.data)
        except Exception:
            return f"the data of {getattr(layer, 'name', '')!r} cannot be read any more"
        if current.shape != p.job.volume.shape or not np.array_equal(current, p.job.volume):
            return f"the data of {getattr(layer, 'name', '')!r} changed"
        return None

    def accept(self):
        """Write the preview into the layer (one undoable step); returns the number of voxels
        written. Raises ``ValueError`` (with the reason) if the preview is out of date."""
        reason = self.check_accept()
        if reason:
            raise ValueError(f"preview not applied: {reason}")
        p = self.preview
        layer, job = p.job.layer, p.job
        idx = p.outcome.changed_index
        values = p.outcome.new_values
        lead = tuple(np.full(len(idx[0]), i, np.intp) for i in job.lead)
        full = lead + tuple(idx)
        if hasattr(layer, "data_setitem") and hasattr(layer, "block_history"):
            with layer.block_history():
                layer.data_setitem(full, values)
            self._undo = _Undo(layer, "history")
        else:  # no history (Image layers, plain arrays): keep the previous values
            old = np.array(layer.data[full], copy=True)
            layer.data[full] = values
            if hasattr(layer, "refresh"):
                layer.refresh()
            self._undo = _Undo(layer, "values", (full, old))
        stats = p.outcome.result.stats
        meta = self._meta()
        if meta is not None:
            meta["order"] = list(stats.order or p.params.order)
            if self.locked_supported:
                meta["locked"] = list(p.params.locked)
            meta["last_repair"] = {"seed": stats.seed, "method": stats.method,
                                   "changed": stats.changed}
        # the write is ours: the data moved on, the accepted preview and the sites are gone
        self._version += 1
        self.preview = None
        self.sites = None
        self.find_counts, self.site_index = None, -1
        for e in self.labels:
            _quiet(e, gained=None, lost=None, c1=None, c2=None)
        self.changed.emit("accepted")
        return int(stats.changed)

    @property
    def can_undo(self):
        return self._undo is not None

    def undo(self):
        """Undo the last Accept; returns the layer restored (None if nothing to undo)."""
        u = self._undo
        if u is None:
            return None
        self._undo = None
        if u.kind == "history":
            u.layer.undo()
        else:
            full, old = u.payload
            u.layer.data[full] = old
            if hasattr(u.layer, "refresh"):
                u.layer.refresh()
        self._version += 1
        self.changed.emit("undone")
        return u.layer

    # --- the points shown (Previous / Next) -------------------------------------------------

    def points_shown(self, n_c1, n_c2):
        """New points are shown (``n_c1 + n_c2`` found): no current point yet."""
        self.find_counts = (int(n_c1), int(n_c2))
        self.site_index = -1

    def step_site(self, delta, n):
        """The index of the point ``delta`` steps on from the current one among ``n`` (wraps
        around; from none, +1 is the first and -1 the last); it becomes the current one."""
        if n <= 0:
            return None
        start = self.site_index if self.site_index >= 0 else (-1 if delta > 0 else 0)
        self.site_index = (start + delta) % n
        return self.site_index

    def add_known_values(self, layer, values):
        """Big layer: label values seen so far (Find reads only part of it); True if new."""
        known = self.known_values.setdefault(id(layer), set())
        before = len(known)
        known.update(values)
        return len(known) != before

    # --- text --------------------------------------------------------------------------------

    def title(self, value):
        try:
            return self.entry(value).title
        except KeyError:
            return str(value)

    def describe_labels(self, values):
        """``"2 Left-WM, 41 Right-WM"`` for label values (names where known)."""
        return ", ".join(self.title(v) for v in values)
