"""Compilation of the per-sample kernels (numba), so that the estimator and the controller keep the loop's deadline.

The loop's numerics are small (a 9-state filter, two 5-state observers) and run once per sample: in interpreted
Python their cost is the interpreter's and numpy's call overhead, not arithmetic. A function decorated with
:func:`kernel` is compiled by numba the first time it is called (machine code cached next to the module, so a
process started later loads it in milliseconds) and runs at the speed of C with no other change: the same source,
plain loops over float64 arrays and floats, IEEE arithmetic (no ``fastmath``: no reassociation, no contraction).

Without numba installed (a warning says so at import), or with ``NUMBA_DISABLE_JIT=1`` (numba's own switch), the
kernels run as the Python they are written in: the same results, to the last bit of the arithmetic (``math``
functions may differ by an ulp), at interpreted speed: about 2 ms per sample for the robust path with
``algebraic_ekf``, too slow for the real-time loop. :data:`COMPILED` says which.
"""

from __future__ import annotations

import warnings

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the package usable without it
    numba = None
    warnings.warn(
        "numba is not installed: avc_ros's per-sample kernels run interpreted, about 2 ms per sample for the robust "
        "path with algebraic_ekf (the ECP's period is 0.884 ms): offline analysis works, the real-time loop will not "
        "keep its deadline. pip install numba",
        RuntimeWarning,
        stacklevel=2,
    )

#: The kernels are compiled (numba is installed and not disabled).
COMPILED = numba is not None and not numba.config.DISABLE_JIT


def kernel(fn):
    """Compile ``fn`` with numba (``nopython``, cached, releasing the GIL), or return it unchanged without numba.

    The compiled function keeps the interpreted one as ``fn.py_func`` (the tests compare the two)."""
    if numba is None:
        fn.py_func = fn
        return fn
    compiled = numba.njit(cache=True, nogil=True)(fn)
    if not hasattr(compiled, "py_func"):  # (NUMBA_DISABLE_JIT=1 hands the function back)
        compiled.py_func = fn
    return compiled
