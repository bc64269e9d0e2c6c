"""Sequential desaturation with yaw last: PX4's multicopter mixer (air-mode disabled).

``mode="px4"`` (the default) reproduces PX4-Autopilot's ``ControlAllocationSequentialDesaturation``
on top of its ``ControlAllocationPseudoInverse``: the plain pseudo-inverse of the effective
matrix with failed motors' columns zeroed, normalised as PX4 normalises its mixer, thrust, roll
and pitch mixed and desaturated in turn (the first thrust pass may only reduce thrust, its half
second pass may re-centre), then yaw added with a 15 % margin above the upper limits and thrust
reduced again, and a final clip. ``mode="weighted"`` mixes with the fault-updated weighted
pseudo-inverse (6-13) instead and judges weak entries relative to each column. A heuristic that
solves no optimisation problem: it gives up yaw first, then the other axes as far as needed,
and does not look for the command closest to the demand.

PX4's mode has a CasADi form (``SequentialDesaturation.casadi_function()``): the passes are
loops with fixed bounds, so the same rules
(:func:`allocation.kernels.desaturation_gain` and its twin
:func:`allocation.casadi_kernels.desaturation_gain_sx`) unroll into straight-line code; the
mixer's pseudo-inverse is taken through the Gram matrix with its null space completed
(:func:`allocation.casadi_kernels.gram_solve`). That equals numpy's SVD pseudo-inverse to
round-off (1e-13 on the command in the tests) except for a near-singular effective matrix, where
a Gram pivot below ``1e-12`` of its diagonal counts as zero and numpy's cutoff (singular values
below ``1e-15`` of the largest) decides otherwise.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

import casadi as ca
import numpy as np

from models.validation import require_non_negative

from .casadi_kernels import desaturation_gain_sx, gram_solve
from .casadi_problem import Constants, Faulted, allocation_outputs, symbols, tolerances
from .kernels import desaturation_gain
from .problem import AllocationProblem
from .status import AllocationStatus
from .wpi import PseudoInverseBase

__all__ = ["MODES", "SequentialDesaturation"]

#: The mixers of :class:`SequentialDesaturation`.
MODES: tuple[str, ...] = ("px4", "weighted")
#: Row (and mixer column) of each virtual axis.
THRUST, ROLL, PITCH, YAW = 0, 1, 2, 3
#: PX4 (FRD body axes, thrust along -z) sees rotorftc's (U_z, U_phi, U_theta, U_psi) (x forward,
#: y left, z up) as (-thrust, roll, -pitch, -yaw): the sign of each axis in PX4's frame.
_PX4_SIGN = np.array([-1.0, 1.0, -1.0, -1.0])
#: PX4's constants: ``computeDesaturationGain`` skips normalised mixer entries below 0.2,
#: ``normalizeControlAllocationMatrix`` zeroes entries below 1e-3, ``MINIMUM_YAW_MARGIN``.
_PX4_WEAK, _PX4_ZERO, PX4_YAW_MARGIN = 0.2, 1e-3, 0.15
_FLT_EPSILON = float(np.finfo(np.float32).eps)
#: Entries of a desaturation vector below this fraction of its largest entry are always ignored
#: in the weighted mode: they are round-off, and dividing by them would give huge gains.
_ROUND_OFF = 1e-9


def px4_mixer_scale(mix: np.ndarray) -> np.ndarray:
    """PX4's normalisation of a mixer (``updateControlAllocationMatrixScale``, multicopter).

    ``mix`` is (m, 4) in rotorftc's axis order, columns in PX4's signs. Roll and pitch share
    the larger of ``sqrt(|col|^2 / (n_nonzero / 2))``; yaw is scaled by the column's largest
    (signed) entry; thrust by the mean absolute entry over its nonzero entries
    (PX4-Autopilot, ``src/lib/control_allocation/control_allocation/``
    ``ControlAllocationPseudoInverse.cpp``).

    Returns
    -------
    numpy.ndarray
        The four column scales.
    """
    def roll_pitch(col: np.ndarray) -> float:
        nonzero = int(np.count_nonzero(np.abs(col) > _PX4_ZERO))
        return math.sqrt(float(col @ col) / (nonzero / 2.0)) if nonzero else 1.0

    thrust = np.abs(mix[:, THRUST])
    nonzero = int(np.count_nonzero(thrust > _FLT_EPSILON))
    rp = max(roll_pitch(mix[:, ROLL]), roll_pitch(mix[:, PITCH]))
    return np.array([thrust.sum() / nonzero if nonzero else 1.0, rp, rp, float(mix[:, YAW].max())])


class SequentialDesaturation(PseudoInverseBase):
    """Sequential desaturation with yaw given up first, as PX4 mixes a multicopter.

    A heuristic (``exact = False``): an unmet demand is reported "saturated" by the base class.
    ``iterations`` counts the desaturation passes that moved the command.

    Parameters
    ----------
    problem
        The allocation problem; ``B`` must have the 4 rows (U_z, U_phi, U_theta, U_psi).
    mode
        ``"px4"``: PX4's mixer (the pseudo-inverse of ``B diag(l_c)`` with failed columns
        zeroed, normalised with the scales of the healthy vehicle, as PX4 keeps them after a
        failure; entries below 0.2 of the normalised mixer are not used for gains).
        ``"weighted"``: the fault-updated weighted pseudo-inverse (6-13) of the problem's
        weights, entries below ``weak`` times the column's largest not used.
    yaw_headroom
        Fraction of each command range by which the upper limits are raised while desaturating
        yaw; the final thrust reduction then removes the excess (0.15 as PX4). This buys yaw
        authority with thrust.
    weak
        The weighted mode's relative threshold (``mode="px4"`` uses PX4's absolute 0.2).
    tol
        See :class:`~allocation.base.Allocator`.
    """

    method: ClassVar[str] = "seqdesat"
    title: ClassVar[str] = "PX4's sequential desaturation (air-mode off), yaw given up first"
    exact: ClassVar[bool] = False
    has_casadi_form: ClassVar[bool] = True

    def __init__(self, problem: AllocationProblem, *, mode: Literal["px4", "weighted"] = "px4",
                 yaw_headroom: float = PX4_YAW_MARGIN, weak: float = 0.2,
                 tol: float = 1e-6) -> None:
        if problem.k != 4:
            raise ValueError("sequential desaturation needs the 4 virtual axes "
                             f"(U_z, U_phi, U_theta, U_psi), got k = {problem.k}")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        require_non_negative("yaw_headroom", yaw_headroom)
        if not (math.isfinite(weak) and 0 <= weak < 1):
            raise ValueError(f"weak must be in [0, 1), got {weak}")
        self.mode = mode
        self.yaw_headroom = float(yaw_headroom)
        self.weak = float(weak)
        # PX4 computes the normalisation once, for the configured (healthy) vehicle.
        self._px4_scale = px4_mixer_scale(np.linalg.pinv(problem.B * _PX4_SIGN[:, None]))
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        super()._configure()  # the weighted mixer: offset + gain v
        if self.mode == "px4":
            # ControlAllocator zeroes a failed motor's column; the mixer is its pseudo-inverse
            # (geninv), normalised and with tiny entries set to 0.
            effective = (self._B_eff * self._healthy) * _PX4_SIGN[:, None]
            mix = np.linalg.pinv(effective) / self._px4_scale
            mix[np.abs(mix) < _PX4_ZERO] = 0.0
            self._columns = mix
            self._set_point = self._px4_scale * _PX4_SIGN  # v -> PX4's normalised set-point
            self._offset = np.zeros(self.problem.m)
            self._usable = [np.abs(mix[:, i]) >= _PX4_WEAK for i in range(4)]
        else:
            self._columns = self._gain
            self._set_point = np.ones(4)
            self._usable = [self._strong_entries(self._gain[:, i]) for i in range(4)]
        # Sign of the thrust change per unit step along the thrust column.
        self._thrust_sign = float(np.sign(self._B_eff[THRUST] @ self._columns[:, THRUST]))

    def _strong_entries(self, d: np.ndarray) -> np.ndarray:
        """Motors whose entry of ``d`` may be used for desaturation (see ``weak``)."""
        largest = float(np.abs(d).max(initial=0.0))
        if largest == 0.0:
            return np.zeros(d.shape, dtype=bool)
        return np.abs(d) > max(self.weak, _ROUND_OFF) * largest

    def _desaturate(self, u: np.ndarray, axis: int, lo: np.ndarray, hi: np.ndarray,
                    reduce_thrust_only: bool = False) -> tuple[np.ndarray, int]:
        """PX4's ``desaturateActuators``: a pass with the full gain, then one with half the
        gain recomputed. With ``reduce_thrust_only`` a first pass that would raise thrust is
        refused and ends the desaturation; the second pass is never restricted (it re-centres
        motors that the first pushed below their lower limit)."""
        d, usable = self._columns[:, axis], self._usable[axis]
        k = desaturation_gain(u, d, lo, hi, usable)
        if reduce_thrust_only and k * self._thrust_sign > 0:
            return u, 0
        passes = 0
        if k != 0.0:
            u = u + k * d
            passes += 1
        k = 0.5 * desaturation_gain(u, d, lo, hi, usable)
        if k != 0.0:
            u = u + k * d
            passes += 1
        return u, passes

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        c = self._set_point * v
        yaw = self._columns[:, YAW] * c[YAW]
        # mixAirmodeDisabled: thrust, roll and pitch; thrust (reduce only), roll, pitch.
        u = self._offset + self._columns @ c - yaw
        u, n_thrust = self._desaturate(u, THRUST, lo, hi, reduce_thrust_only=True)
        u, n_roll = self._desaturate(u, ROLL, lo, hi)
        u, n_pitch = self._desaturate(u, PITCH, lo, hi)
        # mixYaw: yaw on top, desaturated with headroom above the upper limits, then thrust
        # reduced again. The base class makes the final clip.
        u = u + yaw
        u, n_yaw = self._desaturate(u, YAW, lo, hi + self.yaw_headroom * (hi - lo))
        u, n_final = self._desaturate(u, THRUST, lo, hi, reduce_thrust_only=True)
        return u, n_thrust + n_roll + n_pitch + n_yaw + n_final, AllocationStatus.OPTIMAL

    def _casadi_form(self, *, float32: bool = False, name: str | None = None) -> ca.Function:
        """The CasADi form of PX4's mode: ``(v, l_c, umin, umax) -> (u, v_achieved,
        iterations, converged)``, the mixer of ``l_c`` and the passes of :meth:`_solve`
        unrolled; ``iterations`` counts the passes that moved the command, ``converged`` is 1.
        See :meth:`allocation.base.Allocator.casadi_function`.

        Raises
        ------
        NotImplementedError
            In the weighted mode (its mixer is the fault-updated weighted pseudo-inverse; use
            ``mode="px4"``).
        """
        if self.mode != "px4":
            raise NotImplementedError("sequential desaturation has a CasADi form in PX4's mode "
                                      f"only, not mode={self.mode!r}")
        c = Constants.of(self.problem)
        k, m = c.shape
        x = symbols(k, m)
        f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
        b_eff = ca.DM(self.problem.B) * ca.repmat(x["l_c"].T, k, 1)  # B diag(l_c), as numpy
        sign = ca.DM(_PX4_SIGN)
        effective = (b_eff * ca.repmat(f.healthy.T, k, 1)) * ca.repmat(sign, 1, m)
        gram = ca.mtimes(effective, effective.T)
        rank_tol = tolerances(float32).rank
        inverse = ca.horzcat(*[gram_solve(gram, ca.SX.eye(k)[:, i], 0.0, rank_tol)[0]
                               for i in range(k)])
        mix = ca.mtimes(effective.T, inverse) / ca.repmat(ca.DM(self._px4_scale).T, m, 1)
        mix = ca.if_else(ca.fabs(mix) < _PX4_ZERO, 0.0, mix)
        usable = [ca.fabs(mix[:, i]) >= _PX4_WEAK for i in range(4)]
        thrust = ca.dot(b_eff[THRUST, :].T, mix[:, THRUST])
        thrust_sign = ca.sign(thrust)
        lo, hi = f.lo, f.hi
        passes = ca.SX(0.0)

        def desaturate(u: ca.SX, axis: int, upper: ca.SX, reduce_only: bool) -> ca.SX:
            nonlocal passes
            d = mix[:, axis]
            gain = desaturation_gain_sx(u, d, lo, upper, usable[axis])
            refused = gain * thrust_sign > 0 if reduce_only else ca.SX(0.0)
            gain = ca.if_else(refused, 0.0, gain)
            first = u + gain * d
            half = 0.5 * desaturation_gain_sx(first, d, lo, upper, usable[axis])
            half = ca.if_else(refused, 0.0, half)
            passes = passes + (gain != 0) + (half != 0)
            return ca.if_else(refused, u, first + half * d)

        demand = ca.DM(self._px4_scale * _PX4_SIGN) * x["v"]
        yaw = mix[:, YAW] * demand[YAW]
        u = ca.mtimes(mix, demand) - yaw
        u = desaturate(u, THRUST, hi, True)
        u = desaturate(u, ROLL, hi, False)
        u = desaturate(u, PITCH, hi, False)
        u = u + yaw
        u = desaturate(u, YAW, hi + self.yaw_headroom * (hi - lo), False)
        u = desaturate(u, THRUST, hi, True)
        return allocation_outputs(name or f"alloc_{self.method}", x, u, f, passes, ca.SX(1))

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"mode": self.mode, "yaw_headroom": self.yaw_headroom, "weak": self.weak}
