"""The one decorator that turns the scalar mathematics into numba code.

Compilation is lazy (no signatures), so importing :mod:`wmr_ftc` compiles nothing;
``cache=True`` stores the machine code beside the sources so a second process starts
fast. ``error_model="numpy"`` makes a division by zero give inf/NaN (which the engines
treat as "outside the envelope") instead of raising inside compiled code.
Set ``NUMBA_DISABLE_JIT=1`` to run the same functions as plain Python.
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


def jit(fn: F) -> F:
    return numba.njit(cache=True, error_model="numpy", nogil=True)(fn)  # type: ignore[return-value]
