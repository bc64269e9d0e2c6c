"""The allocation problem in CasADi SX, shared by the CasADi forms of the allocators.

Every form is a :class:`casadi.Function`
``alloc(v[k], l_c[m], umin[m], umax[m]) -> (u[m], v_achieved[k], iterations, converged)``
(WLS has a fifth input ``u_prev[m]``, the warm start): health, limits and the demand are
inputs, so fault-updated weights work in generated C as in Python; the problem's ``B``, ``Wv``,
``Wu`` and ``u_pref`` (:class:`Constants`) and the method's options are constants. The
health-dependent data of a call (:class:`Faulted`) follow :mod:`allocation.rules`, like
:meth:`allocation.base.Allocator.set_health`; the result is clipped to the (pinned) limits as in
:meth:`allocation.base.Allocator.allocate`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca
import numpy as np

from codegen.guards import all_finite, is_finite

from .casadi_kernels import (
    CholeskyFactor,
    clip,
    const_times,
    gram_factor,
    half_product,
    masked,
    smallest_nonzero_eigenvalue,
)
from .kernels import MULTIPLIER_TOL, diagonal_of
from .problem import AllocationProblem
from .rules import (
    CASADI,
    counts_as_nonzero,
    effort_scale,
    hold_default,
    normalised_gamma,
    pinned_bounds,
    working_motors,
)

__all__ = [
    "INPUTS",
    "INPUT_DESCRIPTIONS",
    "OUTPUTS",
    "OUTPUT_DESCRIPTIONS",
    "Constants",
    "Faulted",
    "Tolerances",
    "allocation_outputs",
    "guard_non_finite",
    "mx_inputs",
    "symbols",
    "tolerances",
]

#: Names of the inputs common to all forms (WLS appends ``u_prev``) and of the outputs.
INPUTS: tuple[str, ...] = ("v", "l_c", "umin", "umax")
OUTPUTS: tuple[str, ...] = ("u", "v_achieved", "iterations", "converged")

#: Meaning of each input of the generated allocation functions (used in generated READMEs).
INPUT_DESCRIPTIONS: Mapping[str, str] = MappingProxyType({
    "v": "demanded virtual control (U_z in N, U_phi, U_theta, U_psi in N m), length k",
    "l_c": "health of each motor, 1 healthy ... 0 failed; below 1e-6 the motor counts as failed "
           "and is pinned at clip(u_pref, umin, umax); entry j-1 is motor j",
    "umin": "lower command limit of each motor (normalised command; include any rate limit "
            "here: max(umin, u_prev - rate dt))",
    "umax": "upper command limit of each motor (normalised command; include any rate limit "
            "here: min(umax, u_prev + rate dt)); umin <= umax",
    "u_prev": "the previous command (or the midpoint of the limits): the warm start of the "
              "active set (wls; changes only the number of iterations, not the optimum) or the "
              "starting iterate of the fixed-point iteration (fxp; its result depends on it)",
})

#: Meaning of each output of the generated allocation functions.
OUTPUT_DESCRIPTIONS: Mapping[str, str] = MappingProxyType({
    "u": "motor commands, within [umin, umax], failed motors at their pinned value",
    "v_achieved": "achieved virtual control B diag(l_c) u",
    "iterations": "pseudo-inverse solutions (wpi, rpi), active-set iterations (wls; for qp "
                  "those of the active-set finish after qrqp, 1 when qrqp was right), Newton "
                  "steps (ip) or fixed-point iterations (fxp, always its cap); -1 when an input "
                  "was not finite (NaN or inf)",
    "converged": "1 if the method converged (always 1 for fxp, which has no test), 0 if the "
                 "active set (wls, qp) or the interior point (ip) stopped at its iteration cap "
                 "(u is then its last feasible iterate); a failure of qrqp (qp) "
                 "is the nonzero return value of the function instead. A non-finite input (any "
                 "NaN or inf) gives converged 0, iterations -1 and the hold command: u_prev "
                 "where it is an input and finite, else the midpoint of the limits (clip(u_pref) "
                 "if u_pref is nonzero), clipped to the finite limits; never NaN",
})



@dataclass(frozen=True, slots=True)
class Tolerances:
    """Precision-dependent constants baked into a generated allocator.

    Attributes
    ----------
    rank
        A pivot of the LDL' factorisation of a Gram matrix below ``rank`` times its diagonal
        marks a dependent row (squared sine of the angle to the previous rows).
    eigen
        An eigenvalue of ``Wv B_eff (Wv B_eff)'`` below ``eigen`` times the largest counts as
        zero in the gamma normalisation.
    multiplier
        Relative tolerance of the active-set multiplier test (double precision: that of
        Python, :data:`allocation.kernels.MULTIPLIER_TOL`).
    qp
        Primal and dual tolerance of qrqp.
    gradient_scaled
        Scale the multiplier tolerance by the size of the gradient terms at the iterate instead
        of Python's ``max(1, max |c|)`` (``c = gamma A' Wv v + ...``, of the order of gamma):
        in single precision that scale would accept any working set.
    refine
        Finish WLS with the refinement step of Python. Its gradient
        ``gamma A' (Wv v - A u)`` needs the residual to ~1/gamma of the demand, which single
        precision does not resolve: there the step adds errors of ~1e-4 instead of removing
        them, and it is left out.
    """

    rank: float
    eigen: float
    multiplier: float
    qp: float
    gradient_scaled: bool = False
    refine: bool = True


def tolerances(float32: bool = False) -> Tolerances:
    """The tolerances for double (default) or single precision generated code."""
    if float32:
        return Tolerances(rank=1e-5, eigen=1e-5, multiplier=1e-5, qp=1e-5, gradient_scaled=True,
                          refine=False)
    return Tolerances(rank=1e-12, eigen=1e-12, multiplier=MULTIPLIER_TOL, qp=1e-10)


@dataclass(frozen=True)
class Constants:
    """The constants of a generated function (the vehicle's part of the problem)."""

    B: np.ndarray
    Wv: np.ndarray
    Wu: np.ndarray
    u_pref: np.ndarray
    wu_diag: np.ndarray | None

    @classmethod
    def of(cls, problem: AllocationProblem) -> Constants:
        """``B``, ``Wv``, ``Wu``, ``u_pref`` of ``problem`` (its limits and health are inputs)."""
        return cls(B=problem.B, Wv=problem.Wv, Wu=problem.Wu, u_pref=problem.u_pref,
                   wu_diag=diagonal_of(problem.Wu))

    @property
    def shape(self) -> tuple[int, int]:
        """``(k, m)``."""
        return self.B.shape


@dataclass(frozen=True)
class Faulted:
    """Health-dependent data of one call (SX): the twin of what
    :meth:`allocation.base.Allocator.set_health` precomputes, from the same rules
    (:mod:`allocation.rules`).

    For a diagonal ``Wu`` (the usual case) the effort weighting is kept as the vectors
    ``w2 = diag(Wu_eff)^2`` and ``inv_w2 = 1 / w2`` and products with ``A = Wv B diag(l_c)``
    use the constant ``Wv B``, so that an iteration costs a few hundred operations; a general
    ``Wu`` takes the dense path (``Wu_eff`` and ``A`` as matrices).
    """

    c: Constants
    v: ca.SX
    l_c: ca.SX
    healthy: ca.SX
    lo: ca.SX
    hi: ca.SX
    fixed: ca.SX
    target: ca.SX  # Wv v
    A: ca.SX  # Wv (B diag(l_c)), entries rounded as in Python
    w2: ca.SX | None
    inv_w2: ca.SX | None
    Wu_eff: ca.SX | None

    @classmethod
    def build(cls, c: Constants, v: ca.SX, l_c: ca.SX, umin: ca.SX, umax: ca.SX) -> Faulted:
        """The data for demand ``v``, health ``l_c`` and limits ``umin``, ``umax``."""
        healthy, failed = working_motors(l_c, CASADI)
        lo, hi = pinned_bounds(healthy, failed, umin, umax, ca.DM(c.u_pref), CASADI)
        # effective_Wu: weights divided by sqrt(l_cj / l_min).
        scale = effort_scale(l_c, healthy, failed, CASADI)
        target = const_times(c.Wv, v)
        A = const_times(c.Wv, ca.mtimes(ca.DM(c.B), ca.diag(l_c)))
        if c.wu_diag is not None:
            wu2 = ca.DM(c.wu_diag ** 2)
            return cls(c, v, l_c, healthy, lo, hi, lo == hi, target, A, wu2 / scale,
                       scale / wu2, None)
        Wu_eff = ca.mtimes(ca.DM(c.Wu), ca.diag(1 / ca.sqrt(scale)))
        return cls(c, v, l_c, healthy, lo, hi, lo == hi, target, A, None, None, Wu_eff)

    @classmethod
    def from_parameters(cls, c: Constants, p: ca.SX) -> Faulted:
        """The data for a parameter vector that starts with ``(v, l_c, umin, umax)``."""
        k, m = c.shape
        return cls.build(c, p[:k], p[k:k + m], p[k + m:k + 2 * m], p[k + 2 * m:k + 3 * m])

    def packed(self) -> ca.SX:
        """What an iteration needs of this data, as one vector (:meth:`unpacked`): the
        nonzeros of ``A``, ``target``, ``lo``, ``hi``, ``fixed``, then ``w2`` and ``inv_w2``
        (diagonal ``Wu``) or the nonzeros of ``Wu_eff``. Computed once per call and handed to
        each iteration, instead of each iteration recomputing it from ``(v, l_c, umin, umax)``
        (the same operations on the same inputs: the same numbers)."""
        weights = ([self.w2, self.inv_w2] if self.diagonal
                   else [ca.vertcat(*self.Wu_eff.nonzeros())])
        return ca.vertcat(*self.A.nonzeros(), self.target, self.lo, self.hi, self.fixed,
                          *weights)

    def unpacked(self, p: ca.SX) -> Faulted:
        """The data whose :meth:`packed` vector is ``p`` (the leading entries of ``p``), with
        this data's sparsity; ``v``, ``l_c`` and ``healthy`` are not carried (NaN)."""
        k, m = self.c.shape
        at = 0

        def take(n: int) -> ca.SX:
            nonlocal at
            at += n
            return p[at - n:at]

        A = ca.SX(self.A.sparsity(), take(self.A.nnz()))
        target, lo, hi, fixed = take(k), take(m), take(m), take(m)
        if self.diagonal:
            w2, inv_w2, wu_eff = take(m), take(m), None
        else:
            w2 = inv_w2 = None
            wu_eff = ca.SX(self.Wu_eff.sparsity(), take(self.Wu_eff.nnz()))
        missing = ca.SX.nan(1)
        return Faulted(self.c, missing, missing, missing, lo, hi, fixed, target, A, w2, inv_w2,
                       wu_eff)

    @property
    def packed_size(self) -> int:
        """Length of :meth:`packed`."""
        return int(self.packed().numel())

    @property
    def diagonal(self) -> bool:
        """Whether ``Wu`` is diagonal (the effort weighting kept as vectors)."""
        return self.w2 is not None

    def apply(self, u: ca.SX) -> ca.SX:
        """``A u`` with ``A = Wv B diag(l_c)``."""
        return ca.mtimes(self.A, u)

    def apply_t(self, y: ca.SX) -> ca.SX:
        """``A' y``."""
        return ca.mtimes(self.A.T, y)

    def matrix(self) -> ca.SX:
        """``A`` as a (k x m) SX matrix."""
        return self.A

    def effort(self, z: ca.SX) -> ca.SX:
        """``W z`` with the effort Hessian ``W = Wu_eff' Wu_eff``."""
        if self.diagonal:
            return self.w2 * z
        return ca.mtimes(self.effort_hessian(), z)

    def effort_hessian(self) -> ca.SX:
        """``W = Wu_eff' Wu_eff``."""
        if self.diagonal:
            return ca.diag(self.w2)
        return ca.mtimes(self.Wu_eff.T, self.Wu_eff)

    def gram(self, q: ca.SX) -> ca.SX:
        """``A diag(q) A'``."""
        return half_product(ca.mtimes(self.A, ca.diag(q)), self.A)

    def free_metric(self, u: ca.SX, free: ca.SX,
                    qcat_rows: bool) -> tuple[ca.SX | None, ca.SX, ca.SX]:
        """``(Hinv, x0, u + x0)`` for a general Wu: the inverse effort Hessian of the free block
        (zero elsewhere) and the move of the free commands to their effort optimum, the others
        held at ``u``. With ``qcat_rows`` (RPI) the effort of a free set is
        ``|Wu_F (u - u_pref)|`` over the rows of the free motors, as in ``cgi_alloc``;
        otherwise (WLS) ``|Wu (u - u_pref)|``. The two agree for diagonal Wu, where ``Hinv``
        is None (the diagonal is ``free * inv_w2``) and ``u + x0`` puts the free commands at
        u_pref.
        """
        ud = ca.DM(self.c.u_pref)
        m = free.size1()
        if self.diagonal:
            return None, free * (ud - u), free * ud + (1 - free) * u
        if qcat_rows:
            m_inv = ca.solve(masked(self.Wu_eff, free), ca.SX.eye(m))
            m_inv_d = ca.mtimes(m_inv, ca.diag(free))
            x0 = ca.mtimes(m_inv, free * ca.mtimes(self.Wu_eff, ud - u))
            return ca.mtimes(m_inv_d, m_inv_d.T), x0, u + x0
        d = ca.diag(free)
        W = self.effort_hessian()
        h_inv = ca.mtimes(d, ca.mtimes(ca.solve(masked(W, free), ca.SX.eye(m)), d))
        x0 = ca.mtimes(h_inv, ca.mtimes(W, ud - u))
        return h_inv, x0, u + x0

    def solve_free(self, h_inv: ca.SX | None, free: ca.SX, rhs: ca.SX, reg: ca.SX | float,
                    tol: float, factor: CholeskyFactor | None = None
                    ) -> tuple[ca.SX, ca.SX, ca.SX | None, CholeskyFactor]:
        """``(Hinv A' y, y, N y, factor)`` with ``y = (A Hinv A' + reg I + N)^-1 rhs`` and the
        Cholesky factor of that matrix (:func:`~allocation.casadi_kernels.gram_factor`).

        A ``factor`` computed by an earlier call for the same free set and ``reg`` is used
        instead of factoring again (the same numbers); ``N y`` is then not known (None).
        """
        if h_inv is None:
            A_h = ca.mtimes(self.A, ca.diag(free * self.inv_w2))
        else:
            A_h = ca.mtimes(self.matrix(), h_inv)
        if factor is not None:
            y = factor.solve(rhs)
            return ca.mtimes(A_h.T, y), y, None, factor
        G = (half_product(A_h, self.A) if h_inv is None
             else ca.mtimes(A_h, self.matrix().T))
        factor, N = gram_factor(G, reg, tol)
        y = factor.solve(rhs)
        return ca.mtimes(A_h.T, y), y, ca.mtimes(N, y), factor

    def subproblem(self, u: ca.SX, free: ca.SX, reg: ca.SX | float, qcat_rows: bool,
                   tol: float) -> tuple[ca.SX, ca.SX, ca.SX, CholeskyFactor]:
        """Minimiser over the free commands, the others held at ``u``.

        Minimises ``|Wu (u - u_pref)|^2 + (1/reg) |Wv (B_eff u - v)|^2`` (reg = 0: the
        minimum-effort least-squares solution, the step of ``cgi_alloc``) as
        ``u + x0 + Hinv A' y``, ``y = (A Hinv A' + reg I + N)^-1 (Wv v - A (u + x0))``, with
        ``Hinv`` and ``x0`` of :meth:`free_metric`.

        Returns
        -------
        tuple
            ``(u_opt, y, N y, factor)``; ``Wv v - A u_opt = reg y + N y``; ``factor`` that of
            :meth:`solve_free`.
        """
        h_inv, _, moved = self.free_metric(u, free, qcat_rows)
        step, y, n_y, factor = self.solve_free(h_inv, free, self.target - self.apply(moved),
                                               reg, tol)
        return moved + step, y, n_y, factor

    def achieved(self, u: ca.SX) -> ca.SX:
        """``B diag(l_c) u``."""
        return ca.mtimes(ca.mtimes(ca.DM(self.c.B), ca.diag(self.l_c)), u)

    def error_weight(self, gamma: float, normalize: bool, tol: float) -> ca.SX:
        """:func:`allocation.rules.error_weight` in SX: the smallest nonzero eigenvalue of the
        Gram matrix of the working motors (Jacobi) in place of the SVD; ``tol`` is
        :attr:`Tolerances.eigen`."""
        if not normalize:
            return ca.SX(gamma)
        smallest, found = smallest_nonzero_eigenvalue(
            self.gram(self.healthy),
            lambda value, largest: counts_as_nonzero(value, largest, tol, CASADI))
        return normalised_gamma(gamma, smallest, found, CASADI)


def symbols(k: int, m: int, extra: Sequence[str] = ()) -> dict[str, ca.SX]:
    """SX symbols of the inputs (:data:`INPUTS` and the ``extra`` ones, e.g. ``u_prev``)."""
    sizes = {"v": k, "l_c": m, "umin": m, "umax": m, "u_prev": m}
    return {name: ca.SX.sym(name, sizes[name]) for name in (*INPUTS, *extra)}


def mx_inputs(x: Mapping[str, ca.SX]) -> list[ca.MX]:
    """MX symbols shaped like the SX inputs ``x``, for forms composed of several functions."""
    return [ca.MX.sym(n, sym.sparsity()) for n, sym in x.items()]


def guard_non_finite(core: ca.Function, problem: AllocationProblem, name: str) -> ca.Function:
    """``core`` with its inputs checked: the flight-time guard of the generated allocators.

    A ``Switch`` (an ``if`` in C) on "every input is finite": then the result is ``core``'s,
    bit for bit, and the check costs one comparison per input entry. Otherwise ``core`` does
    not run (no solver sees a NaN) and the outputs are the hold command, the twin of
    :meth:`allocation.problem.AllocationProblem.safe_command`: ``u_prev`` where it is an
    input and finite, else :func:`allocation.rules.hold_default` (``clip(u_pref)`` or the
    midpoint), clipped to each finite limit (``u_pref`` where a limit is not finite);
    ``v_achieved = B diag(l_c) u`` with non-finite health entries taken as 0;
    ``iterations = -1`` and ``converged = 0``. A form that carries a memory (an input
    ``memory``, a fifth output ``memory_next``) keeps it if it is finite and forgets it
    (zeros: every flag cleared) if any entry is not.
    """
    names = [core.name_in(i) for i in range(core.n_in())]
    sx = {n: ca.SX.sym(n, core.sparsity_in(i)) for i, n in enumerate(names)}
    ok = {n: is_finite(value) for n, value in sx.items()}
    valid = ca.Function(f"{name}_finite", list(sx.values()), [all_finite(sx.values())],
                        names, ["valid"])
    u_pref = ca.DM(problem.u_pref)
    limits_ok = ca.logic_and(ok["umin"], ok["umax"])
    lo = ca.if_else(ok["umin"], sx["umin"], -ca.inf)
    hi = ca.if_else(ok["umax"], sx["umax"], ca.inf)
    hold = ca.if_else(limits_ok, hold_default(lo, hi, problem.u_pref, CASADI), u_pref)
    if "u_prev" in sx:
        hold = ca.if_else(ok["u_prev"], sx["u_prev"], hold)
    hold = ca.fmin(ca.fmax(hold, lo), hi)
    health = ca.if_else(ok["l_c"], sx["l_c"], 0)
    held_v = ca.mtimes(ca.DM(problem.B), health * hold)
    # One non-finite entry makes the whole memory unusable (a flag could still say "known").
    kept = ([ca.if_else(all_finite([sx["memory"]]), sx["memory"], 0)]
            if core.n_out() == len(OUTPUTS) + 1 else [])
    held = ca.Function(f"{name}_hold", list(sx.values()),
                       [hold, held_v, ca.SX(-1), ca.SX(0), *kept], names,
                       [core.name_out(j) for j in range(core.n_out())])
    switch = ca.Function.if_else(f"{name}_switch", core, held)
    x = [ca.MX.sym(n, core.sparsity_in(i)) for i, n in enumerate(names)]
    return ca.Function(name, x, switch(valid(*x), *x), names,
                       [core.name_out(j) for j in range(core.n_out())])


def allocation_outputs(name: str, inputs: Mapping[str, ca.SX], u: ca.SX, faulted: Faulted,
                       iterations: ca.SX, converged: ca.SX) -> ca.Function:
    """The function ``inputs -> (u, v_achieved, iterations, converged)``, ``u`` clipped to the
    (pinned) limits as :meth:`allocation.base.Allocator.allocate` does."""
    u = clip(u, faulted.lo, faulted.hi)
    return ca.Function(name, list(inputs.values()),
                       [u, faulted.achieved(u), iterations, converged],
                       list(inputs), list(OUTPUTS))
