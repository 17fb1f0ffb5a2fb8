"""Command line interface: ``wellcomposed check | repair | info`` (also ``python -m wellcomposed``).

A thin layer over the public API (:func:`wellcomposed.count_critical_labels`,
:func:`wellcomposed.repair`, :func:`wellcomposed.repair_labels`) and :mod:`wellcomposed.io`.

Exit status: 0 success (``check``: every file is well-composed), 1 (``check`` only) some file is
not well-composed, 2 error (bad input, refused overwrite, failed file), 130 interrupted, 143
terminated (SIGTERM), 141 stdout closed early.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

import numpy as np

from ._validation import float_problem

__all__ = ["main"]

PROG = "wellcomposed"

EXAMPLES = """\
examples:
  wellcomposed check seg.nii.gz                  exit 0 if well-composed, 1 if not
  wellcomposed check --json a.nrrd b.tif         JSON on stdout
  wellcomposed info seg.nii.gz                   shape, dtype, spacing, labels
  wellcomposed repair seg.nii.gz fixed.nii.gz --seed 1 --report report.json
  wellcomposed repair seg.nii.gz fixed.nii.gz --order 3,2,1,0 --changed changed.nii.gz
  wellcomposed repair prob.nii.gz mask.nii.gz --threshold 0.5
  wellcomposed repair dwi.nii.gz b0.nii.gz --volume 0
  wellcomposed repair a.nii.gz b.nii.gz c.nii.gz outdir/ --jobs 3

formats (by extension): .nii .nii.gz (nibabel), .nrrd (pynrrd), .tif .tiff (tifffile),
.npy, .zarr directories (zarr). The output keeps the input's geometry and dtype.
3D Slicer .seg.nrrd (slicerio): every layer, segment names in --order (docs/cli.md).

exit status: 0 ok / well-composed, 1 not well-composed (check), 2 error, 130 interrupted,
143 terminated.
"""


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl+C so every temporary file is removed on the way out."""


def _on_sigterm(signum, frame):
    raise Terminated()


_BUSY = [False]  # a worker process is repairing a file (it has temporaries to remove)


def _worker_signal(signum, frame):
    if _BUSY[0]:
        raise Terminated()
    os._exit(128 + signum)  # idle: nothing to clean up


def _worker_init():
    """--jobs workers: SIGTERM and SIGINT remove the file's temporaries, then end quietly."""
    import signal

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _worker_signal)


def _repair_file_worker(task):
    _BUSY[0] = True
    try:
        return _repair_file(task)
    except KeyboardInterrupt:  # the temporaries are gone (finally clauses): stop now
        os._exit(143)
    finally:
        _BUSY[0] = False


def _catch_sigterm():
    """Handle SIGTERM like SIGINT (in the main thread); return the previous handler or None."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        return signal.signal(signal.SIGTERM, _on_sigterm)
    except (ValueError, OSError):  # pragma: no cover - no signals here
        return None


def _error_line(message):
    message = " ".join(str(message).split())
    return f"{PROG}: error: {message}"


def _os_message(exc):
    """An OSError as 'path: reason' (the path the user gave, see io.VolumeError for writes)."""
    if exc.filename:
        return f"{exc.filename}: {exc.strerror or exc}"
    return str(exc.strerror or exc)


def _file_error(exc, path, err, results):
    """A file that ``check`` / ``info`` could not handle: its one error line on ``err``, its
    entry ``{"path", "error"}`` in ``results``; returns the exit status 2."""
    message = _os_message(exc) if isinstance(exc, OSError) else str(exc)
    print(_error_line(message), file=err)
    results.append({"path": path, "error": message})
    return 2


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``CliError``, exit 2), not a usage dump."""

    def error(self, message):
        message = message.rstrip(".")
        raise CliError(f"{message}; see `{self.prog} --help`.")


# --- argument parsing -------------------------------------------------------------------------


def _order(text):
    """argparse type of --order / --lock: label values, or (.seg.nrrd inputs) segment names."""
    items = [v for v in text.split(",") if v.strip()]
    if any(not v.strip().lstrip("-").isdigit() for v in items):
        from .io_slicer import parse_order_items  # segment names: .seg.nrrd inputs only

        values = tuple(parse_order_items(items))
    else:
        try:
            values = tuple(int(v) for v in items)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"invalid label list {text!r}: expected comma-separated integer labels, e.g. "
                f"3,2,0") from None
    if not values:
        raise argparse.ArgumentTypeError("empty label list: list the labels, e.g. 3,2,0")
    seen = set()
    dupes = [v for v in values if v in seen or seen.add(v)]
    if dupes:
        what = f"label {dupes[0]}" if isinstance(dupes[0], int) else repr(dupes[0])
        raise argparse.ArgumentTypeError(f"{what} is listed twice in {text!r}; give each label "
                                         f"once")
    return values


def _non_negative(text):
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer (0, 1, 2, ...), "
                                         f"got {text!r}")
    return value


def _positive(text):
    value = _non_negative(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer (1, 2, ...), got {text!r}")
    return value


def _threshold(text):
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, e.g. 0.5, got {text!r}")
    return value


def _dtype(text):
    try:
        dtype = np.dtype(text)
    except TypeError:
        raise argparse.ArgumentTypeError(f"unknown dtype {text!r}; use e.g. uint8, int16, "
                                         f"uint16, int32, float32")
    if dtype.kind not in "biuf":
        raise argparse.ArgumentTypeError(f"dtype {text!r} is not bool, integer or float; use "
                                         f"e.g. uint8, int16, float32")
    return dtype


def _chunks_arg(text):
    try:
        values = tuple(int(v) for v in text.replace(" ", "").split(",") if v != "")
    except ValueError:
        values = ()
    if len(values) not in (1, 2, 3) or any(v < 2 for v in values):
        raise argparse.ArgumentTypeError(
            f"invalid chunks {text!r}: expected one block size or one per axis, each at least 2, "
            f"e.g. 256 or 128,256,256")
    return values


_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 1000, "kib": 1 << 10, "m": 1 << 20, "mb": 10 ** 6,
          "mib": 1 << 20, "g": 1 << 30, "gb": 10 ** 9, "gib": 1 << 30, "t": 1 << 40,
          "tb": 10 ** 12, "tib": 1 << 40}


def _size_arg(text):
    t = text.strip().lower()
    num = t.rstrip("abcdefghijklmnopqrstuvwxyz")
    unit = t[len(num):].strip()
    try:
        value = float(num) * _UNITS[unit]
    except (ValueError, KeyError):
        raise argparse.ArgumentTypeError(
            f"invalid size {text!r}: expected bytes with an optional unit, e.g. 4G, 500M, 2GiB")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"invalid size {text!r}: must be positive")
    return int(value)


def _add_repair_options(p, *, unset=False):
    """The options of the repair itself, one definition for ``repair`` and ``mesh --repair``.

    ``unset``: every default None (``--method`` included), so that ``mesh`` can tell which were
    given without ``--repair``.
    """
    import wellcomposed as wc

    p.add_argument("--order", type=_order, metavar="L1,L2,...",
                   help="label importance, most important first (the first only grows, the "
                   "last only shrinks); default: non-zero labels ascending, then 0")
    p.add_argument("--lock", type=_order, metavar="L1,L2,...",
                   help="labels that must not change at all (multi-label repair); an error "
                   "says where a configuration cannot be repaired without touching them")
    p.add_argument("--method", choices=wc.METHODS, default=None if unset else wc.METHODS[0],
                   help=f"repair method (default: {wc.METHODS[0]})")
    p.add_argument("--direction", choices=("grow", "shrink", "both"),
                   help="binary repair: grow (only add foreground; default of paper and "
                   "greedy), shrink (only remove it), both (minimal and exact)")
    flag = dict(action="store_true", default=None if unset else False)
    p.add_argument("--preserve-topology", **flag,
                   help="greedy/minimal: flip only voxels whose change keeps every "
                   "component, tunnel and cavity, next to the input (fewer savings, no "
                   "cut or peeled thin structures)")
    p.add_argument("--keep-topology", **flag,
                   help="multi-label paper/greedy/minimal: prefer the changes that split no "
                   "label and add no component or cavity; where none can, the report says "
                   "which labels split and where (in memory only)")
    p.add_argument("--min-component", type=_positive, metavar="N",
                   help="afterwards undo new components (made only of changed voxels, "
                   "touching none of the input's) smaller than N voxels when that keeps "
                   "the image well-composed")
    p.add_argument("--seed", type=_non_negative, metavar="N",
                   help="seed of the random tie-breaks (default: a fresh one, recorded in "
                   "the report); the same seed gives the same output")
    kind = p.add_mutually_exclusive_group()
    kind.add_argument("--labels", action="store_const", const="labels", dest="mode",
                      help="force the multi-label repair")
    kind.add_argument("--binary", action="store_const", const="binary", dest="mode",
                      help="force the binary repair (nonzero = foreground)")


def _get_parser():
    import wellcomposed as wc

    parser = _Parser(
        prog=PROG,
        description="Find and repair the critical configurations (C1, C2) of 3D binary and "
        "multi-label segmentations, so that every label becomes well-composed.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {wc.__version__}")

    common = _Parser(add_help=False)
    g = common.add_argument_group("input")
    g.add_argument("--volume", type=int, metavar="N",
                   help="pick volume N (0-based) of 4D data (time, channels)")
    g.add_argument("--threshold", type=_threshold, metavar="T",
                   help="binarize the input: voxels with value > T are foreground "
                   "(needed for non-integral float data such as probabilities)")
    v = common.add_argument_group("output")
    verbosity = v.add_mutually_exclusive_group()
    verbosity.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    verbosity.add_argument("-v", "--verbose", action="store_true", help="print more details")

    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    check = sub.add_parser(
        "check", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        help="count critical configurations; exit 1 if a file is not well-composed",
        description="Count the critical configurations of every file: the 2x2 squares (C1) "
        "and 2x2x2 cubes (C2) critical for at least one label, each counted once; --verbose "
        "adds the per-label table. Exit 0 if every file is well-composed, 1 if some file is "
        "not, 2 on error.",
        epilog="examples:\n  wellcomposed check seg.nii.gz\n  wellcomposed check --json *.nrrd",
    )
    check.add_argument("paths", nargs="+", metavar="PATH", help="input volume(s)")
    check.add_argument("--json", action="store_true", help="print a JSON document on stdout")
    check.add_argument("--labels", action="store_const", const="labels", dest="mode",
                       help="treat an integer image that looks like intensities (many distinct "
                       "values, few equal neighbours) as labels anyway")

    info = sub.add_parser(
        "info", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        help="show shape, dtype, spacing, labels and voxel counts",
        description="Show the shape, dtype, spacing, geometry, labels and voxel counts.",
        epilog="example:\n  wellcomposed info seg.nii.gz",
    )
    info.add_argument("paths", nargs="+", metavar="PATH", help="input volume(s)")
    info.add_argument("--json", action="store_true", help="print a JSON document on stdout")

    repair = sub.add_parser(
        "repair", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        help="make every label well-composed and write the result",
        description="Repair IN into OUT (a file), or several inputs into the directory OUTDIR. "
        "Binary data (bool, or values {0, v}) get the binary repair (foreground only grows), "
        "other label maps the multi-label repair; --binary / --labels force one. OUT keeps the "
        "input's geometry and dtype; its format is chosen by its extension. The input is never "
        "overwritten and an existing OUT is refused unless --force.",
        epilog="examples:\n"
        "  wellcomposed repair seg.nii.gz fixed.nii.gz --seed 1 --report r.json\n"
        "  wellcomposed repair seg.nrrd fixed.nrrd --order 3,2,1,0 --changed changed.nrrd\n"
        "  wellcomposed repair a.tif b.tif outdir --jobs 2 --changed changed_dir",
    )
    repair.add_argument("paths", nargs="+", metavar="IN... OUT",
                        help="input volume(s), then the output file (one input) or directory")
    _add_repair_options(repair)
    repair.add_argument("--report", metavar="R.json", help="write a JSON report")
    repair.add_argument("--topology", action="store_true",
                        help="add each label's topology before and after to the report "
                        "(components, tunnels, cavities, Euler characteristic, surface)")
    repair.add_argument("--changed", metavar="CHANGED",
                        help="also write the changed-voxel mask (uint8) with the same geometry: "
                        "a file, or a directory when there are several inputs")
    repair.add_argument("--dtype", type=_dtype, metavar="DTYPE",
                        help="output dtype (default: the input's); refused if labels do not fit")
    repair.add_argument("--force", action="store_true", help="overwrite existing outputs")
    repair.add_argument("--jobs", "-j", type=_non_negative, default=1, metavar="N",
                        help="repair N files in parallel processes (0: one per CPU)")
    repair.add_argument("--chunks", type=_chunks_arg, metavar="N[,N,N]",
                        help="repair block by block (dask; zarr input and output only) with "
                        "blocks of this shape; default for big zarr inputs: the input's chunks "
                        "(or 256 per axis if they are too small or too big)")
    repair.add_argument("--max-memory", type=_size_arg, metavar="SIZE",
                        help="a zarr input whose in-memory repair would need more than SIZE "
                        "(estimated: %d bytes per voxel plus the input) is repaired block by "
                        "block, as with --chunks; default: half the available RAM"
                        % _BYTES_PER_VOXEL)
    from ._cli_mesh import add_parser as _add_mesh_parser  # `mesh` lives in its own module

    _add_mesh_parser(sub, common)
    return parser


# --- loading ----------------------------------------------------------------------------------


def _read(path, volume=None):
    """Read ``path`` (one volume of 4D data: only that volume where the format allows it)."""
    from .io import _LAZY, detect_format, open_volume, read_volume

    if volume is None and detect_format(path) in _LAZY:
        lazy = open_volume(path)  # the header only: a 4D file is refused before it is read
        try:
            if lazy.ndim == 4:
                _need_volume(path, lazy.shape, lazy.volume_axis)
        finally:
            lazy.close()
    return read_volume(path, volume=volume)


def _need_volume(path, shape, volume_axis):
    axis = volume_axis % 4
    raise CliError(f"{path} is 4D (shape {tuple(shape)}, {shape[axis]} volumes along axis "
                   f"{axis}); pick one with --volume N (0..{shape[axis] - 1}).")


def _load(path, volume=None, threshold=None, mode=None):
    """Read ``path``; return (Volume, data to process, thresholded, value counts or None).

    Refuses (CliError) 4D data without ``--volume``, non-finite or non-integral floats without
    ``--threshold``, and integer images that look like intensities unless ``mode`` forces
    labels or binary.
    """
    vol = _read(path, volume)
    data = vol.data
    if data.ndim == 4:
        _need_volume(path, data.shape, vol.volume_axis)
    if data.ndim not in (2, 3):
        raise CliError(f"{path} has {data.ndim} dimensions (shape {data.shape}); expected a "
                       f"2D image or a 3D volume.")
    if data.dtype.kind not in "biuf":
        raise CliError(f"{path} has dtype {data.dtype}; expected booleans, integers or floats.")
    if threshold is not None:
        return vol, data > threshold, True, None
    problem = float_problem(data) if data.dtype.kind == "f" else None
    if problem is not None and problem[0] == "non-finite":
        raise CliError(f"{path} contains non-finite values ({problem[1]}); binarize it with "
                       f"--threshold T (foreground: value > T).")
    if problem is not None:
        raise CliError(f"{path} has non-integral float values (e.g. {problem[1]:g}), not labels; "
                       f"binarize it with --threshold T (foreground: value > T), e.g. "
                       f"--threshold 0.5.")
    value_counts = _value_counts(data)
    if mode is None:
        looks = _classify(data, value_counts)
        if looks["kind"] == "intensities":
            raise CliError(_intensity_message(path, data, value_counts))
    return vol, data, False, value_counts


def _intensity_message(path, data, value_counts):
    values = value_counts[0]
    return (f"{path} looks like an intensity image ({len(values)} distinct values "
            f"{_py(values[0])}..{_py(values[-1])}), not labels; binarize it with --threshold T, "
            f"or pass --labels to treat it as labels anyway.")


def _py(value):
    value = value.item() if hasattr(value, "item") else value
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _value_counts(data):
    """(sorted distinct values, their voxel counts); a histogram for small integer ranges."""
    from . import _labels_nb

    flat = np.asarray(data).ravel(order="K")  # no copy for C or Fortran order
    if flat.dtype == np.bool_:
        flat = flat.view(np.uint8)
    if flat.size and flat.dtype.kind in "iu":
        if not flat.dtype.isnative:
            flat = flat.astype(flat.dtype.newbyteorder("="))
        lo, hi = _labels_nb.min_max(flat)
        if int(hi) - int(lo) < (1 << 22):
            if flat.dtype.kind == "u":  # no overflow: every value >= lo
                shifted = flat - flat.dtype.type(lo) if lo else flat
            else:
                shifted = flat.astype(np.int64) - int(lo)
            hist = np.bincount(shifted, minlength=int(hi) - int(lo) + 1)
            present = np.flatnonzero(hist)
            values = np.array([int(lo) + int(p) for p in present]).astype(data.dtype) \
                if flat.dtype == np.uint64 else (present + int(lo)).astype(data.dtype)
            return values, hist[present]
    values, counts = np.unique(data, return_counts=True)
    return values, counts


def _voxel_counts(data, value_counts=None):
    values, counts = value_counts if value_counts is not None else _value_counts(data)
    return {_py(v): int(c) for v, c in zip(values, counts)}


def _distinct(crit, data=None):
    """CriticalCounts of the DISTINCT configurations (critical for at least one label): the one
    definition of the count (docs/algorithm.md), ``wc.count_critical_labels(x).distinct``."""
    import wellcomposed as wc

    return wc.CriticalCounts(int(crit.distinct.c1), int(crit.distinct.c2))


class Counts:
    """The critical configurations of one image: ``total`` (distinct, the one count) and
    ``labels`` ({label: {"c1", "c2", "voxels"}}, the per-label table)."""

    def __init__(self, data, value_counts=None):
        import wellcomposed as wc

        crit = wc.count_critical_labels(data)
        voxels = _voxel_counts(data, value_counts)
        self.labels = {
            _py(k): {"c1": int(c.c1), "c2": int(c.c2), "voxels": voxels.get(_py(k), 0)}
            for k, c in crit.items()
        }
        d = _distinct(crit, data)
        self.c1, self.c2, self.total = int(d.c1), int(d.c2), int(d.c1) + int(d.c2)

    @classmethod
    def from_parts(cls, c1, c2, labels):
        self = cls.__new__(cls)
        self.c1, self.c2, self.total, self.labels = int(c1), int(c2), int(c1) + int(c2), labels
        return self

    def json(self):
        return {"c1": self.c1, "c2": self.c2, "total": self.total}

    def worst(self, n=3):
        """The ``n`` labels with the most (per-label) critical configurations, most first."""
        ranked = sorted(((c["c1"] + c["c2"], k) for k, c in self.labels.items()
                         if c["c1"] + c["c2"]), key=lambda t: (-t[0], str(t[1])))
        return [(k, m) for m, k in ranked[:n]]

    def text(self):
        """'6442 critical configurations (C1 6000, C2 442)'."""
        word = "configuration" if self.total == 1 else "configurations"
        return f"{self.total} critical {word} (C1 {self.c1}, C2 {self.c2})"


def _worst_text(counts, n=3, names=None):
    """'; most affected labels (per-label C1+C2): 17: 812, 53: 640 (of 84)' or ''.

    ``names`` ({value: name}): each label shown with its name, '17 (Left-Hippocampus): 812'.
    """
    worst = counts.worst(n)
    if not worst or len(counts.labels) <= 2:
        return ""
    names = names or {}
    shown = ", ".join(f"{k} ({names[k]}): {m}" if k in names else f"{k}: {m}" for k, m in worst)
    return (f"; most affected labels (per-label C1+C2): {shown}"
            + (f" (of {len(counts.labels)} labels)" if len(counts.labels) > n else ""))


#: integer images with more distinct values than this are examined for looking like intensities
_MANY_VALUES = 32
#: ... and look like intensities when fewer face-neighbour pairs than this have equal values
#: (both voxels outside the two most frequent values; label maps: 0.8-0.99, T1 / probability
#: maps / distance maps: well below)
_EQUAL_NEIGHBOURS = 0.6


def _classify(data, values=None):
    """What an image looks like: dict(kind=binary|labels|intensities|non-integral, values=n).

    Integral data with many distinct values (> 32) whose neighbouring voxels rarely share a value
    (outside the two most frequent values, e.g. background and a saturated plateau) are
    ``intensities``: a label map is made of regions, an intensity image of gradients and noise.
    """
    if data.dtype == np.bool_:
        return {"kind": "binary", "values": int(len(np.unique(data)))}
    if data.dtype.kind == "f" and float_problem(data) is not None:
        return {"kind": "non-integral", "values": None}
    values, freq = _value_counts(data) if values is None else values
    n = len(values)
    if n <= 1 or (n == 2 and values[0] == 0):
        return {"kind": "binary", "values": n}
    if n <= _MANY_VALUES or data.ndim < 2:
        return {"kind": "labels", "values": n}
    common = values[np.argsort(freq, kind="stable")[-2:]]
    axes = range(data.ndim)
    step = -(-data.size // (1 << 21))
    if step > 1 and data.ndim == 3 and data.shape[0] >= 2 * step:
        data, axes = data[::step], (1, 2)  # in-plane pairs of every step-th plane suffice
    inside = (data != common[0]) & (data != common[1])
    equal = pairs = 0
    for axis in axes:
        a = [slice(None)] * data.ndim
        b = [slice(None)] * data.ndim
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        both = inside[tuple(a)] & inside[tuple(b)]
        pairs += int(both.sum())
        equal += int((both & (data[tuple(a)] == data[tuple(b)])).sum())
    ratio = equal / pairs if pairs else 1.0
    kind = "intensities" if ratio < _EQUAL_NEIGHBOURS else "labels"
    return {"kind": kind, "values": n, "equal_neighbours": round(ratio, 3)}


def _is_binary(data, value_counts=None):
    if data.dtype == np.bool_:
        return True
    values = value_counts[0] if value_counts is not None else _value_counts(data)[0]
    return len(values) <= 1 or (len(values) == 2 and values[0] == 0)


def _json_counts(counts, names=None):
    """Per-label counts for JSON; with ``names`` ({value: name}, from the label table beside
    the input) each label's entry gets its ``"name"``."""
    if not names:
        return {str(k): v for k, v in counts.items()}
    out = {}
    for k, v in counts.items():
        key = _py(k)
        if isinstance(key, str):  # "1001" (keys already made JSON strings)
            try:
                key = int(key)
            except ValueError:
                pass
        name = None if isinstance(key, (bool, np.bool_)) else names.get(key)
        out[str(k)] = {**v, "name": name} if name is not None and isinstance(v, dict) else v
    return out


# --- check ------------------------------------------------------------------------------------


def _for_each_file(args, out, err, one, one_seg):
    """``check`` / ``info``: ``one(path, args)`` -> (JSON entry, status 0 or 1, show(out)) for
    every path (``one_seg``, a function of :mod:`wellcomposed.io_slicer`, for a .seg.nrrd). A file
    that fails gets its one error line and status 2, the others go on; ``--json`` prints every
    entry at the end. Returns the worst status."""
    results, status = [], 0
    for path in args.paths:
        if path.lower().endswith(".seg.nrrd"):  # 3D Slicer segmentation: every layer, names
            from . import io_slicer

            handle = getattr(io_slicer, one_seg)
        else:
            handle = one
        try:
            entry, code, show = handle(path, args)
        except (CliError, ValueError, TypeError, OSError) as exc:
            status = max(status, _file_error(exc, path, err, results))
            continue
        results.append(entry)
        status = max(status, code)
        if not (args.json or args.quiet):
            show(out)
    if args.json:
        json.dump({"files": results}, out, indent=2)
        out.write("\n")
    return status


def _cmd_check(args, out, err):
    return _for_each_file(args, out, err, _check_file, "cli_check")


def _check_file(path, args):
    vol, data, _, value_counts = _load(path, args.volume, args.threshold, args.mode)
    counts = Counts(data, value_counts)
    ok = counts.total == 0
    names = _label_names(path)  # a label table beside the input: names in JSON and text
    entry = {"path": path, "well_composed": ok, "shape": list(data.shape),
             "dtype": str(vol.data.dtype), "volume": args.volume, "critical": counts.json(),
             "labels": _json_counts(counts.labels, names)}

    def show(out):
        n = len(counts.labels)
        what = f"{n} label{'s' if n != 1 else ''}"
        verdict = (f"well-composed ({what})" if ok else
                   f"NOT well-composed: {counts.text()}{_worst_text(counts, names=names)}")
        print(f"{path}: {verdict}", file=out)
        if args.verbose:
            print("  per label (a configuration can be critical for several labels):", file=out)
            for label, c in counts.labels.items():
                print(f"  label {label}: C1 {c['c1']}, C2 {c['c2']}, voxels {c['voxels']}",
                      file=out)

    return entry, 0 if ok else 1, show


# --- info -------------------------------------------------------------------------------------


def _cmd_info(args, out, err):
    return _for_each_file(args, out, err, _info_file, "cli_info_file")


def _info_file(path, args):
    if args.volume is not None or args.threshold is not None:
        vol = _read(path, args.volume)
        data = vol.data
        if data.ndim == 4:
            _need_volume(path, data.shape, vol.volume_axis)
        entry = _info_entry(path, vol, data > args.threshold
                            if args.threshold is not None else data)
    else:
        entry = _info_lazy(path)
    return entry, 0, lambda out: _print_info(entry, out, verbose=args.verbose)


def _info_lazy(path):
    """info without holding a 4D file in memory: the header, then one volume at a time."""
    from .io import open_volume

    lazy = open_volume(path)
    try:
        if lazy.ndim != 4:
            return _info_entry(path, lazy.read(), None)
        entry = _info_geometry(path, lazy, lazy.shape, lazy.dtype)
        entry["volume_axis"] = lazy.volume_axis % 4
        entry["volumes"] = [dict(_info_values(v), volume=i) for i, v in enumerate(lazy.volumes())]
        kinds = sorted({v["looks_like"] for v in entry["volumes"]})
        entry["looks_like"] = kinds[0] if len(kinds) == 1 else "mixed (" + ", ".join(kinds) + ")"
        return entry
    finally:
        lazy.close()


def _info_geometry(path, vol, shape, dtype):
    entry = {"path": path, "format": vol.format, "shape": list(shape), "dtype": str(dtype),
             "spacing": list(vol.spacing)[: len(shape)]}
    if vol.affine is not None:
        entry["affine"] = np.asarray(vol.affine).tolist()
    if vol.format == "nrrd" and vol.header is not None:
        for key in ("space", "space origin", "space directions"):
            if key in vol.header:
                value = vol.header[key]
                entry[key.replace(" ", "_")] = (
                    np.where(np.isfinite(value), value, np.nan).tolist()
                    if isinstance(value, np.ndarray) and value.dtype.kind == "f"
                    else np.asarray(value).tolist() if isinstance(value, np.ndarray) else value
                )
    return entry


_LOOKS = {"binary": "binary mask", "labels": "label map", "intensities": "intensity image",
          "non-integral": "non-integral values"}


def _info_values(data):
    """What one 2D/3D array holds: looks_like, its values (or range) and voxel counts."""
    entry = {}
    integral = data.dtype.kind != "f" or float_problem(data) is None
    value_counts = _value_counts(data) if integral and data.size else None
    looks = (_classify(data, value_counts) if data.size else {"kind": "labels", "values": 0})
    entry["looks_like"] = _LOOKS[looks["kind"]]
    if value_counts is not None:
        values, counts = value_counts
        entry["min"], entry["max"] = _py(values[0]), _py(values[-1])
        entry["nonzero"] = int(data.size - counts[values == 0].sum())
    elif data.size:
        entry["min"], entry["max"] = _py(np.nanmin(data)), _py(np.nanmax(data))
        entry["nonzero"] = int(np.count_nonzero(data))
    if looks["kind"] in ("binary", "labels"):
        entry["labels"] = {str(k): v for k, v in _voxel_counts(data, value_counts).items()}
    else:
        entry["distinct_values"] = looks["values"]
        entry["integral"] = looks["kind"] != "non-integral"
    return entry


def _info_entry(path, vol, data):
    data = vol.data if data is None else data
    entry = _info_geometry(path, vol, data.shape, data.dtype)
    if data.ndim == 4:  # a 4D file read whole (e.g. ASCII NRRD, .seg.nrrd layers)
        entry["volume_axis"] = vol.volume_axis % 4
        from .io import take_volume

        entry["volumes"] = [dict(_info_values(take_volume(data, i, vol.volume_axis)), volume=i)
                            for i in range(data.shape[vol.volume_axis])]
        kinds = sorted({v["looks_like"] for v in entry["volumes"]})
        entry["looks_like"] = kinds[0] if len(kinds) == 1 else "mixed (" + ", ".join(kinds) + ")"
        return entry
    entry.update(_info_values(data))
    return entry


def _values_text(e):
    if "labels" in e:
        n = len(e["labels"])
        return f"{e['looks_like']}, {n} label{'s' if n != 1 else ''}"
    rng = f"{e['min']:g}..{e['max']:g}" if "min" in e else "empty"
    hint = "use --threshold T"
    if e.get("distinct_values") is not None:
        return f"{e['looks_like']}, {e['distinct_values']} distinct values {rng} ({hint})"
    return f"{e['looks_like']} {rng} ({hint})"


def _print_info(entry, out, verbose=False):
    print(f"{entry['path']}:", file=out)
    print(f"  format   {entry['format']}", file=out)
    print(f"  shape    {tuple(entry['shape'])}", file=out)
    print(f"  dtype    {entry['dtype']}", file=out)
    print(f"  spacing  {tuple(round(s, 6) for s in entry['spacing'])}", file=out)
    if "affine" in entry:
        rows = entry["affine"]
        for i, row in enumerate(rows):
            head = "  affine   " if i == 0 else "           "
            print(head + " ".join(f"{x:10.4g}" for x in row), file=out)
    if "space_origin" in entry:
        print(f"  origin   {entry['space_origin']} ({entry.get('space', 'space')})", file=out)
    if "volumes" in entry:
        vols = entry["volumes"]
        print(f"  4D       {len(vols)} volumes along axis {entry['volume_axis']} (pick one with "
              f"--volume N); each looks like: {entry['looks_like']}", file=out)
        shown = vols if verbose else vols[:10]
        for v in shown:
            print(f"    {v['volume']:>5}: {_values_text(v)}, {v.get('nonzero', 0)} nonzero voxels",
                  file=out)
        if len(shown) < len(vols):
            print(f"    ... {len(vols) - len(shown)} more (--verbose lists all)", file=out)
        return
    if "looks_like" in entry:  # (a .seg.nrrd with several layers prints its own lines)
        print(f"  values   {_values_text(entry)}", file=out)
    if "labels" in entry:
        labels = entry["labels"]
        shown = list(labels.items()) if verbose else list(labels.items())[:20]
        for k, v in shown:
            print(f"    {k:>8}: {v} voxels", file=out)
        if len(shown) < len(labels):
            print(f"    ... {len(labels) - len(shown)} more (--verbose lists all)", file=out)


# --- repair -----------------------------------------------------------------------------------


def _versions():
    import numba

    import wellcomposed as wc

    return {"wellcomposed": wc.__version__, "numpy": np.__version__, "numba": numba.__version__,
            "python": sys.version.split()[0]}


def _same_file(a, b):
    a, b = os.path.abspath(a.rstrip("/\\")), os.path.abspath(b.rstrip("/\\"))
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _plan(args):
    """Validate the paths; return a list of (input, output, changed) before anything runs."""
    from .io import detect_format

    if len(args.paths) < 2:
        raise CliError("repair needs an input and an output: wellcomposed repair IN OUT "
                       "(or IN1 IN2 ... OUTDIR).")
    inputs, target = args.paths[:-1], args.paths[-1]
    if len(inputs) == 1:
        tasks = [(inputs[0], target, args.changed)]
        detect_format(target)
        if args.changed is not None:
            detect_format(args.changed)
    else:
        for what, directory in (("OUT", target), ("--changed", args.changed)):
            if directory is None:
                continue
            if os.path.exists(directory) and not os.path.isdir(directory):
                raise CliError(f"with several inputs {what} must be a directory; {directory!r} "
                               f"is a file.")
            if directory.rstrip("/\\").lower().endswith(".zarr") or (
                not os.path.exists(directory)
                and any(directory.lower().endswith(e) for e in
                        (".nii", ".nii.gz", ".nrrd", ".tif", ".tiff", ".npy"))
            ):
                raise CliError(f"with several inputs {what} must be a directory; {directory!r} "
                               f"looks like a file name.")
        tasks, seen = [], {}
        for path in inputs:
            name = os.path.basename(path.rstrip("/\\"))
            if name in seen:
                raise CliError(f"two inputs have the same file name {name!r} ({seen[name]} and "
                               f"{path}); their outputs in {target} would collide.")
            seen[name] = path
            changed = os.path.join(args.changed, name) if args.changed is not None else None
            tasks.append((path, os.path.join(target, name), changed))
    outputs = [(o, "OUT") for _, o, _ in tasks] + [(c, "--changed") for _, _, c in tasks if c]
    if args.report is not None:
        outputs.append((args.report, "--report"))
    problems, unwritable = [], set()
    all_outputs = [o for o, _ in outputs]
    for out_path, what in outputs:
        for in_path in inputs:
            if _same_file(in_path, out_path):
                problems.append(f"{what} {out_path} is the input {in_path}; the input is never "
                                f"overwritten: choose another output path.")
        if all_outputs.count(out_path) > 1:
            problems.append(f"{out_path} is given for two outputs; choose distinct paths.")
        if what == "--report" and os.path.isdir(out_path):
            problems.append(f"--report {out_path} is a directory; give a file name, e.g. "
                            f"{os.path.join(out_path, 'report.json')}.")
        elif os.path.lexists(out_path) and not args.force:
            problems.append(f"{out_path} exists; pass --force to overwrite it.")
        problem = _unwritable(out_path, what, make_parents=len(inputs) > 1 and what != "--report")
        where = os.path.dirname(os.path.abspath(out_path))
        if problem and where not in unwritable:  # one problem per directory
            unwritable.add(where)
            problems.append(problem)
    if problems:
        raise CliError(problems[0] if len(problems) == 1 else
                       problems[0] + f" (and {len(problems) - 1} more problem(s))")
    return tasks


def _full_order(order, values, src):
    """The importance order used: ``--order``'s labels first, then the others in the default
    order (non-zero labels ascending, then 0). Unknown labels are an error naming them."""
    from ._labels import order_values

    _known(order, values, src, "--order")
    return [_py(v) for v in order_values(values, order, values.dtype)]


def _known(listed, values, src, flag):
    """CliError naming the labels of ``listed`` (--order, --lock) that ``src`` does not hold
    (the one message: :func:`wellcomposed._labels.absent_labels_message`)."""
    from ._labels import absent_labels_message

    message = absent_labels_message(listed, values, what=flag, where=src)
    if message is not None:
        raise CliError(message)


def _mode_text(mode, counts, order):
    if mode == "binary":
        return "binary"
    n = len(counts.labels)
    text = f"labels ({n})"
    if order is not None:
        listed = ",".join(map(str, order))
        text = f"labels ({n}, order {listed}{',...' if len(order) < n else ''})"
    return text


def _queue_text(mode):
    """Label of the repair queue's counts (``RepairStats.found`` ...): per-label sums for labels
    (a configuration is queued once per label it is critical for), not the count."""
    return "queue (summed over labels): " if mode == "labels" else "queue: "


def _per_label_lines(before, after, changed):
    lines = ["\n  per label (a configuration can be critical for several labels):"]
    for k, c in before.labels.items():
        a = after.labels.get(k, {"c1": 0, "c2": 0})
        ch = changed.get(str(k), {"gained": 0, "lost": 0})
        lines.append(f"\n  label {k}: C1 {c['c1']}, C2 {c['c2']} -> C1 {a['c1']}, C2 {a['c2']};"
                     f" voxels {c['voxels']} +{ch['gained']} -{ch['lost']}")
    return "".join(lines)


def _unwritable(path, what, make_parents=False):
    """Why ``path`` cannot be written (its directory is missing or not writable), or None.

    Checked before any work starts, by really creating (and removing) a file there: correct for
    root, ACLs and read-only mounts. ``make_parents``: the directory itself may be created (an
    OUTDIR), so its first existing ancestor must be writable.
    """
    import tempfile

    directory = os.path.dirname(os.path.abspath(path.rstrip("/\\") or path))
    if make_parents:
        directory = os.path.abspath(path)
        while not os.path.exists(directory):
            directory = os.path.dirname(directory)
        if not os.path.isdir(directory):
            return f"{what} {path}: {directory} is not a directory; choose another path."
    elif not os.path.isdir(directory):
        return (f"{what} {path}: the directory {directory} does not exist; create it first "
                f"(mkdir -p {directory}).")
    try:
        fd, probe = tempfile.mkstemp(prefix=".wellcomposed-probe-", dir=directory)
    except OSError as exc:
        return (f"{what} {path}: cannot write in {directory} ({exc.strerror or exc}); choose "
                f"another output path or fix its permissions.")
    os.close(fd)
    os.remove(probe)
    return None


def _changed_per_label(before, after, changed):
    lost = _voxel_counts(before[changed]) if changed.any() else {}
    gained = _voxel_counts(after[changed]) if changed.any() else {}
    labels = sorted(set(lost) | set(gained))
    return {str(k): {"gained": gained.get(k, 0), "lost": lost.get(k, 0)} for k in labels}


def _label_names(src):
    """{value: name} from the label table beside ``src`` (empty if none or unreadable)."""
    from .labeltable import find_label_table, read_label_table

    try:
        path = find_label_table(src)
        return read_label_table(path).names if path else {}
    except (OSError, ValueError):
        return {}


def _world_affine(vol, ndim):
    """The voxel-to-RAS (mm) 4x4 matrix of a 3D input with an orientation, else None."""
    from .io import voxel_to_ras

    return voxel_to_ras(vol, spacing=False) if ndim == 3 else None


def _breaks_json(breaks, names, affine=None):
    """The report's ``topology_breaks``: per label its count, voxel index triples (and mm)."""
    out = {}
    for label in sorted(breaks, key=_py):
        idx = np.asarray(breaks[label], np.int64).reshape(len(breaks[label]), -1)
        e = {"count": int(len(idx))}
        name = names.get(_py(label)) if not isinstance(label, (bool, np.bool_)) else None
        if name is not None:
            e["name"] = name
        e["voxels"] = idx.tolist()
        if affine is not None and idx.shape[1] == 3:
            world = idx @ affine[:3, :3].T + affine[:3, 3]
            e["world_mm"] = np.round(world, 4).tolist()
        out[str(_py(label))] = e
    return out


def _breaks_text(breaks, names, n=4, unchecked=()):
    """``"2 labels split (not fixed): 24 CSF, 1003 ctx-lh-parcel003"`` / ``"no label split"``.

    ``breaks``: ``stats.topology_breaks``, the labels left split or with a new cavity;
    ``unchecked``: ``stats.topology_unchecked``, those of them too big to check, which *may* be
    split (said so apart). Empty ``breaks``: no label was split.
    """
    from ._labels import splits_summary

    if not breaks:
        return "no label split"

    def title(label):
        v = _py(label)
        name = names.get(v) if not isinstance(v, bool) else None
        return f"{v} {name}" if name else f"{v}"

    return splits_summary(breaks, unchecked, title=title, n=n, by_count=False)


def _repair_file(task):
    """Repair one file (runs in a worker process with --jobs); never raises for bad input.

    Returns a dict: ``ok``, ``summary`` (one line), ``entry`` (report entry), ``error``.
    """
    import wellcomposed as wc

    from .io import Staging, VolumeError, stage_volume

    src, dst, changed_path = task["input"], task["output"], task["changed"]
    entry = {"input": src, "output": dst, "changed_mask": changed_path}
    try:
        t0 = time.perf_counter()
        if src.lower().endswith(".seg.nrrd") and dst.lower().endswith(".seg.nrrd"):
            from .io_slicer import cli_repair_file  # 3D Slicer segmentation: every layer

            return cli_repair_file(task, entry, t0)
        if _use_chunked(task):
            return _repair_file_chunked(task, entry, t0)
        vol, data, thresholded, value_counts = _load(src, task["volume"], task["threshold"],
                                                     task["mode"])
        if value_counts is None:
            value_counts = _value_counts(data)
        mode = task["mode"]
        if mode is None:
            mode = ("labels" if task["order"] is not None or task["lock"]
                    or not _is_binary(data, value_counts) else "binary")
        order = None
        if mode == "labels" and task["order"] is not None:
            order = _full_order(task["order"], value_counts[0], src)
        if mode == "labels" and task["lock"]:
            _known(task["lock"], value_counts[0], src, "--lock")
        before = Counts(data, value_counts)
        progress, bar = _volume_progress(task, data, src)
        if mode == "binary":
            if task["lock"]:
                raise ValueError("--lock applies to the multi-label repair; drop --binary")
            result = wc.repair(data, seed=task["seed"], method=task["method"],
                               direction=task["direction"],
                               preserve_topology=task["preserve_topology"],
                               keep_topology=task["keep_topology"],
                               min_component=task["min_component"],
                               topology=task["topology"], progress=progress)
        else:
            if task["direction"] is not None:
                raise CliError("--direction applies to the binary repair (a multi-label repair "
                               "grows the first label of --order and shrinks the last); drop "
                               "--direction or pass --binary")
            result = wc.repair_labels(data, order=order, seed=task["seed"],
                                      method=task["method"], locked=task["lock"] or (),
                                      preserve_topology=task["preserve_topology"],
                                      keep_topology=task["keep_topology"],
                                      min_component=task["min_component"],
                                      topology=task["topology"], progress=progress)
        if bar is not None:
            bar.close()
        image = result.image
        out_dtype = task["dtype"] if task["dtype"] is not None else vol.data.dtype
        if thresholded or image.dtype != out_dtype:
            from .io import _fit

            image = _fit(image if image.dtype != np.bool_ else image.astype(np.uint8),
                         out_dtype, dst)
        after = Counts(result.image)
        with Staging() as outputs:
            outputs.add(stage_volume(dst, image, like=vol, force=task["force"]))
            if changed_path is not None:
                outputs.add(stage_volume(changed_path, result.changed.astype(np.uint8),
                                         like=vol, force=task["force"]))
        stats = result.stats
        seconds = time.perf_counter() - t0
        names = _label_names(src)  # label table beside the input (issue 10.5): names in reports
        entry.update({
            "status": "ok",
            "mode": mode,
            "thresholded": task["threshold"] if thresholded else None,
            "volume": task["volume"],
            "shape": list(data.shape),
            "dtype": str(vol.data.dtype),
            "output_dtype": str(image.dtype),
            "method": stats.method,
            "direction": task["direction"],
            "preserve_topology": task["preserve_topology"],
            "keep_topology": task["keep_topology"],
            "min_component": task["min_component"],
            "seed": stats.seed,
            "order": list(stats.order) if stats.order is not None else None,
            "locked": list(task["lock"]) if task["lock"] else [],
            "seconds": round(seconds, 4),
            "repair_seconds": round(stats.seconds, 4),
            "critical": {"input": before.json(), "output": after.json()},
            "input_counts": _json_counts(before.labels, names),
            "output_counts": _json_counts(after.labels, names),
            "changed": int(stats.changed),
            "changed_per_label": _json_counts(
                _changed_per_label(data, result.image, result.changed), names),
            "cases": dict(stats.cases),
            "found": stats.found,
            "created": stats.created,
            "eliminated": stats.eliminated,
            "pops": stats.pops,
            "removals": stats.removals,
            "moves": stats.moves,
            "pruned": stats.pruned,
            "undone_components": stats.undone_components,
            "restored_voxels": stats.restored_voxels,
        })
        split = ""
        if task["keep_topology"]:
            entry.update({
                "topology_breaks": _breaks_json(stats.topology_breaks, names,
                                                _world_affine(vol, data.ndim)),
                "topology_unchecked": [_py(v) for v in stats.topology_unchecked],
                "unsafe": stats.unsafe,
                "demotions": stats.demotions,
            })
            split = ", " + _breaks_text(stats.topology_breaks, names,
                                        unchecked=stats.topology_unchecked)
        if stats.topology is not None:
            entry["topology"] = {when: {str(k): v for k, v in table.items()}
                                 for when, table in stats.topology.items()}
        summary = (f"{src} -> {dst}: {_mode_text(mode, before, task['order'])}, "
                   f"{before.total} critical -> {after.total}, {stats.changed} voxels changed, "
                   f"seed {stats.seed}, {seconds:.2f} s{split}{_worst_text(before, names=names)}")
        if task["verbose"]:
            cases = ", ".join(f"{k} {v}" for k, v in stats.cases.items())
            summary += (f"\n  {before.text()} -> {after.text()}"
                        f"\n  cases: {cases}\n  {_queue_text(mode)}found {stats.found}, created "
                        f"{stats.created}, eliminated {stats.eliminated}, pops {stats.pops}, "
                        f"removals {stats.removals}")
            if stats.order is not None:
                summary += f"\n  order {','.join(map(str, stats.order))}"
            summary += _per_label_lines(before, after, entry["changed_per_label"])
        return {"ok": True, "summary": summary, "entry": entry, "error": None}
    except (CliError, VolumeError, ValueError, TypeError, MemoryError) as exc:
        message = str(exc) if not isinstance(exc, MemoryError) else f"not enough memory for {src}"
        if not isinstance(exc, CliError) and src not in message:
            message = f"{src}: {message}"
        entry.update({"status": "error", "error": message})
        return {"ok": False, "summary": None, "entry": entry, "error": message}


# --- chunked (dask) repair of zarr volumes ----------------------------------------------------

#: estimated peak memory of the in-memory repair per voxel, on top of the input itself (masks,
#: queues, the output and its counts); decides when a zarr input is streamed instead
_BYTES_PER_VOXEL = 16

#: method names the chunked path accepts (their changes are monotone)
_CHUNKED_METHODS = ("paper", "greedy")

#: the tasks of wellcomposed.chunked that repair or write one block / window
_CHUNK_TASKS = ("_phase1_task", "_refill_task", "_window_task", "_flush_task")


def _available_memory():
    """Available physical memory in bytes (os.sysconf), or None when unknown."""
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return None


def _default_max_memory():
    avail = _available_memory()
    return avail // 2 if avail else 4 << 30


def _is_zarr_path(path):
    return os.fspath(path).rstrip("/\\").lower().endswith(".zarr")


def _open_zarr(path):
    """The zarr array of ``path`` without reading it: (array, key in its group, group attrs)."""
    import zarr

    from .io import VolumeError, zarr_array

    if not os.path.exists(path):
        raise VolumeError(f"no such file: {path!r}; check the path.")
    if not os.path.isdir(path):
        raise VolumeError(f"{path!r} is not a zarr directory.")
    try:
        node = zarr.open(path, mode="r")
    except Exception as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VolumeError(f"cannot read {path!r} as zarr: {reason}.") from None
    return zarr_array(node, path)


def _use_chunked(task):
    """Whether this file goes through the chunked path (--chunks, or a big zarr input)."""
    if task.get("chunks"):
        return True
    if not (_is_zarr_path(task["input"]) and _is_zarr_path(task["output"])):
        return False
    if not os.path.isdir(task["input"]):
        return False
    try:
        node, _, _ = _open_zarr(task["input"])
    except ValueError:
        return False  # the in-memory path reports the problem
    shape = tuple(node.shape)
    if len(shape) == 4:
        shape = shape[1:]
    voxels = int(np.prod(shape))
    need = voxels * (_BYTES_PER_VOXEL + node.dtype.itemsize)
    return need > task["max_memory"]


def _block_values(block, check_float):
    """Distinct values of one block (and whether a float block is finite and integral)."""
    block = np.asarray(block)
    if check_float and block.dtype.kind == "f" and float_problem(block) is not None:
        return np.empty(0, block.dtype), False
    if block.dtype.kind in "iu" and block.dtype.itemsize == 1:
        counts = np.bincount(block.reshape(-1).view(np.uint8), minlength=256)
        vals = np.flatnonzero(counts).astype(np.uint8).view(block.dtype)
        return np.sort(vals), True
    return np.unique(block), True


def _block_census(vol, ext, check_float):
    """One block of the chunked census: (its distinct values, float ok, counts).

    ``vol`` is the block ``ext`` plus a one-voxel halo on its high side where a next block
    exists. Counted: the squares and cubes whose origin lies in the block itself, so every
    configuration is counted once whatever the blocks: all those of ``vol``, minus the C1 squares
    lying in a halo plane (they belong to the next block along that axis).
    Counts: ({label: [c1, c2, voxels]}, distinct c1, distinct c2).
    """
    from .chunked import _label_census_block

    vol = np.asarray(vol)
    own = vol[tuple(slice(0, e) for e in ext)]
    values, ok = _block_values(own, check_float)
    if not ok:
        return values, False, ({}, 0, 0)
    if vol.dtype.kind == "f":
        vol = vol.astype(np.int64)
    crit, c1, c2 = _label_census_block(vol, ext)  # the one chunked count (distinct + per label)
    table = {_py(k): [c[0], c[1], 0] for k, c in crit.items()}
    for k, n in _voxel_counts(own).items():
        table.setdefault(k, [0, 0, 0])[2] = n
    return values, True, (table, c1, c2)


def _chunked_census(dask, x3, grid, check_float):
    """Run :func:`_block_census` over the blocks ``grid`` of the 3D dask array ``x3``."""
    from . import chunked

    return dask.compute(*chunked._label_census_tasks(dask, x3, grid, _block_census, check_float))


def _merge_counts(parts):
    """Counts of the whole image from the blocks' counts."""
    table, c1, c2 = {}, 0, 0
    for t, a, b in parts:
        c1, c2 = c1 + a, c2 + b
        for k, (p, q, v) in t.items():
            row = table.setdefault(k, [0, 0, 0])
            row[0] += p
            row[1] += q
            row[2] += v
    labels = {k: {"c1": r[0], "c2": r[1], "voxels": r[2]}
              for k, r in sorted(table.items(), key=lambda kv: kv[0])}
    return Counts.from_parts(c1, c2, labels)


def _default_blocks(chunks, shape):
    """The input's chunks if they make sensible blocks, else 256 per axis (clipped)."""
    good = all(c >= min(64, n) for c, n in zip(chunks, shape)) and int(np.prod(chunks)) <= 2 << 24
    return tuple(int(c) for c in chunks) if good else tuple(min(256, n) for n in shape)


class _ChunkProgress:
    """A tqdm bar counting the chunk tasks of the chunked repair (dask local schedulers)."""

    def __init__(self, desc):
        from dask.callbacks import Callback
        from tqdm import tqdm

        bar = tqdm(total=0, file=sys.stderr, unit="chunk", desc=desc, leave=False)
        self.bar = bar

        def ours(key):
            name = key[0] if isinstance(key, tuple) else key
            return isinstance(name, str) and name.split("-")[0] in _CHUNK_TASKS

        class _Cb(Callback):
            def _start(self, dsk):
                n = sum(1 for k in dsk if ours(k))
                if n:
                    bar.total += n
                    bar.refresh()

            def _posttask(self, key, result, dsk, state, id):
                if ours(key):
                    bar.update(1)

        self.callback = _Cb()

    def __enter__(self):
        self.callback.__enter__()
        return self

    def __exit__(self, *exc):
        self.callback.__exit__(*exc)
        self.bar.close()


def _create_zarr_like(tmp, node, key, group_attrs, shape, chunks, dtype, ndim):
    """An empty zarr array at ``tmp`` like the input ``node`` (attrs, format, compressors)."""
    import zarr

    fmt = node.metadata.zarr_format
    attrs = dict(node.attrs)
    sp = attrs.get("spacing")
    if isinstance(sp, (list, tuple)) and len(sp) != ndim:
        if len(sp) == ndim + 1:
            attrs["spacing"] = list(sp[1:])  # --volume: the volume axis (0) is dropped
        else:
            attrs.pop("spacing")
    if key is None:
        store, name = tmp, None
    else:
        group = zarr.open_group(tmp, mode="w", zarr_format=fmt)
        group.attrs.update(group_attrs or {})
        store, name = group.store, key
    kwargs = dict(store=store, name=name, shape=shape, dtype=dtype, chunks=chunks,
                  zarr_format=fmt, attributes=attrs, fill_value=0, overwrite=True)
    try:
        return zarr.create_array(compressors=node.compressors, **kwargs)
    except Exception:  # a codec that does not carry over: zarr's default
        return zarr.create_array(**kwargs)


def _repair_file_chunked(task, entry, t0):
    """The chunked path of :func:`_repair_file` (zarr in, zarr out); returns its result dict."""
    import dask
    import dask.array as da

    from . import chunked
    from .io import Staged, Staging, _tmp_target

    src, dst, changed_path = task["input"], task["output"], task["changed"]
    if task["method"] not in _CHUNKED_METHODS:
        raise CliError(
            f"--method {task['method']} is not supported by the chunked repair (--chunks, or a "
            f"zarr input larger than --max-memory): use {' or '.join(_CHUNKED_METHODS)}, or "
            f"repair in memory with a larger --max-memory.")
    for flag, key in (("--topology", "topology"), ("--direction", "direction"),
                      ("--preserve-topology", "preserve_topology"),
                      ("--min-component", "min_component")):
        if task[key] not in (None, False):
            raise CliError(f"{flag} needs the whole volume in memory; it is not available with "
                           f"the chunked repair (--chunks, or a zarr input larger than "
                           f"--max-memory).")
    for what, path in (("input", src), ("output", dst), ("--changed", changed_path)):
        if path is not None and not _is_zarr_path(path):
            raise CliError(f"--chunks needs zarr input and output (IN.zarr OUT.zarr); the {what} "
                           f"{path} is not a .zarr directory.")
    node, key, group_attrs = _open_zarr(src)
    x = da.from_zarr(node)
    in_chunks = tuple(node.chunks)
    volume = task["volume"]
    if x.ndim == 4:
        if volume is None:
            raise CliError(f"{src} is 4D (shape {x.shape}, {x.shape[0]} volumes along axis 0); "
                           f"pick one with --volume N (0..{x.shape[0] - 1}).")
        if not -x.shape[0] <= volume < x.shape[0]:
            raise CliError(f"--volume {volume} is out of range: {src} holds {x.shape[0]} "
                           f"volumes (0..{x.shape[0] - 1}).")
        x, in_chunks = x[volume], in_chunks[1:]
    elif volume is not None:
        raise CliError(f"--volume applies to 4D data; {src} has shape {x.shape}.")
    if x.ndim not in (2, 3):
        raise CliError(f"{src} has {x.ndim} dimensions (shape {x.shape}); expected a 2D image or "
                       f"a 3D volume.")
    in_dtype = x.dtype
    if in_dtype.kind not in "biuf":
        raise CliError(f"{src} has dtype {in_dtype}; expected booleans, integers or floats.")
    thresholded = task["threshold"] is not None
    if thresholded:
        x = x > task["threshold"]
    ndim = x.ndim
    shape = tuple(int(n) for n in x.shape)
    blocks = task["chunks"]
    if blocks is None:
        blocks = _default_blocks(in_chunks, shape)
    elif len(blocks) == 1:
        blocks = blocks * ndim
    elif len(blocks) != ndim:
        blocks = blocks[-ndim:] if len(blocks) > ndim else None
        if blocks is None:
            raise CliError(f"--chunks needs 1 or {ndim} values for {src} (shape {shape}).")
    blocks = tuple(min(b, n) for b, n in zip(blocks, shape))
    x = x.rechunk(blocks)
    x3 = x if ndim == 3 else x[None]
    grid = chunked._block_grid(x3, blocks if ndim == 3 else (1,) + blocks)
    store_chunks = grid if ndim == 3 else grid[1:]

    # one read of the input (blocks and a one-voxel halo): its values decide binary / labels,
    # the new value and the order; its critical configurations are counted on the way
    found = _chunked_census(dask, x3, grid, not thresholded)
    if not all(ok for _, ok, _ in found):
        raise CliError(f"{src} has non-integral or non-finite float values, not labels; binarize "
                       f"it with --threshold T (foreground: value > T), e.g. --threshold 0.5.")
    values = np.unique(np.concatenate([v for v, _, _ in found])) if found else np.empty(0)
    before = _merge_counts([c for _, _, c in found])
    mode = task["mode"]
    if mode is None:
        binary = x.dtype == np.bool_ or len(values) <= 1 or (len(values) == 2 and values[0] == 0)
        mode = ("labels" if task["order"] is not None or task["lock"] or not binary
                else "binary")
    if mode == "binary" and task["lock"]:
        raise ValueError("--lock applies to the multi-label repair; drop --binary")
    if task["lock"]:
        _known(task["lock"], values, src, "--lock")
    out_dtype = np.dtype(task["dtype"]) if task["dtype"] is not None else in_dtype
    nonzero = [v.item() for v in values if v != 0]
    if mode == "binary":
        value = True if x.dtype == np.bool_ else (nonzero[0] if len(nonzero) == 1 else 1)
        written = list(values) + [value]
    else:
        value = None
        order = tuple(_full_order(task["order"], values, src)) if task["order"] is not None \
            else (tuple(nonzero) + tuple(v.item() for v in values if v == 0))
        written = list(values)
    if written and out_dtype != x.dtype:
        from .io import _fit

        _fit(np.asarray(written), out_dtype, dst)

    with Staging() as outputs:
        tmp = outputs.add(Staged(_tmp_target(dst, "zarr"), dst, "zarr", task["force"])).tmp
        z = _create_zarr_like(tmp, node, key, group_attrs, shape, store_chunks, out_dtype, ndim)
        kwargs = dict(chunks=grid, seed=task["seed"], method=task["method"], store=z,
                      keep_topology=bool(task["keep_topology"]), return_info=True)
        with (_ChunkProgress(os.path.basename(src.rstrip("/\\"))) if task.get("progress")
              else contextlib.nullcontext()):
            if mode == "binary":
                _, info = chunked.repair_chunked(x, value=value, **kwargs)
            else:
                _, info = chunked.repair_labels_chunked(
                    x, order=order, locked=task["lock"] or (), **kwargs)
        repair_seconds = info.seconds_phase1 + info.seconds_seams
        y = da.from_zarr(z)
        y3 = y if ndim == 3 else y[None]
        after = _merge_counts([c for _, _, c in _chunked_census(dask, y3, grid, False)])
        if changed_path is not None:
            ctmp = outputs.add(Staged(_tmp_target(changed_path, "zarr"), changed_path, "zarr",
                                      task["force"])).tmp
            diff = ((y != 0) != (x != 0)) if mode == "binary" else (y != x.astype(y.dtype))
            cz = _create_zarr_like(ctmp, node, key, group_attrs, shape, store_chunks,
                                   np.uint8, ndim)
            da.store(diff.astype(np.uint8).rechunk(store_chunks), cz, lock=False)
    seconds = time.perf_counter() - t0
    changed = info.changed_phase1 + info.changed_seams
    chunk_info = {
        "chunks": list(info.chunks if ndim == 3 else info.chunks[1:]),
        "blocks": int(np.prod(chunked._nblocks(x3.shape, info.chunks))),
        "halo": info.halo,
        "found_seams": info.found_seams,
        "rounds": info.rounds,
        "windows": {str(k): v for k, v in sorted(info.windows.items())},
        "changed_phase1": info.changed_phase1,
        "changed_seams": info.changed_seams,
        "max_window_voxels": info.max_window_voxels,
        "seconds_phase1": round(info.seconds_phase1, 4),
        "seconds_seams": round(info.seconds_seams, 4),
    }
    entry.update({
        "status": "ok",
        "mode": mode,
        "thresholded": task["threshold"] if thresholded else None,
        "volume": volume,
        "shape": list(shape),
        "dtype": str(in_dtype),
        "output_dtype": str(out_dtype),
        "method": task["method"],
        "seed": info.seed,
        "order": list(order) if mode == "labels" else None,
        "locked": list(task["lock"]) if task["lock"] else [],
        "seconds": round(seconds, 4),
        "repair_seconds": round(repair_seconds, 4),
        "changed": int(changed),
        "critical": {"input": before.json(), "output": after.json()},
        "input_counts": _json_counts(before.labels),
        "output_counts": _json_counts(after.labels),
        "chunked": chunk_info,
    })
    split = ""
    if task["keep_topology"]:  # (topo) the chunked keep_topology report
        entry.update({"keep_topology": True, "unsafe": info.unsafe,
                      "topology_breaks": _breaks_json(info.topology_breaks, {}),
                      "inner_face_changes": _breaks_json(info.inner_face_changes, {})})
        split = (", " + _breaks_text(info.topology_breaks, {})
                 + f", {len(info.inner_face_changes)} label(s) changed on block faces unchecked")
    summary = (f"{src} -> {dst}: {_mode_text(mode, before, task['order'])}, chunked "
               f"{'x'.join(map(str, chunk_info['chunks']))} ({chunk_info['blocks']} blocks), "
               f"{before.total} critical -> {after.total}, {changed} voxels changed, seed "
               f"{info.seed}, {seconds:.2f} s{split}{_worst_text(before)}")
    if task["verbose"]:
        summary += (f"\n  {before.text()} -> {after.text()}"
                    f"\n  phase 1 {info.seconds_phase1:.2f} s ({info.changed_phase1} changed), "
                    f"{info.found_seams} seam configurations"
                    f"{' (summed over labels)' if mode == 'labels' else ''} -> 0 in "
                    f"{info.rounds} round(s) "
                    f"{info.seconds_seams:.2f} s ({info.changed_seams} changed), windows "
                    f"{chunk_info['windows']}")
        if mode == "labels":
            summary += f"\n  order {','.join(map(str, order))}"
        summary += _per_label_lines(before, after, {})
    return {"ok": True, "summary": summary, "entry": entry, "error": None}


# volumes from this size on get a progress bar (when stderr is a terminal)
_BIG_VOLUME = 1 << 26


def _volume_progress(task, data, src):
    """(callback, bar) showing queue pops of one long repair; (None, None) when not wanted."""
    if not task.get("progress") or data.size < _BIG_VOLUME:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=0, file=sys.stderr, unit="pop", desc=os.path.basename(src), leave=False)

    def progress(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    return progress, bar


def _warm_up():
    """Compile (or load from numba's cache) the kernels once before forking workers."""
    import wellcomposed as wc

    tiny = np.zeros((3, 3, 3), np.uint8)
    tiny[0, 0, 0] = tiny[1, 1, 1] = 1
    wc.repair(tiny, seed=0)
    tiny[2, 2, 2] = 2
    wc.repair_labels(tiny, seed=0)
    wc.count_critical_labels(tiny)


def _check_method_options(args):
    """One clear error for method options that do not go together."""
    one_sided = args.method in ("paper", "greedy")
    if args.preserve_topology and args.method not in ("greedy", "minimal"):
        raise CliError(f"--preserve-topology applies to --method greedy or minimal; received "
                       f"--method {args.method}.")
    if getattr(args, "keep_topology", False) and args.method == "exact":
        raise CliError("--keep-topology applies to --method paper, greedy or minimal; received "
                       "--method exact (drop --keep-topology or pick another method).")
    if args.direction == "both" and one_sided:
        raise CliError(f"--method {args.method} changes voxels one way only (--direction grow "
                       f"or shrink); use --method minimal or exact to change them both ways.")
    if args.lock and args.method == "exact":
        raise CliError("--method exact does not support --lock; use --method paper, greedy or "
                       "minimal with --lock.")
    if args.direction in ("grow", "shrink") and args.method == "minimal":
        raise CliError("--method minimal changes voxels both ways; drop --direction, or use "
                       "--method greedy for a one-way repair.")


def _cmd_repair(args, out, err):
    _check_method_options(args)
    from .io_slicer import cli_order_check  # segment names in --order/--lock: .seg.nrrd only

    cli_order_check(args)
    tasks = _plan(args)
    n = len(tasks)
    if args.chunks is not None:
        bad = [p for t in tasks for p in t if p is not None and not _is_zarr_path(p)]
        if bad:
            raise CliError(f"--chunks needs zarr input and output (IN.zarr OUT.zarr); {bad[0]} "
                           f"is not a .zarr directory.")
    max_memory = args.max_memory if args.max_memory is not None else _default_max_memory()
    if n > 1:
        for directory in {os.path.dirname(t[1]) for t in tasks} | (
                {os.path.dirname(t[2]) for t in tasks} if args.changed else set()):
            os.makedirs(directory, exist_ok=True)
    payloads = [
        {"input": i, "output": o, "changed": c, "volume": args.volume,
         "threshold": args.threshold, "mode": args.mode, "order": args.order,
         "lock": args.lock, "topology": args.topology, "direction": args.direction,
         "preserve_topology": args.preserve_topology, "keep_topology": args.keep_topology,
         "min_component": args.min_component,
         "seed": args.seed, "method": args.method, "dtype": args.dtype, "force": args.force,
         "verbose": args.verbose, "chunks": args.chunks, "max_memory": max_memory,
         # one big file in a terminal: a bar fed by the core's progress callback
         "progress": (n == 1 and not args.quiet and hasattr(err, "isatty") and err.isatty())}
        for i, o, c in tasks
    ]
    jobs = args.jobs or os.cpu_count() or 1
    jobs = max(1, min(jobs, n))
    show_bar = n > 1 and not args.quiet and hasattr(err, "isatty") and err.isatty()
    bar = None
    if show_bar:
        from tqdm import tqdm

        bar = tqdm(total=n, file=err, unit="file", desc="repair")

    def emit(line):
        if bar is not None:
            bar.write(line, file=out)
        else:
            print(line, file=out)

    results = [None] * n

    def handle(k, res):
        results[k] = res
        if res["ok"]:
            if not args.quiet:
                emit(res["summary"])
        else:
            if bar is not None:
                bar.write(_error_line(res["error"]), file=err)
            else:
                print(_error_line(res["error"]), file=err)
        if bar is not None:
            bar.update(1)

    try:
        if jobs == 1:
            for k, p in enumerate(payloads):
                handle(k, _repair_file(p))
        else:
            import concurrent.futures as cf

            _warm_up()
            with cf.ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init) as pool:
                futures = {pool.submit(_repair_file_worker, p): k
                           for k, p in enumerate(payloads)}
                try:
                    for fut in cf.as_completed(futures):
                        k = futures[fut]
                        try:
                            res = fut.result()
                        except Exception as exc:  # a worker died (e.g. out of memory)
                            message = f"{payloads[k]['input']}: worker failed: {exc!r}"
                            res = {"ok": False, "summary": None, "error": message,
                                   "entry": {"input": payloads[k]["input"],
                                             "output": payloads[k]["output"],
                                             "status": "error", "error": message}}
                        handle(k, res)
                except BaseException:
                    # stop the workers first (SIGTERM: each removes its temporary files and
                    # exits, committing nothing), then the pool
                    procs = list((getattr(pool, "_processes", None) or {}).values())
                    for proc in procs:
                        try:
                            proc.terminate()
                        except Exception:  # pragma: no cover - already gone
                            pass
                    for proc in procs:
                        proc.join(timeout=30)
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
    finally:
        if bar is not None:
            bar.close()
    failed = sum(1 for r in results if not r["ok"])
    if args.report is not None and failed < n:  # a failed single file writes nothing
        report = {
            "wellcomposed_report": 1,
            "command": "repair",
            "versions": _versions(),
            "method": args.method,
            "direction": args.direction,
            "preserve_topology": args.preserve_topology,
            "keep_topology": args.keep_topology,
            "min_component": args.min_component,
            "seed": args.seed,
            "order": list(args.order) if args.order is not None else None,
            "locked": list(args.lock) if args.lock else [],
            "failed": failed,
            "files": [r["entry"] for r in results],
        }
        _write_json(args.report, report, force=args.force)
    if failed and n > 1 and not args.quiet:
        print(_error_line(f"{failed} of {n} files failed"), file=err)
    return 2 if failed else 0


def _write_json(path, obj, force=False):
    import tempfile

    from .io import _atomic_replace, _default_permissions, _write_error

    directory = os.path.dirname(os.path.abspath(path))
    if os.path.lexists(path) and not force:
        raise CliError(f"{path} exists; pass --force to overwrite it.")
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".tmp-", dir=directory)
    except OSError as exc:
        raise _write_error(path, exc) from None
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2)
            f.write("\n")
        _default_permissions(tmp)
        _atomic_replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        if isinstance(exc, OSError):
            raise _write_error(path, exc, tmp) from None
        raise


def _cmd_mesh(args, out, err):
    from ._cli_mesh import run

    return run(args, out, err)


# --- entry point ------------------------------------------------------------------------------


def main(argv=None) -> int:
    """Run the command line; return the exit status (0, 1, 2; 130 if interrupted)."""
    out, err = sys.stdout, sys.stderr
    parser = _get_parser()
    try:
        args = parser.parse_args(argv)
    except CliError as exc:  # usage errors: one line, status 2
        print(_error_line(exc), file=err)
        return 2
    except SystemExit as exc:  # --help, --version
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    commands = {"check": _cmd_check, "info": _cmd_info, "repair": _cmd_repair, "mesh": _cmd_mesh}
    previous = _catch_sigterm()
    try:
        return commands[args.command](args, out, err)
    except BrokenPipeError:  # `wellcomposed check -v x | head`: the reader has gone, quietly
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:  # pragma: no cover
            pass
        return 141
    except (CliError, ValueError, TypeError, OSError) as exc:
        # io.VolumeError is a ValueError; OSError: permissions, full disk, ...
        message = _os_message(exc) if isinstance(exc, OSError) else str(exc)
        print(_error_line(message), file=err)
        return 2
    except Terminated:
        print(f"{PROG}: terminated (SIGTERM); no partial output left", file=err)
        return 143
    except (ArithmeticError, RuntimeError, MemoryError, LookupError, AssertionError) as exc:
        # a bug of ours: still one line and status 2 (1 would mean "not well-composed")
        print(_error_line(f"internal error {type(exc).__name__}: {exc}; please report it "
                          f"with the command line"), file=err)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=err)
        return 130
    finally:
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
