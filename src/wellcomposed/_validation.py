"""Input checks shared by the public functions: one clear error, never a copy we do not need."""

import numpy as np

__all__ = ["as_volume", "check_float_values", "float_problem", "native_c_contiguous"]


def as_volume(array, *, name="mask"):
    """Validate ``array`` and return it as a 3D array of an integer or bool dtype.

    2D input becomes a one-slice volume (a view). Integral floats are converted to int64 (or to
    bool for masks, by the caller). Nothing is copied unless conversion requires it, and the
    input is never modified.

    Returns
    -------
    volume : ndarray, ndim 3
    original_ndim : int
    original_dtype : numpy.dtype (differs from ``volume.dtype`` for float input)
    """
    if not isinstance(array, np.ndarray):
        if hasattr(array, "__array__") or isinstance(array, (list, tuple)):
            array = np.asarray(array)
        else:
            raise TypeError(
                f"{name} must be a numpy array (or array-like) of integers or booleans; "
                f"received {type(array).__name__}. Convert it with numpy.asarray first."
            )
    kind = array.dtype.kind
    if kind in "OSUVMm" or kind == "c":
        raise TypeError(
            f"{name} must hold booleans, integers or integral floats; received dtype "
            f"{array.dtype}. Convert it to an integer label image first, e.g. "
            f"`{name}.astype(np.uint8)` for a mask."
        )
    if array.ndim not in (2, 3):
        hint = (
            " Iterate over the extra axis, e.g. `[wc.repair(v) for v in volume]` for a time series."
            if array.ndim > 3
            else ""
        )
        raise ValueError(
            f"{name} must be a 2D image or a 3D volume; received an array with ndim="
            f"{array.ndim} and shape {array.shape}.{hint}"
        )
    if kind == "f":
        check_float_values(array, name=name)
        original_dtype = array.dtype
        array = array.astype(np.int64)
    else:
        original_dtype = array.dtype
    original_ndim = array.ndim
    if array.ndim == 2:
        array = array[np.newaxis]
    return array, original_ndim, original_dtype


def native_c_contiguous(array):
    """A C-contiguous, native byte order version of ``array`` (the array itself if it is one)."""
    if not array.dtype.isnative:
        array = array.astype(array.dtype.newbyteorder("="))
    return np.ascontiguousarray(array)


def float_problem(array):
    """The first value of a float array that is not a finite integer: ``("non-finite", value)``
    or ``("non-integral", value)``; None when every value is one (empty arrays included).

    The one test of float data behind :func:`check_float_values` and the CLI's refusals.

    >>> kind, value = float_problem(np.array([2.0, 0.5]))
    >>> kind, float(value)
    ('non-integral', 0.5)
    >>> float_problem(np.array([1.0, np.inf]))[0]
    'non-finite'
    >>> float_problem(np.array([3.0, -1.0])) is None
    True
    """
    finite = np.isfinite(array)
    if not finite.all():
        return "non-finite", array[~finite].flat[0]
    frac = array != np.round(array)
    if frac.any():
        return "non-integral", array[frac].flat[0]
    return None


def check_float_values(array, *, name="mask"):
    """Refuse float values that are not finite integers inside the int64 range.

    The one check of float input for every path (:func:`as_volume`, and each block of the
    chunked repair): NaN and inf get the same "non-finite" error everywhere.
    """
    problem = float_problem(array)
    if problem is not None and problem[0] == "non-finite":
        raise ValueError(
            f"{name} contains non-finite values (found {problem[1]}); expected booleans or "
            f"integer labels. Replace them first, e.g. `np.nan_to_num({name})`."
        )
    if problem is not None:
        raise ValueError(
            f"{name} has non-integral float values (found {problem[1]}); expected a mask or "
            f"integer labels. Threshold probabilities first, e.g. `{name} > 0.5`."
        )
    if array.size and (array.min() < -(2.0**63) or array.max() >= 2.0**63):
        raise ValueError(
            f"{name} has float values outside the int64 range; expected integer labels."
        )
