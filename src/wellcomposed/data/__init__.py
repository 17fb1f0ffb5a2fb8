"""Sample data: a real brain tissue segmentation and synthetic noisy volumes.

The bundled volume ``tissue_icbm152.npz`` is a CSF / grey-matter /
white-matter label map (0 background, 1 CSF, 2 GM, 3 WM) of 197 x 233 x 189
voxels of 1 mm, derived from the ICBM152 2009a nonlinear symmetric atlas
probability maps (McConnell Brain Imaging Centre, Montreal Neurological
Institute, McGill University) by ``tools/make_sample.py``.  Its copyright
notice and the derivation are in ``NOTICE-ICBM152.txt`` next to it.

Only numpy is needed at runtime.

Functions
---------
load_tissue
    The label volume (uint8).
load_tissue_with_geometry
    The label volume with its affine and voxel spacing.
load_tissue_mask
    One tissue (``"csf"``, ``"gm"`` or ``"wm"``) as a boolean mask.
add_noise_g3
    The G3 noise recipe: Gaussian noise added to a mask, then thresholded.
noisy_phantom
    Two overlapping balls passed through :func:`add_noise_g3`.
load_parcellation
    An atlas-like parcellation of the bundled brain into many labels, with its label table.
"""

from __future__ import annotations

import functools
import numbers
import types
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = [
    "TISSUE_LABELS",
    "load_tissue",
    "load_tissue_with_geometry",
    "load_tissue_mask",
    "add_noise_g3",
    "noisy_phantom",
    "load_parcellation",
]

_SAMPLE_FILE = "tissue_icbm152.npz"

#: Label value of each tissue class in :func:`load_tissue`.
TISSUE_LABELS = types.MappingProxyType({"background": 0, "csf": 1, "gm": 2, "wm": 3})

_MASK_NAMES = ("csf", "gm", "wm")


def _read_sample_bytes() -> bytes:
    try:
        return resources.files(__name__).joinpath(_SAMPLE_FILE).read_bytes()
    except (ModuleNotFoundError, TypeError):  # module loaded outside its package
        return (Path(__file__).resolve().parent / _SAMPLE_FILE).read_bytes()


@functools.lru_cache(maxsize=1)
def _sample() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read the bundled npz once; the cached arrays are made read-only."""
    import io

    with np.load(io.BytesIO(_read_sample_bytes()), allow_pickle=False) as npz:
        labels = np.ascontiguousarray(npz["labels"], dtype=np.uint8)
        affine = np.asarray(npz["affine"], dtype=np.float64)
        spacing = np.asarray(npz["spacing"], dtype=np.float64)
    for arr in (labels, affine, spacing):
        arr.flags.writeable = False
    return labels, affine, spacing


def load_tissue() -> np.ndarray:
    """Load the ICBM152 CSF / GM / WM label volume.

    Returns
    -------
    labels : numpy.ndarray of uint8, shape (197, 233, 189)
        0 background, 1 CSF, 2 grey matter, 3 white matter (see
        :data:`TISSUE_LABELS`), in the array order of the source NIfTI files
        (voxel ``(i, j, k)``; 1 mm isotropic).  A fresh, writable array on
        every call: modifying it does not affect later calls.

    See Also
    --------
    load_tissue_with_geometry : the same volume with its affine and spacing.
    load_tissue_mask : one tissue as a boolean mask.

    Notes
    -----
    Derived from the ICBM152 2009a nonlinear symmetric GM and WM probability
    maps and T1 template shipped with nilearn 0.14.1; copyright notice and
    derivation in ``NOTICE-ICBM152.txt``.

    Examples
    --------
    >>> import numpy as np
    >>> from wellcomposed.data import load_tissue
    >>> labels = load_tissue()
    >>> labels.shape, labels.dtype
    ((197, 233, 189), dtype('uint8'))
    >>> np.unique(labels).tolist()
    [0, 1, 2, 3]
    """
    return _sample()[0].copy()


def load_tissue_with_geometry() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Load the label volume together with its geometry.

    Returns
    -------
    labels : numpy.ndarray of uint8, shape (197, 233, 189)
        As returned by :func:`load_tissue`.
    affine : numpy.ndarray of float64, shape (4, 4)
        Voxel-to-world (MNI, mm) affine of the source NIfTI files.
    spacing : numpy.ndarray of float64, shape (3,)
        Voxel size in mm along each array axis.

    All three are fresh, writable arrays.

    Examples
    --------
    >>> from wellcomposed.data import load_tissue_with_geometry
    >>> labels, affine, spacing = load_tissue_with_geometry()
    >>> affine.shape, spacing.tolist()
    ((4, 4), [1.0, 1.0, 1.0])
    >>> (affine @ [0, 0, 0, 1]).tolist()  # world position of voxel (0, 0, 0)
    [-98.0, -134.0, -72.0, 1.0]
    """
    labels, affine, spacing = _sample()
    return labels.copy(), affine.copy(), spacing.copy()


def load_tissue_mask(tissue: str = "wm") -> np.ndarray:
    """Load one tissue of the ICBM152 label volume as a boolean mask.

    Parameters
    ----------
    tissue : {"csf", "gm", "wm"}, default "wm"
        Cerebrospinal fluid, grey matter or white matter (case-insensitive).

    Returns
    -------
    mask : numpy.ndarray of bool, shape (197, 233, 189)
        True where :func:`load_tissue` has that tissue's label.

    Raises
    ------
    ValueError
        If `tissue` is not one of the names above.

    Examples
    --------
    >>> from wellcomposed.data import load_tissue_mask
    >>> wm = load_tissue_mask("wm")
    >>> wm.dtype, wm.shape
    (dtype('bool'), (197, 233, 189))
    >>> bool(0.05 < wm.mean() < 0.10)
    True
    """
    key = tissue.lower() if isinstance(tissue, str) else None
    if key not in _MASK_NAMES:
        raise ValueError(
            f"unknown tissue {tissue!r}; expected one of "
            + ", ".join(repr(n) for n in _MASK_NAMES)
        )
    return _sample()[0] == TISSUE_LABELS[key]


def _check_sigma(sigma) -> float:
    if isinstance(sigma, (bool, np.bool_)) or not isinstance(sigma, numbers.Real):
        raise ValueError(f"sigma must be a real number >= 0, got {sigma!r}")
    value = float(sigma)
    if not value >= 0 or not np.isfinite(value):  # also rejects NaN
        raise ValueError(f"sigma must be a finite number >= 0, got {sigma!r}")
    return value


def add_noise_g3(mask, sigma: float, *, seed=None) -> np.ndarray:
    """Corrupt a binary mask with the G3 recipe: Gaussian noise, then threshold.

    Each voxel value ``float(mask)`` (0.0 or 1.0) gets independent Gaussian
    noise of mean 0 and standard deviation `sigma`; voxels whose noisy value
    is ``> 0.5`` are foreground.  A voxel thus flips with probability
    ``P(N(0, sigma) > 0.5)``, the same for background and foreground.

    Parameters
    ----------
    mask : array_like
        Binary volume (any shape).  Non-boolean input is taken as
        ``mask != 0``.  It is never modified.
    sigma : float
        Standard deviation of the noise, ``>= 0``.  ``sigma=0`` returns a
        copy of the mask.
    seed : None, int, numpy.random.SeedSequence or numpy.random.Generator, optional
        Passed to :func:`numpy.random.default_rng`; the same seed gives the
        same result.  ``None`` draws fresh entropy.

    Returns
    -------
    noisy : numpy.ndarray of bool
        New array, same shape as `mask`.

    Raises
    ------
    ValueError
        If `sigma` is negative, NaN, infinite or not a real number.

    Examples
    --------
    >>> import numpy as np
    >>> from wellcomposed.data import add_noise_g3
    >>> mask = np.zeros((8, 8, 8), dtype=bool)
    >>> mask[2:6, 2:6, 2:6] = True
    >>> bool((add_noise_g3(mask, 0.0) == mask).all())
    True
    >>> a = add_noise_g3(mask, 0.4, seed=7)
    >>> b = add_noise_g3(mask, 0.4, seed=7)
    >>> bool((a == b).all()), a.dtype
    (True, dtype('bool'))
    """
    sigma = _check_sigma(sigma)
    arr = np.asarray(mask)
    binary = arr if arr.dtype == bool else arr != 0
    if sigma == 0.0:
        return binary.copy()
    rng = np.random.default_rng(seed)
    noisy = binary.astype(np.float64)
    noisy += rng.normal(0.0, sigma, size=binary.shape)
    return noisy > 0.5


def noisy_phantom(shape=(64, 64, 64), *, sigma: float = 0.3, seed=0) -> np.ndarray:
    """Synthetic noisy test volume: two overlapping balls with G3 noise.

    The clean object is the union of two solid balls, centred at 40 % and
    60 % of the extent of each axis, with radii 25 % and 20 % of the smallest
    extent; it is then passed through :func:`add_noise_g3`.

    Parameters
    ----------
    shape : tuple of 3 ints, default (64, 64, 64)
        Shape of the volume (each at least 1).
    sigma : float, default 0.3
        Noise standard deviation (see :func:`add_noise_g3`); 0 gives the
        clean balls.
    seed : int or None, default 0
        Random seed (see :func:`add_noise_g3`); the same seed gives the same
        volume.

    Returns
    -------
    volume : numpy.ndarray of bool, shape `shape`

    Raises
    ------
    ValueError
        If `shape` is not three positive integers or `sigma` is invalid.

    Examples
    --------
    >>> from wellcomposed.data import noisy_phantom
    >>> vol = noisy_phantom()
    >>> vol.shape, vol.dtype
    ((64, 64, 64), dtype('bool'))
    >>> bool((noisy_phantom(seed=3) == noisy_phantom(seed=3)).all())
    True
    >>> clean = noisy_phantom(sigma=0)
    >>> bool(clean[25, 25, 25]), bool(clean[0, 0, 0])
    (True, False)
    """
    try:
        dims = tuple(shape)
    except TypeError:
        dims = ()
    if len(dims) != 3 or not all(
        isinstance(n, numbers.Integral) and not isinstance(n, (bool, np.bool_)) and n >= 1
        for n in dims
    ):
        raise ValueError(f"shape must be a tuple of 3 positive integers, got {shape!r}")
    sigma = _check_sigma(sigma)

    dims = tuple(int(n) for n in dims)
    grid = np.ogrid[tuple(slice(0, d) for d in dims)]
    smallest = min(dims)
    clean = np.zeros(dims, dtype=bool)
    for frac, radius in ((0.4, 0.25 * smallest), (0.6, 0.20 * smallest)):
        dist2 = sum((g - frac * (d - 1)) ** 2 for g, d in zip(grid, dims))
        clean |= dist2 <= radius**2
    return add_noise_g3(clean, sigma, seed=seed)


def _palette(n, seed):
    """``n`` distinct, saturated RGBA colours (golden-ratio hues), deterministic."""
    import colorsys

    h0 = np.random.default_rng(seed).random()
    out = []
    for k in range(n):
        h = (h0 + 0.618033988749895 * k) % 1.0
        s, v = (0.75, 0.95) if k % 2 == 0 else (0.55, 0.8)
        out.append(tuple(float(c) for c in colorsys.hsv_to_rgb(h, s, v)) + (1.0,))
    return out


def _farthest_seeds(points, k, rng):
    """``k`` rows of ``points`` spread by farthest-point sampling from a random start."""
    chosen = [int(rng.integers(len(points)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return points[chosen]


@functools.lru_cache(maxsize=4)
def _parcellation(n_labels, seed):
    from scipy.spatial import cKDTree

    tissue, affine, _ = _sample()
    n_ctx = n_labels - 3
    out = np.zeros(tissue.shape, np.uint16)
    out[tissue == 1] = 24  # FreeSurfer: CSF
    ijk = np.indices(tissue.shape[:1], dtype=np.float64)[0]
    x_world = affine[0, 0] * ijk + affine[0, 3]  # the x axis is array axis 0 here
    left_rows = x_world < 0
    rng = np.random.default_rng(seed)
    names = {0: "Unknown", 24: "CSF", 2: "Left-Cerebral-White-Matter",
             41: "Right-Cerebral-White-Matter"}
    wm = tissue == 3
    out[wm & left_rows[:, None, None]] = 2
    out[wm & ~left_rows[:, None, None]] = 41
    gm = tissue == 2
    for side, rows, base, k in (("lh", left_rows, 1000, (n_ctx + 1) // 2),
                                ("rh", ~left_rows, 2000, n_ctx // 2)):
        if k == 0:
            continue
        coords = np.argwhere(gm & rows[:, None, None])
        sample = coords[rng.choice(len(coords), min(len(coords), 20000), replace=False)]
        seeds = _farthest_seeds(sample.astype(np.float64), k, rng)
        _, nearest = cKDTree(seeds).query(coords, workers=1)
        out[tuple(coords.T)] = (base + 1 + nearest).astype(np.uint16)
        for j in range(k):
            names[base + 1 + j] = f"ctx-{side}-parcel{j + 1:03d}"
    values = sorted(names)
    colors = dict(zip(values, _palette(len(values), seed)))
    colors[0] = (0.0, 0.0, 0.0, 0.0)
    out.flags.writeable = False
    return out, names, colors


def load_parcellation(n_labels: int = 84, *, seed=0):
    """An atlas-like parcellation of the bundled brain into ``n_labels`` labels.

    Built for testing on many-label data like a public atlas (Desikan-Killiany has 84 labels,
    Destrieux about 190): the grey matter of :func:`load_tissue` is cut into ``n_labels - 3``
    cortical parcels (Voronoi cells of seeds spread over each hemisphere by farthest-point
    sampling), the white matter into a left and a right label, and the CSF is one label, with
    FreeSurfer-style values and names (``ctx-lh-parcel001`` = 1001, ``ctx-rh-...`` = 2001,
    2 / 41 left / right white matter, 24 CSF, 0 background). Parcel boundaries, like those of
    real atlases, hold many critical configurations between labels.

    Parameters
    ----------
    n_labels : int, default 84
        Number of labels besides the background, at least 4.
    seed : int, keyword-only, default 0
        Seed of the parcel seeds and the colours (the result is deterministic for a seed).

    Returns
    -------
    labels : numpy.ndarray of uint16, shape (197, 233, 189)
        Fresh, writable.
    affine : numpy.ndarray of float64, shape (4, 4)
        As in :func:`load_tissue_with_geometry`.
    table : wellcomposed.labeltable.LabelTable
        Names and RGBA colours of every value (0 included).

    Examples
    --------
    >>> from wellcomposed.data import load_parcellation
    >>> labels, affine, table = load_parcellation(84)
    >>> labels.dtype, len(np.unique(labels)) - 1
    (dtype('uint16'), 84)
    >>> table.names[1001], table.names[41]
    ('ctx-lh-parcel001', 'Right-Cerebral-White-Matter')
    """
    from ..labeltable import LabelTable

    if isinstance(n_labels, bool) or not isinstance(n_labels, numbers.Integral) \
            or not 4 <= n_labels <= 1000:
        raise ValueError(f"n_labels must be an integer from 4 to 1000, got {n_labels!r}")
    labels, names, colors = _parcellation(int(n_labels), seed)
    return (labels.copy(), _sample()[1].copy(),
            LabelTable(dict(names), dict(colors), "", "generated"))
