"""Run the session's jobs in a background thread and bring their outcome back to the GUI thread.

A :class:`JobRunner` is a QObject owned by the dock widget. ``start(job, on_done)`` runs
``job.run(progress)`` in a daemon thread; progress (throttled) and the outcome come back through
queued Qt signals, and ``on_done(job, result, error)`` is called on the GUI thread. When the
widget goes (:meth:`JobRunner.shutdown`, also on ``destroyed``) every job is cancelled, its
callbacks dropped and the threads joined (each stops at its next bounded batch), so no signal
ever reaches a deleted widget ("wrapped C/C++ object has been deleted").

:class:`Warmer` runs :func:`._model.warm_up` (compile / load the numba kernels on tiny inputs,
with :func:`._layers.display_steps`: napari's own kernels for the changed-voxels layer and
label colours) in a thread as soon as the widget opens, pausing between steps while a job
runs; the dtypes of the layers open, and of a layer picked meanwhile, go first.
"""

from __future__ import annotations

import threading
import time

from qtpy.QtCore import QObject, Signal

from ._layers import display_steps
from ._model import warm_up

__all__ = ["JobRunner", "Warmer"]


_IDLE = threading.Event()  # no job of any widget is running (the warm-up waits for it)
_IDLE.set()
_RUNNING = set()
_RUNNING_LOCK = threading.Lock()


def _running(job, on):
    with _RUNNING_LOCK:
        (_RUNNING.add if on else _RUNNING.discard)(job)
        (_IDLE.clear if _RUNNING else _IDLE.set)()


class JobRunner(QObject):
    """Runs jobs in threads; see the module docstring."""

    _progressed = Signal(object, int, int)
    _finished = Signal(object, object, object)

    def __init__(self, parent=None, *, throttle=0.05):
        super().__init__(parent)
        self._threads = {}  # job -> (thread, on_done, on_progress)
        self._closed = False
        self._throttle = throttle
        self._progressed.connect(self._on_progress)
        self._finished.connect(self._on_finished)

    @property
    def running(self):
        return [j for j, (t, _, _) in self._threads.items() if t.is_alive()]

    def start(self, job, on_done, on_progress=None):
        if self._closed:
            raise RuntimeError("the widget is closed")
        last = [0.0]

        def progress(done, total):
            now = time.perf_counter()
            if now - last[0] >= self._throttle or done >= total:
                last[0] = now
                self._emit(self._progressed, job, int(done), int(total))

        def target():
            result = error = None
            _running(job, True)
            try:
                result = job.run(progress)
            except BaseException as exc:  # handed to the GUI thread
                error = exc
            finally:
                _running(job, False)
            self._emit(self._finished, job, result, error)

        thread = threading.Thread(target=target, name=f"wellcomposed-{job.kind}", daemon=True)
        self._threads[job] = (thread, on_done, on_progress)
        thread.start()
        return thread

    def _emit(self, signal, *args):
        if self._closed:
            return
        try:
            signal.emit(*args)
        except RuntimeError:  # the QObject went away between the check and the emit
            pass

    def _on_progress(self, job, done, total):
        entry = self._threads.get(job)
        if entry is not None and entry[2] is not None and not self._closed:
            entry[2](job, done, total)

    def _on_finished(self, job, result, error):
        entry = self._threads.pop(job, None)
        if entry is None or self._closed:
            return
        entry[0].join(timeout=1.0)
        entry[1](job, result, error)

    def wait(self, timeout=None):
        """Wait for every running thread (the GUI callbacks still come through the queue)."""
        end = None if timeout is None else time.perf_counter() + timeout
        for thread, _, _ in list(self._threads.values()):
            left = None if end is None else max(0.0, end - time.perf_counter())
            thread.join(left)

    def shutdown(self, timeout=10.0):
        """Cancel every job, drop their callbacks, join their threads."""
        self._closed = True
        for job in list(self._threads):
            if getattr(job, "stale", None) is None:
                job.stale = "the widget was closed"
            job.cancel.set()
        self.wait(timeout)
        self._threads.clear()
        for sig, slot in ((self._progressed, self._on_progress),
                          (self._finished, self._on_finished)):
            try:
                sig.disconnect(slot)
            except (TypeError, RuntimeError):
                pass


class Warmer(QObject):
    """Runs :func:`warm_up` once in a daemon thread; ``ready`` is emitted on the GUI thread."""

    ready = Signal(float, str)  # seconds, error ("" if none)
    _wanted = []  # label dtypes of layers picked while the warm-up runs: warmed next
    _lock = threading.Lock()
    _done = threading.Event()  # once per process: later widgets are ready at once
    _seconds = 0.0

    def start(self, dtypes=()):
        """Warm up in a thread (the kernels for the label ``dtypes`` first); False if done
        already in this process."""
        cls = type(self)
        if cls._done.is_set():
            return False

        def target():
            t0 = time.perf_counter()
            err = ""
            with cls._lock:
                if not cls._done.is_set():
                    try:
                        # between steps, wait while a Find / Preview runs (its own kernels
                        # come first; compiling the others would only slow it down)
                        pause = lambda: _IDLE.wait(60.0)  # noqa: E731
                        warm_up(pause=pause, dtypes=dtypes, wanted=lambda: list(cls._wanted),
                                display=display_steps())
                    except Exception as exc:  # pragma: no cover - reported, not raised
                        err = str(exc)
                    cls._seconds = time.perf_counter() - t0
                    cls._done.set()
            try:
                self.ready.emit(cls._seconds, err)
            except RuntimeError:  # the widget is gone
                pass

        threading.Thread(target=target, name="wellcomposed-warm-up", daemon=True).start()
        return True

    @classmethod
    def is_ready(cls):
        return cls._done.is_set()

    @classmethod
    def want(cls, dtype):
        """Warm the kernels for label ``dtype`` next (a layer was picked)."""
        if not cls._done.is_set() and dtype not in cls._wanted:
            cls._wanted.append(dtype)
