"""The ``fast-sw`` extra's compiled paths (numba): whether they may be used, and loading one with a fallback.

Each is optional and gives the same result as the numpy/OpenCV code it replaces, so a numba that cannot load or
compile here (one built for another numpy, say) only costs speed: one warning per compiled module and process, and
the plain path. ``ASCSW_SW_COMPILED=0`` turns all of them off (SW's matching and labelling, the projector's depth
gather, back-projection and voxel grid).
"""
from __future__ import annotations

import importlib.util
import os
import warnings
from typing import Callable, Optional, TypeVar

T = TypeVar("T")
F = TypeVar("F", bound=Callable)


def allowed() -> bool:
    """numba is installed and ``ASCSW_SW_COMPILED`` is not 0."""
    return os.environ.get("ASCSW_SW_COMPILED", "1") != "0" and importlib.util.find_spec("numba") is not None


def load_or_warn(load: Callable[[], T], what: str, instead: str, stacklevel: int = 2) -> Optional[T]:
    """``load()`` (which imports and warms up a compiled module), or None with a warning naming ``what`` failed and
    ``instead``, what is used in its place; ``stacklevel`` as for warnings.warn, counted from this function's
    caller. Callers cache the result: once per process."""
    try:
        return load()
    except Exception as e:  # noqa: BLE001 - an optional accelerator: any failure falls back to the same result
        warnings.warn(f"numba is installed but the compiled {what} failed to load ({type(e).__name__}: {e}); using "
                      f"{instead}. Install a numba that matches this numpy, or set ASCSW_SW_COMPILED=0.",
                      RuntimeWarning, stacklevel=stacklevel + 1)
        return None


def jit(fn: F) -> F:
    """numba's compilation of ``fn`` (for the compiled modules, which import numba anyway), cached on disk where
    numba finds a writable place (the package's __pycache__, or NUMBA_CACHE_DIR); a read-only install without one
    compiles once per process instead (~1 s at start)."""
    from numba import njit

    try:
        return njit(cache=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return njit(fn)
