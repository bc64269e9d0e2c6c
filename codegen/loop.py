"""A closed loop compiled whole: generated step functions run N steps by a small C driver.

:func:`compile_loop` generates, in one C file, the controller step, the allocator (if any) and
the plant step, each with :func:`codegen.options.code_generator` exactly as
:func:`codegen.compile_function` generates it alone (so the arithmetic, hence every result, is
the same bit for bit), and appends the driver ``templates/loop_driver.c.in``, which calls them
step after step. It is built into a shared library cached like the compiled functions (by the
SHA-256 of the source, compiler, flags, CasADi version and machine) and loaded with ctypes.

Data flow: the caller owns every array. One :class:`LoopIO` record (a C struct, mirrored here
by :data:`FIELDS`) names the time-tabulated inputs (time, reference, noise, true and reported
health, disturbances, parameters, stuck motors, actuator noise), the constants, the state
carried between steps (plant and controller state, previous command, a fault estimator's
state, an allocator's memory) and the output tables
(states, commands, logs); ``rotorftc_loop_run`` runs steps ``k0 .. k1 - 1`` on them with no
allocation beyond its work vectors and no state of its own. A run can therefore be cut in
chunks (progress), resumed after a step the caller did itself (``RL_FALLBACK``), and
independent runs can be flown from independent records (``rotorftc_loop_run_many``, for batches
of scenarios).

This module knows C and the driver's record only; what the loop means (the simulator, the
flight-control system, the allocator's statuses) is :mod:`simulation.fused`'s business, and
what each part hands to it is the part's ``fused_form()`` (:class:`NotFusable` if it cannot).
"""

from __future__ import annotations

import ctypes
import os
import re
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi
import numpy as np

from .options import code_generator, render_template
from .runtime import build_library, cached_or_built, find_compiler, library_path

__all__ = [
    "FIELDS",
    "LoopBuildError",
    "LoopCode",
    "LoopIO",
    "LoopLayout",
    "LoopLibrary",
    "NotFusable",
    "compile_loop",
    "generate_loop_source",
    "is_reentrant",
]

_BASENAME = "rotorftc_loop"


class LoopBuildError(RuntimeError):
    """The loop could not be generated, compiled or loaded (no compiler, a build error)."""


class NotFusable(Exception):
    """A part of a control system cannot run inside the generated loop; the message says why.

    Raised by a part's ``fused_form()`` (an allocator of :mod:`allocation`, a control law of
    :mod:`controllers`) and by the fused engine (:mod:`simulation.fused`), which then flies the
    stepwise engine and records the message.
    """


class LoopCode:
    """Return codes of ``rotorftc_loop_run`` (``enum`` in the driver template)."""

    RANGE_DONE = 0
    TILT = 1
    NON_FINITE = 2
    GROUND = 3
    ENVELOPE = 4
    FALLBACK = 5
    EVAL_ERROR = 6
    NO_MEMORY = 7


#: The driver's record, in C order: ``(name, C type)``. Scalars are ``long long``, ``int`` or
#: ``double``; pointers are passed as addresses of numpy buffers (``None``: NULL).
FIELDS: tuple[tuple[str, str], ...] = (
    # The range to run, and how it ended.
    ("k0", "long long"), ("k1", "long long"), ("end", "long long"), ("stop_k", "long long"),
    ("code", "int"),
    # State carried from step to step (in at k0, out at the stop).
    ("x", "casadi_real*"), ("s", "casadi_real*"), ("u_prev", "casadi_real*"),
    # Time-tabulated inputs, n rows each.
    ("t", "const casadi_real*"), ("ref", "const casadi_real*"),
    ("noise", "const casadi_real*"), ("health", "const casadi_real*"),
    ("dist", "const casadi_real*"), ("theta", "const casadi_real*"),
    ("stuck_mask", "const unsigned char*"), ("stuck_value", "const casadi_real*"),
    ("act_noise", "const casadi_real*"),
    ("ctrl_dt", "double"), ("plant_dt", "double"),
    # Loss criteria.
    ("has_ground", "int"), ("ground_level", "double"), ("max_tilt", "double"),
    ("max_pos", "const casadi_real*"), ("max_att", "const casadi_real*"),
    # Allocation: the reported-health segment of each step and each segment's data.
    ("segment", "const int32_t*"), ("seg_health", "const casadi_real*"),
    ("seg_B", "const casadi_real*"), ("seg_lo", "const casadi_real*"),
    ("seg_hi", "const casadi_real*"), ("seg_working", "const unsigned char*"),
    ("seg_any_failed", "const unsigned char*"),
    # Allocation constants.
    ("umin", "const casadi_real*"), ("umax", "const casadi_real*"),
    ("u_pref", "const casadi_real*"), ("at_limit", "const casadi_real*"),
    ("rate_step", "const casadi_real*"), ("tol", "double"), ("exact", "int"),
    ("st_optimal", "int"), ("st_saturated", "int"), ("st_infeasible", "int"),
    ("st_failed", "int"), ("st_invalid", "int"),
    # A step whose allocation the caller did (after RL_FALLBACK), and the data handed back.
    ("override_k", "long long"), ("override_u", "const casadi_real*"), ("override_iter", "int"),
    ("fb_v", "casadi_real*"), ("fb_lo", "casadi_real*"), ("fb_hi", "casadi_real*"),
    ("fb_iter", "int"),
    # The memory an allocator carries from call to call (in at k0, out at the stop), and the
    # memory its failed call left (committed with the caller's command at override_k).
    ("am", "casadi_real*"), ("fb_am", "casadi_real*"),
    # Output tables, n rows each.
    ("states", "casadi_real*"), ("commands", "casadi_real*"), ("applied", "casadi_real*"),
    ("invalid", "unsigned char*"), ("diag", "casadi_real*"),
    ("v_demand", "casadi_real*"), ("v_alloc", "casadi_real*"), ("status", "int8_t*"),
    ("iterations", "int32_t*"), ("saturated", "unsigned char*"),
    # Health the controller is told (its state holds it at HEALTH_AT): the reported health of
    # each step and where it changes; a fault estimator's state (in at k0, out at the stop),
    # the health last told, and their logs.
    ("reported", "const casadi_real*"), ("report_change", "const unsigned char*"),
    ("q", "casadi_real*"), ("told", "casadi_real*"), ("told_log", "casadi_real*"),
    ("fdi_diag", "casadi_real*"),
)

_CTYPES = {"long long": ctypes.c_longlong, "int": ctypes.c_int, "double": ctypes.c_double}


class LoopIO(ctypes.Structure):
    """The driver's record (``rotorftc_loop_io``). Pointer fields hold buffer addresses."""

    _fields_ = [(name, ctypes.c_void_p if ctype.endswith("*") else _CTYPES[ctype])
                for name, ctype in FIELDS]


def _struct_source() -> str:
    lines = ["typedef struct {"]
    lines += [f"  {ctype} {name};" for name, ctype in FIELDS]
    lines.append("} rotorftc_loop_io;")
    return "\n".join(lines)


@dataclass(frozen=True)
class LoopLayout:
    """Sizes of the loop, read from its functions (see :func:`compile_loop`)."""

    nx: int
    m: int
    nr: int
    ns: int
    nc: int
    nd: int
    ndist: int
    ntheta: int
    k: int
    warm: bool
    nq: int = 0
    nqd: int = 0
    health_at: int = -1
    np: int = 0
    na: int = 0
    judged: bool = False


def _check_inputs(fn: casadi.Function, what: str, sizes: Sequence[int | None]) -> None:
    if fn.n_in() != len(sizes):
        raise LoopBuildError(f"{what} {fn.name()} has {fn.n_in()} inputs, the loop needs "
                             f"{len(sizes)}")
    for i, size in enumerate(sizes):
        if size is not None and fn.nnz_in(i) != size:
            raise LoopBuildError(f"input {fn.name_in(i)} of {what} {fn.name()} has "
                                 f"{fn.nnz_in(i)} values, the loop needs {size}")


def layout_of(controller: casadi.Function, plant: casadi.Function,
              allocator: casadi.Function | None, fdi: casadi.Function | None = None,
              health_at: int = -1, alloc_stage: casadi.Function | None = None,
              alloc_advance: casadi.Function | None = None,
              judged: bool = False) -> LoopLayout:
    """The sizes of a loop, checked against the signatures the driver calls.

    ``controller(t, y[12], r, s, dt) -> (command, s_next, diagnostics)``,
    ``plant(x, u[m], l_c[m], d, theta, dt) -> x_next``,
    ``allocator(v[k], l_c[m], umin[m], umax[m][, u_prev[m]][, p][, a]) -> (u[m],
    v_achieved[k], iterations, converged[, a_next])`` (``p`` with ``alloc_stage(l_c[m]) ->
    p``, the allocator's health stage, run once per health segment; ``a`` the memory it
    carries, with ``alloc_advance(a, u_prev[m], told) -> a`` run every period first),
    ``fdi(t, y[12], r, u_prev[m], reported[m], q) -> (told[m], q_next, diagnostics)``;
    ``health_at``: where the controller state holds the health it is told (-1: it is not
    told); ``judged``: the allocator's ``converged`` is its status (1 optimal, 2 saturated,
    else the caller's fallback).
    """
    if plant.n_in() != 6 or plant.n_out() != 1:
        raise LoopBuildError(f"plant {plant.name()} must be (x, u, l_c, d, theta, dt) -> x_next")
    nx, m = plant.nnz_in(0), plant.nnz_in(1)
    _check_inputs(plant, "plant", (None, m, m, None, None, 1))
    if plant.nnz_out(0) != nx:
        raise LoopBuildError(f"plant {plant.name()} returns {plant.nnz_out(0)} states, takes {nx}")
    if controller.n_out() != 3:
        raise LoopBuildError(f"controller {controller.name()} must return (command, s_next, "
                             "diagnostics)")
    _check_inputs(controller, "controller", (1, 12, None, None, 1))
    ns = controller.nnz_in(3)
    if controller.nnz_out(1) != ns:
        raise LoopBuildError(f"controller {controller.name()} returns {controller.nnz_out(1)} "
                             f"state values, takes {ns}")
    nc = controller.nnz_out(0)
    k, warm, n_p, n_a = 0, False, 0, 0
    if alloc_advance is not None:
        if allocator is None:
            raise LoopBuildError("an allocator memory needs an allocator")
        n_a = alloc_advance.nnz_in(0)
        if alloc_advance.n_out() != 1 or alloc_advance.nnz_out(0) != n_a:
            raise LoopBuildError(f"allocator advance {alloc_advance.name()} must be (a, "
                                 "u_prev, told) -> a_next")
        _check_inputs(alloc_advance, "allocator advance", (n_a, m, 1))
    if judged and allocator is None:
        raise LoopBuildError("a judged status needs an allocator")
    if alloc_stage is not None:
        if allocator is None:
            raise LoopBuildError("a health stage of the allocator needs an allocator")
        if alloc_stage.n_in() != 1 or alloc_stage.n_out() != 1:
            raise LoopBuildError(f"allocator health stage {alloc_stage.name()} must be "
                                 "(l_c) -> p")
        _check_inputs(alloc_stage, "allocator health stage", (m,))
        n_p = alloc_stage.nnz_out(0)
    if allocator is not None:
        n_in = allocator.n_in() - (alloc_stage is not None) - (alloc_advance is not None)
        if n_in not in (4, 5) or allocator.n_out() != 4 + (alloc_advance is not None):
            raise LoopBuildError(f"allocator {allocator.name()} must be (v, l_c, umin, umax"
                                 "[, u_prev][, p][, a]) -> (u, v_achieved, iterations, "
                                 "converged[, a_next])")
        k, warm = allocator.nnz_in(0), n_in == 5
        _check_inputs(allocator, "allocator", ((k, m, m, m, m)[:n_in]
                                               + ((n_p,) if alloc_stage is not None else ())
                                               + ((n_a,) if n_a else ())))
        sizes = [m, k, 1, 1] + ([n_a] if alloc_advance is not None else [])
        if [allocator.nnz_out(i) for i in range(allocator.n_out())] != sizes:
            raise LoopBuildError(f"allocator {allocator.name()} outputs must have sizes "
                                 f"{tuple(sizes)}")
        if nc != k:
            raise LoopBuildError(f"controller {controller.name()} commands {nc} values, the "
                                 f"allocator takes {k}")
    elif nc != m:
        raise LoopBuildError(f"controller {controller.name()} commands {nc} values for {m} "
                             "motors")
    nr = controller.nnz_in(2)
    nq = nqd = 0
    if fdi is not None:
        if allocator is not None:
            raise LoopBuildError("a fault estimator in the loop is for a law that commands the "
                                 "motors (the allocator's health segments are tabulated)")
        if fdi.n_out() != 3:
            raise LoopBuildError(f"fault estimator {fdi.name()} must return (told, q_next, "
                                 "diagnostics)")
        _check_inputs(fdi, "fault estimator", (1, 12, nr, m, m, None))
        nq, nqd = fdi.nnz_in(5), fdi.nnz_out(2)
        if fdi.nnz_out(0) != m or fdi.nnz_out(1) != nq:
            raise LoopBuildError(f"fault estimator {fdi.name()} outputs must have sizes ({m}, "
                                 f"{nq}, ...)")
    if health_at >= 0 and (allocator is not None or health_at + m > ns):
        raise LoopBuildError(f"the controller's health at {health_at} does not fit its state "
                             f"({ns} values, {m} motors) or the loop has an allocator")
    return LoopLayout(nx=nx, m=m, nr=nr, ns=ns, nc=nc,
                      nd=controller.nnz_out(2), ndist=plant.nnz_in(3),
                      ntheta=plant.nnz_in(4), k=k, warm=warm, nq=nq, nqd=nqd,
                      health_at=health_at, np=n_p, na=n_a, judged=bool(judged))


def generate_loop_source(controller: casadi.Function, plant: casadi.Function,
                         allocator: casadi.Function | None = None,
                         fdi: casadi.Function | None = None,
                         health_at: int = -1,
                         alloc_stage: casadi.Function | None = None,
                         alloc_advance: casadi.Function | None = None,
                         judged: bool = False) -> tuple[str, LoopLayout]:
    """C source of the loop (the functions and the driver) and its layout."""
    layout = layout_of(controller, plant, allocator, fdi, health_at, alloc_stage,
                       alloc_advance, judged)
    functions = [controller, *([allocator] if allocator is not None else []), plant,
                 *([fdi] if fdi is not None else []),
                 *([alloc_stage] if alloc_stage is not None else []),
                 *([alloc_advance] if alloc_advance is not None else [])]
    names = [fn.name() for fn in functions]
    if len(set(names)) != len(names):
        raise LoopBuildError(f"the loop's functions need distinct names, got {names}")
    cg = code_generator(_BASENAME)
    for fn in functions:
        cg.add(fn)
    try:
        src = cg.dump()
    except RuntimeError as exc:
        raise LoopBuildError(f"code generation failed: {exc}") from exc
    decl, setup, teardown, mem = [], [], [], {}
    for i, name in enumerate(names):
        mem[name] = "0"
        if f"{name}_incref(void)" in src:
            setup.append(f"  {name}_incref();")
            teardown.append(f"  {name}_decref();")
        if f"{name}_checkout(void)" in src:
            decl.append(f"  int rl_mem{i} = 0;")
            setup.append(f"  rl_mem{i} = {name}_checkout();")
            setup.append(f"  if (rl_mem{i} < 0) {{ free(iw); free(w); io->code = RL_NO_MEMORY; "
                         "return RL_NO_MEMORY; }")
            teardown.insert(0, f"  {name}_release(rl_mem{i});")
            mem[name] = f"rl_mem{i}"
    driver = render_template("loop_driver.c.in", {
        "NX": layout.nx, "M": layout.m, "NR": layout.nr, "NS": layout.ns, "NC": layout.nc,
        "ND": layout.nd, "NDIST": layout.ndist, "NTHETA": layout.ntheta,
        "HAS_ALLOC": int(allocator is not None), "K": layout.k, "WARM": int(layout.warm),
        "SZ_ARG": max(max(fn.sz_arg() for fn in functions), 6),
        "SZ_RES": max(max(fn.sz_res() for fn in functions), 4),
        "SZ_IW": max(max(fn.sz_iw() for fn in functions), 1),
        "SZ_W": max(max(fn.sz_w() for fn in functions), 1),
        "STRUCT": _struct_source(),
        "CTRL": controller.name(), "CTRL_MEM": mem[controller.name()],
        "ALLOC": allocator.name() if allocator is not None else "rl_no_allocator",
        "ALLOC_MEM": mem[allocator.name()] if allocator is not None else "0",
        "PLANT": plant.name(), "PLANT_MEM": mem[plant.name()],
        "HAS_FDI": int(fdi is not None), "NQ": layout.nq, "NQD": layout.nqd,
        "HEALTH_AT": layout.health_at,
        "FDI": fdi.name() if fdi is not None else "rl_no_fdi",
        "FDI_MEM": mem[fdi.name()] if fdi is not None else "0",
        "NP": layout.np,
        "STAGE": alloc_stage.name() if alloc_stage is not None else "rl_no_stage",
        "STAGE_MEM": mem[alloc_stage.name()] if alloc_stage is not None else "0",
        "NA": layout.na, "JUDGED": int(layout.judged),
        "ADVANCE": alloc_advance.name() if alloc_advance is not None else "rl_no_advance",
        "ADVANCE_MEM": mem[alloc_advance.name()] if alloc_advance is not None else "0",
        "MEM_DECL": "\n".join(decl), "MEM_SETUP": "\n".join(setup),
        "MEM_TEARDOWN": "\n".join(teardown),
    })
    return src + driver, layout


class LoopLibrary:
    """A compiled loop: call :meth:`run` on a filled :class:`LoopIO`.

    Attributes
    ----------
    layout
        The loop's sizes.
    library_path
        The cached shared library.
    reentrant
        Runs on independent records may overlap in threads: every generated function keeps
        its work in the driver's work vectors (its ``checkout`` hands out no static memory).
    build_seconds
        Wall time :func:`compile_loop` spent compiling it, s (0.0 when it was found in the
        cache).
    """

    def __init__(self, library_path: Path, layout: LoopLayout, *, reentrant: bool = False,
                 build_seconds: float = 0.0) -> None:
        # CDLL releases the GIL during the run: runs on independent records may use threads.
        lib = ctypes.CDLL(os.fspath(library_path))
        lib.rotorftc_loop_sizeof_io.argtypes = []
        lib.rotorftc_loop_sizeof_io.restype = ctypes.c_longlong
        if lib.rotorftc_loop_sizeof_io() != ctypes.sizeof(LoopIO):
            raise LoopBuildError(f"library {library_path} was built for another record layout")
        lib.rotorftc_loop_run.argtypes = [ctypes.POINTER(LoopIO)]
        lib.rotorftc_loop_run.restype = ctypes.c_int
        lib.rotorftc_loop_run_many.argtypes = [ctypes.POINTER(LoopIO), ctypes.c_longlong]
        lib.rotorftc_loop_run_many.restype = ctypes.c_int
        self._lib = lib
        self.layout = layout
        self.reentrant = reentrant
        self.library_path = Path(library_path)
        self.build_seconds = float(build_seconds)

    def run(self, io: LoopIO) -> int:
        """Run steps ``io.k0 .. io.k1 - 1``; the return code is also ``io.code``."""
        return int(self._lib.rotorftc_loop_run(ctypes.byref(io)))

    def run_many(self, ios: ctypes.Array) -> int:
        """Run independent records one after the other; the worst error code (0 if none)."""
        return int(self._lib.rotorftc_loop_run_many(ios, len(ios)))


_CHECKOUT = re.compile(r"int (\w+)_checkout\(void\) \{(.*?)\n\}", re.S)


def is_reentrant(source: str) -> bool:
    """Whether the generated functions of ``source`` may run in several threads at once.

    CasADi gives a function with per-call memory (a solver's, say) a static pool handed out by
    ``<name>_checkout``; one without returns 0 and keeps everything in the caller's ``iw`` and
    ``w``, which the driver allocates per call. Only the latter kind is reentrant.
    """
    bodies = [body.strip() for _, body in _CHECKOUT.findall(source)]
    return all(body == "return 0;" for body in bodies)


def address(array: np.ndarray | None, dtype: type, size: int | None = None) -> int | None:
    """Address of a C-contiguous ``array`` of ``dtype`` (and ``size`` elements if given), for a
    pointer field; None for None.

    Raises
    ------
    ValueError
        For another dtype, a non-contiguous array or another size: the driver reads raw
        memory.
    """
    if array is None:
        return None
    if array.dtype != np.dtype(dtype) or not array.flags.c_contiguous:
        raise ValueError(f"loop buffers must be C-contiguous {np.dtype(dtype)}, got "
                         f"{array.dtype} (contiguous: {array.flags.c_contiguous})")
    if size is not None and array.size != size:
        raise ValueError(f"loop buffer needs {size} values, got {array.size}")
    return array.ctypes.data


def compile_loop(
    controller: casadi.Function,
    plant: casadi.Function,
    allocator: casadi.Function | None = None,
    *,
    fdi: casadi.Function | None = None,
    health_at: int = -1,
    alloc_stage: casadi.Function | None = None,
    alloc_advance: casadi.Function | None = None,
    judged: bool = False,
    cache_dir: str | os.PathLike | None = None,
    cflags: Sequence[str] = ("-O2",),
    compiler: str | None = None,
) -> LoopLibrary:
    """Generate, build (or find in the cache) and load the loop of these functions.

    Parameters
    ----------
    controller
        ``step(t, y[12], r, s, dt) -> (command, s_next, diagnostics)``.
    plant
        ``step(x, u, l_c, d, theta, dt) -> x_next``.
    allocator
        ``alloc(v, l_c, umin, umax[, u_prev]) -> (u, v_achieved, iterations, converged)``,
        or None when the controller commands the motors.
    fdi
        ``fdi(t, y, r, u_prev, reported, q) -> (told, q_next, diagnostics)``: fault
        diagnosis and the health the controller is told, run before the controller each
        period (a law that commands the motors only), or None.
    health_at
        Offset in the controller state of the health it holds (the driver writes the health
        told there, clipped to [0, 1], whenever it changes), or -1.
    alloc_stage
        ``stage(l_c) -> p``: the allocator's health stage (what depends on the health only,
        e.g. the normalised gamma of WLS), run at each change of the reported health, its
        result the allocator's last input (before the memory); or None.
    alloc_advance
        ``advance(a, u_prev, told) -> a_next``: what each period does to the memory ``a`` the
        allocator carries (``told`` 1 at a change of the reported health), run before the
        allocation, invalid demands included; the memory is then the allocator's last input
        and its next value a fifth output; or None.
    judged
        The allocator's ``converged`` output is its status: 1 "optimal", 2 "saturated"
        (no demand test), anything else the caller's fallback.
    cache_dir, cflags, compiler
        As for :func:`codegen.compile_function` (same cache, same default flags).

    Raises
    ------
    LoopBuildError
        If the signatures do not fit the driver, or no compiler is found, or the build or
        loading fails. There is no virtual-machine fallback: the caller runs its own loop.
    """
    cflags = shlex.split(cflags) if isinstance(cflags, str) else [str(f) for f in cflags]
    cmd = find_compiler(compiler)
    if cmd is None:
        raise LoopBuildError(f"C compiler {compiler or os.environ.get('CC') or 'gcc/cc'!r} "
                             "not found")
    src, layout = generate_loop_source(controller, plant, allocator, fdi, health_at,
                                       alloc_stage, alloc_advance, judged)
    reentrant = is_reentrant(src)
    stem = "_".join(fn.name() for fn in (controller, allocator, plant, fdi) if fn is not None)
    target = library_path(f"loop_{stem[:80]}", src, cmd, cflags, cache_dir)
    try:
        return cached_or_built(
            target, lambda seconds: LoopLibrary(target, layout, reentrant=reentrant,
                                                build_seconds=seconds),
            lambda: build_library(src, cmd, cflags, target))
    except (OSError, RuntimeError) as exc:
        raise LoopBuildError(f"building the loop failed: {exc}") from exc
