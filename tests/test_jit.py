"""vss_core.jit: kernels compiled on their first call."""

from __future__ import annotations

import pytest


def test_a_kernel_whose_first_compile_fails_compiles_on_the_next_call(monkeypatch):
    """vss_core.jit: a failed first compile (numba missing, interrupted) leaves the
    module's kernels pending, so the next call compiles them instead of recursing."""
    import builtins
    import sys
    import types

    from vss_core import jit

    mod = types.ModuleType("vss_jit_probe")
    sys.modules[mod.__name__] = mod
    monkeypatch.setitem(sys.modules, mod.__name__, mod)

    def twice(x):  # pragma: no cover - compiled
        return 2 * x

    twice.__module__ = mod.__name__
    mod.twice = jit.njit(cache=False)(twice)
    real = builtins.__import__

    def no_numba(name, *args, **kwargs):
        if name == "numba":
            raise ImportError("numba is being upgraded")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_numba)
    with pytest.raises(ImportError, match="being upgraded"):
        mod.twice(3)
    monkeypatch.setattr(builtins, "__import__", real)
    assert mod.twice(3) == 6


def test_kernels_calling_each_other_by_name_run_compiled():
    """The stabilisation kernels (one calls another by name) give the same maps whether
    or not numba has compiled them yet, and afterwards the module holds dispatchers."""
    import numpy as np

    from vss_core.similarity import warp

    rng = np.random.default_rng(0)
    depth = (600 + rng.random((40, 50))).astype(np.float32)
    a, b = warp.inverse_matrices(np.eye(3), np.array([0.5, -0.3, 0.0]))
    d, disp = warp.warp_depth(depth, a, b, (0.0, 0.0, 650.0), (1.0, 1.0), depth)
    assert type(warp._sample_nan).__name__ == "CPUDispatcher"
    ref, _ = warp.warp_depth(depth, a, b, (0.0, 0.0, 650.0), (1.0, 1.0), depth)
    np.testing.assert_array_equal(d, ref)
    assert np.isfinite(d[5:-5, 5:-5]).all() and np.abs(disp[1, 5:-5, 5:-5] - 0.5).max() < 1e-6  # t = +0.5 mm: frame 0.5 px right
