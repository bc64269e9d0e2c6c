"""Yaw-last allocation: keep thrust, roll and pitch; let yaw go when the demand is unattainable.

A vehicle without redundancy (a quadrotor with a weakened motor) may be unable to meet the whole
demand yet able to meet thrust, roll and pitch if yaw is let go: with 6 N Qball-X4 motors and
motor 1 at 50 %, hover with yaw held needs 13.7 N that the zero-moment thrust (12 N) cannot
give, but with yaw free up to 18 N of thrust is attainable and the vehicle hovers in a steady
yaw spin. :class:`YawLast` wraps any Python allocator: a demand the inner method meets is
returned as it is; otherwise the yaw demand is moved to the nearest attainable value for the
demanded thrust, roll and pitch (the interval of attainable yaw, :func:`attainable_yaw`), and if
thrust, roll and pitch themselves are unattainable the allocator minimises their error with yaw
weighted 1e-4. This is what PX4's sequential desaturation does by construction (yaw desaturated
first); here the optimal methods keep their optimality on the axes that are kept.

The interval is read off the facets of the attainable moment set (a zonotope, Durham 1994), not
solved as two linear programmes: a hyperplane's support over the box is a weighted sum of
``|n' b_j|``, so the ends of the interval are a minimum and a maximum over the facets, the same
arithmetic in numpy and in SX. Around WLS the whole call therefore has a CasADi form, which the
fused loop flies (:meth:`YawLast.fused_form`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from codegen.loop import NotFusable

from .base import Allocator, FusedAllocation
from .casadi_problem import OUTPUTS, guard_non_finite, symbols
from .direct import MAX_FACET_SUBSETS, facet_normals
from .methods import make_method
from .problem import AllocationProblem
from .rules import CASADI, NUMPY, SINGULAR_VALUE_FLOOR, Backend, pinned_bounds, working_motors
from .status import AllocationStatus

__all__ = ["EDGE", "FUSED_INNER", "PARALLEL_TO_YAW", "YawGeometry", "YawLast", "attainable_yaw"]

YAW = 3
#: Round-off allowed at the edge of the attainable set, in the units of the row-scaled
#: effectiveness (:attr:`YawGeometry.scale`: one motor's largest contribution to an axis is 1).
EDGE = 1e-9
#: A facet whose unit normal has a yaw component below this is parallel to the yaw axis (a
#: coaxial pair's: the pair's difference is a pure yaw moment) and bounds no yaw.
PARALLEL_TO_YAW = 1e-9
#: Weight of the yaw error when thrust, roll and pitch cannot all be met.
_SOFT_YAW_WEIGHT = 1e-4
#: Inner methods around which yaw-last flies fused: those whose generated form equals the
#: Python method to round-off on every demand (the WLS active set; dyn's equals it to ~1e-7,
#: qp's is another solver, the heuristics' branches turn on round-off at the boundary).
FUSED_INNER: tuple[str, ...] = ("wls",)


@dataclass(frozen=True)
class YawGeometry:
    """The constant geometry of the attainable set of a 4-axis effectiveness ``B`` (6-4).

    ``B_eff = B diag(l_c)`` scales each column by a health ``l_c >= 0``, so the facet
    directions of every zonotope ``{B_eff u : lo <= u <= hi}`` are among those of ``B``'s
    column subsets (:func:`~allocation.direct.facet_normals`), whatever the health and the
    limits, and a direction's support is ``sum_j |n' b_j| l_j (hi_j - lo_j) / 2``: the
    constants below, per call only products with ``l_c (hi - lo)``.

    Attributes
    ----------
    scale
        (4,) row scales, ``1 / max_j |B_ij|``: the facets are found and tested on
        ``diag(scale) B``, whose axes are comparable (thrust in N, moments in N m).
    B
        (4, m) ``diag(scale) B``.
    pair_normals, pair_support
        (P, 3) unit normals of the planes spanned by two columns of the thrust, roll and pitch
        rows (the facets of their attainable set, both signs) and (P, m) ``|n' b_j|``.
    yaw_normals, yaw_support
        (T, 4) unit normals of the hyperplanes spanned by three columns, each with a positive
        yaw component above :data:`PARALLEL_TO_YAW` (one of each sign pair), and (T, m) their
        supports.
    spanning
        (S, 3) motor triples whose thrust, roll and pitch columns are independent: the
        interval is exact when the motors that can move include one.
    """

    scale: np.ndarray
    B: np.ndarray
    pair_normals: np.ndarray
    pair_support: np.ndarray
    yaw_normals: np.ndarray
    yaw_support: np.ndarray
    spanning: np.ndarray

    @classmethod
    def of(cls, B: np.ndarray) -> YawGeometry:
        """The geometry of ``B`` (4 x m).

        Raises
        ------
        ValueError
            With more motors than :data:`~allocation.direct.MAX_FACET_SUBSETS` triples allow.
        """
        B = np.asarray(B, dtype=float)
        m = B.shape[1]
        if math.comb(m, 3) > MAX_FACET_SUBSETS:
            raise ValueError(f"yaw-last allocation enumerates the facets of the attainable set: "
                             f"at most {MAX_FACET_SUBSETS} motor triples, got m = {m}")
        largest = np.abs(B).max(axis=1)
        scale = 1.0 / np.where(largest > 0, largest, 1.0)
        Bs = scale[:, None] * B
        pairs = facet_normals(Bs[:YAW])
        pairs = np.zeros((0, YAW)) if pairs is None else pairs
        triples = facet_normals(Bs)
        triples = np.zeros((0, 4)) if triples is None else triples
        triples = triples[triples[:, YAW] > PARALLEL_TO_YAW]
        subsets = [s for s in itertools.combinations(range(m), 3) if _independent(Bs[:YAW, s])]
        return cls(scale=scale, B=Bs, pair_normals=pairs, pair_support=np.abs(pairs @ Bs[:YAW]),
                   yaw_normals=triples, yaw_support=np.abs(triples @ Bs),
                   spanning=np.array(subsets, dtype=int).reshape(-1, 3))


def _independent(columns: np.ndarray) -> bool:
    s = np.linalg.svd(columns, compute_uv=False)
    return bool(s[0] > 0.0 and s[-1] > SINGULAR_VALUE_FLOOR * s[0])


def attainable_yaw(g: YawGeometry, health: Any, v: Any, lo: Any, hi: Any,
                   ops: Backend) -> tuple[Any, Any, Any]:
    """The attainable yaw moments for the demanded thrust, roll and pitch ``v[:3]``.

    The interval of ``(B_eff u)[3]`` over ``{lo <= u <= hi : (B_eff u)[:3] = v[:3]}`` from the
    facets of the attainable set (:class:`YawGeometry`), the dual of the two linear programmes
    ``min/max (B_eff u)[3]``: ``(T, L, M)`` is attainable iff it is within every facet of the
    attainable set of the first three rows (up to :data:`EDGE`), and then each facet of the
    whole set with a yaw component bounds the yaw moment on one side. Exact when the motors
    that can move (``l_c (hi - lo) > 0``) include three with independent thrust, roll and
    pitch columns; otherwise (thrust, roll and pitch not independently attainable) the result
    says "not attainable". One rule for numpy (:data:`~allocation.rules.NUMPY`) and the CasADi
    form (:data:`~allocation.rules.CASADI`).

    Returns
    -------
    lower, upper, attainable
        The ends of the interval in N m (equal, their midpoint, where round-off crossed them
        at the edge of the attainable set) and whether ``v[:3]`` is attainable.
    """
    if not (len(g.spanning) and len(g.yaw_normals)):
        return 0.0, 0.0, False  # no three motors move thrust, roll and pitch independently
    const = ops.const
    half = 0.5 * health * (hi - lo)
    centre = const(g.B) @ (0.5 * health * (hi + lo))
    offset = const(g.scale) * v - centre
    # (T, L, M) within every facet of its attainable set.
    outside = ops.absolute(const(g.pair_normals) @ offset[:YAW]) - const(g.pair_support) @ half
    inside = ops.largest(outside) <= EDGE
    # Each facet with a yaw component a: |n3' offset3 + a (y - c_y)| <= support.
    reach = const(g.yaw_support) @ half
    along = const(g.yaw_normals[:, :YAW]) @ offset[:YAW]
    slope = const(g.yaw_normals[:, YAW])
    lower = ops.largest((-reach - along) / slope) + centre[YAW]
    upper = -ops.largest((along - reach) / slope) + centre[YAW]
    moving = half > 0
    t = g.spanning.T.tolist()
    spans = ops.largest(moving[t[0]] * moving[t[1]] * moving[t[2]]) > 0
    attainable = ops.logical_and(ops.logical_and(inside, spans), lower <= upper + EDGE)
    middle = 0.5 * (lower + upper)
    crossed = lower > upper
    return (ops.where(crossed, middle, lower) / g.scale[YAW],
            ops.where(crossed, middle, upper) / g.scale[YAW], attainable)


class YawLast(Allocator):
    """An allocator that gives up yaw first when the demand is unattainable.

    Parameters
    ----------
    problem
        The allocation problem (``B`` with the 4 rows U_z, U_phi, U_theta, U_psi).
    method
        Label of the inner allocator (``wls`` by default; any label of a Python method,
        such as ``qp-osqp``, built with :func:`allocation.methods.make_method`).
    tol
        See :class:`~allocation.base.Allocator`; also the inner allocator's.
    **options
        Options of the inner allocator.

    Raises
    ------
    ValueError
        For a problem without the 4 axes, a wrapped or stateful inner method, or more motors
        than the facet enumeration allows (:meth:`YawGeometry.of`).

    Notes
    -----
    The status compares with the demand as given: a call that had to give up yaw reports
    "saturated" (or "infeasible_demand" for an exact inner method), with ``v_error`` on yaw.
    """

    method: ClassVar[str] = "yawlast"
    title: ClassVar[str] = "any method, yaw given up first when the demand is unattainable"
    variant_option: ClassVar[str] = "method"

    def __init__(self, problem: AllocationProblem, *, method: str = "wls", tol: float = 1e-6,
                 **options: Any) -> None:
        if problem.k != 4:
            raise ValueError("yaw-last allocation needs the 4 virtual axes (U_z, U_phi, "
                             f"U_theta, U_psi), got k = {problem.k}")
        if method.partition("-")[0] in (self.method, "compiled"):
            raise ValueError(f"yaw-last allocation needs a Python method inside, got {method!r}")
        self.inner_method = method
        self.options = dict(options)
        self._inner = make_method(method, problem, tol=tol, **options)
        if self._inner.stateful:
            # Yaw-last calls the inner solve, twice at most per call: the state the inner
            # method's allocate() advances (the lag-aware estimate) would stand still.
            raise ValueError(f"yaw-last allocation cannot wrap {method!r}: it carries a state "
                             "from call to call that only its own allocate() advances")
        self.geometry = YawGeometry.of(problem.B)
        soft = np.ones(problem.k)
        soft[YAW] = _SOFT_YAW_WEIGHT
        # gamma used as given: normalised by the smallest singular value of the yaw-deweighted
        # matrix (~1e-4 of the others) it would grow by ~1e8 and the normal equations would
        # not factor (LinAlgError, then the fallback and "solver_failed").
        self._soft = make_method("wls", AllocationProblem(
            problem.B, problem.umin, problem.umax, Wv=np.diag(soft) @ problem.Wv,
            Wu=problem.Wu, u_pref=problem.u_pref), tol=tol, normalize_gamma=False)
        self.exact = self._inner.exact
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        self._inner.set_health(self._health)
        self._soft.set_health(self._health)

    def yaw_interval(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray
                     ) -> tuple[float, float] | None:
        """The attainable yaw moments for the demanded thrust, roll and pitch ``v[:3]`` within
        ``[lo, hi]`` at the current health (:func:`attainable_yaw`); None if those three are
        not attainable together."""
        lower, upper, attainable = attainable_yaw(self.geometry, self._health,
                                                  np.asarray(v, dtype=float), lo, hi, NUMPY)
        return (float(lower), float(upper)) if attainable else None

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        u, iterations, status = self._inner._solve(v, lo, hi, u0)
        if u is not None and status == AllocationStatus.OPTIMAL:
            error = np.abs(v - self._B_eff @ np.minimum(np.maximum(u, lo), hi)).max()
            if error <= self.tol * max(1.0, float(np.abs(v).max())):
                return u, iterations, status
        interval = self.yaw_interval(v, lo, hi)
        if interval is None:
            return self._soft._solve(v, lo, hi, u0)
        kept = v.copy()
        kept[YAW] = min(max(v[YAW], interval[0]), interval[1])
        u, more, status = self._inner._solve(kept, lo, hi, u0)
        return u, iterations + more, status

    def settings(self) -> dict[str, Any]:
        """The inner method and its options."""
        return {"inner": self.inner_method, **self.options}

    # -- the fused loop ---------------------------------------------------------------------

    def fused_form(self) -> FusedAllocation:
        """This allocator for the fused loop: the whole call as CasADi functions.

        The inner method's generated form; where it misses the demand, :func:`attainable_yaw`
        in SX and the inner form again on the kept demand, or the soft WLS, each behind a
        ``Switch`` so that a met demand costs one inner solve. Equal to the Python method to
        round-off, as the inner method's generated form is (a note says so).

        Raises
        ------
        codegen.loop.NotFusable
            For an inner method without a CasADi form, one set to solve with an external
            solver, or one not in :data:`FUSED_INNER` (a heuristic, or dyn).
        """
        label = f"{self.method}-{self.inner_method}"
        inner = self.inner_method
        if not self._inner.has_casadi_form:
            raise NotFusable(f"allocator {label} is not a CasADi function: its inner method "
                             f"{inner} has no CasADi form")
        solver = self._inner.settings().get("solver")
        if solver is not None:
            raise NotFusable(f"allocator {label}: its inner method solves with {solver}, which "
                             "is not a CasADi function")
        if self._inner.method not in FUSED_INNER:
            # Every kept demand lies on the boundary of the attainable set, where a
            # heuristic's branches (rpi's redistribution) turn on round-off, and a form that
            # equals its method to a tolerance only (dyn's, ~1e-7) can change the answer.
            why = ("is a heuristic, whose answer on the boundary of the attainable set (where "
                   "every kept demand lies) turns on round-off" if not self._inner.exact else
                   f"has a generated form equal to the Python {inner} to a tolerance, not to "
                   "round-off, which on the boundary of the attainable set (where every kept "
                   "demand lies) can change the answer")
            raise NotFusable(f"allocator {label} flies stepwise: its inner method {inner} {why}")
        if self._fused_function is None:
            try:
                self._fused_function = self._fused_functions()
            except (NotImplementedError, ValueError) as exc:
                raise NotFusable(f"allocator {label} has no usable CasADi form: {exc}") from exc
        stage, fn = self._fused_function
        note = (f"allocator {label} ran as its generated CasADi form (its inner method as "
                f"compiled-{self.inner_method}; equal to the Python {label} to round-off, not "
                "bit for bit)")
        return self._fused_allocation(fn, (note,), stage)

    def _fused_functions(self) -> tuple[ca.Function, ca.Function]:
        """``(stage, call)`` of :meth:`fused_form`: ``stage(l_c) -> p`` stacks the inner
        WLS's health stage on the soft WLS's, ``call(v, l_c, umin, umax, u_prev, p)`` is
        guarded as :meth:`~allocation.base.Allocator.casadi_stages` is."""
        p = self.problem
        k, m = p.k, p.m
        name = f"fused_{self.method}"
        # Both are WLSActiveSet (FUSED_INNER), whose form splits at the health.
        inner_stage, inner = self._inner._casadi_split(name=f"{name}_inner")
        soft_stage, soft = self._soft._casadi_split(name=f"{name}_soft")
        l_c = ca.MX.sym("l_c", m)
        stage = ca.Function(f"{name}_health", [l_c],
                            [ca.vertcat(inner_stage(l_c), soft_stage(l_c))], ["l_c"], ["p"])

        # The interval and the kept demand (SX), and the test of the first solve.
        x = symbols(k, m, ("u_prev",))
        v, h = x["v"], x["l_c"]
        working, failed = working_motors(h, CASADI)
        lo, hi = pinned_bounds(working, failed, x["umin"], x["umax"], ca.DM(p.u_pref), CASADI)
        lower, upper, attainable = attainable_yaw(self.geometry, h, v, lo, hi, CASADI)
        kept = ca.vertcat(v[:YAW], ca.fmin(ca.fmax(v[YAW], lower), upper))
        kept_fn = ca.Function(f"{name}_kept", [v, h, x["umin"], x["umax"]], [kept, attainable])
        u1, ok1 = ca.SX.sym("u", m), ca.SX.sym("converged")
        achieved = ca.mtimes(ca.mtimes(ca.DM(p.B), ca.diag(h)), ca.fmin(ca.fmax(u1, lo), hi))
        error = ca.mmax(ca.fabs(v - achieved))
        met = ca.logic_and(ok1 > 0.5, error <= self.tol * ca.fmax(1.0, ca.mmax(ca.fabs(v))))
        met_fn = ca.Function(f"{name}_met", [v, h, x["umin"], x["umax"], u1, ok1], [met])

        # The composition: a Switch on "met", then one on "attainable", so that a met demand
        # costs one inner solve and a missed one two (or one and the soft solve).
        args = {key: ca.MX.sym(key, sym.sparsity()) for key, sym in x.items()}
        q = ca.MX.sym("p", stage.nnz_out(0))
        q_inner, q_soft = q[:inner_stage.nnz_out(0)], q[inner_stage.nnz_out(0):]
        given = [*args.values(), q]
        first = [ca.MX.sym(key, m if key == "u" else k if key == "v_achieved" else 1)
                 for key in OUTPUTS]
        kept_in = ca.MX.sym("kept", k)
        second = _call(inner, args, kept_in, q_inner)
        again = ca.Function(f"{name}_again", [*given, *first, kept_in],
                            [second[0], second[1], first[2] + second[2], second[3]])
        given_up = ca.Function(f"{name}_give_up", [*given, *first, kept_in],
                               _call(soft, args, args["v"], q_soft))
        which = ca.Function.if_else(f"{name}_which", again, given_up)
        kept_mx, attainable_mx = kept_fn(args["v"], args["l_c"], args["umin"], args["umax"])
        retry = ca.Function(f"{name}_retry", [*given, *first],
                            which(attainable_mx, *given, *first, kept_mx))
        keep = ca.Function(f"{name}_keep", [*given, *first], first)
        choose = ca.Function.if_else(f"{name}_choose", keep, retry)
        solved = _call(inner, args, args["v"], q_inner)
        outputs = choose(met_fn(args["v"], args["l_c"], args["umin"], args["umax"], solved[0],
                                solved[3]), *given, *solved)
        core = ca.Function(f"{name}_core", [*args.values(), q], list(outputs), [*x, "p"],
                           list(OUTPUTS))
        return stage, guard_non_finite(core, p, f"{name}_call")


def _call(core: ca.Function, args: dict[str, ca.MX], v: ca.MX, q: ca.MX) -> list[ca.MX]:
    """A split WLS form's ``core`` on demand ``v``, the named inputs it takes and its health
    stage's output ``q`` (its last input)."""
    given = {**args, "v": v}
    return list(core(*(given[core.name_in(i)] for i in range(core.n_in() - 1)), q))
