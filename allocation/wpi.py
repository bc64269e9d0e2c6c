"""Weighted pseudo-inverse allocation (6-13) with fault-updated weights, clipped to the limits.

Solves, without limits, ``min ||Wu (u - u_pref)||`` over the minimisers of ``||Wv (B u - v)||``,
for a full-row-rank ``B`` the weighted pseudo-inverse (6-13)
``u = u_pref + W^-1 B' (B W^-1 B')^-1 (v - B u_pref)``, ``W = Wu' Wu`` (the thesis prints W where
W^-1 is meant; see docs/theory.md), and clips the result to the limits. Saturation is handled by
clipping only: do not expect the demand to be met when a motor saturates (the redistributed
pseudo-inverse of :mod:`allocation.rpi` and the optimal methods do better there).
"""

from __future__ import annotations

from typing import ClassVar

import casadi as ca
import numpy as np

from .base import Allocator
from .casadi_problem import Constants, Faulted, allocation_outputs, symbols, tolerances
from .kernels import affine_first_step, diagonal_of
from .rules import CASADI, NUMPY, starting_point
from .status import AllocationStatus

__all__ = ["PseudoInverseBase", "WeightedPseudoInverse"]


class PseudoInverseBase(Allocator):
    """Shared precomputation of the pseudo-inverse methods: the first pseudo-inverse solution,
    the working motors free, as an affine map ``offset + gain v`` of the demand."""

    def _configure(self) -> None:
        p = self.problem
        self._free0 = self._healthy
        self._wu_diag = diagonal_of(self._Wu_eff)
        start = starting_point(self._static_bounds[0], p.u_pref, NUMPY, free=self._free0)
        if self._free0.any():
            self._offset, self._gain = affine_first_step(self._B_eff, start, self._free0, p.Wv,
                                                         self._Wu_eff, p.u_pref)
        else:
            self._offset, self._gain = start, np.zeros((p.m, p.k))


class WeightedPseudoInverse(PseudoInverseBase):
    """Weighted pseudo-inverse (6-13) with fault-updated weights, clipped to the limits.

    A heuristic (``exact = False``): when a motor saturates the clipped command misses the
    demand and the status is "saturated", even where another command would meet it.
    """

    method: ClassVar[str] = "wpi"
    title: ClassVar[str] = ("weighted pseudo-inverse (6-13), fault-updated weights, clipped to "
                            "the limits")
    has_casadi_form: ClassVar[bool] = True

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        # The base class clips to the limits.
        return self._offset + self._gain @ v, 1, AllocationStatus.OPTIMAL

    def _casadi_form(self, *, float32: bool = False, name: str | None = None) -> ca.Function:
        """The CasADi form: ``(v, l_c, umin, umax) -> (u, v_achieved, iterations, converged)``.

        The free motors are the working ones (``l_c >= 1e-6``), as in Python; iterations and
        converged are 1. See :meth:`allocation.base.Allocator.casadi_function`.
        """
        c = Constants.of(self.problem)
        k, m = c.shape
        x = symbols(k, m)
        f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
        start = starting_point(f.lo, ca.DM(c.u_pref), CASADI, free=f.healthy)
        u, _, _, _ = f.subproblem(start, f.healthy, 0.0, True, tolerances(float32).rank)
        return allocation_outputs(name or f"alloc_{self.method}", x, u, f, ca.SX(1), ca.SX(1))
