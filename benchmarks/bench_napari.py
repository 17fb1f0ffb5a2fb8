"""napari widget on atlas-like volumes: Find, Preview, event-loop blocking, cold start.

Run under a display::

    xvfb-run -a -s "-screen 0 1280x1024x24" .venv/bin/python benchmarks/bench_napari.py

Volumes: :func:`wellcomposed.data.load_parcellation` with 84 and 200 labels (the bundled brain,
197×233×189, cut into parcels like a Desikan-Killiany / Destrieux atlas). The widget is driven as
a user does (Find / Preview buttons, then wait for the worker's result to be shown); the core
calls are timed in the same run, interleaved with the widget's (medians of ``--repeat``):

- Find (worker + points layer shown) against ``wc.count_critical_labels`` (target ≤ 2×);
- Preview again after moving a label (worker + the changed-voxels layer updated) against
  ``wc.repair_labels`` with the same parameters (order, seed, and ``keep_topology`` when "keep
  every label in one piece" is ticked, the default) (≤ 1.5× + 0.3 s);
- the first Find and the first Preview of a layer, which add the points / changed-voxels layer
  (napari builds their visuals on the GUI thread; the widget adds them, in steps of one
  event-loop turn each, before the worker starts), are reported on their own rows: ``--first``
  fresh layers of the same volume (default 3), the median time and the longest event-loop
  block of each run (median and range; target ≤ 100 ms like the others);
- the longest the event loop was blocked during Find and Preview: a 10 ms QTimer heartbeat, the
  largest gap between two ticks (target ≤ 100 ms);
- cold start: a fresh process with an empty numba cache (``NUMBA_CACHE_DIR`` a new directory)
  from ``import napari`` to the first Find result shown, and the same with the warm cache.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import napari
from qtpy.QtWidgets import QApplication
from wellcomposed.data import load_parcellation
viewer = napari.Viewer(show=False)
_, w = viewer.window.add_plugin_dock_widget("wellcomposed", "Well-composed repair")
t_open = time.perf_counter() - t0
app = QApplication.instance()
labels, affine, table = load_parcellation(int(sys.argv[1]))
t_loaded = time.perf_counter() - t0
layer = viewer.add_labels(labels)
w.layer_combo.value = layer
t_click = time.perf_counter() - t0
w.find()
while w.busy:
    app.processEvents(); time.sleep(0.002)
app.processEvents()
t_find = time.perf_counter() - t0
while not w.ready:
    app.processEvents(); time.sleep(0.01)
print(json.dumps(dict(open=t_open, loaded=t_loaded, click=t_click, first_find=t_find,
                      find_only=t_find - t_click, points=len(w._points_layer.data))))
w.close_session()
viewer.close()
"""


class Heartbeat:
    """A 10 ms QTimer; ``max_gap`` is the longest time between two ticks since ``reset``."""

    def __init__(self, interval_ms=10):
        from qtpy.QtCore import QTimer

        self.timer = QTimer()
        self.timer.setInterval(interval_ms)
        self.timer.timeout.connect(self._tick)
        self.last = None
        self.max_gap = 0.0
        self.timer.start()

    def _tick(self):
        now = time.perf_counter()
        if self.last is not None:
            self.max_gap = max(self.max_gap, now - self.last)
        self.last = now

    def reset(self):
        """Start a measurement now: a block that starts at the click counts from the click."""
        self.last = time.perf_counter()
        self.max_gap = 0.0


def cold_start(n_labels):
    """First Find in fresh processes: empty numba cache, then the warm one."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for what in ("cold", "warm"):
            r = subprocess.run([sys.executable, "-c", CHILD, str(n_labels)], env=env,
                               capture_output=True, text=True, check=True)
            out[what] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def main(repeat=5, sizes=(84, 200), cold=True, first=3, poll=False):
    import napari
    from qtpy.QtCore import QEventLoop
    from qtpy.QtWidgets import QApplication

    import wellcomposed as wc
    from wellcomposed.data import load_parcellation

    # a hidden window: under Xvfb a shown one crashed in mesa's glDrawArrays (software GL)
    # during the first Find, with or without this session's changes; GL drawing is not timed
    viewer = napari.Viewer(show=False)
    _, widget = viewer.window.add_plugin_dock_widget("wellcomposed", "Well-composed repair")
    app = QApplication.instance()
    beat = Heartbeat()
    while not widget.ready:
        app.processEvents()
        time.sleep(0.01)

    def run(start):
        """Click -> the result in its layer (the widget idle, the layer refreshed).

        The wait is Qt's own: ``processEvents(WaitForMoreEvents)`` sleeps until an event
        comes (the worker's result, a heartbeat tick every 10 ms), as ``app.exec()`` does.
        Before session 4 it polled (``processEvents(); sleep(1 ms)``): the result waited up
        to 1 ms for the poll, and once it was shown the loop slept 1 ms more before it
        looked, ~1.5 ms added to every Find / Preview and to none of the core calls
        (``--poll`` measures that way again)."""
        beat.reset()
        t = time.perf_counter()
        start()
        while widget.busy:
            if poll:
                app.processEvents()
                time.sleep(0.001)
            else:
                app.processEvents(QEventLoop.ProcessEventsFlag.WaitForMoreEvents)
        app.processEvents()
        beat._tick()  # a block at the very end counts too
        return time.perf_counter() - t, beat.max_gap

    rows = []
    load0 = os.getloadavg()[0]
    for n in sizes:
        labels, affine, table = load_parcellation(n)
        # the first Find and Preview of a layer add the points / changed-voxels layer: measured
        # on `first` fresh layers of the same volume (each removed, its result layers with it)
        firsts = []
        for k in range(first):
            layer = viewer.add_labels(labels, name=f"parcellation {n}" + (f" ({k})" if k else ""))
            widget.layer_combo.value = layer
            app.processEvents()
            firsts.append(run(widget.find) + run(widget.preview))
            if k < first - 1:
                widget.discard()
                viewer.layers.remove(layer)
                app.processEvents()
        firsts = np.array(firsts)  # rows: find time, find block, preview time, preview block
        # the core call with the widget's parameters (keep every label in one piece: ticked)
        core_kw = {}
        if widget.session.multilabel_option and widget.keep_labels.value:
            core_kw[widget.session.multilabel_option] = True
        t_count, t_find, t_core, t_prev, gap_find, gap_prev = [], [], [], [], [], []
        for _ in range(repeat):  # interleaved: core, widget, core, widget
            t = time.perf_counter()
            counts = wc.count_critical_labels(labels)
            t_count.append(time.perf_counter() - t)
            dt, gap = run(widget.find)
            t_find.append(dt)
            gap_find.append(gap)
            # the user's loop: move a label (the preview goes out of date), Preview again
            order = widget.order()
            widget.session.to_bottom(order[0])
            t = time.perf_counter()
            wc.repair_labels(labels, order=widget.order(), seed=0, **core_kw)
            t_core.append(time.perf_counter() - t)
            dt, gap = run(widget.preview)
            t_prev.append(dt)
            gap_prev.append(gap)
        med = {k: float(np.median(v)) for k, v in dict(
            count=t_count, find=t_find, core=t_core, prev=t_prev).items()}
        n_points = len(widget._points_layer.data)
        assert n_points == counts.total, (n_points, counts.total)
        rows.append((f"{n} labels: Find (worker + {n_points:,} points shown)",
                     f"{med['find']:.2f} s", f"count_critical_labels {med['count']:.2f} s",
                     f"{med['find'] / med['count']:.2f}×", "≤ 2×",
                     "yes" if med["find"] <= 2 * med["count"] else "**no**"))
        budget = 1.5 * med["core"] + 0.3
        kw = ", keep_topology" if core_kw else ""
        rows.append((f"{n} labels: Preview (worker + changed voxels shown)",
                     f"{med['prev']:.2f} s", f"repair_labels{kw} {med['core']:.2f} s",
                     f"{med['prev'] / med['core']:.2f}×",
                     f"≤ 1.5× + 0.3 s = {budget:.2f} s",
                     "yes" if med["prev"] <= budget else "**no**"))
        for what, col, extra in (("Find", 0, "points"), ("Preview", 2, "changed-voxels")):
            t, gap = firsts[:, col], 1000 * firsts[:, col + 1]
            over = int((gap > 100).sum())
            rows.append((f"{n} labels: first {what} of a layer (adds the {extra} layer; "
                         f"{len(t)} fresh layers)", f"{np.median(t):.2f} s",
                         f"longest block: median {np.median(gap):.0f} ms, "
                         f"{gap.min():.0f}–{gap.max():.0f} ms", "", "≤ 100 ms",
                         "yes" if not over else f"**no** ({over} of {len(t)})"))
        gf, gp = max(gap_find), max(gap_prev)
        rows.append((f"{n} labels: longest event-loop block (10 ms heartbeat, worst of "
                     f"{repeat})", f"Find {1000 * gf:.0f} ms, Preview {1000 * gp:.0f} ms", "",
                     "", "≤ 100 ms", "yes" if max(gf, gp) <= 0.1 else "**no**"))
        widget.discard()
        viewer.layers.remove(layer)

    if cold:
        for n in sizes[-1:]:
            c = cold_start(n)
            for what in ("cold", "warm"):
                r = c[what]
                rows.append((f"{n} labels, fresh process, {what} numba cache: first Find",
                             f"{r['first_find']:.1f} s from `import napari`",
                             f"widget open {r['open']:.1f} s, volume made "
                             f"{r['loaded']:.1f} s, layer added {r['click']:.1f} s; Find click → "
                             f"points {r['find_only']:.2f} s", "", "—", ""))
    widget.close_session()
    viewer.close()
    print(f"{time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC, {platform.machine()}, "
          f"{os.cpu_count()} cores (shared; load average {load0:.1f} at the start, "
          f"{os.getloadavg()[0]:.1f} at the end), napari {napari.__version__}, display "
          f"{os.environ.get('DISPLAY', 'none')}; medians of {repeat}, interleaved; wait: "
          f"{'1 ms polling' if poll else 'processEvents(WaitForMoreEvents)'}\n")
    print("| what | widget | core, same run | ratio | target | met |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--first", type=int, default=3,
                    help="fresh layers for the first Find / Preview rows (default 3)")
    ap.add_argument("--no-cold", action="store_true")
    ap.add_argument("--poll", action="store_true",
                    help="wait for a result by 1 ms polling (the measurement before session 4)")
    args = ap.parse_args()
    main(repeat=args.repeat, cold=not args.no_cold, first=args.first, poll=args.poll)
