"""The one decorator that turns the scalar mathematics into numba code.

Compilation is lazy (no signatures), so importing :mod:`wmr_ftc` compiles nothing;
``cache=True`` stores the machine code so a second process starts fast.
``error_model="numpy"`` makes a division by zero give inf/NaN (which the engines treat
as "outside the envelope") instead of raising inside compiled code.
Set ``NUMBA_DISABLE_JIT=1`` to run the same functions as plain Python.

Why a cache directory of our own: numba invalidates a cached function only when *its
own* source file changes, not when a function it calls in another file does (an engine
would keep running an old ``laws.py`` inlined into it). The cache therefore lives in a
directory named after a hash of all the package's sources, so any change to any module
starts a fresh cache. It is ``$WMR_FTC_CACHE_DIR``, else ``$XDG_CACHE_HOME/wmr-ftc`` or
``~/.cache/wmr-ftc``, each with a ``numba-<hash>`` sub-directory.
"""

from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


@lru_cache(maxsize=1)
def cache_dir() -> str:
    """The numba cache directory for this exact set of package sources."""
    package = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    base = os.environ.get("WMR_FTC_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "wmr-ftc")
    return os.path.join(base, f"numba-{digest.hexdigest()[:16]}")


def jit(fn: F, signature: str | None = None, *, inline: bool = False) -> F:
    """numba.njit(cache=True) with the cache in :func:`cache_dir` (see the module notes);
    with ``signature`` it is compiled for that one signature only (eagerly); ``inline``:
    inlined into its callers by numba (``inline="always"``), so arrays it receives cost
    no reference counting per call."""
    saved = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = cache_dir()  # read once, when the dispatcher's cache is created
    try:
        options: dict[str, Any] = dict(cache=True, error_model="numpy", nogil=True)
        if inline:
            options["inline"] = "always"
        if signature is None:
            return numba.njit(**options)(fn)  # type: ignore[return-value]
        return numba.njit(signature, **options)(fn)  # type: ignore[return-value]
    finally:
        numba.config.CACHE_DIR = saved
