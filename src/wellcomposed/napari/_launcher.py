"""Start a job in the worker after adding its (empty) result layer, one step per event-loop turn.

:class:`JobLauncher` is the part of the job lifecycle between the click and the worker: the
placeholder layer's steps (a generator from :class:`._result_layers.ResultLayers`) run one per
event-loop turn (the layer is made in one turn, added in the next, napari's visuals and layer
controls of it in the two after; 1 ms timers, since zero-delay ones ran back to back), then
:class:`._workers.JobRunner` starts the job. Adding a napari layer costs ~70-150 ms of the GUI
thread, which at the end of a job came on top of showing the result; it is done before the worker
starts because while the worker runs the same work took 3-5× longer (the worker's threads hold
the cores and, between kernels, the GIL). No single turn holds the event loop for all of it (the
first Find / Preview of a layer blocked it 120-270 ms in one go).

A job still adding its placeholder is :attr:`JobLauncher.pending`: cancelling it, dropping it or
closing the widget starts it at once (it stops at once and ends the usual way) or ends it.
"""

from __future__ import annotations

from qtpy.QtCore import QTimer

from ._layers import NEXT_TURN_MS

__all__ = ["JobLauncher"]


class JobLauncher:
    """Runs placeholder steps, then ``runner.start(job, on_done, on_progress)``.

    ``is_current(job)``: whether ``job`` is still the session's job (a job dropped meanwhile
    skips its remaining steps)."""

    def __init__(self, runner, on_done, on_progress, is_current):
        self.runner = runner
        self.on_done = on_done
        self.on_progress = on_progress
        self.is_current = is_current
        self.pending = None  # a job whose placeholder layer is being added (not started yet)
        self.closed = False

    def launch(self, job, placeholder=None):
        """Add ``job``'s placeholder (``placeholder()`` gives its steps, or None), then start
        it; ``job.placeholder`` becomes the layer added (None if none)."""
        job.placeholder = None
        steps = None
        if placeholder is not None:
            try:
                steps = placeholder()
            except Exception:  # pragma: no cover - the result adds its layer anyway
                steps = None
        self._step(job, steps)
        return job

    def _step(self, job, steps):
        """One step of the placeholder layer's steps per event-loop turn, then the worker."""
        if self.closed:  # closed between two turns: the job never runs
            job.cancel.set()
            job.done.set()
            return
        if steps is not None and self.is_current(job) and not job.cancel.is_set():
            try:
                next(steps)
            except StopIteration as done:
                job.placeholder = done.value
            except Exception:  # pragma: no cover - the result adds its layer anyway
                pass
            else:
                self.pending = job
                # 1 ms, not 0: Qt runs zero-delay timers back to back, before timers already
                # due (a heartbeat, repaints), so the steps were one block of the event loop
                QTimer.singleShot(NEXT_TURN_MS, lambda: self.pending is job
                                  and self._step(job, steps))
                return
        self.pending = None
        # a job cancelled meanwhile (its layer removed...) runs too: it stops at once and its
        # end goes the usual way (the session drops it, the placeholder goes)
        self.runner.start(job, self.on_done, self.on_progress)

    def start_pending(self):
        """Start at once a job still adding its placeholder (it was cancelled or dropped)."""
        job, self.pending = self.pending, None
        if job is not None and not self.closed:
            self.runner.start(job, self.on_done, self.on_progress)

    def close(self):
        """No job starts any more; one still adding its placeholder is ended (never run)."""
        self.closed = True
        job, self.pending = self.pending, None
        if job is not None:  # never started: nothing will set it done
            job.cancel.set()
            job.done.set()
