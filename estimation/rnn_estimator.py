"""The Chapter 5 fault-estimator bank: four recurrent networks, one per motor (Fig. 5.2).

Network ``j`` estimates the remaining control effectiveness ``l_cj`` of motor ``j`` from its
PWM command ``u_j`` and the tracking error of the attitude angle the motor acts on: pitch
``theta~ = theta - theta_d`` (5-4) for motors 1 and 2, roll ``phi~ = phi - phi_d`` for motors 3
and 4 (Section 5.4.2). Each network is the partially recurrent network of (5-14), Fig. 5.3::

    X_h1(k+1) = sigmoid(W_h1 [X_h1(k); U(k)])      first hidden layer, fed back as the context
    X_h2(k+1) = sigmoid(W_h2 X_h1(k+1))            second hidden layer
    Y(k+1)    = W_O X_h2(k+1)                      linear output

with 2 inputs, two hidden layers of 10 sigmoid units and one output, so ``W_h1`` is 10 x 12
(context first, then the inputs, as in (5-30)), ``W_h2`` 10 x 10 and ``W_O`` 1 x 10: 230
weights. The thesis mentions no biases and its weight shapes leave no room for them, so by
default there are none (``RNNArchitecture.bias``); the context units, sigmoid outputs in
(0, 1), already give the first layer a non-zero offset input, and the second layer's inputs are
all positive. With ``bias=True`` each layer gets a bias column (appended last), 251 weights.

Indexing: sample ``k`` of a sequence is the input ``U_k``; the network's output after consuming
it (``Y(k+1)`` of (5-14)) is the estimate of ``l_c`` at sample ``k`` and is what the training
compares with the target of sample ``k``. The context before the first sample is zero
(Algorithm 1).

Weight vector: "the weights associated with the first neuron in the first hidden layer, followed
by those of the second neuron, ..." then the second hidden layer and the output layer (Section
5.3.2): the matrices row by row, ``W_h1``, ``W_h2``, ``W_O``.

Input normalisation: the command enters as the project's normalised motor command ``u`` in
[0, 1], which is the thesis' PWM duty cycle up to the affine map ``0.05 + 0.05 u`` of the
Qball-X4's ESCs (``models.parameters.ActuatorParams``); tracking errors in rad. Before the
network each input is standardised, ``(x - offset) / scale``, with an offset and scale per
network and input that the training takes from the training data (mean and standard deviation;
``estimation.ekf_training``) and that travel with the weights. The thesis does not say how its
inputs are scaled; without this the 0.01 rad tracking errors would need weights a hundred times
larger than the command's, against an isotropic initial covariance ``P_1|0`` (5-19).

Everything is CasADi: one bank step is a :class:`casadi.Function` (``RNNBank.step_function``)
that the simulator runs compiled (``codegen.compile_function``) and that exports to C
(``codegen.export_function``) with the weights as constants; the training differentiates the
same network expressions (``network_output``) with CasADi's AD.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

from codegen import CompiledFunction, VirtualMachineFunction, compile_function

from .base import FusedEstimator

__all__ = [
    "ERROR_CHANNELS",
    "RNNArchitecture",
    "RNNBank",
    "RNNEstimator",
    "bank_inputs",
    "estimator_step_function",
    "flight_inputs",
    "network_output",
    "sigmoid",
    "unpack_weights",
]

#: Which tracking error feeds which network: measurement row and reference channel.
#: Measurements are ``models.dynamics.RIGID_STATE_NAMES`` (row 6 phi, row 7 theta), references
#: ``models.references.CHANNELS`` (channel 3 phi, channel 4 theta; column 0 the value).
ERROR_CHANNELS: Mapping[str, tuple[int, int]] = {"phi": (6, 3), "theta": (7, 4)}

ErrorChannel = Literal["theta", "phi"]
_PHI_ROW, _PHI_CHANNEL = ERROR_CHANNELS["phi"]
_THETA_ROW, _THETA_CHANNEL = ERROR_CHANNELS["theta"]


def sigmoid(x: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """Logistic activation ``1 / (1 + exp(-x))`` of the hidden layers (5-14)."""
    return 1.0 / (1.0 + ca.exp(-x))


@dataclass(frozen=True)
class RNNArchitecture:
    """Shape of the estimator bank: four networks of (5-14) (Section 5.4.2).

    Parameters
    ----------
    n_inputs
        Inputs per network (2: the command and a tracking error).
    hidden
        Units of the two hidden layers ``(N1, N2)``; the first is also the context layer.
    bias
        Give every layer a bias (a constant 1 appended to its input). The thesis has none
        (230 weights); see the module docstring.
    n_networks
        Networks in the bank, one per motor.
    error_channels
        The tracking error network ``j`` takes: ``"theta"`` (pitch) or ``"phi"`` (roll).
        Fig. 5.2: pitch for motors 1 and 2, roll for motors 3 and 4.

    Raises
    ------
    ValueError
        On sizes that are not positive integers, not exactly two hidden layers, or error
        channels that do not match the networks.
    """

    n_inputs: int = 2
    hidden: tuple[int, int] = (10, 10)
    bias: bool = False
    n_networks: int = 4
    error_channels: tuple[ErrorChannel, ...] = ("theta", "theta", "phi", "phi")

    def __post_init__(self) -> None:
        for name in ("n_inputs", "n_networks"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        hidden = tuple(self.hidden)
        if len(hidden) != 2 or not all(
            isinstance(h, int | np.integer) and not isinstance(h, bool) and h >= 1
            for h in hidden
        ):
            raise ValueError(f"hidden must be two positive layer sizes (N1, N2), got "
                             f"{self.hidden!r}")
        object.__setattr__(self, "hidden", (int(hidden[0]), int(hidden[1])))
        if not isinstance(self.bias, bool | np.bool_):
            raise ValueError(f"bias must be True or False, got {self.bias!r}")
        object.__setattr__(self, "bias", bool(self.bias))
        channels = tuple(self.error_channels)
        if len(channels) != self.n_networks or any(c not in ERROR_CHANNELS for c in channels):
            raise ValueError(f"error_channels must give 'theta' or 'phi' for each of the "
                             f"{self.n_networks} networks, got {self.error_channels!r}")
        object.__setattr__(self, "error_channels", channels)

    @property
    def weight_shapes(self) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
        """Shapes of ``W_h1``, ``W_h2`` and ``W_O`` (with a bias column each if ``bias``)."""
        n1, n2 = self.hidden
        b = int(self.bias)
        return (n1, n1 + self.n_inputs + b), (n2, n1 + b), (1, n2 + b)

    @property
    def n_weights(self) -> int:
        """Weights of one network (230 for the thesis' network)."""
        return sum(rows * cols for rows, cols in self.weight_shapes)

    @property
    def n_context(self) -> int:
        """Context units of one network (the first hidden layer, N1)."""
        return self.hidden[0]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (inverse of :meth:`from_dict`)."""
        out = asdict(self)
        out["hidden"] = list(self.hidden)
        out["error_channels"] = list(self.error_channels)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RNNArchitecture:
        """The architecture a :meth:`to_dict` describes.

        Raises
        ------
        ValueError
            Unknown or missing fields, or invalid values.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"architecture must be an object, got {type(data).__name__}")
        fields = {"n_inputs", "hidden", "bias", "n_networks", "error_channels"}
        unknown, missing = set(data) - fields, fields - set(data)
        if unknown or missing:
            raise ValueError(f"architecture fields: unknown {sorted(unknown)}, "
                             f"missing {sorted(missing)}")
        try:
            return cls(n_inputs=data["n_inputs"], hidden=tuple(data["hidden"]),
                       bias=data["bias"], n_networks=data["n_networks"],
                       error_channels=tuple(data["error_channels"]))
        except TypeError as exc:
            raise ValueError(f"architecture: {exc}") from None


def unpack_weights(arch: RNNArchitecture, w: ca.SX | ca.MX | np.ndarray) -> tuple:
    """Split a network's weight vector into ``(W_h1, W_h2, W_O)``.

    The vector holds the matrices row by row (one neuron's weights after the other, Section
    5.3.2), so for CasADi each block is reshaped column-major to the transposed shape and
    transposed back.

    Parameters
    ----------
    arch
        The architecture.
    w
        Weight vector of length ``arch.n_weights`` (CasADi symbol or numpy array).

    Returns
    -------
    tuple
        The three weight matrices, of the type of ``w``.
    """
    mats, start = [], 0
    for rows, cols in arch.weight_shapes:
        block = w[start:start + rows * cols]
        if isinstance(w, np.ndarray):
            mats.append(block.reshape(rows, cols))
        else:
            mats.append(ca.reshape(block, cols, rows).T)
        start += rows * cols
    return tuple(mats)


def network_output(arch: RNNArchitecture, w: ca.SX | ca.MX, context: ca.SX | ca.MX,
                   x: ca.SX | ca.MX) -> tuple[ca.SX | ca.MX, ca.SX | ca.MX]:
    """One step of a network, (5-14): the output and the next context.

    Parameters
    ----------
    arch
        The architecture.
    w
        Weight vector (``arch.n_weights``).
    context
        First-hidden-layer output of the previous step, ``X_h1(k)`` (``N1``).
    x
        Network input ``U(k)`` after normalisation (``n_inputs``).

    Returns
    -------
    y, context_next
        The output ``Y(k+1)`` (scalar) and ``X_h1(k+1)``.
    """
    w_h1, w_h2, w_o = unpack_weights(arch, w)
    one = [1.0] if arch.bias else []
    x_h1 = sigmoid(ca.mtimes(w_h1, ca.vertcat(context, x, *one)))
    x_h2 = sigmoid(ca.mtimes(w_h2, ca.vertcat(x_h1, *one)))
    y = ca.mtimes(w_o, ca.vertcat(x_h2, *one))
    return y, x_h1


def bank_inputs(arch: RNNArchitecture, u: np.ndarray, phi_error: np.ndarray,
                theta_error: np.ndarray) -> np.ndarray:
    """The bank's inputs from motor commands and tracking errors, shape ``(N, n_networks, 2)``.

    The one place that says what network ``j`` sees: ``[u_j, theta~]`` or ``[u_j, phi~]``
    by ``arch.error_channels`` (Fig. 5.2, Section 5.4.2). Training data and the estimator in
    the loop are both formed here, so they cannot disagree.

    Parameters
    ----------
    arch
        The architecture.
    u
        Motor commands, ``(N, n_networks)`` (or ``(n_networks,)`` for one sample), the
        normalised command in [0, 1] (values outside are clipped: the ESC applies no more).
    phi_error, theta_error
        Roll and pitch tracking errors ``phi - phi_d`` and ``theta - theta_d`` (5-4), rad,
        ``(N,)`` (or scalars).

    Returns
    -------
    numpy.ndarray
        ``(N, n_networks, 2)``: the command, then the tracking error.
    """
    u = np.atleast_2d(np.asarray(u, dtype=float))
    if u.shape[1] != arch.n_networks:
        raise ValueError(f"u must have {arch.n_networks} columns, got shape {u.shape}")
    errors = {"phi": np.broadcast_to(np.asarray(phi_error, dtype=float).reshape(-1), (len(u),)),
              "theta": np.broadcast_to(np.asarray(theta_error, dtype=float).reshape(-1),
                                       (len(u),))}
    out = np.empty((len(u), arch.n_networks, 2))
    out[:, :, 0] = np.clip(u, 0.0, 1.0)
    for j, channel in enumerate(arch.error_channels):
        out[:, j, 1] = errors[channel]
    return out


def flight_inputs(arch: RNNArchitecture, commands: np.ndarray, measurements: np.ndarray,
                  references: np.ndarray, u0: np.ndarray | None = None) -> np.ndarray:
    """The inputs the estimator saw over a logged flight, ``(N, n_networks, 2)``.

    At control period ``k`` the simulator gives the estimator the measurement and reference
    of period ``k`` and ``u_prev``, the command of period ``k - 1`` (at ``k = 0`` the initial
    actuator state); :class:`RNNEstimator` forms its inputs from exactly these. This function
    does the same over a whole log, so that training data made from flights match what the
    estimator sees in the loop.

    Parameters
    ----------
    arch
        The architecture.
    commands
        ``(N, n_networks)`` commands of each period (``SimulationResult``'s commands).
    measurements
        ``(N, >= 8)`` measured states (row 6 phi, row 7 theta).
    references
        ``(N, 6, 3)`` references (channel 3 phi, channel 4 theta, column 0 the value).
    u0
        ``u_prev`` of period 0; default ``commands[0]``.
    """
    commands = np.asarray(commands, dtype=float)
    measurements = np.asarray(measurements, dtype=float)
    references = np.asarray(references, dtype=float)
    n = commands.shape[0]
    if measurements.shape[0] != n or references.shape[0] != n or references.shape[1:] != (6, 3):
        raise ValueError("commands, measurements (N, 12) and references (N, 6, 3) must cover "
                         "the same N periods")
    u_prev = np.vstack([commands[:1] if u0 is None else np.reshape(u0, (1, -1)), commands[:-1]])
    errors = {c: measurements[:, row] - references[:, channel, 0]
              for c, (row, channel) in ERROR_CHANNELS.items()}
    return bank_inputs(arch, u_prev, errors["phi"], errors["theta"])


def _as_float_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    arr.setflags(write=False)
    return arr


class RNNBank:
    """The parallel bank of networks of Fig. 5.2 with its weights.

    Parameters
    ----------
    architecture
        The networks' shape.
    weights
        One weight vector per network (``architecture.n_weights`` each), or an array
        ``(n_networks, n_weights)``.
    input_offset, input_scale
        Normalisation of the inputs, ``(n_networks, n_inputs)``: network ``j`` sees
        ``(input - offset[j]) / scale[j]``. Default: none (0 and 1).

    Raises
    ------
    ValueError
        On wrongly shaped or non-finite weights, or a non-positive scale.

    Notes
    -----
    The arrays are stored read-only; the bank does not change after construction. Its
    compiled step (:meth:`compiled_step`) is built on first use and kept by the bank.
    """

    def __init__(self, architecture: RNNArchitecture, weights: Sequence[np.ndarray] | np.ndarray,
                 *, input_offset: np.ndarray | None = None,
                 input_scale: np.ndarray | None = None) -> None:
        if not isinstance(architecture, RNNArchitecture):
            raise ValueError(f"architecture must be an RNNArchitecture, got "
                             f"{type(architecture).__name__}")
        self.architecture = arch = architecture
        m, s, r = arch.n_networks, arch.n_weights, arch.n_inputs
        try:
            stacked = np.array([np.asarray(w, dtype=float) for w in weights])
        except ValueError:
            raise ValueError(f"weights must be {m} vectors of {s} weights") from None
        self._weights = _as_float_array("weights", stacked, (m, s))
        self.input_offset = _as_float_array(
            "input_offset", np.zeros((m, r)) if input_offset is None else input_offset, (m, r))
        self.input_scale = _as_float_array(
            "input_scale", np.ones((m, r)) if input_scale is None else input_scale, (m, r))
        if np.any(self.input_scale <= 0.0):
            raise ValueError("input_scale must be positive")
        self._compiled: CompiledFunction | VirtualMachineFunction | None = None

    @property
    def weights(self) -> list[np.ndarray]:
        """The weight vectors, one per network (read-only views)."""
        return list(self._weights)

    @property
    def weight_matrix(self) -> np.ndarray:
        """All weights, ``(n_networks, n_weights)`` (read-only)."""
        return self._weights

    def matrices(self, j: int) -> dict[str, np.ndarray]:
        """Network ``j``'s weight matrices ``{"W_h1", "W_h2", "W_O"}`` (copies)."""
        w_h1, w_h2, w_o = unpack_weights(self.architecture, self._weights[j])
        return {"W_h1": w_h1.copy(), "W_h2": w_h2.copy(), "W_O": w_o.copy()}

    def zero_context(self) -> np.ndarray:
        """The context before the first sample, ``(n_networks, N1)`` zeros (Algorithm 1)."""
        return np.zeros((self.architecture.n_networks, self.architecture.n_context))

    def step_function(self, name: str = "rnn_bank_step") -> ca.Function:
        """One step of the whole bank as a CasADi function, the weights as constants.

        ``name(inputs[n_networks x 2], context[n_networks x N1]) -> (l_hat[n_networks],
        context_next[n_networks x N1])``: row ``j`` of ``inputs`` is network ``j``'s raw input
        ``[u_j, tracking error]`` (normalised inside), row ``j`` of ``context`` its context.
        ``l_hat`` is the raw linear output (not clipped). This is the function the estimator
        runs compiled and the one to export to C.
        """
        arch = self.architecture
        m, r, n1 = arch.n_networks, arch.n_inputs, arch.n_context
        inputs = ca.SX.sym("inputs", m, r)
        context = ca.SX.sym("context", m, n1)
        outs, nexts = [], []
        for j in range(m):
            x = (inputs[j, :].T - ca.DM(self.input_offset[j])) / ca.DM(self.input_scale[j])
            y, c_next = network_output(arch, ca.DM(self._weights[j]), context[j, :].T, x)
            outs.append(y)
            nexts.append(c_next.T)
        return ca.Function(name, [inputs, context], [ca.vertcat(*outs), ca.vertcat(*nexts)],
                           ["inputs", "context"], ["l_hat", "context_next"])

    def compiled_step(self) -> CompiledFunction | VirtualMachineFunction:
        """:meth:`step_function` compiled (``codegen.compile_function``), built once."""
        if self._compiled is None:
            self._compiled = compile_function(self.step_function())
        return self._compiled

    def estimate(self, inputs: np.ndarray, context0: np.ndarray | None = None, *,
                 episode_starts: Sequence[int] | np.ndarray | None = None,
                 compiled: bool = True) -> np.ndarray:
        """Run the bank over a sequence: the raw outputs, ``(N, n_networks)``.

        Parameters
        ----------
        inputs
            ``(N, n_networks, n_inputs)`` raw inputs (as :func:`bank_inputs` forms them).
        context0
            Context before the first sample, ``(n_networks, N1)``; default zeros.
        episode_starts
            Samples at which a new flight starts: the context is reset to zero before them
            (as in training). Default: only the first.
        compiled
            Run the compiled step (default) or CasADi's virtual machine.

        Returns
        -------
        numpy.ndarray
            Network ``j``'s output after sample ``k`` at ``[k, j]`` (not clipped).
        """
        arch = self.architecture
        m, r, n1 = arch.n_networks, arch.n_inputs, arch.n_context
        inputs = np.asarray(inputs, dtype=float)
        if inputs.ndim != 3 or inputs.shape[1:] != (m, r):
            raise ValueError(f"inputs must have shape (N, {m}, {r}), got {inputs.shape}")
        n = inputs.shape[0]
        ctx = self.zero_context() if context0 is None else _as_float_array(
            "context0", context0, (m, n1))
        resets = np.zeros(n, dtype=bool)
        if episode_starts is not None:
            starts = np.asarray(episode_starts, dtype=int).reshape(-1)
            if np.any((starts < 0) | (starts >= max(n, 1))):
                raise ValueError("episode_starts must be sample indices")
            resets[starts] = True
        fn = self.compiled_step() if compiled else VirtualMachineFunction(self.step_function())
        # Flat buffer in CasADi's column-major order: inputs (m x r) then context (m x n1).
        rows = inputs.transpose(0, 2, 1).reshape(n, m * r)
        flat = np.empty(m * r + m * n1)
        flat[m * r:] = ctx.ravel(order="F")
        out = np.empty((n, m))
        for k in range(n):
            if resets[k]:
                flat[m * r:] = 0.0
            flat[:m * r] = rows[k]
            res = fn.call_flat(flat)
            out[k] = res[:m]
            flat[m * r:] = res[m:]
        return out


def estimator_step_function(bank: RNNBank) -> ca.Function:
    """The estimator's period as one CasADi function: clipping, the bank step, the hold.

    ``rnn_estimator_step(u[m], errors[2], state[m N1 + 2 m]) -> (state_next, invalid)`` with
    ``errors = [phi - phi_d, theta - theta_d]`` and ``state = [context (m x N1,
    column-major), l_hat (m), raw (m)]``: the commands are clipped to [0, 1]
    (:func:`bank_inputs`' convention), each network gets its command and the error of its
    channel, the bank steps (:meth:`RNNBank.step_function`) and ``l_hat`` is its output
    clipped to [0, 1]. If any command or error is not finite (``|x| <= DBL_MAX`` fails for NaN
    and infinities) the state is held and ``invalid`` is 1. Keeping all of this in the
    compiled function leaves the Python side of a period to a few buffer copies.
    """
    arch = bank.architecture
    m, n1 = arch.n_networks, arch.n_context
    u, errors = ca.SX.sym("u", m), ca.SX.sym("errors", 2)
    state = ca.SX.sym("state", m * n1 + 2 * m)
    context = ca.reshape(state[:m * n1], m, n1)
    by_channel = {"phi": errors[0], "theta": errors[1]}
    inputs = ca.horzcat(ca.fmin(ca.fmax(u, 0.0), 1.0),
                        ca.vertcat(*[by_channel[c] for c in arch.error_channels]))
    raw, context_next = bank.step_function()(inputs, context)
    stepped = ca.vertcat(ca.vec(context_next), ca.fmin(ca.fmax(raw, 0.0), 1.0), raw)
    finite = 1.0
    for x in ca.vertsplit(ca.vertcat(u, errors)):
        finite = finite * (ca.fabs(x) <= np.finfo(float).max)
    return ca.Function("rnn_estimator_step", [u, errors, state],
                       [ca.if_else(finite, stepped, state), 1.0 - finite],
                       ["u", "errors", "state"], ["state_next", "invalid"])


class RNNEstimator:
    """The bank as the fault estimator of a flight-control system (Fig. 5.2).

    Implements ``estimation.base.Estimator``: per control period the inputs are the
    previous motor command ``u_prev`` (the command applied over the period just ended, the
    thesis' PWM input ``u_j``, normalised to [0, 1] and clipped to it, see the module
    docstring) and the pitch and roll tracking errors ``theta - theta_d`` (measurement row 7
    minus reference channel 4) and ``phi - phi_d`` (row 6 minus channel 3) of the current
    measurement; the bank steps once and its outputs, clipped to [0, 1], are the health
    estimate ``l_hat``. The whole period runs compiled (:func:`estimator_step_function`).

    Parameters
    ----------
    bank
        The trained bank.
    vehicle
        Optional: checked to have as many motors as the bank has networks.

    Notes
    -----
    Diagnostics per step: ``rnn_raw`` (the unclipped outputs) and ``rnn_invalid_input``
    (1.0 when a command or tracking error was not finite). On such a step the bank does not
    step: the context, the raw outputs and the estimate of the previous step are held, so
    the estimate stays finite. Before the first step the estimate is 1 (healthy).
    """

    def __init__(self, bank: RNNBank, *, vehicle: Any = None) -> None:
        if not isinstance(bank, RNNBank):
            raise ValueError(f"bank must be an RNNBank, got {type(bank).__name__}")
        arch = bank.architecture
        if arch.n_inputs != 2:
            raise ValueError("the estimator feeds each network a command and one tracking "
                             f"error (2 inputs), the bank's networks take {arch.n_inputs}")
        n_motors = getattr(vehicle, "n_motors", arch.n_networks)
        if n_motors != arch.n_networks:
            raise ValueError(f"the bank has {arch.n_networks} networks, the vehicle "
                             f"{n_motors} motors")
        self.bank = bank
        m, n1 = arch.n_networks, arch.n_context
        self._m = m
        self._fn = compile_function(estimator_step_function(bank))
        # Call buffer [u, errors (phi, theta), state]; state = [context, l_hat, raw].
        self._flat = np.zeros(m + 2 + m * n1 + 2 * m)
        self._state = slice(m + 2, None)
        self._l_hat = slice(m + 2 + m * n1, 2 * m + 2 + m * n1)
        self._raw = slice(2 * m + 2 + m * n1, None)
        self._fused: FusedEstimator | None = None
        self.reset(0.0, np.zeros(12), np.zeros((6, 3)), m)

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray,
              n_motors: int) -> None:
        """Start a run: zero context (Algorithm 1), estimate healthy until the first step."""
        if int(n_motors) != self._m:
            raise ValueError(f"the bank has {self._m} networks, the vehicle {n_motors} motors")
        self._flat[:] = 0.0
        self._flat[self._l_hat] = 1.0
        self._flat[self._raw] = 1.0

    def step(self, t: float, measurement: np.ndarray, reference: np.ndarray,
             u_prev: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """One control period: the health estimate (m,) in [0, 1] and diagnostics."""
        m, flat = self._m, self._flat
        try:
            flat[:m] = u_prev
        except ValueError:
            raise ValueError(f"u_prev must have {m} commands, got shape "
                             f"{np.shape(u_prev)}") from None
        flat[m] = measurement[_PHI_ROW] - reference[_PHI_CHANNEL, 0]
        flat[m + 1] = measurement[_THETA_ROW] - reference[_THETA_CHANNEL, 0]
        res = self._fn.call_flat(flat)
        flat[self._state] = res[:-1]
        return flat[self._l_hat].copy(), {"rnn_raw": flat[self._raw].copy(),
                                          "rnn_invalid_input": float(res[-1])}

    def fused_form(self) -> FusedEstimator:
        """The period as the fused loop runs it (:class:`estimation.base.FusedEstimator`):
        :func:`estimator_step_function` on the tracking errors of the measurement and the
        reference row; the state is its ``[context, l_hat, raw]``."""
        if self._fused is None:
            m = self._m
            t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
            u, e = ca.SX.sym("u_prev", m), ca.SX.sym("e", self._flat.size - m - 2)
            # The reference row is channel-major: entry 3 c + d is derivative d of channel c.
            errors = ca.vertcat(y[_PHI_ROW] - r[3 * _PHI_CHANNEL],
                                y[_THETA_ROW] - r[3 * _THETA_CHANNEL])
            e_next, invalid = estimator_step_function(self.bank)(u, errors, e)
            n1 = self.bank.architecture.n_context
            l_hat, raw = e_next[m * n1:m * n1 + m], e_next[m * n1 + m:]
            fn = ca.Function("rnn_estimator_fused", [t, y, r, u, e],
                             [l_hat, e_next, ca.vertcat(raw, invalid)],
                             ["t", "y", "r", "u_prev", "e"], ["l_hat", "e_next", "diagnostics"])
            self._fused = FusedEstimator(fn, {"rnn_raw": slice(0, m), "rnn_invalid_input": m})
        return self._fused

    def fused_state(self) -> np.ndarray:
        """The state of :meth:`fused_form`: ``[context, l_hat, raw]``."""
        return self._flat[self._state].copy()

    def load_fused_state(self, state: np.ndarray) -> None:
        """Continue from a state of :meth:`fused_form`."""
        self._flat[self._state] = state

    def describe(self) -> dict[str, Any]:
        """JSON-able description for run metadata."""
        return {"type": "RNNEstimator", "architecture": self.bank.architecture.to_dict()}
