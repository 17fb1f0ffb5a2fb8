"""Label tables beside an image: names and colours of the labels (no Qt, no napari).

Used by the readers (CLI, napari, mesh export) so that a label's name shows wherever its value
does.

Three formats are read, recognised by their content:

- **TSV** with ``index`` and ``name`` columns (BIDS ``dseg.tsv`` style; an optional ``color``
  column holds ``#RRGGBB``);
- **ITK-SNAP label description**: ``IDX R G B A VIS MSH "LABEL"`` (A in [0, 1]);
- **FreeSurfer colour LUT**: ``index name R G B A`` (``FreeSurferColorLUT.txt``; A is ignored,
  the colour is drawn opaque).

:func:`find_label_table` looks beside ``atlas.nii.gz`` for ``atlas.tsv``, ``atlas.txt``,
``atlas_LUT.txt``, ``atlas.lut``, ``atlas.label`` and ``atlas_dseg.tsv``, in that order.
"""

from __future__ import annotations

import os
import re
import shlex
from dataclasses import dataclass, field

__all__ = ["LabelTable", "read_label_table", "find_label_table", "write_label_table", "SUFFIXES"]

SUFFIXES = (".tsv", ".txt", "_LUT.txt", "_lut.txt", ".lut", ".label", "_dseg.tsv")


@dataclass
class LabelTable:
    """``names`` {value: name}, ``colors`` {value: (r, g, b, a) floats in [0, 1]}."""

    names: dict = field(default_factory=dict)
    colors: dict = field(default_factory=dict)
    path: str = ""
    format: str = ""

    def features(self):
        """A ``layer.features`` table: ``index`` and ``name`` columns."""
        index = sorted(self.names)
        return {"index": index, "name": [self.names[i] for i in index]}

    def colormap(self):
        """{value: RGBA} for napari's ``Labels(colormap=...)``; 0 and unknown transparent."""
        cmap = {None: (0.0, 0.0, 0.0, 0.0)}
        for v, c in self.colors.items():
            cmap[v] = (0.0, 0.0, 0.0, 0.0) if v == 0 else tuple(float(x) for x in c)
        return cmap


def _stem(path):
    base = os.fspath(path)
    low = base.lower()
    for ext in (".nii.gz", ".nii", ".zarr", ".nrrd", ".mha", ".mhd"):
        if low.endswith(ext):
            return base[: -len(ext)]
    return os.path.splitext(base)[0]


def find_label_table(image_path):
    """The label table file beside ``image_path``, or None."""
    stem = _stem(image_path)
    for suffix in SUFFIXES:
        p = stem + suffix
        if os.path.isfile(p):
            return p
    return None


def _hex(s):
    s = s.strip().lstrip("#")
    if not re.fullmatch(r"[0-9a-fA-F]{6}([0-9a-fA-F]{2})?", s):
        return None
    rgba = [int(s[i:i + 2], 16) / 255 for i in range(0, len(s), 2)]
    return tuple(rgba + [1.0] * (4 - len(rgba)))


def _read_tsv(lines, path):
    header = [h.strip().lower() for h in lines[0].split("\t")]
    if "index" not in header or "name" not in header:
        raise ValueError(
            f"{path}: a TSV label table needs 'index' and 'name' columns (BIDS dseg.tsv); "
            f"found columns {header}")
    i_idx, i_name = header.index("index"), header.index("name")
    i_col = header.index("color") if "color" in header else None
    names, colors = {}, {}
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.rstrip("\n").split("\t")
        try:
            v = int(float(cells[i_idx]))
        except (ValueError, IndexError):
            raise ValueError(f"{path}, line {n}: expected an integer index, got "
                             f"{cells[i_idx] if i_idx < len(cells) else ''!r}") from None
        names[v] = cells[i_name].strip() if i_name < len(cells) else ""
        if i_col is not None and i_col < len(cells):
            c = _hex(cells[i_col])
            if c is not None:
                colors[v] = c
    return LabelTable(names, colors, os.fspath(path), "tsv")


def _itk_snap_line(text):
    parts = shlex.split(text)
    v = int(parts[0])
    r, g, b = (int(x) for x in parts[1:4])
    a = float(parts[4])
    name = parts[7] if len(parts) > 7 else parts[-1]
    return v, name, (r / 255, g / 255, b / 255, 1.0 if a > 0 else 0.0)


def _freesurfer_line(text):
    parts = text.split()
    v = int(parts[0])
    name = parts[1]
    r, g, b = (int(x) for x in parts[2:5])
    return v, name, (r / 255, g / 255, b / 255, 1.0)


#: line formats of the column tables: format -> (parser, what a line must look like)
_LINE_FORMATS = {
    "itk-snap": (_itk_snap_line, "an ITK-SNAP label line 'IDX R G B A VIS MSH \"LABEL\"'"),
    "freesurfer": (_freesurfer_line, "a FreeSurfer LUT line 'index name R G B A'"),
}


def _read_columns(lines, path):
    names, colors = {}, {}
    fmt = None
    for n, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        kind = "itk-snap" if '"' in text else "freesurfer"  # ITK-SNAP quotes its names
        parse, expected = _LINE_FORMATS[kind]
        try:
            v, name, color = parse(text)
        except (ValueError, IndexError):
            raise ValueError(f"{path}, line {n}: expected {expected}, got {text!r}") from None
        fmt = fmt or kind
        names[v] = name
        colors[v] = color
    if not names:
        raise ValueError(f"{path}: no label found (expected a FreeSurfer LUT, an ITK-SNAP "
                         "label description or a TSV with index and name columns)")
    return LabelTable(names, colors, os.fspath(path), fmt)


def read_label_table(path):
    """Read a label table (format recognised from the content); ``ValueError`` if unreadable.

    Examples
    --------
    >>> import tempfile, os
    >>> d = tempfile.mkdtemp(); p = os.path.join(d, "atlas.tsv")
    >>> _ = open(p, "w").write("index\\tname\\tcolor\\n0\\tbackground\\t#000000\\n17\\thippocampus\\t#dcd814\\n")
    >>> t = read_label_table(p)
    >>> t.names
    {0: 'background', 17: 'hippocampus'}
    >>> t.format
    'tsv'
    """
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.read().splitlines()
    content = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not content:
        raise ValueError(f"{path}: the label table is empty")
    first = content[0]
    if "\t" in first and (re.search(r"\bindex\b", first.lower())
                          or os.fspath(path).lower().endswith(".tsv")):
        return _read_tsv(content, path)  # a .tsv without index / name columns says so
    return _read_columns(lines, path)


def _hex_colour(c):
    return "#" + "".join(f"{int(round(float(x) * 255)):02x}" for x in tuple(c)[:3])


def write_label_table(table, path, *, format="tsv", force=False):
    """Write ``table`` as a BIDS-style TSV (``index name color``) or a FreeSurfer LUT.

    The file is written atomically (a temporary file beside it, then a rename) and an existing
    one is replaced only with ``force=True``.

    Parameters
    ----------
    table : LabelTable
    path : str or path-like
    format : {"tsv", "freesurfer"}, keyword-only
    force : bool, keyword-only
        Replace an existing file (``FileExistsError`` otherwise).

    Examples
    --------
    >>> import tempfile, os
    >>> t = LabelTable({0: "background", 5: "left hippocampus"}, {5: (1.0, 0.5, 0.0, 1.0)})
    >>> p = os.path.join(tempfile.mkdtemp(), "atlas.tsv")
    >>> write_label_table(t, p)
    >>> read_label_table(p).names
    {0: 'background', 5: 'left hippocampus'}
    >>> read_label_table(p).colors[5]
    (1.0, 0.5019607843137255, 0.0, 1.0)
    """
    if format not in ("tsv", "freesurfer"):
        raise ValueError(f"format must be 'tsv' or 'freesurfer', got {format!r}")
    rows = []
    for v in sorted(table.names):
        name = str(table.names[v])
        c = table.colors.get(v, (0.0, 0.0, 0.0, 1.0))
        if format == "tsv":
            if "\t" in name or "\n" in name:
                raise ValueError(f"label {v}: a TSV name cannot hold a tab or a newline: "
                                 f"{name!r}")
            rows.append(f"{v}\t{name}\t{_hex_colour(c)}")
        else:
            if not name or any(ch.isspace() for ch in name):
                raise ValueError(f"label {v}: a FreeSurfer LUT name cannot be empty or hold "
                                 f"spaces: {name!r} (use format='tsv')")
            r, g, b = (int(round(float(x) * 255)) for x in tuple(c)[:3])
            rows.append(f"{v:<6d} {name:<40s} {r:3d} {g:3d} {b:3d} 0")
    head = ["index\tname\tcolor"] if format == "tsv" else ["#No. Label Name R G B A"]
    path = os.fspath(path)
    if os.path.exists(path) and not force:
        raise FileExistsError(f"{path} exists; pass force=True to replace it")
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.tmp-",
                               dir=os.path.dirname(os.path.abspath(path)))
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write("\n".join(head + rows) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
