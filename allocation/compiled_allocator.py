"""The generated C allocators behind the :class:`~allocation.base.Allocator` interface.

:class:`CompiledAllocator` builds the CasADi form of an allocator (its ``casadi_function``,
:mod:`allocation.methods`), compiles it with :func:`codegen.compile_function`
and calls the shared library in ``_solve``, passing the health and the (pinned, rate-limited)
bounds of the call as inputs. It is what studies use as "the generated C allocator": the same
code as ``rotorftc codegen allocation`` writes, with the input guarding, statuses and result
assembly of the Python allocators.
"""

from __future__ import annotations

import os
from typing import ClassVar

import numpy as np

from codegen import compile_function
from codegen.loop import NotFusable

from .base import Allocator, FusedAllocation
from .methods import ALLOCATORS, CASADI_METHODS, method_allocator
from .problem import AllocationProblem
from .status import AllocationStatus

__all__ = ["CompiledAllocator"]


class CompiledAllocator(Allocator):
    """An allocator whose solve is the generated C code of its method.

    Parameters
    ----------
    problem
        The allocation problem, or a Python allocator whose method, problem, options and
        current health are compiled (``CompiledAllocator(WLSActiveSet(problem, gamma=1e5))``;
        ``method`` is then ignored and ``options`` go to its ``casadi_function``, e.g.
        ``early_exit``). ``B``,
        ``Wv``, ``Wu`` and ``u_pref`` become constants of the
        generated code, health and limits are passed on every call.
    method
        One of :data:`allocation.methods.CASADI_METHODS` (``wpi``, ``rpi``, ``wls``, ``qp``).
    float32
        Compile in single precision.
    tol
        See :class:`~allocation.base.Allocator`; default 1e-6, 1e-4 in single precision (whose
        commands are accurate to ~1e-5 of the range).
    cache_dir
        Library cache (default :func:`codegen.default_cache_dir`).
    **options
        Options of the method (``gamma``, ``normalize_gamma``, ``max_iter``, ``early_exit``).

    Notes
    -----
    The status is that of the Python allocator: "optimal", then "saturated" or
    "infeasible_demand" when the demand is not met (WLS and QP are exact), "solver_failed"
    when WLS reached its iteration cap or qrqp failed (then, as in Python, the redistributed
    pseudo-inverse fallback), "invalid_input" for a non-finite demand. Without a C compiler,
    float64 falls back to CasADi's virtual machine (with a warning), float32 raises; the QP
    has no single-precision version (see :func:`~allocation.qp.qp_function`).
    """

    method: ClassVar[str] = "compiled"
    #: Labels ``compiled-<method>`` set ``method`` (see :mod:`allocation.registry`).
    variant_option: ClassVar[str] = "method"

    def __init__(self, problem: AllocationProblem | Allocator, *, method: str = "rpi",
                 float32: bool = False, tol: float | None = None,
                 cache_dir: str | os.PathLike | None = None, **options) -> None:
        source = problem if isinstance(problem, Allocator) else None
        if source is not None:
            problem, method = source.problem, source.method
        if method not in CASADI_METHODS:
            raise ValueError(f"no generated code for allocation method {method!r}; choose one "
                             f"of {', '.join(CASADI_METHODS)}")
        self.solver_method = method
        self.exact = ALLOCATORS[method].exact
        self.float32 = bool(float32)
        if source is None:
            self.options = dict(options)
            source, form_options = method_allocator(method, problem, **options)
        else:
            self.options = {**source.settings(), **options}
            form_options = dict(options)
        self.function = source.casadi_function(float32=self.float32, **form_options)
        # For the fused loop: the same form split at the health, built when first asked.
        self._stages_of = (source, form_options, self.function)
        self._stages: tuple | None = None
        self.compiled = compile_function(self.function, cache_dir=cache_dir,
                                         float32=self.float32)
        k, m = problem.B.shape
        self._k, self._m = k, m
        self._flat = np.zeros(self.function.nnz_in())
        self._warm = "u_prev" in self.function.name_in()
        super().__init__(problem, tol=(1e-4 if self.float32 else 1e-6) if tol is None else tol)
        if source is not None:
            self.set_health(source.health)

    def _configure(self) -> None:
        k, m = self._k, self._m
        self._flat[k:k + m] = self._health

    def evaluate(
        self,
        v: np.ndarray,
        l_c: np.ndarray,
        umin: np.ndarray,
        umax: np.ndarray,
        u_prev: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, int, bool]:
        """The generated function itself for explicit health and limits.

        Touches neither the allocator's health nor its last command; inputs are not guarded
        (finite values, ``umin <= umax``, health in [0, 1] are the caller's business).

        Parameters
        ----------
        v
            Demand (k,).
        l_c, umin, umax
            Health and limits (m,).
        u_prev
            Warm start of WLS (default: the midpoint of the limits); ignored otherwise.

        Returns
        -------
        tuple
            ``(u, v_achieved, iterations, converged)``.

        Raises
        ------
        RuntimeError
            If the generated function reports a failure (qrqp).
        """
        k, m = self._k, self._m
        x = np.empty(self.function.nnz_in())
        x[:k], x[k:k + m], x[k + m:k + 2 * m], x[k + 2 * m:k + 3 * m] = v, l_c, umin, umax
        if self._warm:
            x[k + 3 * m:] = 0.5 * (np.asarray(umin) + np.asarray(umax)) if u_prev is None \
                else u_prev
        out = np.array(self.compiled.call_flat(x), dtype=float)
        return out[:m], out[m:m + k], int(out[m + k]), bool(out[m + k + 1] > 0.5)

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray | None, int, AllocationStatus]:
        k, m = self._k, self._m
        x = self._flat
        x[:k] = v
        x[k + m:k + 2 * m] = lo
        x[k + 2 * m:k + 3 * m] = hi
        if self._warm:
            start = self._last_u if u0 is None else u0
            x[k + 3 * m:] = 0.5 * (lo + hi) if start is None else start
        try:
            out = self.compiled.call_flat(x)
        except RuntimeError:
            return None, 0, AllocationStatus.SOLVER_FAILED
        u = np.array(out[:m], dtype=float)
        converged = bool(out[m + k + 1] > 0.5)
        return u, max(int(out[m + k]), 0), (AllocationStatus.OPTIMAL if converged
                                            else AllocationStatus.SOLVER_FAILED)

    def fused_form(self) -> FusedAllocation:
        """The generated function itself for the fused loop: the same code both engines run
        (for a form split at the health, :meth:`~allocation.base.Allocator.casadi_stages`, its
        two functions, the health stage run once per reported-health segment: the same
        answer bit for bit).

        Raises
        ------
        codegen.loop.NotFusable
            In single precision (the fused loop is double precision).
        """
        if self.float32:
            raise NotFusable("the generated allocator is single precision; the fused loop is "
                             "double precision")
        source, form_options, built = self._stages_of
        if self.function is not built:  # replaced by the caller: that function it is
            return self._fused_allocation(self.function, ())
        if self._stages is None:
            self._stages = source.casadi_stages(**form_options) or (None, self.function)
        stage, fn = self._stages
        return self._fused_allocation(fn, (), stage)

    def describe(self) -> dict:
        """JSON-able description for run metadata."""
        path = getattr(self.compiled, "library_path", None)
        return {**super().describe(), "method": self.solver_method, "float32": self.float32,
                "options": self.options, "library": None if path is None else str(path)}
