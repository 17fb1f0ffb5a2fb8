"""Where numba keeps the compiled kernels (``cache=True``) when the package directory is read-only.

numba caches next to the source files (``__pycache__``). A system-wide or read-only install
cannot be written there, and every run would compile again (about 20 s). :func:`configure`
points ``NUMBA_CACHE_DIR`` at a user cache directory in that case. It must run before numba
compiles anything; ``wellcomposed/__init__.py`` calls it first. An explicit
``NUMBA_CACHE_DIR`` is always respected.
"""

import os
import sys

_APP = "wellcomposed"


def user_cache_dir():
    """The per-user cache directory for numba's files: ``<user cache>/wellcomposed/numba``.

    ``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux, ``~/Library/Caches`` on macOS,
    ``%LOCALAPPDATA%`` on Windows (platformdirs' conventions, without depending on it).
    """
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or os.path.join(os.path.expanduser("~"),
                                                              "AppData", "Local")
    elif sys.platform == "darwin":
        base = os.path.join(os.path.expanduser("~"), "Library", "Caches")
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"),
                                                                ".cache")
    return os.path.join(base, _APP, "numba")


def _writable(directory):
    """Whether files can be created in ``directory``: one ``access(2)`` call, nothing written.

    ``access`` answers for mode bits, ACLs and read-only mounts (``EROFS``) alike, and for root
    (who may write anywhere but on a read-only mount); this runs at every ``import wellcomposed``,
    so it must not create a file (a probe file cost a create + unlink on every import, worse on
    network file systems). numba makes its own check before writing its cache.
    """
    flags = os.W_OK | os.X_OK
    try:
        if os.access in os.supports_effective_ids:
            return os.access(directory, flags, effective_ids=True)
        return os.access(directory, flags)
    except (OSError, ValueError):  # pragma: no cover - a path the OS cannot take
        return False


def configure(package_dir=None, environ=None):
    """Set ``NUMBA_CACHE_DIR`` to :func:`user_cache_dir` if the package dir is not writable.

    Returns the cache directory chosen, or None when nothing was changed (the variable was
    already set, or numba can cache next to the sources). Never raises.
    """
    environ = os.environ if environ is None else environ
    if environ.get("NUMBA_CACHE_DIR"):
        return None
    package_dir = package_dir or os.path.dirname(os.path.abspath(__file__))
    pycache = os.path.join(package_dir, "__pycache__")
    target = pycache if os.path.isdir(pycache) else package_dir
    if _writable(target):
        return None
    cache = user_cache_dir()
    try:
        os.makedirs(cache, exist_ok=True)
    except OSError:
        return None
    if not _writable(cache):
        return None
    environ["NUMBA_CACHE_DIR"] = cache
    config = sys.modules.get("numba.core.config")
    if config is not None and environ is os.environ:  # numba imported first: tell it too
        config.CACHE_DIR = cache
    return cache
