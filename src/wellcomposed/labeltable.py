"""Label tables: the names of the labels of a segmentation, read from a text file.

Three common formats are recognised from their content:

* **FreeSurfer colour LUT** (``FreeSurferColorLUT.txt`` style): ``index name R G B A`` per line,
  ``#`` comments;
* **ITK-SNAP label description** (``label_descriptions.txt``): ``index R G B A VIS MSH "name"``
  per line, ``#`` comments;
* **TSV** with a header naming an ``index`` and a ``name`` column (the BIDS ``dseg.tsv``), tab
  separated.

:func:`find_label_table` looks for a table next to an image: the image's name with its extension
(``.nii.gz``, ``.nii``, ``.nrrd``, ``.tif``, ``.tiff``, ``.npy``, ``.zarr``) replaced by
``.tsv``, ``.txt``, ``.lut``, ``.ctbl`` or ``.label``, in that order (``seg.nii.gz`` ->
``seg.tsv``, ...).

>>> import os, tempfile
>>> from wellcomposed.labeltable import read_label_table
>>> path = os.path.join(tempfile.mkdtemp(), "seg.txt")
>>> _ = open(path, "w").write("# FreeSurfer LUT\\n0 Unknown 0 0 0 0\\n2 Left-WM 245 245 245 0\\n")
>>> read_label_table(path)
{0: 'Unknown', 2: 'Left-WM'}
"""

from __future__ import annotations

import os
import re
import shlex

__all__ = ["LabelTableError", "read_label_table", "find_label_table", "safe_name"]

#: extensions of a label table next to an image, in the order they are looked for
TABLE_EXTENSIONS = (".tsv", ".txt", ".lut", ".ctbl", ".label")

_IMAGE_EXTENSIONS = (".nii.gz", ".nii", ".nrrd", ".tiff", ".tif", ".npy", ".zarr")


class LabelTableError(ValueError):
    """A label table that cannot be read; the message says which line and why."""


def _int(token):
    try:
        value = float(token)
    except ValueError:
        return None
    return int(value) if value.is_integer() else None


def _read_tsv(lines, path):
    header = [h.strip().lower() for h in lines[0][1].split("\t")]
    if "index" not in header or "name" not in header:
        raise LabelTableError(f"{path}: the TSV header {lines[0][1]!r} has no 'index' and 'name' "
                              f"columns (BIDS dseg.tsv style).")
    i_col, n_col = header.index("index"), header.index("name")
    table = {}
    for number, line in lines[1:]:
        cells = line.split("\t")
        if len(cells) <= max(i_col, n_col):
            raise LabelTableError(f"{path}, line {number}: expected {len(header)} tab-separated "
                                  f"columns, found {len(cells)}.")
        index = _int(cells[i_col].strip())
        if index is None:
            raise LabelTableError(f"{path}, line {number}: the index {cells[i_col]!r} is not an "
                                  f"integer.")
        table[index] = cells[n_col].strip()
    return table


def _read_itksnap(lines, path):
    table = {}
    for number, line in lines:
        try:
            tokens = shlex.split(line)
        except ValueError as exc:
            raise LabelTableError(f"{path}, line {number}: {exc} (ITK-SNAP label "
                                  f"descriptions quote each name).") from None
        index = _int(tokens[0]) if tokens else None
        if index is None or len(tokens) < 2:
            raise LabelTableError(f"{path}, line {number}: expected 'index R G B A VIS MSH "
                                  f"\"name\"', found {line!r}.")
        table[index] = tokens[-1]
    return table


def _read_lut(lines, path):
    table = {}
    for number, line in lines:
        tokens = line.split()
        index = _int(tokens[0])
        if index is None or len(tokens) < 2:
            raise LabelTableError(f"{path}, line {number}: expected 'index name R G B A' "
                                  f"(FreeSurfer LUT), found {line!r}.")
        table[index] = tokens[1]
    return table


def read_label_table(path):
    """``{label value: name}`` from a FreeSurfer LUT, ITK-SNAP description or TSV table.

    Raises LabelTableError (a ValueError) naming the file and line when it cannot be read.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            raw = f.read().splitlines()
    except OSError as exc:
        raise LabelTableError(f"cannot read the label table {path!r}: {exc.strerror}.") from None
    lines = [(k + 1, line.rstrip("\r")) for k, line in enumerate(raw)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise LabelTableError(f"the label table {path!r} has no entries.")
    first = lines[0][1]
    if "\t" in first and _int(first.split("\t")[0].strip()) is None:
        return _read_tsv(lines, path)
    if '"' in first:
        return _read_itksnap(lines, path)
    return _read_lut(lines, path)


def find_label_table(image_path):
    """The label table next to ``image_path`` (see the module notes), or None."""
    image_path = os.fspath(image_path).rstrip("/\\")
    base = image_path
    low = image_path.lower()
    for ext in _IMAGE_EXTENSIONS:
        if low.endswith(ext):
            base = image_path[: len(image_path) - len(ext)]
            break
    for ext in TABLE_EXTENSIONS:
        candidate = base + ext
        if os.path.isfile(candidate):
            return candidate
    return None


def safe_name(name):
    """``name`` made safe for a file name: characters other than letters, digits, ``.-_``
    become ``_``.

    >>> safe_name("Left Cerebral/White Matter")
    'Left_Cerebral_White_Matter'
    """
    out = re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).strip("._")
    return out or "unnamed"
