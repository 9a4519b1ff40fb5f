"""Compilation of the per-sample kernels (numba), so that the estimator and the controller keep the loop's deadline.

The loop's numerics are small (a 9-state filter, two 5-state observers, the simulated plant's RK4 step, the
tracker's sums over its receding windows) and run once per sample: in interpreted Python their cost is the
interpreter's and numpy's call overhead, not arithmetic. A function decorated with
:func:`kernel` is compiled by numba the first time it is called (machine code cached next to the module, so a
process started later loads it in milliseconds) and runs at the speed of C with no other change: the same source,
plain loops over float64 arrays and floats, IEEE arithmetic (no ``fastmath``: no reassociation, no contraction).

Without numba installed (a warning says so at the first kernel call), or with ``NUMBA_DISABLE_JIT=1`` (numba's own
switch), the kernels run as the Python they are written in: the same results, to the last bit of the arithmetic
(``math`` functions may differ by an ulp), at interpreted speed: about 2 ms per sample for the robust path with
``algebraic_ekf``, too slow for the real-time loop. :data:`COMPILED` says which.

numba itself (0.4 s to import) is imported at the first call of a kernel, not when a module that defines kernels
is: reading a parameter file, whose schema holds the default estimator's and law's parameters, imports those
modules, and a command that never runs the loop (``avc analyze``, ``avc bag``) never pays for numba.
"""

from __future__ import annotations

import functools
import sys
import warnings

_numba = None  # the numba module once imported; False if it is not installed
_pending: dict[str, list] = {}  # module name -> its kernels not yet handed to numba


def _load():
    """numba (imported on the first need), or None without it (warned once)."""
    global _numba
    if _numba is None:
        try:
            import numba

            _numba = numba
        except ImportError:  # pragma: no cover - numba is a dependency; this keeps the package usable without it
            _numba = False
            warnings.warn(
                "numba is not installed: avc_ros's per-sample kernels run interpreted, about 2 ms per sample for the "
                "robust path with algebraic_ekf (the ECP's period is 0.884 ms): offline analysis works, the real-time "
                "loop will not keep its deadline. pip install numba",
                RuntimeWarning,
                stacklevel=3,
            )
    return _numba or None


def __getattr__(name: str):
    if name == "COMPILED":  # (computed on first use: it needs numba)
        numba = _load()
        return numba is not None and not numba.config.DISABLE_JIT
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _dispatcher(fn):
    numba = _load()
    if numba is None:
        return fn
    compiled = numba.njit(cache=True, nogil=True)(fn)
    if not hasattr(compiled, "py_func"):  # (NUMBA_DISABLE_JIT=1 hands the function back)
        compiled.py_func = fn
    return compiled


def _bind(module: str) -> None:
    """Hand every pending kernel of ``module`` to numba and rebind the module's names to them, all at once: a
    kernel that calls another is typed by numba against the module's globals, which must be numba functions then
    (numba compiles each on its first call, with the argument types of that call)."""
    mod = sys.modules[module]
    for proxy in _pending.pop(module, ()):
        proxy._target = _dispatcher(proxy.py_func)
        if getattr(mod, proxy.py_func.__name__, None) is proxy:
            setattr(mod, proxy.py_func.__name__, proxy._target)


class _Kernel:
    """A kernel before its first call: the call imports numba, binds the module's kernels and forwards. A lazy one
    runs interpreted instead, until its module is bound (:func:`bind`, or a call of one of its eager kernels)."""

    def __init__(self, fn, lazy: bool = False):
        functools.update_wrapper(self, fn)
        self.py_func = fn
        self.lazy = lazy
        self._target = None
        _pending.setdefault(fn.__module__, []).append(self)

    def __call__(self, *args):
        if self._target is None:
            if self.lazy:
                return self.py_func(*args)
            _bind(self.py_func.__module__)
        return self._target(*args)


def kernel(fn):
    """Compile ``fn`` with numba (``nopython``, cached, releasing the GIL) at its first call, or run it as it is
    without numba. The function keeps the interpreted one as ``fn.py_func`` (the tests compare the two)."""
    return _Kernel(fn)


def lazy_kernel(fn):
    """As :func:`kernel`, but a call does not import numba: the function runs interpreted until its module is bound
    (:func:`bind`), and compiled from then on. For code that also runs where numba is not otherwise needed (the
    plant's step in ``avc analyze``'s uncontrolled companion: numba's import would cost more than it saves there),
    and that must never be compiled in the middle of a run (a module is bound when the caller chooses)."""
    return _Kernel(fn, lazy=True)


def loaded() -> bool:
    """Whether numba has been imported (by a kernel's first call, or :func:`bind`)."""
    return bool(_numba)


def bind(module: str) -> bool:
    """Hand ``module``'s kernels, the lazy ones too, to numba now (importing numba if needed); False without numba."""
    if _load() is None:
        return False
    _bind(module)
    return True
