"""``wellcomposed mesh IN OUT``: the watertight surface of one or several labels.

Registered in :mod:`wellcomposed.cli` by :func:`add_parser` and run by :func:`run`; it reuses
the CLI's loading, error and method-option helpers and :mod:`wellcomposed.io`'s atomic writes.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

EXAMPLES = """\
examples:
  wellcomposed mesh fixed.nii.gz wm.stl --label 3
  wellcomposed mesh seg.nii.gz surf_{name}.ply --repair --seed 1
  wellcomposed mesh aseg.nii.gz {name}.vtk --label Left-Hippocampus --label 53 --repair

formats (by OUT's extension): .stl (binary), .ply (binary), .obj, .off, .vtk, .vtu (meshio).
Vertices are in the image's world coordinates (NIfTI affine, NRRD space directions and origin,
else the voxel spacing), triangles oriented outward. Label names come from --label-table or a
table next to IN (wellcomposed.labeltable: IN's name with .tsv, .txt, _LUT.txt, .lut, .label or
_dseg.tsv; FreeSurfer LUT, ITK-SNAP label descriptions or a BIDS-style TSV).
"""

#: options that only make sense with --repair (dest -> flag)
_REPAIR_ONLY = {"order": "--order", "lock": "--lock", "direction": "--direction",
                "preserve_topology": "--preserve-topology",
                "keep_topology": "--keep-topology", "min_component": "--min-component",
                "seed": "--seed", "mode": "--labels/--binary", "repaired": "--repaired"}


def add_parser(sub, common):
    """Add the ``mesh`` subcommand to the subparsers ``sub`` (``common``: shared options; the
    repair options are :func:`wellcomposed.cli._add_repair_options`, as for ``repair``)."""
    from . import cli

    p = sub.add_parser(
        "mesh", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        help="write the closed surface of labels (STL, PLY, OBJ, OFF, VTK, VTU)",
        description="Write the watertight, outward-oriented triangle surface of one or several "
        "labels of IN (scikit-image marching cubes; one closed 2-manifold per boundary "
        "component). IN must be well-composed for those labels, or pass --repair to repair it "
        "first. One file per label: with several labels OUT needs a {label} or {name} "
        "placeholder. Existing outputs are refused unless --force; writes are atomic.",
        epilog=EXAMPLES,
    )
    p.add_argument("input", metavar="IN", help="input volume")
    p.add_argument("output", metavar="OUT",
                   help="surface file; {label} / {name} are replaced by each label's value / name")
    p.add_argument("--label", "-l", action="append", metavar="L", dest="mesh_labels",
                   help="label value or name from the label table (repeat, or comma-separate); "
                   "default: every non-zero label")
    p.add_argument("--label-table", metavar="FILE",
                   help="label names (FreeSurfer LUT, ITK-SNAP descriptions or TSV); default: a "
                   "table next to IN, if any")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    r = p.add_argument_group("repair first (the options of `wellcomposed repair`)")
    r.add_argument("--repair", action="store_true",
                   help="repair IN (in memory) before meshing; needed when IN is not "
                   "well-composed")
    r.add_argument("--repaired", metavar="IMAGE",
                   help="also write the repaired image (same geometry and dtype as IN)")
    cli._add_repair_options(r, unset=True)
    return p


# --- helpers ---------------------------------------------------------------------------------


def safe_name(name):
    """``name`` made safe for a file name: runs of characters other than letters, digits and
    ``.-_`` become ``_``.

    >>> safe_name("Left Cerebral/White Matter")
    'Left_Cerebral_White_Matter'
    """
    import re

    out = re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).strip("._")
    return out or "unnamed"


def _affine_of(vol, ndim):
    """Voxel-to-RAS 4x4 matrix of a loaded Volume (:func:`wellcomposed.io.voxel_to_ras`;
    None for a 2D image: spacing is used)."""
    from .io import voxel_to_ras

    return voxel_to_ras(vol) if ndim == 3 else None


def _label_values(tokens, present, table, binary, src):
    """The labels asked by --label (values or names), in order, without repeats."""
    from .cli import CliError

    if not tokens:
        return list(present)
    by_name = {}
    for value, name in (table or {}).items():
        by_name.setdefault(str(name).lower(), value)
    out = []
    for token in (t.strip() for chunk in tokens for t in chunk.split(",")):
        if not token:
            continue
        try:
            value = int(token)
        except ValueError:
            value = by_name.get(token.lower())
            if value is None:
                hint = ("; the label table has no such name" if table else
                        "; names need a label table (--label-table FILE or one next to IN)")
                raise CliError(f"--label {token!r} is neither a label value nor a label "
                               f"name{hint}.") from None
        if binary:
            value = present[0] if present and value in (1, present[0]) else value
        if value not in present:
            shown = ", ".join(map(str, present[:12])) + (" ..." if len(present) > 12 else "")
            raise CliError(f"--label {token} is not in {src}; its non-zero labels: "
                           f"{shown or 'none'}.")
        if value not in out:
            out.append(value)
    return out


def _outputs(template, values, names, src):
    from .cli import CliError

    placeholder = "{label}" in template or "{name}" in template
    if len(values) > 1 and not placeholder:
        shown = ", ".join(map(str, values[:8])) + (" ..." if len(values) > 8 else "")
        raise CliError(f"{len(values)} labels to mesh ({shown}) but OUT {template!r} has no "
                       f"{{label}} or {{name}} placeholder; use e.g. surf_{{label}}.stl, or pick "
                       f"one label with --label.")
    return [template.replace("{label}", str(int(v))).replace("{name}", names[v]) for v in values]


def _check_paths(args, outputs):
    from . import cli
    from .mesh import _format_of

    problems = []
    for path in outputs + ([args.repaired] if args.repaired else []):
        if path != args.repaired:
            _format_of(path)  # unknown extension: one clear error before any work
        if cli._same_file(args.input, path):
            problems.append(f"{path} is the input; the input is never overwritten: choose "
                            f"another output path.")
        elif os.path.lexists(path) and not args.force:
            problems.append(f"{path} exists; pass --force to overwrite it.")
        if outputs.count(path) > 1:
            problems.append(f"{path} would be written for several labels (same {{name}}?); use "
                            f"{{label}} in OUT.")
        d = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(d):
            problems.append(f"the output directory {d} does not exist; create it first.")
    if args.repaired:
        from .io import detect_format

        detect_format(args.repaired)
    if problems:
        raise cli.CliError(problems[0] if len(problems) == 1 else
                           problems[0] + f" (and {len(problems) - 1} more problem(s))")


def _critical(data, values):
    """{label: CriticalCounts} of the asked labels that are not well-composed."""
    import wellcomposed as wc

    if data.dtype == np.bool_:
        c = wc.count_critical(data)
        return {True: c} if c.total else {}
    counts = wc.count_critical_labels(data)
    return {v: counts[v] for v in values if v in counts and counts[v].total}


def _repair(args, data):
    """Repair ``data`` like `wellcomposed repair` does; returns the RepairResult."""
    import wellcomposed as wc

    from . import cli

    args.method = args.method or wc.METHODS[0]
    cli._check_method_options(args)
    mode = args.mode
    if mode is None:
        mode = ("labels" if args.order is not None or args.lock or not cli._is_binary(data)
                else "binary")
    common = dict(seed=args.seed, method=args.method, min_component=args.min_component,
                  preserve_topology=bool(args.preserve_topology),
                  keep_topology=bool(args.keep_topology))
    if mode == "binary":
        if args.lock:
            raise cli.CliError("--lock applies to the multi-label repair; drop --binary.")
        return wc.repair(data, direction=args.direction, **common), mode
    if args.direction is not None:
        raise cli.CliError("--direction applies to the binary repair; drop --direction or pass "
                           "--binary.")
    # the same checks as `repair` (cli._full_order / cli._known): labels not in IN are refused
    order = args.order
    from ._labels import label_values

    values = label_values(data)[0] if (order or args.lock) else None
    if order is not None:
        order = tuple(cli._full_order(order, values, args.input))
    if args.lock:
        cli._known(args.lock, values, args.input, "--lock")
    return wc.repair_labels(data, order=order, locked=args.lock or (), **common), mode


# --- the command ------------------------------------------------------------------------------


def run(args, out, err):
    """Run ``wellcomposed mesh``; return the exit status (errors raise CliError/ValueError)."""
    import wellcomposed as wc

    from . import cli
    from .labeltable import find_label_table, read_label_table
    from .mesh import _stage_surface

    t0 = time.perf_counter()
    if not args.repair:
        given = [flag for dest, flag in _REPAIR_ONLY.items()
                 if getattr(args, dest, None) not in (None, False)]
        if args.method is not None:
            given.insert(0, "--method")
        if given:
            raise cli.CliError(f"{given[0]} applies with --repair; add --repair or drop it.")
    from .mesh import _format_of

    _format_of(args.output)
    table_path = args.label_table or find_label_table(args.input)
    table = read_label_table(table_path).names if table_path else {}
    loaded = cli._load(args.input, args.volume, args.threshold)
    vol, data = loaded[0], loaded[1]
    binary = data.dtype == np.bool_
    present = ([True] if data.any() else []) if binary else [
        cli._py(v) for v in np.unique(data) if v != 0]
    if not present:
        raise cli.CliError(f"{args.input} has no non-zero voxels: there is no surface to make.")
    values = _label_values(args.mesh_labels, present, table, binary, args.input)
    names = {v: safe_name(table.get(int(v), int(v))) for v in values}
    outputs = _outputs(args.output, values, names, args.input)
    _check_paths(args, outputs)

    summary = []
    image = data
    if args.repair:
        result, mode = _repair(args, data)
        image = result.image
        stats = result.stats
        split = (", " + cli._breaks_text(stats.topology_breaks, table)
                 if args.keep_topology else "")
        summary.append(f"{args.input}: repaired ({mode}, {stats.method}), {stats.changed} voxels "
                       f"changed, seed {stats.seed}{split}")
    else:
        bad = _critical(data, values)
        if bad and binary:  # one count: foreground and background share the configurations
            c = bad[True]
            parts, more = f"{c.total} critical configurations: C1 {c.c1}, C2 {c.c2}", ""
        elif bad:  # only the asked labels matter: their own (per-label) counts
            parts = "per label: " + "; ".join(f"label {cli._py(k)}: C1 {c.c1}, C2 {c.c2}"
                                              for k, c in list(bad.items())[:4])
            more = f"; {len(bad) - 4} more labels" if len(bad) > 4 else ""
        if bad:
            raise cli.CliError(f"{args.input} is not well-composed ({parts}{more}): its surface "
                               f"would not be a closed 2-manifold; pass --repair to repair it "
                               f"first (with the options of `wellcomposed repair`).")
    affine = _affine_of(vol, data.ndim)
    geometry = ({"affine": affine} if affine is not None
                else {"spacing": tuple(float(s) for s in vol.spacing[: data.ndim])})
    surfs = wc.surfaces(image, values, **geometry)
    from .io import Staging, stage_volume

    with Staging() as staged:
        for v, path in zip(values, outputs):
            staged.add(_stage_surface(path, surfs[v], force=args.force))
        if args.repaired:
            img = image
            if loaded[2]:  # thresholded: write the mask as uint8
                img = image.astype(np.uint8)
            staged.add(stage_volume(args.repaired, img, like=vol, force=args.force))
    seconds = time.perf_counter() - t0
    for v, path in zip(values, outputs):
        s = surfs[v]
        name = f" ({table[int(v)]})" if int(v) in table else ""
        line = (f"{args.input} -> {path}: label {cli._py(v)}{name}, {len(s.faces)} triangles, "
                f"{len(s.vertices)} vertices")
        if args.verbose:
            line += f", Euler characteristic {s.euler}"
        summary.append(line)
    if args.repaired:
        summary.append(f"{args.input} -> {args.repaired}: the repaired image")
    if not args.quiet:
        for line in summary:
            print(line, file=out)
        if args.verbose:
            print(f"  {seconds:.2f} s" + (f", label table {table_path}" if table_path else ""),
                  file=out)
    return 0
