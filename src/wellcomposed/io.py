"""Read and write 3D volumes for the command line, keeping their geometry.

Formats, chosen by the file name's extension, are handled by their libraries (the ``io``
extra: ``pip install 'wellcomposed[io]'``):

========================  ===========  ==================================================
extension                 library      geometry kept on write
========================  ===========  ==================================================
``.nii``, ``.nii.gz``     nibabel      affine and the whole header (NIfTI-1 or NIfTI-2)
``.seg.nrrd``             slicerio     segments (names, colours, layers) and geometry
``.nrrd``                 pynrrd       the whole header (space directions, origin, ...)
``.tif``, ``.tiff``       tifffile     voxel spacing (JSON description + resolution tags)
``.npy``                  numpy        nothing (spacing 1)
``.zarr`` (directory)     zarr         array (and group) attributes, chunks, zarr format
========================  ===========  ==================================================

When the output format differs from the input's, only the voxel spacing is carried over.

Writes are atomic: data go to a temporary file (or directory) next to the target, which is then
renamed over it, so an interrupted write never leaves a partial file. Several outputs of one
command (an image, its changed mask, surfaces) are staged first and committed together by
:class:`Staging`; an error or a signal before the commit leaves none of them.

>>> import numpy as np, tempfile, os
>>> from wellcomposed.io import read_volume, write_volume
>>> d = tempfile.mkdtemp()
>>> write_volume(os.path.join(d, "a.npy"), np.zeros((2, 3, 4), np.uint8))
>>> read_volume(os.path.join(d, "a.npy")).data.shape
(2, 3, 4)
"""

from __future__ import annotations

import copy
import os
import shutil
import tempfile
from dataclasses import dataclass, field, replace
from typing import Any, Optional

import numpy as np

__all__ = [
    "FORMATS",
    "Volume",
    "VolumeError",
    "detect_format",
    "open_volume",
    "read_volume",
    "write_volume",
    "stage_volume",
    "Staging",
    "voxel_to_ras",
]

#: format name -> extensions (lower case)
FORMATS = {
    "nifti": (".nii.gz", ".nii"),
    "seg.nrrd": (".seg.nrrd",),  # 3D Slicer segmentation (io_slicer); before plain .nrrd
    "nrrd": (".nrrd",),
    "tiff": (".tiff", ".tif"),
    "npy": (".npy",),
    "zarr": (".zarr",),
}

_LIBRARY = {"nifti": "nibabel", "nrrd": "pynrrd", "tiff": "tifffile", "zarr": "zarr",
            "seg.nrrd": "slicerio"}
_MODULE = {"nifti": "nibabel", "nrrd": "nrrd", "tiff": "tifffile", "zarr": "zarr",
           "seg.nrrd": "slicerio"}


class VolumeError(ValueError):
    """A file that cannot be read or written; the message says what and how to fix it."""


@dataclass
class Volume:
    """A volume read from disk.

    Attributes
    ----------
    data : ndarray, in the array order of the file's library (NIfTI and NRRD: x, y, z).
    spacing : tuple of float, one per axis of ``data``.
    format : one of :data:`FORMATS`.
    path : the file it came from (None if built in memory).
    affine : 4x4 voxel-to-world matrix (NIfTI), else None.
    header : format-specific header restored on write (nibabel header, NRRD dict, zarr info).
    attrs : zarr attributes (dict), else empty.
    volume_axis : the axis holding volumes/time/channels when ``data`` is 4D.
    segments : ``.seg.nrrd``: the segments (:class:`wellcomposed.io_slicer.Segment`: id, name,
        color, label_value, layer); see :func:`wellcomposed.io_slicer.label_table`. Else empty.
    """

    data: np.ndarray
    spacing: tuple = ()
    format: Optional[str] = None
    path: Optional[str] = None
    affine: Optional[np.ndarray] = None
    header: Any = None
    attrs: dict = field(default_factory=dict)
    volume_axis: int = -1
    segments: tuple = ()

    def select(self, index):
        """The 3D volume ``index`` of a 4D volume (geometry adjusted), as a new Volume."""
        if self.data.ndim != 4:
            raise VolumeError(
                f"--volume applies to 4D data; {self.path or 'the input'} has shape "
                f"{self.data.shape}."
            )
        axis = self.volume_axis % 4
        n = self.data.shape[axis]
        if not -n <= index < n:
            raise VolumeError(
                f"--volume {index} is out of range: {self.path or 'the input'} holds {n} "
                f"volumes (0..{n - 1})."
            )
        if self.format == "seg.nrrd":
            from .io_slicer import select_layer

            return select_layer(self, index)
        data = take_volume(self.data, index, axis)
        spacing = tuple(s for i, s in enumerate(self.spacing) if i != axis)
        header = self.header
        if self.format == "nrrd" and header is not None:
            header = _nrrd_drop_axis(header, axis)
        elif self.format == "zarr" and header is not None:
            header = dict(header, chunks=None)
        return replace(self, data=data, spacing=spacing, header=header)


def take_volume(data, index, axis):
    """Volume ``index`` along ``axis`` of a 4D array (or plane of a 3D one), as a C-contiguous
    copy of that part only.

    ``np.take`` first copies a non-C-contiguous input whole (a Fortran-order NRRD, a memory map,
    a block of a Fortran-order array): basic indexing reads only the part.
    """
    view = data[(slice(None),) * (axis % data.ndim) + (index,)]
    return np.array(view, order="C", subok=False)


_TO_RAS = {  # NRRD ``space`` -> the sign flip taking its coordinates to RAS
    "right-anterior-superior": (1.0, 1.0, 1.0), "ras": (1.0, 1.0, 1.0),
    "left-posterior-superior": (-1.0, -1.0, 1.0), "lps": (-1.0, -1.0, 1.0),
    "left-anterior-superior": (-1.0, 1.0, 1.0), "las": (-1.0, 1.0, 1.0),
}


def voxel_to_ras(vol, *, spacing=True):
    """The 4x4 voxel-to-RAS (mm) matrix of a :class:`Volume`'s three spatial axes, or None.

    The one definition of an input's world coordinates: the volume's ``affine`` (NIfTI,
    ``.seg.nrrd``: already voxel -> RAS); else a NRRD's ``space directions`` and
    ``space origin`` taken from its ``space`` to RAS (LPS and LAS are flipped; an unnamed or
    other space, e.g. ``scanner-xyz``, is used as is); else, with ``spacing=True``, the voxel
    spacing on the diagonal (None with ``spacing=False``, or with fewer than 3 spatial axes).

    Examples
    --------
    >>> v = Volume(data=np.zeros((2, 2, 2)), spacing=(2.0, 2.0, 2.0), format="nrrd",
    ...            header={"space": "left-posterior-superior",
    ...                    "space directions": 2 * np.eye(3),
    ...                    "space origin": np.array([10.0, 20.0, 30.0])})
    >>> voxel_to_ras(v)[:3].tolist()
    [[-2.0, 0.0, 0.0, -10.0], [0.0, -2.0, 0.0, -20.0], [0.0, 0.0, 2.0, 30.0]]
    """
    if vol.affine is not None:
        return np.array(vol.affine, dtype=np.float64)
    header = vol.header if vol.format == "nrrd" else None
    if isinstance(header, dict) and header.get("space directions") is not None:
        dirs = header["space directions"]
        rows = [np.asarray(dirs[i], np.float64) for i in range(len(dirs))
                if not _nrrd_is_none(dirs, i)]
        if len(rows) == 3 and all(r.shape == (3,) for r in rows):
            a = np.eye(4)
            a[:3, :3] = np.array(rows).T  # column i: the world step of spatial axis i
            origin = header.get("space origin")
            if origin is not None:
                origin = np.asarray(origin, np.float64)
                if origin.shape == (3,) and np.isfinite(origin).all():
                    a[:3, 3] = origin
            flip = _TO_RAS.get(str(header.get("space", "")).strip().lower())
            if flip is not None:
                a = np.diag(list(flip) + [1.0]) @ a
            return a
    if not spacing:
        return None
    sp = list(vol.spacing)
    if len(sp) == 4:
        del sp[vol.volume_axis % 4]
    if len(sp) < 3:
        return None
    return np.diag([float(s) for s in sp[:3]] + [1.0])


def detect_format(path):
    """The format name for ``path``'s extension; VolumeError if unknown."""
    name = os.fspath(path).rstrip("/\\").lower()
    for fmt, exts in FORMATS.items():
        if name.endswith(exts):
            return fmt
    known = ", ".join(e for exts in FORMATS.values() for e in exts)
    raise VolumeError(
        f"unknown file extension for {os.fspath(path)!r}; use one of {known} "
        f"(the output format is chosen by the extension)."
    )


def _require(fmt):
    if fmt == "npy":
        return np
    import importlib

    try:
        return importlib.import_module(_MODULE[fmt])
    except ImportError:
        raise VolumeError(
            f"reading and writing {fmt} files needs {_LIBRARY[fmt]}; install it with "
            f"`pip install 'wellcomposed[io]'`."
        ) from None


# --- reading ----------------------------------------------------------------------------------


def _check_path(path):
    path = os.fspath(path)
    fmt = detect_format(path)
    if not os.path.exists(path):
        raise VolumeError(f"no such file: {path!r}; check the path.")
    if fmt == "zarr" and not os.path.isdir(path):
        raise VolumeError(f"{path!r} is not a zarr directory.")
    if fmt != "zarr" and os.path.isdir(path):
        raise VolumeError(f"{path!r} is a directory, expected a {fmt} file.")
    _require(fmt)
    return path, fmt


def _reading(path, fmt, read):
    """Call ``read()``; turn the libraries' many errors on corrupt files into one VolumeError."""
    import logging

    # tifffile (and others) log warnings about damaged files before raising: our error line
    # says it all, so keep their loggers quiet while reading
    loggers = [logging.getLogger(name) for name in ("tifffile", "nibabel", "nrrd", "zarr")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR + 10)
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return read()
    except VolumeError:
        raise
    except MemoryError:
        raise VolumeError(f"not enough memory to read {path!r}.") from None
    except Exception as exc:  # the libraries raise many kinds of errors on corrupt files
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VolumeError(
            f"cannot read {path!r} as {fmt}: {reason}. Is the file complete and not corrupt?"
        ) from None
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _finish(vol, path, fmt):
    vol.path, vol.format = path, fmt
    vol.spacing = tuple(float(s) for s in vol.spacing)
    if len(vol.spacing) != vol.data.ndim:
        vol.spacing = (tuple(vol.spacing) + (1.0,) * vol.data.ndim)[: vol.data.ndim]
    return vol


def read_volume(path, *, volume=None) -> Volume:
    """Read ``path`` (format by extension) into a :class:`Volume`.

    ``volume``: the index of one volume of 4D data; only that volume is read where the format
    allows it: NIfTI through nibabel's array proxy (a ``.nii.gz`` is decompressed up to that
    volume), ``.npy`` and raw NRRD memory-mapped, gzip / bzip2 NRRD in one pass through the
    stream keeping only that volume, TIFF through tifffile's zarr store (only that volume's
    pages), zarr by slicing. Read whole, then sliced: ASCII NRRD, NRRD with a detached data file
    or a line skip, TIFF without zarr installed, and ``.seg.nrrd`` (slicerio). VolumeError if
    the data are not 4D or the index is out of range.

    Raises VolumeError for a missing, unreadable or corrupt file or an unknown extension.
    """
    path, fmt = _check_path(path)
    if volume is not None and fmt in _LAZY:
        lazy = _reading(path, fmt, lambda: _LAZY[fmt](path))
        try:
            lazy.path, lazy.format = path, fmt
            index = lazy.check_index(volume)
            vol = _reading(path, fmt, lambda: lazy.volume(index))
        finally:
            lazy.close()
        return _finish(vol, path, fmt)
    vol = _finish(_reading(path, fmt, lambda: _READERS[fmt](path)), path, fmt)
    if volume is not None:
        vol = vol.select(volume)
    return vol


class LazyVolume:
    """A file's geometry and shape without its data, and its 4D volumes one at a time.

    Attributes: ``shape``, ``dtype``, ``ndim``, ``spacing``, ``affine``, ``header``, ``attrs``,
    ``volume_axis``, ``path``, ``format`` as in :class:`Volume`.
    """

    def __init__(self, shape, dtype, spacing, get, *, affine=None, header=None, attrs=None,
                 volume_axis=-1, iterate=None, select_header=None, close=None):
        self.shape, self.dtype = tuple(int(n) for n in shape), np.dtype(dtype)
        self.ndim = len(self.shape)
        self.spacing = tuple(float(s) for s in spacing)
        if len(self.spacing) != self.ndim:
            self.spacing = (self.spacing + (1.0,) * self.ndim)[: self.ndim]
        self.affine, self.header, self.attrs = affine, header, dict(attrs or {})
        self.volume_axis = volume_axis
        self.path = self.format = None
        self._get, self._iterate = get, iterate
        self._select_header = select_header or (lambda h: h)
        self._close = close

    @property
    def n_volumes(self):
        return self.shape[self.volume_axis % self.ndim] if self.ndim == 4 else 1

    def check_index(self, index):
        where = self.path or "the input"
        if self.ndim != 4:
            raise VolumeError(f"--volume applies to 4D data; {where} has shape {self.shape}.")
        n = self.n_volumes
        if not -n <= index < n:
            raise VolumeError(f"--volume {index} is out of range: {where} holds {n} volumes "
                              f"(0..{n - 1}).")
        return index % n

    def _as_volume(self, data):
        axis = self.volume_axis % 4
        spacing = tuple(s for i, s in enumerate(self.spacing) if i != axis)
        return Volume(data=data, spacing=spacing, format=self.format, path=self.path,
                      affine=self.affine, header=self._select_header(self.header),
                      attrs=dict(self.attrs), volume_axis=-1)

    def volume(self, index):
        """Volume ``index`` of 4D data as a 3D :class:`Volume` (only that volume is read)."""
        return self._as_volume(np.asarray(self._get(index)))

    def read(self):
        """The whole data (3D), as a :class:`Volume`."""
        return Volume(data=np.asarray(self._get(None)), spacing=self.spacing,
                      format=self.format, path=self.path, affine=self.affine,
                      header=self.header, attrs=dict(self.attrs), volume_axis=self.volume_axis)

    def volumes(self):
        """Iterate over the volumes of 4D data, one ndarray at a time, in file order."""
        if self._iterate is not None:
            yield from self._iterate()
        else:
            for i in range(self.n_volumes):
                yield np.asarray(self._get(i))

    def close(self):
        if self._close is not None:
            self._close()


def open_volume(path) -> LazyVolume:
    """Open ``path`` without reading its data (NIfTI, NRRD, TIFF, ``.npy``, zarr; ``.seg.nrrd``
    is read whole; see :func:`read_volume` for which encodings read one volume at a time).

    For :func:`wellcomposed.cli`'s ``info``: the geometry at once, then the volumes of 4D data
    one at a time (:meth:`LazyVolume.volumes`), so a 4D file is never held in memory at once.
    """
    path, fmt = _check_path(path)
    if fmt in _LAZY:
        lazy = _reading(path, fmt, lambda: _LAZY[fmt](path))
    else:
        vol = _finish(_reading(path, fmt, lambda: _READERS[fmt](path)), path, fmt)
        data = vol.data
        axis = vol.volume_axis

        def get(i):
            return data if i is None else take_volume(data, i, axis)

        lazy = LazyVolume(data.shape, data.dtype, vol.spacing, get, affine=vol.affine,
                          header=vol.header, attrs=vol.attrs, volume_axis=axis)
    lazy.path, lazy.format = path, fmt
    return lazy


def _nifti_scaled(img):
    """Whether the data have a real scaling (scl_slope/scl_inter; nibabel moves them from the
    header into the array proxy on load)."""
    proxy = img.dataobj
    slope = float(getattr(proxy, "slope", 1.0))
    inter = float(getattr(proxy, "inter", 0.0))
    return (np.isfinite(slope) and slope != 1.0) or (np.isfinite(inter) and inter != 0.0)


def _nifti_image(path):
    """``nibabel.load(path)``, refused unless it is a NIfTI-1 or NIfTI-2 image."""
    import nibabel as nib

    img = nib.load(path)
    if not isinstance(img, (nib.Nifti1Image, nib.Nifti2Image)):
        raise VolumeError(f"{path!r} is not a NIfTI image.")
    return img


def _lazy_nifti(path):
    img = _nifti_image(path)
    header = img.header
    proxy = img.dataobj
    scaled = _nifti_scaled(img)
    shape = tuple(proxy.shape)
    raw = np.dtype(header.get_data_dtype())
    dtype = raw
    if scaled and all(shape):  # the scaled dtype, from one voxel
        dtype = np.asarray(proxy[(slice(0, 1),) * len(shape)]).dtype

    def get(i):
        index = (Ellipsis,) if i is None else (slice(None),) * 3 + (i,)
        data = proxy[index] if scaled else proxy._get_unscaled(index)
        return np.asarray(data)

    def iterate():
        # one sequential pass over the file: a .nii.gz is decompressed once, not once per volume
        n = shape[3]
        per = int(np.prod(shape[:3])) * raw.itemsize
        from nibabel.openers import ImageOpener
        from nibabel.volumeutils import apply_read_scaling

        with ImageOpener(path, "rb") as f:
            f.seek(int(proxy.offset))
            for _ in range(n):
                buf = f.read(per)
                if len(buf) != per:
                    raise VolumeError(f"{path!r} ends early (truncated NIfTI data); is the file "
                                      f"complete?")
                data = np.frombuffer(buf, raw).reshape(shape[:3], order="F")
                if scaled:
                    data = apply_read_scaling(data, proxy.slope, proxy.inter)
                yield np.asarray(data)

    zooms = header.get_zooms()[: len(shape)]
    return LazyVolume(shape, dtype, zooms, get, affine=img.affine.copy(),
                      header=header.copy(), volume_axis=-1,
                      iterate=iterate if len(shape) == 4 and proxy.order == "F" else None)


def _load_npy(path, mmap_mode=None):
    """``np.load`` of a ``.npy`` with one clear error for a bad magic, pickled objects or
    anything but a single array (the one check of :func:`_read_npy` and :func:`_lazy_npy`)."""
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":
            raise VolumeError(f"{path!r} is not a .npy file (bad magic); is it complete?")
    try:
        data = np.load(path, mmap_mode=mmap_mode, allow_pickle=False)
    except ValueError as exc:
        if "pickle" in str(exc).lower() or "object" in str(exc).lower():
            raise VolumeError(
                f"{path!r} holds Python objects (pickled data), which are not read for safety; "
                f"save a numeric array instead."
            ) from None
        raise
    if not isinstance(data, np.ndarray):
        raise VolumeError(f"{path!r} does not hold a single array.")
    return data


def _lazy_npy(path):
    data = _load_npy(path, mmap_mode="r")

    def get(i):
        return np.array(data if i is None else data[i])

    return LazyVolume(data.shape, data.dtype, (1.0,) * data.ndim, get, volume_axis=0)


def _lazy_zarr(path):
    import zarr

    node, key, group_attrs = zarr_array(zarr.open(path, mode="r"), path)
    attrs = dict(node.attrs)
    ndim = len(node.shape)
    spacing = attrs.get("spacing")
    if not (isinstance(spacing, (list, tuple)) and len(spacing) == ndim):
        spacing = (1.0,) * ndim
    header = {"key": key, "group_attrs": group_attrs, "chunks": tuple(node.chunks),
              "zarr_format": node.metadata.zarr_format}

    def get(i):
        return np.asarray(node[...] if i is None else node[i])

    return LazyVolume(node.shape, node.dtype, spacing, get, header=header, attrs=attrs,
                      volume_axis=0, select_header=lambda h: dict(h, chunks=None))


def _read_nifti(path):
    img = _nifti_image(path)
    header = img.header
    scaled = _nifti_scaled(img)
    data = np.asanyarray(img.dataobj) if scaled else img.dataobj.get_unscaled()
    data = np.asarray(data)
    zooms = header.get_zooms()[: data.ndim]
    return Volume(data=data, spacing=tuple(zooms), affine=img.affine.copy(),
                  header=img.header.copy(), volume_axis=-1)


def _read_nrrd(path):
    import nrrd

    data, header = nrrd.read(path)
    header = dict(header)
    spacing, axis = _nrrd_geometry(header, data.ndim)
    return Volume(data=data, spacing=spacing, header=header, volume_axis=axis)


def _nrrd_geometry(header, ndim):
    """(spacing, volume axis) of a NRRD header: ``spacings`` or the norms of ``space
    directions``; the volume axis of 4D data is the first one whose kind is not spatial (or
    whose direction is none), else the last."""
    spacing = [1.0] * ndim
    if "spacings" in header:
        spacing = [s if np.isfinite(s) else 1.0 for s in np.asarray(header["spacings"], float)]
    elif "space directions" in header:
        dirs = header["space directions"]
        spatial = [i for i in range(ndim) if not _nrrd_is_none(dirs, i)]
        for i in spatial:
            spacing[i] = float(np.linalg.norm(dirs[i]))
    axis = -1
    kinds = header.get("kinds")
    if ndim == 4 and kinds is not None:
        other = [i for i, k in enumerate(kinds) if str(k).lower() not in ("domain", "space")]
        if other:
            axis = other[0]
    elif ndim == 4 and "space directions" in header:
        nones = [i for i in range(4) if _nrrd_is_none(header["space directions"], i)]
        if nones:
            axis = nones[0]
    return tuple(spacing), axis


#: NRRD encodings whose volumes are read one at a time (raw: memory-mapped; gzip, bzip2: one
#: pass through the stream keeping only the volume asked); others (ASCII) are read whole
_NRRD_STREAMED = ("raw", "gzip", "gz", "bzip2", "bz2")

#: bytes decompressed at a time when a volume is picked out of a gzip / bzip2 NRRD
_STREAM_CHUNK = 1 << 20


def _lazy_nrrd(path):
    """A NRRD's header, then one volume at a time where the encoding allows it.

    Raw data (attached, any byte skip) are memory-mapped: a volume costs its own bytes. gzip and
    bzip2 data are decompressed in one pass that keeps only that volume (``_STREAM_CHUNK`` bytes
    at a time): memory is one volume, time is the decompression up to the volume's last byte.
    ASCII data, a detached data file or a line skip: the file is read whole (pynrrd), then sliced.
    """
    import nrrd

    with open(path, "rb") as fh:
        header = nrrd.read_header(fh)
        offset = fh.tell()
    header = dict(header)
    sizes = [int(n) for n in header["sizes"]]
    ndim = len(sizes)
    spacing, axis = _nrrd_geometry(header, ndim)
    encoding = str(header.get("encoding", "raw")).lower()
    line_skip = int(header.get("lineskip", header.get("line skip", 0)))
    byte_skip = int(header.get("byteskip", header.get("byte skip", 0)))
    attached = header.get("datafile", header.get("data file")) is None
    try:
        from nrrd.reader import _determine_datatype

        dtype = _determine_datatype(header)
    except Exception:  # an unknown type or a missing endian: pynrrd's read says so
        dtype = None
    whole = []

    def read_whole():
        if not whole:
            whole.append(nrrd.read(path)[0])
        return whole[0]

    streamed = (dtype is not None and attached and line_skip == 0 and encoding in _NRRD_STREAMED
                and (byte_skip == 0 or (encoding == "raw" and byte_skip >= -1)))
    nbytes = int(np.prod(sizes, dtype=np.int64)) * (dtype.itemsize if dtype is not None else 0)
    if streamed and encoding == "raw":
        start = offset + byte_skip if byte_skip >= 0 else os.path.getsize(path) - nbytes

        def volume(i):
            mm = np.memmap(path, dtype=dtype, mode="r", offset=start, shape=tuple(sizes),
                           order="F")
            try:
                return take_volume(mm, i, axis)
            finally:
                del mm
    elif streamed:
        def volume(i):
            return _nrrd_stream_volume(path, offset, encoding, sizes, dtype, axis % ndim, i)
    else:
        def volume(i):
            return take_volume(read_whole(), i, axis)

    def get(i):
        if i is None or ndim != 4:
            return read_whole()
        return volume(i)

    def one_pass():  # the volumes follow each other in the file: one pass for all
        yield from _nrrd_stream_volumes(path, offset, encoding, sizes, dtype)

    def whole_pass():  # one decompression of the whole file, not one per volume
        data = read_whole()
        for i in range(data.shape[axis]):
            yield take_volume(data, i, axis)

    iterate = None  # raw: each volume memory-mapped in turn
    if ndim == 4 and streamed and encoding != "raw" and axis % 4 == 3:
        iterate = one_pass
    elif ndim == 4 and not (streamed and encoding == "raw"):
        iterate = whole_pass

    return LazyVolume(sizes, dtype if dtype is not None else np.uint8, spacing, get,
                      header=header, volume_axis=axis, iterate=iterate,
                      select_header=lambda h: _nrrd_drop_axis(h, axis % 4))


def _decompressed(path, offset, encoding):
    """The decompressed bytes of a gzip / bzip2 NRRD's data, at most _STREAM_CHUNK at a time."""
    import bz2
    import zlib

    gz = encoding in ("gzip", "gz")
    dec = zlib.decompressobj(zlib.MAX_WBITS | 32) if gz else bz2.BZ2Decompressor()
    with open(path, "rb") as f:
        f.seek(offset)
        pending = b""
        while True:
            if gz:
                data = dec.unconsumed_tail or f.read(1 << 18)
                if not data:
                    rest = dec.flush()
                    if rest:
                        yield rest
                    return
                out = dec.decompress(data, _STREAM_CHUNK)
            else:
                if dec.eof:
                    return
                data = f.read(1 << 18) if dec.needs_input else b""
                if dec.needs_input and not data:
                    return
                out = dec.decompress(data, max_length=_STREAM_CHUNK)
            if out:
                yield out
            if gz and dec.eof:
                pending = dec.unused_data  # a further gzip member (concatenated streams)
                if not pending:
                    return
                dec = zlib.decompressobj(zlib.MAX_WBITS | 32)
                out = dec.decompress(pending, _STREAM_CHUNK)
                if out:
                    yield out


def _truncated(path):
    return VolumeError(f"{path!r} ends early (truncated NRRD data); is the file complete?")


def _nrrd_stream_volume(path, offset, encoding, sizes, dtype, axis, index):
    """Volume ``index`` along ``axis`` of compressed NRRD data, in one pass keeping only it.

    In the file (Fortran order) the volume is ``b`` runs of ``a`` elements, run ``r`` starting
    at element ``(r * n + index) * a`` (``a``: the axes before ``axis``, ``n`` its size, ``b``:
    the axes after it). Runs of a few bytes are gathered whole slabs (``n * a`` elements) at a
    time with numpy; long runs are copied straight out of each decompressed chunk.
    """
    a = int(np.prod(sizes[:axis], dtype=np.int64))
    n = sizes[axis]
    b = int(np.prod(sizes[axis + 1:], dtype=np.int64))
    item = dtype.itemsize
    out = np.empty(a * b, dtype)
    raw = out.view(np.uint8)
    slab = n * a * item
    if slab <= _STREAM_CHUNK:  # short runs: whole slabs through numpy
        buf, done = bytearray(), 0
        for chunk in _decompressed(path, offset, encoding):
            buf += chunk
            m = min(len(buf) // slab, b - done)
            if m:
                block = np.frombuffer(buf, dtype, m * n * a).reshape(m, n, a)
                out[done * a:(done + m) * a] = block[:, index, :].reshape(-1)
                del block  # the view goes before the buffer shrinks
                del buf[:m * slab]
                done += m
            if done == b:
                break
        if done < b:
            raise _truncated(path)
    else:  # long runs: copy the part of the current run each chunk holds
        run, pos, run_bytes = 0, 0, a * item
        for chunk in _decompressed(path, offset, encoding):
            end = pos + len(chunk)
            while run < b:
                start = (run * n + index) * run_bytes
                stop = start + run_bytes
                if start >= end:
                    break
                lo, hi = max(start, pos), min(stop, end)
                if hi > lo:
                    dst = run * run_bytes + (lo - start)
                    raw[dst:dst + hi - lo] = np.frombuffer(chunk, np.uint8, hi - lo, lo - pos)
                if stop > end:
                    break
                run += 1
            pos = end
            if run == b:
                break
        if run < b:
            raise _truncated(path)
    return out.reshape([s for i, s in enumerate(sizes) if i != axis], order="F")


def _nrrd_stream_volumes(path, offset, encoding, sizes, dtype):
    """Every volume of compressed 4D NRRD data whose volume axis is the last (the slowest):
    consecutive in the file, read in one pass, one volume in memory at a time."""
    per = int(np.prod(sizes[:3], dtype=np.int64)) * dtype.itemsize
    buf, count = bytearray(), 0
    for chunk in _decompressed(path, offset, encoding):
        buf += chunk
        while len(buf) >= per and count < sizes[3]:
            vol = np.frombuffer(buf, dtype, per // dtype.itemsize).copy()
            del buf[:per]
            count += 1
            yield vol.reshape(sizes[:3], order="F")
        if count == sizes[3]:
            return
    if count < sizes[3]:
        raise _truncated(path)


def _nrrd_is_none(dirs, i):
    row = dirs[i]
    if row is None:
        return True
    row = np.asarray(row, dtype=float)
    return not np.isfinite(row).all()


_NRRD_PER_AXIS = ("sizes", "spacings", "thicknesses", "axis mins", "axis maxs", "centerings",
                  "centers", "labels", "units", "kinds", "space directions")


def _nrrd_drop_axis(header, axis):
    header = copy.deepcopy(header)
    for key in _NRRD_PER_AXIS:
        if key in header:
            value = header[key]
            if isinstance(value, np.ndarray):
                header[key] = np.delete(value, axis, axis=0)
            else:
                header[key] = [v for i, v in enumerate(value) if i != axis]
    return header


def _read_tiff(path):
    import tifffile

    with tifffile.TiffFile(path) as tif:
        data = tif.asarray()
        spacing = _tiff_spacing(tif, data.ndim)
    return Volume(data=data, spacing=spacing, volume_axis=0)


def _tiff_spacing(tif, ndim):
    """Voxel spacing of a TIFF: our JSON description, else the resolution tags (and ImageJ's
    ``spacing`` for the third axis from the end); 1 where unknown."""
    spacing = None
    meta = tif.shaped_metadata
    if meta and isinstance(meta[0], dict) and "voxel_spacing" in meta[0]:
        spacing = list(meta[0]["voxel_spacing"])
    if spacing is None or len(spacing) != ndim:
        spacing = [1.0] * ndim
        page = tif.pages[0]
        for tag, axis in (("XResolution", -1), ("YResolution", -2)):
            t = page.tags.get(tag)
            if t is not None and ndim >= 2:
                num, den = t.value
                if num and den:
                    spacing[axis] = den / num
        ij = tif.imagej_metadata
        if ij and "spacing" in ij and ndim >= 3:
            spacing[-3] = float(ij["spacing"])
    return tuple(spacing)


def _lazy_tiff(path):
    """A TIFF's shape and spacing, then one volume (index along axis 0) at a time.

    Through tifffile's zarr store of the first series: a volume reads only its own pages (or
    tiles), compressed or not. Without zarr the file is read whole, then sliced.
    """
    import tifffile

    tif = tifffile.TiffFile(path)
    try:
        series = tif.series[0]
        shape, dtype = tuple(series.shape), series.dtype
        spacing = _tiff_spacing(tif, len(shape))
        store = None
        if len(shape) == 4:
            try:
                import zarr

                store = zarr.open(series.aszarr(), mode="r")
                if tuple(store.shape) != shape:
                    store = None
            except Exception:  # no zarr, or a layout its store does not take: read whole
                store = None
    except BaseException:
        tif.close()
        raise

    def get(i):
        if i is not None and store is not None:
            return np.asarray(store[i])
        data = tif.asarray()
        return data if i is None else data[i]

    return LazyVolume(shape, dtype, spacing, get, volume_axis=0, close=tif.close)


def _read_npy(path):
    data = _load_npy(path)
    return Volume(data=data, spacing=(1.0,) * data.ndim, volume_axis=0)


def zarr_array(node, path):
    """The array a zarr node stands for: (array, key in its group or None, group attrs or None).

    A group must hold one array, or an array named "0" (OME-Zarr style: full resolution first).
    """
    import zarr

    if not isinstance(node, zarr.Group):
        return node, None, None
    arrays = sorted(name for name, _ in node.arrays())
    if "0" in arrays:
        key = "0"
    elif len(arrays) == 1:
        key = arrays[0]
    else:
        raise VolumeError(
            f"zarr group {path!r} holds {len(arrays)} arrays ({', '.join(arrays) or 'none'});"
            f" expected a single array (or an array named '0')."
        )
    return node[key], key, dict(node.attrs)


def _read_zarr(path):
    return _lazy_zarr(path).read()


def _read_seg(path):
    from .io_slicer import read_segmentation

    return read_segmentation(path)


#: formats whose header is read first and whose 4D volumes are read one at a time
_LAZY = {"nifti": _lazy_nifti, "nrrd": _lazy_nrrd, "tiff": _lazy_tiff, "npy": _lazy_npy,
         "zarr": _lazy_zarr}

_READERS = {
    "seg.nrrd": _read_seg,
    "nifti": _read_nifti,
    "nrrd": _read_nrrd,
    "tiff": _read_tiff,
    "npy": _read_npy,
    "zarr": _read_zarr,
}


# --- writing ----------------------------------------------------------------------------------

# dtypes each format stores; others are converted (losslessly, or an error)
_CONVERT = {
    "nifti": {np.dtype(bool): np.dtype(np.uint8), np.dtype(np.float16): np.dtype(np.float32)},
    "nrrd": {np.dtype(bool): np.dtype(np.uint8), np.dtype(np.float16): np.dtype(np.float32)},
    "seg.nrrd": {np.dtype(bool): np.dtype(np.uint8)},
    "tiff": {np.dtype(bool): np.dtype(np.uint8)},
    "npy": {},
    "zarr": {},
}


def _fit(data, dtype, path):
    """``data`` as ``dtype``, or VolumeError if some values do not fit."""
    dtype = np.dtype(dtype)
    if data.dtype == dtype:
        return data
    if data.dtype.kind not in "biuf" or dtype.kind not in "biuf":
        raise VolumeError(f"cannot write dtype {data.dtype} as {dtype} to {path!r}.")
    if data.size:
        if dtype.kind == "b":
            ok = bool(np.isin(data, (0, 1)).all())
        else:
            converted = data.astype(dtype)
            with np.errstate(invalid="ignore", over="ignore"):
                ok = bool((converted == data).all()) and not (
                    data.dtype.kind == "f" and dtype.kind != "f" and not np.isfinite(data).all()
                )
                if dtype.kind in "iu" and data.dtype.kind in "iub":
                    info = np.iinfo(dtype)
                    ok = ok and int(data.min()) >= info.min and int(data.max()) <= info.max
        if not ok:
            lo, hi = data.min(), data.max()
            raise VolumeError(
                f"the values of the output ({lo}..{hi}) do not fit dtype {dtype} for {path!r}; "
                f"choose a wider dtype or another output format."
            )
    return data.astype(dtype)


def _native(data):
    if not data.dtype.isnative:
        data = data.astype(data.dtype.newbyteorder("="))
    return data


def _tmp_target(path, fmt):
    """A fresh temporary path next to ``path``, with the same extension (libraries look at it)."""
    directory = os.path.dirname(os.path.abspath(path)) or "."
    base = os.path.basename(os.fspath(path).rstrip("/\\"))
    ext = next(e for e in FORMATS[fmt] if base.lower().endswith(e))
    prefix = "." + base[: len(base) - len(ext)] + ".tmp-"
    if fmt == "zarr":
        return tempfile.mkdtemp(prefix=prefix, suffix=ext, dir=directory)
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=ext, dir=directory)
    os.close(fd)
    return tmp


def _remove(path):
    try:
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        elif os.path.lexists(path):
            os.remove(path)
    except OSError:
        pass


def _default_permissions(path):
    """mkstemp/mkdtemp create private files: give the usual permissions (umask applied)."""
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(path, (0o777 if os.path.isdir(path) else 0o666) & ~umask)
    except OSError:
        pass


def _fsync_path(path, directory=False):
    try:
        fd = os.open(path, (os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)) if directory
                     else os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # e.g. directories on some file systems
        pass
    finally:
        os.close(fd)


def _fsync_tree(path):
    """Flush a written file (or every file and directory of a zarr tree) to disk."""
    if os.path.isdir(path) and not os.path.islink(path):
        for root, dirs, names in os.walk(path):
            for name in names:
                _fsync_path(os.path.join(root, name))
            _fsync_path(root, directory=True)
    else:
        _fsync_path(path)


def _write_error(path, exc, tmp=None):
    """A VolumeError for a failed write that names ``path`` (the user's), never the temporary."""
    if isinstance(exc, OSError) and exc.strerror:
        reason = exc.strerror
    else:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if tmp:
        reason = reason.replace(tmp, path)
    directory = os.path.dirname(os.path.abspath(path))
    hint = ("choose another output path or fix its permissions"
            if isinstance(exc, PermissionError) or getattr(exc, "errno", None) == 30
            else "check the path and the free disk space")
    return VolumeError(f"cannot write {path!r} (in {directory}): {reason}; {hint}.")


def _atomic_replace(tmp, path):
    """fsync ``tmp``, rename it to ``path``, fsync the directory (the rename is durable)."""
    _fsync_tree(tmp)
    os.replace(tmp, path)
    _fsync_path(os.path.dirname(os.path.abspath(path)) or ".", directory=True)


class Staged:
    """A volume written to a temporary path; :meth:`commit` renames it into place."""

    def __init__(self, tmp, path, fmt, force):
        self.tmp, self.path, self.format, self.force = tmp, path, fmt, force

    def commit(self):
        if self.tmp is None:
            raise RuntimeError("already committed or discarded")
        tmp, self.tmp = self.tmp, None
        path = self.path
        _default_permissions(tmp)
        if os.path.lexists(path) and not self.force:
            _remove(tmp)
            raise VolumeError(f"{path!r} exists; pass --force to overwrite it.")
        if os.path.isdir(path) and not os.path.islink(path):
            # os.replace cannot replace a non-empty directory: move the old one aside first
            trash = tempfile.mkdtemp(prefix="." + os.path.basename(path) + ".old-",
                                     dir=os.path.dirname(os.path.abspath(path)))
            os.rmdir(trash)
            os.replace(path, trash)
            try:
                _atomic_replace(tmp, path)
            except BaseException as exc:
                os.replace(trash, path)
                _remove(tmp)
                if isinstance(exc, OSError):
                    raise _write_error(path, exc, tmp) from None
                raise
            _remove(trash)
        else:
            try:
                _atomic_replace(tmp, path)
            except BaseException as exc:
                _remove(tmp)
                if isinstance(exc, OSError):
                    raise _write_error(path, exc, tmp) from None
                raise

    def discard(self):
        if self.tmp is not None:
            _remove(self.tmp)
            self.tmp = None

    def __del__(self):  # never leave a temporary behind
        try:
            self.discard()
        except Exception:
            pass


class Staging:
    """Several outputs written together: stage each, then all are committed at once.

    A context manager: :meth:`add` takes a :class:`Staged` (from :func:`stage_volume`,
    ``mesh._stage_surface`` or built on a temporary path); when the block ends without error
    every output is renamed into place, in the order added. On any error -- SIGTERM and Ctrl+C
    included (the CLI raises them as KeyboardInterrupt) -- the temporaries are removed and no
    output of the block is written (a failed commit removes the outputs not yet committed).

    >>> import numpy as np, tempfile, os
    >>> d = tempfile.mkdtemp()
    >>> with Staging() as out:
    ...     _ = out.add(stage_volume(os.path.join(d, "a.npy"), np.zeros((2, 2, 2), np.uint8)))
    ...     _ = out.add(stage_volume(os.path.join(d, "b.npy"), np.ones((2, 2, 2), np.uint8)))
    >>> sorted(os.listdir(d))
    ['a.npy', 'b.npy']
    """

    def __init__(self):
        self._staged = []

    def add(self, staged):
        """Keep ``staged`` (a :class:`Staged`) for the commit; return it."""
        self._staged.append(staged)
        return staged

    def commit(self):
        while self._staged:
            self._staged[0].commit()
            self._staged.pop(0)

    def discard(self):
        staged, self._staged = self._staged, []
        for s in staged:
            s.discard()

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        try:
            if kind is None:
                self.commit()
        finally:
            self.discard()
        return False


def stage_volume(path, data, like: Optional[Volume] = None, *, force=False, dtype=None) -> Staged:
    """Write ``data`` to a temporary file next to ``path``; return a :class:`Staged` to commit.

    The geometry of ``like`` is kept (its header when the format is the same, else its spacing).
    ``dtype``: write as this dtype (VolumeError if the values do not fit); default ``data``'s,
    converted losslessly when the format cannot store it (bool -> uint8, float16 -> float32).
    """
    path = os.fspath(path)
    fmt = detect_format(path)
    if os.path.lexists(path) and not force:
        raise VolumeError(f"{path!r} exists; pass --force to overwrite it.")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise VolumeError(f"the output directory {directory!r} does not exist; create it first.")
    _require(fmt)
    data = _native(np.asarray(data))
    if dtype is not None:
        data = _fit(data, dtype, path)
    target = _CONVERT[fmt].get(data.dtype)
    if target is not None:
        data = _fit(data, target, path)
    if fmt in ("nifti", "nrrd") and data.dtype.kind not in "iuf":
        raise VolumeError(f"{fmt} cannot store dtype {data.dtype} ({path!r}).")
    if fmt == "seg.nrrd" and like is not None and like.format != fmt:
        from .io_slicer import geometry_like

        like = geometry_like(like)  # its affine (or spacing) and segments, as a seg.nrrd volume
    if like is not None and like.format != fmt:
        like = Volume(data=like.data, spacing=like.spacing, format=None,
                      affine=like.affine if fmt == "nifti" else None)
    try:
        tmp = _tmp_target(path, fmt)
    except OSError as exc:
        raise _write_error(path, exc) from None
    try:
        _WRITERS[fmt](tmp, data, like)
    except BaseException as exc:
        _remove(tmp)
        if isinstance(exc, (VolumeError, KeyboardInterrupt, SystemExit)):
            raise
        if isinstance(exc, MemoryError):
            raise VolumeError(f"not enough memory to write {path!r}.") from None
        raise _write_error(path, exc, tmp) from None
    return Staged(tmp, path, fmt, force)


def write_volume(path, data, like: Optional[Volume] = None, force=False, *, dtype=None):
    """Write ``data`` to ``path`` atomically, keeping the geometry of ``like``.

    Refuses an existing ``path`` unless ``force``. See :func:`stage_volume`.
    """
    stage_volume(path, data, like, force=force, dtype=dtype).commit()


def _spacing_for(like, ndim):
    if like is None or not like.spacing:
        return (1.0,) * ndim
    sp = tuple(float(s) for s in like.spacing)
    return (sp + (1.0,) * ndim)[:ndim]


def _write_nifti(tmp, data, like):
    import nibabel as nib

    if like is not None and like.header is not None:
        header = like.header.copy()
        cls = nib.Nifti2Image if isinstance(header, nib.Nifti2Header) else nib.Nifti1Image
        header.set_data_dtype(data.dtype)
        img = cls(data, like.affine, header=header)
        img.header.set_slope_inter(np.nan, np.nan)  # data are written as they are
    else:
        affine = like.affine if like is not None else None
        if affine is None:
            affine = np.diag(list(_spacing_for(like, 3)) + [1.0])
        img = nib.Nifti1Image(data, affine, dtype=data.dtype)
        if like is not None and like.affine is None:
            img.header.set_zooms(_spacing_for(like, data.ndim))
    nib.save(img, tmp)


def _write_nrrd(tmp, data, like):
    import nrrd

    if like is not None and like.header is not None:
        header = copy.deepcopy(like.header)
        for key in ("data file", "datafile", "line skip", "lineskip", "byte skip", "byteskip",
                    "type", "dimension", "sizes", "endian"):
            header.pop(key, None)
        header.setdefault("encoding", "gzip")
    else:
        header = {"encoding": "gzip", "spacings": list(_spacing_for(like, data.ndim))}
    nrrd.write(tmp, np.asarray(data), header=header)


def _write_tiff(tmp, data, like):
    import tifffile

    spacing = _spacing_for(like, data.ndim)
    kwargs = {}
    if data.ndim >= 2 and spacing[-1] > 0 and spacing[-2] > 0:
        kwargs["resolution"] = (1.0 / spacing[-1], 1.0 / spacing[-2])
    tifffile.imwrite(tmp, data, metadata={"voxel_spacing": list(spacing)}, **kwargs)


def _write_npy(tmp, data, like):
    with open(tmp, "wb") as f:
        np.save(f, data, allow_pickle=False)


def _write_zarr(tmp, data, like):
    import zarr

    header = (like.header if like is not None and like.header is not None else {}) or {}
    attrs = dict(like.attrs) if like is not None and like.format == "zarr" else {}
    if like is not None and like.format != "zarr" and like.spacing:
        attrs["spacing"] = list(_spacing_for(like, data.ndim))
    if "spacing" in attrs and (not isinstance(attrs["spacing"], (list, tuple))
                               or len(attrs["spacing"]) != data.ndim):
        attrs["spacing"] = list(_spacing_for(like, data.ndim))
    chunks = header.get("chunks")
    if not chunks or len(chunks) != data.ndim:
        chunks = "auto"
    zarr_format = header.get("zarr_format", 3)
    key = header.get("key")
    if key is None:
        store = tmp
        name = None
    else:
        group = zarr.open_group(tmp, mode="w", zarr_format=zarr_format)
        group.attrs.update(header.get("group_attrs") or {})
        store, name = group.store, key
    arr = zarr.create_array(store=store, name=name, shape=data.shape, dtype=data.dtype,
                            chunks=chunks, zarr_format=zarr_format, attributes=attrs,
                            overwrite=True)
    arr[...] = data


def _write_seg(tmp, data, like):
    from .io_slicer import write_segmentation

    write_segmentation(tmp, data, like=like)


_WRITERS = {
    "seg.nrrd": _write_seg,
    "nifti": _write_nifti,
    "nrrd": _write_nrrd,
    "tiff": _write_tiff,
    "npy": _write_npy,
    "zarr": _write_zarr,
}
