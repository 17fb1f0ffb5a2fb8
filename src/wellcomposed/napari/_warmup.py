"""Compile / load every numba kernel the widget calls, on tiny inputs (no Qt, no napari).

:class:`._workers.Warmer` runs :func:`warm_up` in a thread as soon as the widget opens; the tests
run it once per session (``conftest.py``) so that no wall-clock wait includes compilation.
"""

from __future__ import annotations

import numpy as np

import wellcomposed as wc

from ._sites import label_values

__all__ = ["COMMON_DTYPES", "warm_up", "warm_up_steps"]


def _tolerant(fn):
    """``fn`` with a method this core does not have (ValueError / TypeError) ignored."""
    def run():
        try:
            fn()
        except Exception:  # a method / option this core does not have: nothing to warm
            pass
    return run


COMMON_DTYPES = ("uint8", "uint16", "int16", "int32")  # label maps as files store them


def _label_dtype(dtype):
    """The dtype name whose kernels a label volume of ``dtype`` uses (bool: uint8), or None."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        return None
    if dt.kind not in "biu":
        return None
    return "uint8" if dt == np.bool_ else str(dt)


def _for_dtype(dtype):
    """Find, the one count and the default Preview in ``dtype`` (numba compiles the scan
    kernels for each dtype of the volume)."""
    labels = np.zeros((3, 3, 3), dtype)
    labels[0, 0, 0] = labels[1, 1, 1] = 1
    labels[2, 2, 2] = 2
    # random 8³ volumes of spread-out values (4: labels get split and bridged; 10: more values
    # than the few-values path takes), so the kernels an atlas reaches are compiled too (the
    # 3³ one reached none of them: the first Preview of a parcellation compiled seven kernels
    # in the worker, ~25 s on a cold cache, blocking the event loop up to 0.9 s)
    rng = np.random.default_rng(0)
    mixed = [np.asarray([0, 3, 9, 20], dtype)[rng.integers(0, 4, (8,) * 3)],
             (3 * rng.integers(0, 10, (8,) * 3)).astype(dtype)]
    return [
        (f"find {dtype}", lambda: (wc.find_critical_labels(labels), label_values(labels))),
        (f"count {dtype}", lambda: wc.count_critical_labels(labels)),
        (f"preview {dtype}",
         _tolerant(lambda: (wc.repair_labels(labels, seed=0, keep_topology=True),
                            [wc.repair_labels(m, seed=0, keep_topology=True) for m in mixed]))),
    ]


def warm_up_steps(dtypes=(), display=()):
    """The warm-up as ``(what, call)`` steps, most needed first: Find, the one count and the
    default Preview (paper, multi-label, keep every label in one piece) for ``dtypes`` (those
    of the layers open), then the ``display`` callables (napari's own kernels, see
    ``_layers.display_steps``), then for the other common label dtypes (a uint16 atlas compiled its
    own scan kernels at the first Find: ~10 s on a cold cache), then binary images and the
    other methods and options."""
    labels = np.zeros((3, 3, 3), np.uint8)
    labels[0, 0, 0] = labels[1, 1, 1] = 1
    labels[2, 2, 2] = 2
    mask = labels == 1
    first = [d for d in map(_label_dtype, dtypes) if d is not None]
    first = list(dict.fromkeys(first)) or ["uint8"]
    steps = [step for d in first for step in _for_dtype(d)]
    steps += [(f"display {k}", call) for k, call in enumerate(display)]
    steps += [step for d in COMMON_DTYPES if d not in first for step in _for_dtype(d)]
    steps += [
        ("find bool", lambda: wc.find_critical_labels(mask)),
        ("preview-binary", lambda: (wc.repair(mask, seed=0), wc.count_critical(mask))),
        ("paper", lambda: wc.repair_labels(labels, seed=0)),
        ("find-binary", lambda: wc.find_critical(mask)),
    ]
    for method in ("greedy", "minimal"):
        for kw in ({}, {"preserve_topology": True}):
            steps.append((f"{method} {kw}", _tolerant(
                lambda m=method, k=kw: (wc.repair(mask, seed=0, method=m, **k),
                                        wc.repair_labels(labels, seed=0, method=m, **k)))))
        steps.append((f"{method} keep_topology", _tolerant(
            lambda m=method: wc.repair_labels(labels, seed=0, method=m, keep_topology=True))))
    return steps


def warm_up(pause=None, dtypes=(), wanted=None, display=()):
    """Compile / load every kernel the widget calls, on tiny inputs (seconds on a cold cache,
    milliseconds on a warm one), those for the label ``dtypes`` given first. Safe to call from
    any thread. ``pause()``, if given, is called between steps (the widget's warm-up thread
    waits there while a Find or Preview runs, so that a first click is not slowed by
    compiling what it does not need); ``wanted()``, if given, lists dtypes whose steps go
    next (the layer picked while the warm-up runs)."""
    steps = warm_up_steps(dtypes, display)
    moved = set()
    while steps:
        if pause is not None:
            pause()
        for d in (wanted() if wanted is not None else ()):  # a layer picked meanwhile
            d = _label_dtype(d)
            if d is not None and d not in moved:
                moved.add(d)
                mine = [st for st in steps if st[0].endswith(f" {d}")]
                steps = mine + [st for st in steps if not st[0].endswith(f" {d}")]
        steps.pop(0)[1]()
