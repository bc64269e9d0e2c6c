"""Direct allocation (Durham): the demand's direction kept, its size scaled to the attainable set.

Durham's direct allocation (W. C. Durham, "Constrained control allocation", J. Guidance,
Control, and Dynamics 16(4), 1993, pp. 717-725; QCAT ``dir_alloc``, O. Härkegård) solves the
linear programme

    max a   subject to   B_eff du = a d,   lo - u_ref <= du <= hi - u_ref,

for the direction ``d = v - B_eff u_ref`` of the demand seen from a reference command
``u_ref`` (the "origin" of the attainable set, see below), and then takes

* ``a >= 1`` (the demand is attainable): ``u = u_ref + du / a``, which meets ``v`` exactly: the
  solution on the way to the boundary, scaled down as QCAT does;
* ``a < 1``: ``u = u_ref + du``, the point where the ray from ``B_eff u_ref`` through ``v``
  leaves the attainable moment set (AMS): the demand's direction is kept, its magnitude
  reduced.

``a`` is the demand's distance to the AMS boundary in units of the demand (``a - 1`` is the
attainability margin) and is kept as :attr:`DirectAllocation.last_scale` after every call;
:meth:`DirectAllocation.direct_scale` computes it for any demand without allocating.

The origin. QCAT works relative to ``u = 0``, which assumes ``umin <= 0 <= umax``; with the
normalised commands in [0, 1] of this project ``u = 0`` is a vertex of the box and ``a`` would be
0 for almost every direction. The direction is therefore taken from ``u_ref``, by default the
middle of the limits of the call (``origin="center"``), whose image ``B_eff u_ref`` is the centre
of the AMS (a zonotope, centrally symmetric about it): ``a`` then measures the same thing in
every direction. ``origin="pref"`` uses ``clip(u_pref)`` (e.g. the hover command), ``"zero"``
QCAT's ``clip(0)`` (equal to ``"center"`` for symmetric limits). Failed motors are pinned (at
``clip(u_pref)``, :mod:`allocation.rules`) and take no part; with a rate limit the limits of the
call, hence the centre, follow the previous command (a frame-wise direct allocation: the
direction is the change of the demand from about the previous command, ``a`` the margin of
this step). M. Bodson, "Evaluation of optimization methods for control allocation", JGCD 25(4),
2002, gives the LP form used here and compares it with the facet search.

Solvers. ``"daqp"`` and ``"linprog"`` solve the LP above (DAQP with a zero Hessian, i.e. its
proximal-point LP mode, which solves this LP to round-off, HiGHS by SciPy's ``linprog`` where
DAQP reports a failure or leaves an answer that cannot be made exact; SciPy's HiGHS
``linprog`` alone); ``"facet"`` (the default) uses the facet
form of the AMS (W. C. Durham, "Attainable moments for the constrained control allocation
problem", JGCD 17(6), 1994, pp. 1371-1373): the AMS of ``k`` virtual axes is bounded by
hyperplanes spanned by ``k - 1`` columns of ``B``; with their unit normals ``n_i`` (enumerated
once, :func:`facet_normals`) and the support values ``h_i = max n_i' B_eff du`` over the box,

    a = min over n_i' d > 0 of h_i / (n_i' d),

and the boundary commands follow from the facet: the motors whose column is off the facet's
plane at the limit on its side, those in the plane solved from the remaining ``k`` equations
(the one closest to ``u_ref`` when a degenerate facet, as the coaxial octorotor's, leaves one
degree of freedom). Where the facet form does not apply (fewer than ``k`` independent working
motors, a face with more freedom, a failed check) the LP is solved by DAQP.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import daqp
import numpy as np
from scipy.optimize import linprog

from .base import Allocator, _usable, _vector_of
from .problem import AllocationProblem
from .result import AllocationResult
from .rules import SINGULAR_VALUE_FLOOR
from .status import AllocationStatus

__all__ = ["DIRECT_SOLVERS", "MAX_FACET_SUBSETS", "ORIGINS", "DirectAllocation",
           "facet_normals"]

#: The solvers of :class:`DirectAllocation`: the facet form (LP by DAQP where it does not
#: apply), or the LP by DAQP or by SciPy's HiGHS.
DIRECT_SOLVERS: tuple[str, ...] = ("facet", "daqp", "linprog")
#: The reference commands ("origins") the demand's direction is taken from.
ORIGINS: tuple[str, ...] = ("center", "pref", "zero")
#: Most ``(k - 1)``-subsets of the columns of ``B`` the facet form enumerates; a larger problem
#: is solved by the LP alone.
MAX_FACET_SUBSETS = 20000

#: A column counts as lying in a facet's plane when ``|n' b_j| <= _IN_PLANE |b_j|``.
_IN_PLANE = 1e-9
#: A facet counts as facing the direction when ``n' d > _FACING`` (unit n, ``max |d| = 1``).
_FACING = 1e-12
#: The facet form's boundary commands are accepted when they keep the limits and meet the
#: boundary point to this fraction of the range and of the point.
_FACET_CHECK = 1e-9
#: DAQP's infinity and the primal tolerance used (its default, 1e-6, would let bounds slip).
_DAQP_INF = 1e30
_DAQP_PRIMAL_TOL = 1e-12
_DAQP_EQUALITY = 5


def facet_normals(B: np.ndarray) -> np.ndarray | None:
    """Unit normals of the hyperplanes spanned by ``k - 1`` columns of ``B`` (k x m), both signs.

    These are the candidate facet normals of every zonotope ``{B_eff du : lo <= du <= hi}``
    with ``B_eff`` the columns of ``B`` scaled by positive health, whatever its limits: the
    facets of a full-dimensional zonotope are spanned by ``k - 1`` of its generators (Durham
    1994). Parallel hyperplanes (degenerate column sets) are listed once per sign. None when
    there are more than :data:`MAX_FACET_SUBSETS` subsets, or no hyperplane (rank of ``B``
    below ``k``).
    """
    b = np.asarray(B, dtype=float)
    k, m = b.shape
    if k == 1:
        return np.array([[1.0], [-1.0]]) if np.any(b) else None
    if math.comb(m, k - 1) > MAX_FACET_SUBSETS:
        return None
    normals = []
    for subset in itertools.combinations(range(m), k - 1):
        _, s, vt = np.linalg.svd(b[:, subset].T)
        if s[0] == 0.0 or s[-1] <= SINGULAR_VALUE_FLOOR * s[0]:
            continue
        n = vt[-1] / np.linalg.norm(vt[-1])
        normals.append(n * np.sign(n[np.flatnonzero(np.abs(n) > 1e-12)[0]]))
    if not normals:
        return None
    found = np.array(normals)
    # Parallel planes are found by rounding (a duplicate left by it costs time, not accuracy);
    # each is kept as computed.
    _, first = np.unique(np.round(found, 11), axis=0, return_index=True)
    unique = found[np.sort(first)]
    return np.vstack([unique, -unique])


@dataclass(slots=True)
class _Face:
    """A facet's boundary solve for a set of moving motors.

    Attributes
    ----------
    free
        Indices of the moving motors whose column lies in the facet's plane.
    upper
        Mask of the other moving motors at their upper limit on the facet (the rest of them
        at the lower one; pinned motors do not move).
    cols, pinv
        The columns of ``free`` and their pseudo-inverse.
    null, null_idx, null_inv
        A null-space direction of ``cols`` (None if there is none), the entries where it is
        nonzero and their inverses.
    """

    free: np.ndarray
    upper: np.ndarray
    cols: np.ndarray
    pinv: np.ndarray
    null: np.ndarray | None
    null_idx: np.ndarray | None
    null_inv: np.ndarray | None


@dataclass(slots=True)
class _Frame:
    """The limits of one call seen from the reference command, with the data of these limits:
    the facet form's (support values, per facet its boundary commands off the plane) and the
    LP's (per set of moving motors)."""

    u_ref: np.ndarray
    v_ref: np.ndarray
    dlo: np.ndarray
    dhi: np.ndarray
    h: np.ndarray | None
    faces: dict[int, tuple[np.ndarray, ...]] = field(default_factory=dict)
    lps: dict[bytes, _LPData] = field(default_factory=dict)


@dataclass(slots=True)
class _Shape:
    """What depends on the set of pinned motors: the motors that move, whether they span all
    axes (the facet form applies), and the per-facet boundary solves, computed when first used.
    """

    free: np.ndarray
    full_rank: bool
    faces: dict[int, _Face | None] = field(default_factory=dict)


@dataclass(slots=True)
class _LPData:
    """The LP in ``x = (du_F, a_hat)`` for one frame and set of moving motors: the direction
    column of ``A`` is set per call."""

    A: np.ndarray
    c: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    H: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    sense: np.ndarray

    @classmethod
    def build(cls, B_f: np.ndarray, dlo: np.ndarray, dhi: np.ndarray) -> _LPData:
        k, n = B_f.shape
        c = np.zeros(n + 1)
        c[-1] = -1.0
        lo, hi = np.append(dlo, 0.0), np.append(dhi, np.inf)
        zeros = np.zeros(k)
        return cls(A=np.hstack([B_f, np.zeros((k, 1))]), c=c, lo=lo, hi=hi,
                   H=np.zeros((n + 1, n + 1)),
                   upper=np.concatenate([np.minimum(hi, _DAQP_INF), zeros]),
                   lower=np.concatenate([np.maximum(lo, -_DAQP_INF), zeros]),
                   sense=np.concatenate([np.zeros(n + 1, dtype=np.int32),
                                         np.full(k, _DAQP_EQUALITY, dtype=np.int32)]))

    def daqp(self, A: np.ndarray) -> tuple[np.ndarray | None, int]:
        """The LP by DAQP (zero Hessian: its proximal-point LP mode); ``(x, iterations)``, x
        None unless DAQP reports an optimum."""
        x, _, flag, info = daqp.solve(self.H, self.c, A, self.upper, self.lower, self.sense,
                                      primal_tol=_DAQP_PRIMAL_TOL)
        iterations = int(info.get("iterations", 1))
        if flag != 1 or not np.all(np.isfinite(x)):
            return None, iterations
        return np.asarray(x, dtype=float), iterations


class DirectAllocation(Allocator):
    """Direct allocation (Durham 1993, 1994; QCAT ``dir_alloc``) relative to a reference command.

    See the module docstring for the problem, the origin and the solvers. The demand's
    direction from ``B_eff u_ref`` is kept: an attainable demand is met exactly, an
    unattainable one is scaled back onto the boundary of the attainable set along that
    direction (status "infeasible_demand"; the method is exact: ``a < 1`` proves the demand
    unattainable). The weights ``Wv``, ``Wu`` play no part (the solution is geometric);
    ``u_pref`` only through the pinning of failed motors and ``origin="pref"``.

    The attainability margin ``a`` of the last call is :attr:`last_scale` (NaN after invalid
    input or a solver failure, ``inf`` for a demand at the origin ``B_eff u_ref``, whose
    direction is undefined: ``u_ref`` is returned); :meth:`direct_scale` gives it for any
    demand.

    No CasADi form (``has_casadi_form`` False). The facet form is bounded, heap-free work (a
    product with the facet normals, an argmin, a ``k x k`` solve) and would transcribe to SX,
    but it needs the LP where the working motors do not span all axes or a face leaves more
    than one degree of freedom, and CasADi generates no LP solver: ``qrqp`` with a zero
    Hessian fails on this LP (0 of 100 octorotor demands). With a small proximal Hessian
    (1e-9 I, an exact regularisation only below a problem-dependent threshold) it solved the
    same 100 to 1e-13 in ``a``: the route for a CasADi form, not taken here.

    Parameters
    ----------
    problem
        The allocation problem.
    solver
        One of :data:`DIRECT_SOLVERS`: "facet" (default: the facet form, the LP by DAQP where
        it does not apply), "daqp" or "linprog" (the LP alone; DAQP's failures are retried
        with ``linprog``).
    origin
        One of :data:`ORIGINS`: "center" (default, the middle of the limits of the call),
        "pref" (``clip(u_pref)``) or "zero" (``clip(0)``, QCAT's origin).
    tol
        See :class:`~allocation.base.Allocator`.

    Raises
    ------
    ValueError
        For an unknown solver or origin, or a non-positive tol.
    """

    method: ClassVar[str] = "dir"
    title: ClassVar[str] = ("direct allocation (Durham, QCAT dir_alloc): the demand's direction "
                            "kept, scaled to the attainable set")
    exact: ClassVar[bool] = True
    has_casadi_form: ClassVar[bool] = False
    variant_option: ClassVar[str] = "solver"

    def __init__(self, problem: AllocationProblem, *, solver: str = "facet",
                 origin: str = "center", tol: float = 1e-6) -> None:
        if solver not in DIRECT_SOLVERS:
            raise ValueError(f"unknown direct-allocation solver {solver!r}; valid: "
                             f"{', '.join(DIRECT_SOLVERS)}")
        if origin not in ORIGINS:
            raise ValueError(f"unknown direct-allocation origin {origin!r}; valid: "
                             f"{', '.join(ORIGINS)}")
        self.solver = solver
        self.origin = origin
        #: The attainability margin ``a`` of the last :meth:`allocate` call (see the class
        #: docstring): ``>= 1`` attainable, ``< 1`` scaled back, NaN if not computed.
        self.last_scale = math.nan
        self._normals = facet_normals(problem.B) if solver == "facet" else None
        if self._normals is not None:
            norms = np.linalg.norm(problem.B, axis=0)
            self._in_plane = np.abs(self._normals @ problem.B) <= _IN_PLANE * norms
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        self._shapes: dict[bytes, _Shape] = {}
        if self._normals is not None:
            nb = self._normals @ self._B_eff
            self._nb_pos, self._nb_neg = np.maximum(nb, 0.0), np.minimum(nb, 0.0)
        self._static_frame = self._frame(*self._static_bounds)

    # ------------------------------------------------------------------ the attainable set

    def _reference(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        if self.origin == "center":
            return 0.5 * (lo + hi)
        target = self.problem.u_pref if self.origin == "pref" else np.zeros_like(lo)
        return np.minimum(np.maximum(target, lo), hi)

    def _frame(self, lo: np.ndarray, hi: np.ndarray) -> _Frame:
        u_ref = self._reference(lo, hi)
        dlo, dhi = lo - u_ref, hi - u_ref
        h = None
        if self._normals is not None:
            h = self._nb_pos @ dhi + self._nb_neg @ dlo
        return _Frame(u_ref=u_ref, v_ref=self._B_eff @ u_ref, dlo=dlo, dhi=dhi, h=h)

    def _shape(self, lo: np.ndarray, hi: np.ndarray) -> _Shape:
        free = lo < hi
        key = free.tobytes()
        shape = self._shapes.get(key)
        if shape is None:
            full_rank = False
            if self._normals is not None and free.any():
                sv = np.linalg.svd(self._B_eff[:, free], compute_uv=False)
                full_rank = (sv.size == self.problem.k and sv[0] > 0
                             and sv[-1] > SINGULAR_VALUE_FLOOR * sv[0])
            shape = self._shapes[key] = _Shape(free=free, full_rank=bool(full_rank))
        return shape

    def reference(self, u_prev: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(u_ref, B_eff u_ref)``: the reference command and the AMS origin the direction of
        a demand is taken from, for the limits of a call with ``u_prev``."""
        frame = self._frame_for(self._bounds_for(u_prev))
        return frame.u_ref.copy(), frame.v_ref.copy()

    def direct_scale(self, v_d: np.ndarray, u_prev: np.ndarray | None = None) -> float:
        """The attainability margin ``a`` of demand ``v_d`` (as :attr:`last_scale` after
        ``allocate(v_d, u_prev)``), without allocating: ``B_eff u_ref + a (v_d - B_eff u_ref)``
        is on the boundary of the attainable set. NaN for a non-finite demand or a solver
        failure, ``inf`` for ``v_d = B_eff u_ref``.

        Raises
        ------
        ValueError
            For a demand or previous command of the wrong shape.
        """
        v = np.asarray(v_d, dtype=float)
        if v.shape != (self.problem.k,):
            v = _vector_of("v_d", v, self.problem.k)
        bounds = self._bounds_for(u_prev)
        if not np.all(np.isfinite(v)):
            return math.nan
        try:
            scaled = self._scale(v, self._frame_for(bounds), self._shape(*bounds))
        except Exception:
            return math.nan
        return math.nan if scaled is None else scaled[0]

    def _bounds_for(self, u_prev: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        prev = None
        if u_prev is not None:
            prev = np.asarray(u_prev, dtype=float)
            if prev.shape != (self.problem.m,):
                prev = _vector_of("u_prev", prev, self.problem.m)
            prev = _usable(prev, self._ones_m)
        return self._pinned_bounds(prev)

    def _frame_for(self, bounds: tuple[np.ndarray, np.ndarray]) -> _Frame:
        lo, hi = bounds
        if lo is self._static_bounds[0] and hi is self._static_bounds[1]:
            return self._static_frame
        return self._frame(lo, hi)

    # ------------------------------------------------------------------ allocation

    def allocate(self, v_d: np.ndarray, u_prev: np.ndarray | None = None) -> AllocationResult:
        """See :meth:`allocation.base.Allocator.allocate`; also sets :attr:`last_scale`."""
        self.last_scale = math.nan
        return super().allocate(v_d, u_prev)

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray | None, int, AllocationStatus]:
        frame = self._frame_for((lo, hi))
        scaled = self._scale(v, frame, self._shape(lo, hi))
        if scaled is None:
            return None, 0, AllocationStatus.SOLVER_FAILED
        a, delta, iterations = scaled
        self.last_scale = a
        if a >= 1.0:
            u = frame.u_ref + delta / a  # delta = 0 when a is inf
        elif a > 0.0:
            u = frame.u_ref + delta
        else:
            u = frame.u_ref.copy()
        return u, iterations, AllocationStatus.OPTIMAL

    def _scale(self, v: np.ndarray, frame: _Frame,
               shape: _Shape) -> tuple[float, np.ndarray, int] | None:
        """``(a, du, iterations)`` with ``B_eff du = a (v - v_ref)`` on the AMS boundary;
        None if the LP failed."""
        d = v - frame.v_ref
        size = float(np.abs(d).max())
        zeros = np.zeros_like(frame.u_ref)
        if size == 0.0:
            return math.inf, zeros, 0
        if not shape.free.any():
            return 0.0, zeros, 0
        d_hat = d / size  # well-scaled LP data whatever the demand's magnitude
        if shape.full_rank and frame.h is not None:
            found = self._facet(d_hat, frame, shape)
            if found is not None:
                return found[0] / size, found[1], 1
        found = self._lp(d_hat, frame, shape.free)
        if found is None:
            return None
        return found[0] / size, found[1], found[2]

    def _facet(self, d_hat: np.ndarray, frame: _Frame,
               shape: _Shape) -> tuple[float, np.ndarray] | None:
        """The facet form: ``(a_hat, du)`` or None where it does not give an answer."""
        assert self._normals is not None and frame.h is not None
        nd = self._normals @ d_hat
        ratio = np.divide(frame.h, nd, out=np.full_like(nd, np.inf), where=nd > _FACING)
        i = int(ratio.argmin())
        a_hat = float(ratio[i])
        if a_hat == math.inf:
            return None
        a_hat = max(a_hat, 0.0)
        face = self._face(i, shape)
        if face is None:
            return None
        bound = frame.faces.get(i)
        if bound is None:
            # Off the facet's plane every moving motor is at the limit on the facet's side.
            delta = np.where(face.upper, frame.dhi, frame.dlo)
            delta[face.free] = 0.0
            delta[~shape.free] = 0.0
            lo_f, hi_f = frame.dlo[face.free], frame.dhi[face.free]
            slack = _FACET_CHECK * np.maximum(hi_f - lo_f, 1.0)
            bound = frame.faces[i] = (delta, self._B_eff @ delta, lo_f, hi_f, lo_f - slack,
                                      hi_f + slack)
        delta_b, v_b, lo_f, hi_f, lo_ok, hi_ok = bound
        point = a_hat * d_hat
        rest = point - v_b
        sol = face.pinv @ rest
        if face.null is not None:
            # One free direction (a degenerate facet): the solution closest to u_ref.
            j = face.null_idx
            ta = (lo_f[j] - sol[j]) * face.null_inv
            tb = (hi_f[j] - sol[j]) * face.null_inv
            t_lo, t_hi = float(np.minimum(ta, tb).max()), float(np.maximum(ta, tb).min())
            if t_lo > t_hi + _FACET_CHECK:
                return None
            sol = sol + (min(max(0.0, t_lo), t_hi) if t_lo <= t_hi else 0.5 * (t_lo + t_hi)
                         ) * face.null
        if ((sol < lo_ok).any() or (sol > hi_ok).any()
                or np.abs(face.cols @ sol - rest).max()
                > _FACET_CHECK * max(1.0, float(np.abs(point).max()))):
            return None
        delta = delta_b.copy()
        delta[face.free] = np.minimum(np.maximum(sol, lo_f), hi_f)
        return a_hat, delta

    def _face(self, i: int, shape: _Shape) -> _Face | None:
        """Facet i's boundary solve for the motors that move; None when its plane leaves more
        than one direction free (the LP decides)."""
        if i in shape.faces:
            return shape.faces[i]
        in_plane = self._in_plane[i] & shape.free
        free = np.flatnonzero(in_plane)
        upper = (self._nb_pos[i] > 0.0) & shape.free & ~in_plane
        cols = self._B_eff[:, free]
        face = None
        if free.size == 0:
            face = _Face(free, upper, cols, np.zeros((0, self.problem.k)), None, None, None)
        else:
            u, s, vt = np.linalg.svd(cols, full_matrices=True)
            rank = int(np.sum(s > SINGULAR_VALUE_FLOOR * s[0])) if s[0] > 0 else 0
            if free.size - rank <= 1:
                pinv = (vt[:rank].T / s[:rank]) @ u[:, :rank].T
                null = null_idx = null_inv = None
                if free.size > rank:
                    null = vt[rank]
                    null_idx = np.flatnonzero(np.abs(null) > 1e-12)
                    null_inv = 1.0 / null[null_idx]
                face = _Face(free, upper, cols, pinv, null, null_idx, null_inv)
        shape.faces[i] = face
        return face

    def _lp(self, d_hat: np.ndarray, frame: _Frame,
            free: np.ndarray) -> tuple[float, np.ndarray, int] | None:
        """``max a  s.t.  B_F du_F - a d_hat = 0``, the box: ``(a_hat, du, iterations)``."""
        key = free.tobytes()
        data = frame.lps.get(key)
        if data is None:
            data = frame.lps[key] = _LPData.build(self._B_eff[:, free], frame.dlo[free],
                                                  frame.dhi[free])
        A = data.A.copy()
        A[:, -1] = -d_hat
        x, iterations = None, 0
        if self.solver != "linprog":
            x, iterations = data.daqp(A)
            # DAQP's answer near a bound (within its tolerance, beyond the snap of _exact)
            # cannot always be made exact (hypothesis found 5e-8 of error with motors at
            # 6 % and 25 %): HiGHS then solves the LP, as when DAQP fails.
            x = None if x is None else _exact(A, x, data.lo, data.hi, strict=True)
        if x is None:
            k = A.shape[0]
            res = linprog(data.c, A_eq=A, b_eq=np.zeros(k),
                          bounds=np.column_stack([data.lo, data.hi]), method="highs")
            if res.status != 0:
                return None
            x, iterations = res.x, iterations + int(res.nit)
            x = _exact(A, x, data.lo, data.hi)
        delta = np.zeros_like(frame.u_ref)
        delta[free] = x[:-1]
        return max(float(x[-1]), 0.0), delta, iterations

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"solver": self.solver, "origin": self.origin}


def _exact(A: np.ndarray, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
           strict: bool = False) -> np.ndarray | None:
    """An LP solution of ``A x = 0`` within ``[lo, hi]`` made exact to round-off: the entries
    at a bound (to the solver's tolerance) put on it, the residual removed by the least change
    of the others. When that fails: None with ``strict``, else the solution within the
    bounds."""
    span = np.where(np.isfinite(hi), hi - lo, 1.0)
    near = 1e-7 * np.maximum(span, 1.0)
    at_lo, at_hi = x <= lo + near, x >= hi - near
    out = np.where(at_lo, lo, np.where(at_hi, hi, x))
    inside = ~(at_lo | at_hi)
    if not inside.any():
        return out
    residual = A @ out
    scale = 1e-13 * max(1.0, float(np.abs(A).max() * np.abs(out).max()))
    if np.abs(residual).max() <= scale:
        return out
    step, *_ = np.linalg.lstsq(A[:, inside], residual, rcond=None)
    sol = out[inside] - step
    if (np.abs(A[:, inside] @ sol + A[:, ~inside] @ out[~inside]).max() > scale
            or np.any(sol < lo[inside]) or np.any(sol > hi[inside])):
        return None if strict else np.minimum(np.maximum(x, lo), hi)
    out[inside] = sol
    return out
