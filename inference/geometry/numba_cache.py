"""Where the compiled kernels are cached: numba's own choice, a private fallback, or nowhere.

numba (``cache=True``) stores compiled kernels beside the source (``__pycache__``), in
``NUMBA_CACHE_DIR``, or in the user's cache folder (``~/.cache/numba``); when none of them
is writable it refuses to define the function at all ("cannot cache function ...: no
locator available"), so a user who can write neither the installed package nor a home
folder could not triangulate. :func:`kernel_cache_enabled` runs numba's own locator
search once, before any kernel is defined; when it finds nothing it points numba at a
private folder under the system temporary directory (created 0700, used only if it is
ours and not shared), and failing that the kernels run uncached (compiled in every
process, with one warning).
"""

from __future__ import annotations

import functools
import logging
import os
import stat
import tempfile

import numba as nb
from numba.core import config

logger = logging.getLogger(__name__)

FALLBACK_PREFIX = "oms-numba-cache-"


def _probe() -> None:  # decorated with cache=True only to ask numba for a cache locator
    pass


def _locator_found() -> bool:
    try:
        nb.njit(cache=True)(_probe)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return False
    return True


def _private_folder() -> str | None:
    """A 0700 folder of this user's under the temporary directory, or None."""
    try:
        path = os.path.join(tempfile.gettempdir(), f"{FALLBACK_PREFIX}{os.geteuid()}")
        os.makedirs(path, mode=0o700, exist_ok=True)
        info = os.lstat(path)
    except OSError:
        return None
    # Cached kernels are loaded (unpickled) on import: never use a folder another user
    # could have planted or can write.
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.geteuid() or info.st_mode & 0o077:
        return None
    return path


@functools.cache
def kernel_cache_enabled() -> bool:
    """True when the kernels can be cached (possibly in the private fallback folder)."""
    if _locator_found():
        return True
    folder = _private_folder()
    if folder is not None:
        previous = config.CACHE_DIR
        config.CACHE_DIR = folder
        if _locator_found():
            os.environ["NUMBA_CACHE_DIR"] = folder  # so that a reload of numba's config keeps it
            logger.info("numba kernel cache: no writable default location, using %s", folder)
            return True
        config.CACHE_DIR = previous
    logger.warning(
        "numba kernel cache: no writable location (package folder, NUMBA_CACHE_DIR, home, "
        "temporary directory); the triangulation kernels compile in every process "
        "(set NUMBA_CACHE_DIR to a writable folder to avoid this)"
    )
    return False


CACHE = kernel_cache_enabled()
