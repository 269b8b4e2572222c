"""numba compilation for the project's kernels, with a cache that knows what each kernel calls.

Why not plain ``numba.njit(cache=True)``: numba keys a cached kernel by the source of the file it is defined
in, but a compiled call to a function of another file (``undistort_kernel.distort_one`` from the pose LM,
say) is built into the caller's machine code. After an edit to the callee, the caller's cache still
matches its own file, and the old code would run, silently. ``njit(deps=...)`` puts the cache in a folder
named by a hash of the kernel's own file and of every module it calls, so an edit anywhere in that set
compiles afresh. numba is a hard dependency; the numpy oracles the kernels are tested against live in
``tests/oracles.py``.
"""

from __future__ import annotations

import hashlib
import inspect
import os
from pathlib import Path
from types import ModuleType

import numba

_CACHE_DIRS: set[str] = set()       # every cache folder a kernel imported so far uses


def _cache_dir(files: list[str]) -> str:
    h = hashlib.sha256()
    for f in sorted(set(files)):
        h.update(Path(f).read_bytes())
    key = "numba-" + h.hexdigest()[:16]
    home = Path(files[0]).parent / "__pycache__"
    if os.access(home if home.exists() else home.parent, os.W_OK):
        return str(home / key)
    return str(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ram-toolkit" / key)


def njit(fn=None, *, deps: tuple[ModuleType, ...] = (), **options):
    """``numba.njit(cache=True, nogil=True, **options)``, cached under a key of ``fn``'s file and ``deps``'
    files (the modules whose compiled functions ``fn`` calls). Usable as ``@njit`` or ``@njit(deps=(m,))``."""
    def wrap(f):
        files = [inspect.getsourcefile(f)] + [inspect.getsourcefile(m) for m in deps]
        old = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = _cache_dir(files)      # read once, when the dispatcher sets up its cache
        _CACHE_DIRS.add(numba.config.CACHE_DIR)
        try:
            return numba.njit(cache=True, nogil=True, **options)(f)
        finally:
            numba.config.CACHE_DIR = old
    return wrap if fn is None else wrap(fn)


def without_blas_probe() -> None:
    """Import numba's array-math lowering with its BLAS probe answered "none", once, before the first kernel
    loads (``corners.load_kernels`` calls it on its thread).

    Why: numba imports ``numba.np.arraymath`` when it sets up its compiler, on a process's first kernel, and
    that module probes for BLAS by importing ``scipy.linalg`` (0.17-0.19 s, most of it scipy's array-API
    layer reading every attribute of numpy), which every ``ram map`` and ``ram estimate`` waited for before
    its first frame's refinement. No kernel here calls BLAS (``small_linalg`` says why), and the probe only
    decides whether ``np.dot`` of two vectors in a kernel lowers to BLAS or to a loop, so the answer changes
    no kernel of this project; numba's linear algebra still finds scipy's BLAS when a kernel asks for it."""
    import sys

    if "numba.np.arraymath" in sys.modules:
        return
    from numba.np import linalg

    probe = linalg.ensure_blas

    def absent():
        raise ImportError("BLAS probe skipped (mapper.jit.without_blas_probe)")

    linalg.ensure_blas = absent
    try:
        from numba.np import arraymath
    finally:
        linalg.ensure_blas = probe
    arraymath.ensure_blas = probe


def cold_kernels() -> bool:
    """Whether some kernel imported so far has nothing cached yet, so that its first call compiles (40-60 s
    for all of them on a fresh machine; ``python -m mapper.warm`` does it once). A cache folder holds the
    kernels of one file with one set of dependencies and gets an index (``.nbi``) per compiled kernel, so an
    empty or missing folder is a file whose kernels were never compiled against these sources."""
    return any(not any(Path(d).rglob("*.nbi")) for d in _CACHE_DIRS)
