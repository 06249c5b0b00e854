"""Compiled kernels, with numba started on their first call.

Importing numba takes about 0.3 s and starting its compiler (even to load a cached
kernel) about 0.5 s more.  A process that never calls a kernel -- a synthesis that plans
and draws its preview, a ``vss info`` -- pays neither: :func:`njit` marks a kernel, and
the first call of any kernel of a module compiles (or loads from numba's cache) every
kernel of that module, putting the compiled dispatchers in place of the wrappers in the
module, so kernels that call each other by name call compiled code.
"""

from __future__ import annotations

import functools
import sys
import threading
from collections.abc import Callable

__all__ = ["njit", "compiled"]

_lock = threading.Lock()
_pending: dict[str, list] = {}


def njit(**options) -> Callable:
    """``numba.njit(**options)``, applied on the kernel's first call.

    The wrapper returned keeps the Python function as ``py_func`` (as numba's
    dispatchers do).
    """
    def mark(func: Callable) -> Callable:
        _pending.setdefault(func.__module__, []).append((func, options))
        done = None

        @functools.wraps(func)
        def kernel(*args):
            nonlocal done
            if done is None:
                done = compiled(func)
            return done(*args)

        kernel.py_func = func
        return kernel

    return mark


def compiled(func: Callable):
    """The numba dispatcher of kernel ``func`` (compiling its module's kernels first)."""
    module = sys.modules[func.__module__]
    with _lock:
        todo = _pending.get(func.__module__)
        if todo:
            import numba  # a failure here leaves the kernels pending: the next call retries

            for f, options in todo:
                setattr(module, f.__name__, numba.njit(**options)(f))
            del _pending[func.__module__]
    return getattr(module, func.__name__)
