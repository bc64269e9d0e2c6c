"""A vehicle: parameters, rotor geometry and the CasADi functions built from them.

The functions are built once per vehicle and cached on it. Their inputs make faults,
disturbances, payload changes and parametric uncertainty inputs rather than rebuilt models:

``dynamics(x, u, l_c, d, theta) -> x'``
    the full nonlinear model (2-4) to (2-19) with the motor lag (2-12), for commands ``u`` in
    [0, 1], health ``l_c`` (1 healthy, 0 failed), disturbance ``d`` (navigation-frame force,
    body-frame torque) and uncertain parameters ``theta = [m, I_xx, I_yy, I_zz]``.
``step(x, u, l_c, d, theta, dt) -> x_next``
    ``substeps`` classical RK4 steps over ``dt`` with the inputs held (zero-order hold);
    :meth:`Vehicle.compiled_step` is the same function compiled, as the simulator runs it.
``rigid_body(x12, nu, Omega, d, theta) -> x12'``
    the rigid body driven by the virtual control nu = (U_z, U_phi, U_theta, U_psi).
``outputs(x, l_c) -> (nu, thrust)``
    achieved virtual control B L_c u* and the thrust of each rotor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from codegen import CompiledFunction, VirtualMachineFunction, compile_function

from .dynamics import ModelForm, motor_lag, rigid_body_rhs, rotor_speed_residual, virtual_control
from .geometry import (
    RotorGeometry,
    coaxial_octorotor,
    effectiveness_matrix,
    qball_x4_cross,
    wrench_effectiveness,
)
from .parameters import (
    ActuatorParams,
    RigidBodyParams,
    octorotor_rigid_body,
    qball_x4_actuators,
    qball_x4_rigid_body,
)

__all__ = ["Vehicle", "coaxial_octorotor_vehicle", "make_vehicle", "qball_x4", "rk4_step"]


def rk4_step(rhs: ca.Function, n_in_extra: int, substeps: int, name: str) -> ca.Function:
    """Fixed-step classical RK4 over ``dt`` in ``substeps`` sub-steps, inputs held.

    Parameters
    ----------
    rhs
        ``rhs(x, *inputs) -> x'``.
    n_in_extra
        Number of held inputs after the state.
    substeps
        Number of RK4 sub-steps per call (>= 1).
    name
        Name of the returned function.

    Returns
    -------
    casadi.Function
        ``step(x, *inputs, dt) -> x(t + dt)``.
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    x = ca.SX.sym("x", rhs.size1_in(0))
    inputs = [ca.SX.sym(rhs.name_in(i + 1), rhs.sparsity_in(i + 1)) for i in range(n_in_extra)]
    dt = ca.SX.sym("dt")
    h = dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = rhs(xk, *inputs)
        k2 = rhs(xk + h / 2 * k1, *inputs)
        k3 = rhs(xk + h / 2 * k2, *inputs)
        k4 = rhs(xk + h * k3, *inputs)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    names = ["x", *[rhs.name_in(i + 1) for i in range(n_in_extra)], "dt"]
    return ca.Function(name, [x, *inputs, dt], [xk], names, ["x_next"])


@dataclass(frozen=True, eq=False)
class Vehicle:
    """A multirotor: airframe, motors, rotor layout and model form.

    Parameters
    ----------
    name
        Identifier used in results and generated code.
    body
        Airframe parameters.
    actuators
        Motor parameters on the normalised command.
    geometry
        Rotor layout.
    form
        ``"full"`` for (2-4) to (2-19); ``"small_angle"`` for the Euler-rate form (5-1), (6-1).
    """

    name: str
    body: RigidBodyParams
    actuators: ActuatorParams
    geometry: RotorGeometry
    form: ModelForm = "full"
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.form not in ("full", "small_angle"):
            raise ValueError(f"form must be 'full' or 'small_angle', got {self.form!r}")
        if not self.name.isidentifier():
            raise ValueError(f"vehicle name must be an identifier (used in C), got {self.name!r}")

    @property
    def n_motors(self) -> int:
        """Number of motors m."""
        return self.geometry.n_rotors

    @property
    def n_states(self) -> int:
        """12 rigid-body states plus one lagged command per motor."""
        return 12 + self.n_motors

    @property
    def effectiveness(self) -> np.ndarray:
        """(4, m) effectiveness B per unit normalised command (N, N m): (2-18), (6-2); for
        tilted rotors the rows ``F_z, M_x, M_y, M_z`` of :attr:`wrench_effectiveness` (the
        lateral force is not allocated: :attr:`lateral_force_note`)."""
        a = self.actuators
        if self.geometry.tilted:
            return self.wrench_effectiveness[[2, 3, 4, 5]]
        return effectiveness_matrix(self.geometry, a.max_thrust, a.max_torque)

    @property
    def wrench_effectiveness(self) -> np.ndarray:
        """(6, m) body-frame force and moment per unit command, rows
        :data:`models.geometry.WRENCH_AXES` (tilted rotors included)."""
        a = self.actuators
        return wrench_effectiveness(self.geometry, a.max_thrust, a.max_torque)

    @property
    def lateral_force_note(self) -> str | None:
        """One line when tilted rotors push sideways: the allocators' 4-row model does not
        allocate that force (the plant applies it); None for upright rotors."""
        tilted = self.geometry.tilted
        if not tilted:
            return None
        lateral = np.abs(self.wrench_effectiveness[:2]).sum(axis=1)
        return (f"rotors {', '.join(map(str, tilted))} are tilted: their lateral force (up to "
                f"{lateral[0]:.2f} N along x, {lateral[1]:.2f} N along y at full command) is "
                "not allocated (the allocators use thrust, roll, pitch and yaw); the plant "
                "applies it")

    @property
    def effectiveness_pwm(self) -> np.ndarray:
        """(4, m) effectiveness per unit PWM with the thesis' K_u and K_y, i.e. (2-18), (6-2)."""
        a = self.actuators
        return effectiveness_matrix(self.geometry, a.thrust_gain, a.torque_gain)

    @property
    def nominal_uncertain(self) -> np.ndarray:
        """Nominal [m, I_xx, I_yy, I_zz]."""
        return self.body.uncertain_vector

    def _symbols(self) -> dict[str, ca.SX]:
        m = self.n_motors
        return {
            "x": ca.SX.sym("x", self.n_states),
            "u": ca.SX.sym("u", m),
            "l_c": ca.SX.sym("l_c", m),
            "d": ca.SX.sym("d", 6),
            "theta": ca.SX.sym("theta", 4),
        }

    @property
    def rigid_body(self) -> ca.Function:
        """``rigid_body(x12, nu, Omega, d, theta) -> x12'``."""
        if "rigid_body" not in self._cache:
            x12, nu, omega = ca.SX.sym("x", 12), ca.SX.sym("nu", 4), ca.SX.sym("Omega")
            d, theta = ca.SX.sym("d", 6), ca.SX.sym("theta", 4)
            rhs = rigid_body_rhs(x12, nu, omega, d, theta, self.body, self.form)
            self._cache["rigid_body"] = ca.Function(
                f"{self.name}_rigid_body", [x12, nu, omega, d, theta], [rhs],
                ["x", "nu", "Omega", "d", "theta"], ["xdot"],
            )
        return self._cache["rigid_body"]

    @property
    def dynamics(self) -> ca.Function:
        """``dynamics(x, u, l_c, d, theta) -> x'``: rigid body, effectiveness and motor lag."""
        if "dynamics" not in self._cache:
            s = self._symbols()
            lagged = s["x"][12:]
            nu = virtual_control(ca.DM(self.effectiveness), s["l_c"], lagged)
            omega = rotor_speed_residual(lagged, s["l_c"], ca.DM(self.geometry.spin),
                                         self.actuators)
            if self.geometry.tilted:
                # Tilted rotors: the full body force (the gyroscopic term keeps the upright
                # approximation, docs/theory.md).
                lateral = virtual_control(ca.DM(self.wrench_effectiveness[:2]), s["l_c"],
                                          lagged)
                rigid = rigid_body_rhs(s["x"][:12], nu, omega, s["d"], s["theta"], self.body,
                                       self.form, lateral)
            else:
                rigid = self.rigid_body(s["x"][:12], nu, omega, s["d"], s["theta"])
            xdot = ca.vertcat(rigid, motor_lag(s["u"], lagged, self.actuators))
            self._cache["dynamics"] = ca.Function(
                f"{self.name}_dynamics", list(s.values()), [xdot], list(s), ["xdot"]
            )
        return self._cache["dynamics"]

    def step(self, substeps: int = 1) -> ca.Function:
        """``step(x, u, l_c, d, theta, dt) -> x_next``: RK4 with ``substeps`` sub-steps."""
        key = ("step", substeps)
        if key not in self._cache:
            self._cache[key] = rk4_step(self.dynamics, 4, substeps, f"{self.name}_step")
        return self._cache[key]

    def compiled_step(self, substeps: int = 1, *, compiled: bool = True
                      ) -> CompiledFunction | VirtualMachineFunction:
        """:meth:`step` as generated C (``compiled``) or in CasADi's virtual machine, built
        once per vehicle: what the simulator's stepwise engine calls each control period."""
        key = ("plant_step", substeps, bool(compiled))
        if key not in self._cache:
            fn = self.step(substeps)
            self._cache[key] = compile_function(fn) if compiled else VirtualMachineFunction(fn)
        return self._cache[key]

    @property
    def outputs(self) -> ca.Function:
        """``outputs(x, l_c) -> (nu, thrust)``: achieved virtual control and rotor thrusts."""
        if "outputs" not in self._cache:
            s = self._symbols()
            lagged = s["x"][12:]
            nu = virtual_control(ca.DM(self.effectiveness), s["l_c"], lagged)
            thrust = self.actuators.max_thrust * ca.DM(self.geometry.thrust_scale) * s["l_c"] \
                * lagged
            self._cache["outputs"] = ca.Function(
                f"{self.name}_outputs", [s["x"], s["l_c"]], [nu, thrust],
                ["x", "l_c"], ["nu", "thrust"],
            )
        return self._cache["outputs"]

    def describe(self) -> dict:
        """JSON-able description for run metadata."""
        return {
            "name": self.name,
            "form": self.form,
            "layout": self.geometry.name,
            "n_motors": self.n_motors,
            # Products of inertia only when the body has them (records of principal-axis
            # vehicles stay as they were).
            "body": {k: getattr(self.body, k) for k in self.body.__dataclass_fields__
                     if k != "products_of_inertia" or any(self.body.products_of_inertia)},
            "actuators": {k: getattr(self.actuators, k)
                          for k in self.actuators.__dataclass_fields__},
        }


def make_vehicle(
    name: str,
    geometry: RotorGeometry,
    body: RigidBodyParams | None = None,
    actuators: ActuatorParams | None = None,
    form: ModelForm = "full",
) -> Vehicle:
    """A vehicle of any layout, with Qball-X4 airframe and motors unless given."""
    return Vehicle(
        name=name,
        body=body if body is not None else qball_x4_rigid_body(),
        actuators=actuators if actuators is not None else qball_x4_actuators(),
        geometry=geometry,
        form=form,
    )


def qball_x4(
    body: RigidBodyParams | None = None,
    actuators: ActuatorParams | None = None,
    form: ModelForm = "full",
) -> Vehicle:
    """The Quanser Qball-X4 quadrotor of Chapters 2 to 5 (Table 3.1, Fig. 2.2)."""
    body = body if body is not None else qball_x4_rigid_body()
    return make_vehicle("qball_x4", qball_x4_cross(body.arm_length), body, actuators, form)


def coaxial_octorotor_vehicle(
    body: RigidBodyParams | None = None,
    actuators: ActuatorParams | None = None,
    form: ModelForm = "full",
    lower_thrust_scale: float = 1.0,
) -> Vehicle:
    """The coaxial octorotor of Chapter 6 (Fig. 6.1, (6-1), (6-2))."""
    body = body if body is not None else octorotor_rigid_body()
    geometry = coaxial_octorotor(body.arm_length, lower_thrust_scale=lower_thrust_scale)
    return make_vehicle("octorotor", geometry, body, actuators, form)
