"""Training the estimator bank: the back-propagation-through-time EKF of Section 5.3.2.

Each network is trained on its own (Section 5.4.3), with its weight vector ``W`` as the state
of the extended Kalman filter (5-15), (5-16)::

    W_k+1 = W_k + omega_k,          D_k = f(W_k, V_k, U_k) + nu_k,

linearised with the Jacobian ``F_k = dY_k / dW`` (5-17), (5-27) to (5-30). One update,
(5-18) with the gain's inverse restored (see below)::

    alpha_k   = d_k - Y_k(W_k|k-1, V_k, U_k)                     innovation
    G_k       = P_k|k-1 F_k' [F_k P_k|k-1 F_k' + Q_nu]^-1          Kalman gain
    W_k+1|k   = W_k|k-1 + eta G_k alpha_k
    P_k+1|k   = P_k|k-1 - G_k F_k P_k|k-1 + Q_omega I

initialised with ``P_1|0 = delta^-1 I``, ``delta = 0.01`` (5-19), and run as Algorithm 1.

Choices and readings (``docs/theory.md``, "Chapter 5: RNN estimator bank and EKF training"):

- **Print slip.** (5-18) and Algorithm 1 line 12 print ``G = P F' [F P F' + Q_nu]``; the
  Kalman gain needs the inverse of the innovation covariance, ``[F P F' + Q_nu]^-1``. With one
  output it is the scalar ``1 / (F P F' + Q_nu)``.
- **alpha and the update rule.** Algorithm 1 line 11 writes ``alpha_k = d_k - F_k(W, V_k,
  U_k)``, where ``F_k`` can only stand for the network function ``f`` of (5-15): it is the
  innovation of (5-18), ``d_k - Y_k``. Line 13 updates "if alpha_k > 0.05"; read literally a
  network that overestimates the health would never be corrected, so the threshold is taken
  on ``|alpha_k|``: a dead zone, of width :attr:`TrainingSettings.alpha_threshold` (0.05, the
  printed value; 0 updates on every sample). When it is not exceeded neither ``W`` nor ``P`` changes
  (lines 14 and 15 are both inside the ``if``), so ``Q_omega`` is not added either.
- **Jacobian.** Back-propagation through time truncated two steps back, as (5-30) writes it:
  the network is unrolled over samples ``k-1`` and ``k`` from the context ``X_h1(k-2)``,
  which is held constant, and CasADi's AD differentiates the output of sample ``k`` with
  respect to all weights (``W_h1`` enters both unrolled steps). :func:`ekf_forward_function`.
- **Start.** Per epoch the context starts at zero, the network runs twice without updating
  and updates start at the third sample (Algorithm 1 lines 6 and 7); the same at every
  ``episode_starts`` of the data, where a new flight begins. Line 6 also re-initialises
  ``P_1|0`` every epoch: kept (``reset_covariance=True``). Its "W_N1^0 = 0" cannot mean the
  weights (that would undo every epoch's training); read as the recurrent state, which is
  the context.
- **Annealing** (Section 5.4.3, Remark 5.1): the learning rate from 1 to 1e-5, ``Q_omega``
  from 1e-2 to 1e-6 and ``Q_nu`` from 100 to 5 "with the change of training epoch". The shape
  is not given (:data:`SCHEDULES`): ``"geometric"`` (the default; linear in the logarithm),
  ``a (b / a)^(e / (E - 1))`` at epoch ``e`` of ``E``, because the ranges span up to five
  decades and each epoch then scales by the same factor (the learning rate is below 0.1 from
  epoch 40 of 200 on); or ``"linear"`` in the values themselves, ``a + (b - a) e / (E - 1)``
  (the learning rate stays above 0.5 for the first 100 epochs of 200 and drops to 1e-5 only
  at the last). Both run from the printed first value at epoch 0 to the printed last one at
  epoch ``E - 1``.
- **Initial weights:** "small random values", ``N(0, 0.1^2)`` from
  ``numpy.random.default_rng(seed)``, network 1's vector first.
- **Input normalisation:** offset and scale per network and input from the training points
  (mean and standard deviation), kept in the bank (``estimation.rnn_estimator``).
- **Points:** the first ``settings.points`` samples of the data (all if there are fewer).

Speed: per sample one compiled CasADi call gives the output, the Jacobian and the context
(``codegen.compile_function``); the ``O(s^2)`` covariance algebra, ``s = 230``, is two BLAS
calls on the symmetric ``P`` (``dsymv`` for ``P F'``, ``dsyr`` for the rank-one downdate)
done in place, single-threaded (``threadpoolctl.threadpool_limits``: at this size OpenBLAS's
threads cost more than they save on a shared two-core machine). :func:`ekf_update_function` is
the same update entirely in CasADi, the reference the fast path is tested against; compiled it
is slower (its dense products are strictly sequential dot products), see
``benchmarks/bench_fdd.py``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import blas
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from codegen import compile_function

from .rnn_estimator import RNNArchitecture, RNNBank, network_output

__all__ = [
    "SCHEDULES",
    "TrainingData",
    "TrainingReport",
    "TrainingSettings",
    "annealed",
    "ekf_forward_function",
    "ekf_update_function",
    "forward_function",
    "train_bank",
    "update_mask",
]


# --------------------------------------------------------------------------------------------
# data and settings
# --------------------------------------------------------------------------------------------

#: The annealing schedules of Section 5.4.3 ("changes from 1 to 1e-5 ... with the change of
#: training epoch"; the shape is not printed), by name (:func:`annealed`).
SCHEDULES: dict[str, str] = {
    "geometric": "linear in the logarithm: every epoch multiplies by the same factor (the "
                 "learning rate below 0.1 from epoch 40 of 200)",
    "linear": "linear in the value: the learning rate above 0.5 for the first half of the "
              "epochs, 1e-5 only at the last",
}


@dataclass
class TrainingData:
    """Supervised training sequences for the bank.

    Parameters
    ----------
    inputs
        ``(N, n_networks, 2)``: per sample and network the raw inputs ``[u_j, tracking
        error]`` (``estimation.rnn_estimator.bank_inputs`` forms them).
    targets
        ``(N, n_networks)``: the true remaining effectiveness ``l_cj`` of each motor.
    episode_starts
        Sorted sample indices where a new flight starts (the context is reset there); the
        first must be 0. Default: one flight.

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values, or invalid episode starts.
    """

    inputs: np.ndarray
    targets: np.ndarray
    episode_starts: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=int))

    def __post_init__(self) -> None:
        self.inputs = np.array(self.inputs, dtype=float)
        self.targets = np.array(self.targets, dtype=float)
        if self.inputs.ndim != 3 or self.inputs.shape[0] < 1:
            raise ValueError(f"inputs must have shape (N, n_networks, n_inputs), got "
                             f"{self.inputs.shape}")
        n, m, _ = self.inputs.shape
        if self.targets.shape != (n, m):
            raise ValueError(f"targets must have shape ({n}, {m}), got {self.targets.shape}")
        if not (np.all(np.isfinite(self.inputs)) and np.all(np.isfinite(self.targets))):
            raise ValueError("inputs and targets must be finite")
        raw = np.asarray(self.episode_starts)
        if raw.ndim != 1 or raw.size < 1 or not np.issubdtype(raw.dtype, np.integer):
            raise ValueError(f"episode_starts must be a 1-D array of sample indices, got {raw!r}")
        starts = raw.astype(int)
        if starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= n:
            raise ValueError("episode_starts must start at 0, increase strictly and stay below "
                             f"{n}")
        self.episode_starts = starts

    @property
    def n_samples(self) -> int:
        """Samples ``N``."""
        return self.inputs.shape[0]

    def head(self, n: int) -> TrainingData:
        """The first ``n`` samples (all if there are fewer), with their episode starts."""
        n = min(int(n), self.n_samples)
        return TrainingData(self.inputs[:n], self.targets[:n],
                            self.episode_starts[self.episode_starts < n])


@dataclass(frozen=True)
class TrainingSettings:
    """Settings of the EKF training, Section 5.4.3 and Algorithm 1.

    Parameters
    ----------
    epochs
        Passes over the data (200).
    points
        Training samples used: the first ``points`` of the data (8000).
    p0
        ``P_1|0 = p0 I``; the thesis' ``0.01^-1`` (5-19).
    learning_rate, q_omega, q_nu
        ``(first epoch, last epoch)`` of the annealed learning rate ``eta`` (1 to 1e-5), the
        process noise ``Q_omega`` (1e-2 to 1e-6) and the measurement noise ``Q_nu`` (100 to
        5), along ``annealing`` in between (:func:`annealed`).
    annealing
        The shape of the annealing schedule, a key of :data:`SCHEDULES`: ``"geometric"``
        (default) or ``"linear"`` (``model.json`` records it as ``schedule``).
    alpha_threshold
        The update dead zone: an update is made only when ``|alpha_k|`` exceeds it (0.05,
        Algorithm 1 line 13; 0: every sample updates).
    warmup
        Samples run without updating at the start of each epoch and flight (2: "run the
        network twice", updates from ``k = 3``).
    reset_covariance
        Re-initialise ``P`` to ``p0 I`` at the start of every epoch (Algorithm 1 line 6).
    init_std
        Standard deviation of the normal initial weights.
    normalise_inputs
        Standardise each input with the training data's mean and standard deviation.
    seed
        Seed of the initial weights.
    architecture
        The bank to train.
    """

    epochs: int = 200
    points: int = 8000
    p0: float = 100.0
    learning_rate: tuple[float, float] = (1.0, 1e-5)
    q_omega: tuple[float, float] = (1e-2, 1e-6)
    q_nu: tuple[float, float] = (100.0, 5.0)
    alpha_threshold: float = 0.05
    annealing: str = "geometric"
    warmup: int = 2
    reset_covariance: bool = True
    init_std: float = 0.1
    normalise_inputs: bool = True
    seed: int = 0
    architecture: RNNArchitecture = field(default_factory=RNNArchitecture)

    def __post_init__(self) -> None:
        for name in ("epochs", "points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if isinstance(self.warmup, bool) or not isinstance(self.warmup, int) or self.warmup < 0:
            raise ValueError(f"warmup must be a non-negative integer, got {self.warmup!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        for name in ("p0", "init_std"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be positive and finite")
        if not (isinstance(self.alpha_threshold, int | float)
                and math.isfinite(self.alpha_threshold) and self.alpha_threshold >= 0):
            raise ValueError(f"alpha_threshold (the update dead zone) must be non-negative and "
                             f"finite, got {self.alpha_threshold!r}")
        if self.annealing not in SCHEDULES:
            raise ValueError(f"unknown annealing schedule {self.annealing!r}; valid: "
                             f"{', '.join(SCHEDULES)}")
        for name in ("learning_rate", "q_omega", "q_nu"):
            pair = tuple(float(v) for v in getattr(self, name))
            if len(pair) != 2 or not all(math.isfinite(v) and v > 0 for v in pair):
                raise ValueError(f"{name} must be (first, last), both positive, got "
                                 f"{getattr(self, name)!r}")
            object.__setattr__(self, name, pair)
        if not isinstance(self.architecture, RNNArchitecture):
            raise ValueError("architecture must be an RNNArchitecture")

    @classmethod
    def quick(cls, **changes: Any) -> TrainingSettings:
        """A short setting for tests and quick studies: 12 epochs over 1500 points (a few
        seconds), the thesis' annealing endpoints compressed into them."""
        return replace(cls(epochs=12, points=1500), **changes)

    def schedule(self, epoch: int) -> tuple[float, float, float]:
        """``(eta, Q_omega, Q_nu)`` of epoch ``epoch`` (0-based)."""
        return tuple(annealed(pair, epoch, self.epochs, self.annealing)
                     for pair in (self.learning_rate, self.q_omega, self.q_nu))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (model metadata)."""
        out = asdict(self)
        out["architecture"] = self.architecture.to_dict()
        for name in ("learning_rate", "q_omega", "q_nu"):
            out[name] = list(out[name])
        out["schedule"] = out.pop("annealing")
        return out


def annealed(pair: Sequence[float], epoch: int, epochs: int,
             schedule: str = "geometric") -> float:
    """The annealed value at ``epoch``: from ``pair[0]`` (epoch 0) to ``pair[1]`` (epoch
    ``epochs - 1``), geometric (``a (b / a)^(e / (E - 1))``) or linear (``a + (b - a) e /
    (E - 1)``) in between (:data:`SCHEDULES`).

    Raises
    ------
    ValueError
        For an unknown ``schedule``.
    """
    first, last = float(pair[0]), float(pair[1])
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown annealing schedule {schedule!r}; valid: "
                         f"{', '.join(SCHEDULES)}")
    if epochs <= 1:
        return first
    fraction = epoch / (epochs - 1)
    if schedule == "linear":
        return (1.0 - fraction) * first + fraction * last   # exactly the endpoints
    return first * (last / first) ** fraction


@dataclass
class TrainingReport:
    """What a training run did.

    Attributes
    ----------
    rmse
        Per network, the RMS error of the trained network over the training points (a fresh
        forward pass, context reset at each flight), ``(n_networks,)``.
    initial_rmse
        The same for the initial weights.
    updates, skipped
        Per network, EKF updates made and samples skipped by the ``|alpha|`` rule (the
        warm-up samples are neither).
    innovation_rms
        ``(epochs, n_networks)``: RMS of the innovations ``alpha_k`` of each epoch.
    seconds
        Wall time of the training.
    points
        Training samples used.
    epochs
        Epochs run.
    """

    rmse: np.ndarray
    initial_rmse: np.ndarray
    updates: np.ndarray
    skipped: np.ndarray
    innovation_rms: np.ndarray
    seconds: float
    points: int
    epochs: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (model metadata)."""
        return {"rmse": self.rmse.tolist(), "initial_rmse": self.initial_rmse.tolist(),
                "updates": self.updates.tolist(), "skipped": self.skipped.tolist(),
                "final_innovation_rms": self.innovation_rms[-1].tolist()
                if len(self.innovation_rms) else [],
                "seconds": self.seconds, "points": self.points, "epochs": self.epochs}


# --------------------------------------------------------------------------------------------
# the EKF as CasADi functions
# --------------------------------------------------------------------------------------------


def _unrolled_output(arch: RNNArchitecture, w: ca.SX | ca.MX, context2: ca.SX | ca.MX,
                     x_prev: ca.SX | ca.MX, x: ca.SX | ca.MX, reset: ca.SX | ca.MX) -> tuple:
    """Output of sample ``k`` from the context ``X_h1(k-2)``, unrolled over two samples.

    With ``reset`` = 1 sample ``k`` starts a flight: the context before it is zero.
    """
    y_prev, context1 = network_output(arch, w, context2, x_prev)
    del y_prev
    context1 = (1.0 - reset) * context1
    y, _ = network_output(arch, w, context1, x)
    return y, context1


def ekf_forward_function(arch: RNNArchitecture) -> ca.Function:
    """Output and truncated-BPTT Jacobian of one network, (5-17), (5-27) to (5-30).

    ``ekf_forward(w[s], context2[N1], x_prev[r], x[r], reset) -> (y, F[1 x s], context1[N1])``:
    ``y`` is the output of sample ``k`` (normalised input ``x``) computed from the context
    ``X_h1(k-2)`` = ``context2`` through sample ``k-1`` (input ``x_prev``), ``F = dy/dw``
    with ``context2`` held constant (BPTT truncated two steps back), and ``context1`` the
    context after sample ``k-1``, which is ``context2`` of the next sample. ``reset = 1``
    marks sample ``k`` as the first of a flight (zero context before it).
    """
    s, n1, r = arch.n_weights, arch.n_context, arch.n_inputs
    w = ca.SX.sym("w", s)
    context2 = ca.SX.sym("context2", n1)
    x_prev = ca.SX.sym("x_prev", r)
    x = ca.SX.sym("x", r)
    reset = ca.SX.sym("reset")
    y, context1 = _unrolled_output(arch, w, context2, x_prev, x, reset)
    return ca.Function("rnn_ekf_forward", [w, context2, x_prev, x, reset],
                       [y, ca.jacobian(y, w), context1],
                       ["w", "context2", "x_prev", "x", "reset"], ["y", "F", "context1"])


def forward_function(arch: RNNArchitecture) -> ca.Function:
    """One network step with the weights as an input (training-time evaluation).

    ``rnn_forward(w[s], context[N1], x[r]) -> (y, context_next[N1])``, ``x`` normalised.
    """
    s, n1, r = arch.n_weights, arch.n_context, arch.n_inputs
    w, context, x = ca.SX.sym("w", s), ca.SX.sym("context", n1), ca.SX.sym("x", r)
    y, context_next = network_output(arch, w, context, x)
    return ca.Function("rnn_forward", [w, context, x], [y, context_next],
                       ["w", "context", "x"], ["y", "context_next"])


def ekf_update_function(arch: RNNArchitecture) -> ca.Function:
    """One complete EKF update of Algorithm 1 in CasADi (the reference implementation).

    ``rnn_ekf_update(w, P[s x s], context2, x_prev, x, reset, d, allowed, eta, q_omega, q_nu,
    threshold) -> (w_next, P_next, context1, y, alpha, updated)``: the forward pass and
    Jacobian of :func:`ekf_forward_function`, the innovation ``alpha = d - y``, and, when
    ``allowed`` (1 outside the warm-up) and ``|alpha| > threshold``, the update (5-18) with
    the gain ``G = P F' / (F P F' + Q_nu)``; otherwise ``w`` and ``P`` unchanged.
    """
    s, n1, r = arch.n_weights, arch.n_context, arch.n_inputs
    fwd = ekf_forward_function(arch)
    w, p = ca.MX.sym("w", s), ca.MX.sym("P", s, s)
    context2, x_prev, x = ca.MX.sym("context2", n1), ca.MX.sym("x_prev", r), ca.MX.sym("x", r)
    reset, d, allowed = ca.MX.sym("reset"), ca.MX.sym("d"), ca.MX.sym("allowed")
    eta, q_omega, q_nu, threshold = (ca.MX.sym(n) for n in ("eta", "q_omega", "q_nu",
                                                             "threshold"))
    y, f, context1 = fwd(w, context2, x_prev, x, reset)
    alpha = d - y
    gate = allowed * (ca.fabs(alpha) > threshold)
    pf = ca.mtimes(p, f.T)
    gain = pf / (ca.mtimes(f, pf) + q_nu)                        # (5-18), inverse restored
    w_next = w + gate * eta * gain * alpha
    p_next = p - gate * (ca.mtimes(gain, ca.mtimes(f, p)) - q_omega * ca.DM.eye(s))
    return ca.Function(
        "rnn_ekf_update",
        [w, p, context2, x_prev, x, reset, d, allowed, eta, q_omega, q_nu, threshold],
        [w_next, p_next, context1, y, alpha, gate],
        ["w", "P", "context2", "x_prev", "x", "reset", "d", "allowed", "eta", "q_omega", "q_nu",
         "threshold"],
        ["w_next", "P_next", "context1", "y", "alpha", "updated"])


def update_mask(n: int, episode_starts: np.ndarray, warmup: int) -> tuple[np.ndarray, np.ndarray]:
    """Which samples may update and which start a flight.

    Returns
    -------
    allowed, resets
        Boolean ``(n,)`` arrays: ``allowed`` is False for the first ``warmup`` samples of
        each flight (Algorithm 1 line 7), ``resets`` True at each flight's first sample.
    """
    resets = np.zeros(n, dtype=bool)
    resets[episode_starts] = True
    since_start = np.arange(n) - episode_starts[np.searchsorted(episode_starts, np.arange(n),
                                                                side="right") - 1]
    return since_start >= warmup, resets


# --------------------------------------------------------------------------------------------
# the training loop
# --------------------------------------------------------------------------------------------


def _normalisation(inputs: np.ndarray, enabled: bool) -> tuple[np.ndarray, np.ndarray]:
    m, r = inputs.shape[1:]
    if not enabled:
        return np.zeros((m, r)), np.ones((m, r))
    offset = inputs.mean(axis=0)
    scale = inputs.std(axis=0)
    # A constant input (a motor never commanded differently) carries no information: keep
    # it at scale 1 instead of dividing by zero.
    scale = np.where(scale > 1e-9 * np.maximum(1.0, np.abs(offset)), scale, 1.0)
    return offset, scale


def _forward_rmse(fwd: Any, arch: RNNArchitecture, w: np.ndarray, x: np.ndarray,
                  d: np.ndarray, resets: np.ndarray) -> float:
    """RMS error of one network over a sequence (normalised inputs ``x``)."""
    s, n1 = arch.n_weights, arch.n_context
    buf = np.zeros(s + n1 + arch.n_inputs)
    buf[:s] = w
    sq = 0.0
    for k in range(len(d)):
        if resets[k]:
            buf[s:s + n1] = 0.0
        buf[s + n1:] = x[k]
        out = fwd.call_flat(buf)
        sq += (d[k] - out[0]) ** 2
        buf[s:s + n1] = out[1:]
    return math.sqrt(sq / len(d))


def _ekf_epoch(fn: Any, arch: RNNArchitecture, w: np.ndarray, p: np.ndarray,
               xx: np.ndarray, d: np.ndarray, allowed: np.ndarray, eta: float,
               q_omega: float, q_nu: float, threshold: float) -> tuple[int, int, float]:
    """One pass of Algorithm 1 over one network's data, updating ``w`` and ``p`` in place.

    ``xx[k]`` holds ``[x_{k-1}, x_k, reset_k]``; ``p`` is Fortran-ordered and only its lower
    triangle is kept (BLAS symmetric routines). Returns (updates, skipped, sum of alpha^2
    over the allowed samples).
    """
    s, n1 = arch.n_weights, arch.n_context
    buf = np.zeros(s + n1 + xx.shape[1])
    buf[:s] = w
    weights = buf[:s]           # the weights live in the call buffer: updated in place
    ctx = slice(s, s + n1)
    tail = slice(s + n1, None)
    p_diag = p.reshape(-1, order="F")[::s + 1]
    dsymv, dsyr = blas.dsymv, blas.dsyr
    v = np.empty(s)
    updates = skipped = 0
    sq = 0.0
    call = fn.call_flat
    for k in range(len(d)):
        buf[tail] = xx[k]
        out = call(buf)
        alpha = d[k] - out[0]
        if allowed[k]:
            sq += alpha * alpha
            if abs(alpha) > threshold:
                f = out[1:1 + s]
                dsymv(1.0, p, f, lower=1, y=v, overwrite_y=1)        # P F'
                g = 1.0 / (f @ v + q_nu)                             # [F P F' + Q_nu]^-1
                weights += (eta * alpha * g) * v                     # W + eta G alpha
                dsyr(-g, v, lower=1, a=p, overwrite_a=1)             # P - G F P
                p_diag += q_omega                                    # + Q_omega I
                updates += 1
            else:
                skipped += 1
        buf[ctx] = out[1 + s:]
    w[:] = weights
    return updates, skipped, sq


def train_bank(data: TrainingData, settings: TrainingSettings | None = None, *,
               progress: bool = True) -> tuple[RNNBank, TrainingReport]:
    """Train the four networks with the BPTT-based EKF (Algorithm 1).

    Parameters
    ----------
    data
        Training sequences; the first ``settings.points`` samples are used.
    settings
        Training settings (default: the thesis', :class:`TrainingSettings`).
    progress
        Show a tqdm bar over the epochs with the current RMS innovation.

    Returns
    -------
    bank, report
        The trained bank (with the input normalisation) and what the training did.

    Notes
    -----
    Deterministic for a given ``settings.seed`` on a given machine: the initial weights come
    from ``numpy.random.default_rng(seed)`` and nothing else is random.
    """
    settings = TrainingSettings() if settings is None else settings
    if not isinstance(data, TrainingData):
        raise ValueError(f"data must be TrainingData, got {type(data).__name__}")
    arch = settings.architecture
    m, r, s = arch.n_networks, arch.n_inputs, arch.n_weights
    if data.inputs.shape[1:] != (m, r):
        raise ValueError(f"the data has {data.inputs.shape[1]} networks x "
                         f"{data.inputs.shape[2]} inputs, the architecture {m} x {r}")
    t_start = time.perf_counter()
    data = data.head(settings.points)
    n = data.n_samples
    offset, scale = _normalisation(data.inputs, settings.normalise_inputs)
    x = (data.inputs - offset) / scale                        # (n, m, r)
    allowed, resets = update_mask(n, data.episode_starts, settings.warmup)
    rng = np.random.default_rng(settings.seed)
    weights = rng.normal(0.0, settings.init_std, (m, s))
    # Per network: [x_{k-1}, x_k, reset_k] rows for the forward/Jacobian call.
    xx = []
    for j in range(m):
        prev = np.vstack([np.zeros((1, r)), x[:-1, j]])
        xx.append(np.hstack([prev, x[:, j], resets[:, None].astype(float)]))
    fn = compile_function(ekf_forward_function(arch))
    fwd = compile_function(forward_function(arch))
    initial_rmse = np.array([_forward_rmse(fwd, arch, weights[j], x[:, j], data.targets[:, j],
                                           resets) for j in range(m)])
    covariances = [np.asfortranarray(settings.p0 * np.eye(s)) for _ in range(m)]
    updates, skipped = np.zeros(m, dtype=int), np.zeros(m, dtype=int)
    innovation = np.zeros((settings.epochs, m))
    n_allowed = max(int(allowed.sum()), 1)
    bar = tqdm(range(settings.epochs), desc="EKF training", unit="epoch", disable=not progress)
    # At s = 230 a threaded dsyr took 98 us against 7 us on one thread on the shared two-core
    # machine (benchmarks/bench_fdd.py).
    with threadpool_limits(limits=1, user_api="blas"):
        for epoch in bar:
            eta, q_omega, q_nu = settings.schedule(epoch)
            for j in range(m):
                p = covariances[j]
                if settings.reset_covariance and epoch > 0:
                    p[:] = 0.0
                    p.reshape(-1, order="F")[::s + 1] = settings.p0
                done, skip, sq = _ekf_epoch(fn, arch, weights[j], p, xx[j], data.targets[:, j],
                                            allowed, eta, q_omega, q_nu,
                                            settings.alpha_threshold)
                updates[j] += done
                skipped[j] += skip
                innovation[epoch, j] = math.sqrt(sq / n_allowed)
            bar.set_postfix(innovation=f"{innovation[epoch].mean():.4f}",
                            eta=f"{eta:.1e}")
    bar.close()
    rmse = np.array([_forward_rmse(fwd, arch, weights[j], x[:, j], data.targets[:, j], resets)
                     for j in range(m)])
    bank = RNNBank(arch, weights, input_offset=offset, input_scale=scale)
    report = TrainingReport(rmse=rmse, initial_rmse=initial_rmse, updates=updates,
                            skipped=skipped, innovation_rms=innovation,
                            seconds=time.perf_counter() - t_start, points=n,
                            epochs=settings.epochs)
    return bank, report
