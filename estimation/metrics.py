"""How well a health estimate follows the truth: settling, detection delay, false alarms.

The measures of the Chapter 5 studies (``studies.ch5``) and of ``rotorftc fdd evaluate``, on a
logged estimate against the true health; the criteria are argued in ``docs/theory.md``
("Chapter 5").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ESTIMATION_METRICS", "EstimationCriteria", "estimation_metrics"]


@dataclass(frozen=True)
class EstimationCriteria:
    """How an estimate of the actuator health is judged (Chapter 5; ``docs/theory.md``).

    Parameters
    ----------
    settle
        Seconds after each change of a motor's fault state (onset, change of level, recovery)
        that its estimate is given to settle ("within a few seconds"): excluded from
        ``rmse_after_settle``, from the false-alarm check after a recovery and from
        ``min_when_healthy``. 3 s.
    band
        ``|estimate - truth|`` within which an estimate has settled (0.1).
    alarm
        The estimate's alarm level: a motor is declared faulty when its estimate drops below it
        ("healthy motors stay above 0.9"). 0.9.
    persistence
        An alarm counts when the estimate stays below ``alarm`` this long, s (0.1).
    hold
        An estimate has settled only if it then stays within ``band`` at least this long, s
        (0.5; a run that ends sooner has not shown that it settled).
    jump
        A change of the true health of a faulty motor by more than this from one sample to the
        next is an abrupt change of level (Table 5.3: 20 % rising abruptly to 35 %), a change of
        its fault state like an onset: its estimate is given ``settle`` seconds again, and its
        settling time and detection delay are measured from it too (0.01; an incipient fault
        (5-26) moves by ``loss alpha dt``, 7.5e-5 per 1 ms sample for Table 5.2's).
    """

    settle: float = 3.0
    band: float = 0.1
    alarm: float = 0.9
    persistence: float = 0.1
    hold: float = 0.5
    jump: float = 0.01

    def to_dict(self) -> dict[str, float]:
        """JSON-able description."""
        return {"settle": self.settle, "band": self.band, "alarm": self.alarm,
                "persistence": self.persistence, "hold": self.hold, "jump": self.jump}


#: The names :func:`estimation_metrics` gives per motor, with their units.
ESTIMATION_METRICS: Mapping[str, str] = {
    "rmse_after_settle": "1", "max_error_after_settle": "1", "settling_time_s": "s",
    "detection_delay_s": "s", "false_alarm": "", "min_when_healthy": "1",
}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` index ranges of the True runs of ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def estimation_metrics(t: np.ndarray, truth: np.ndarray, estimate: np.ndarray,
                       criteria: EstimationCriteria | None = None) -> dict[str, dict[str, Any]]:
    """Per motor: how well ``estimate`` follows the true health ``truth``.

    Parameters
    ----------
    t
        (N,) sample times, s.
    truth, estimate
        (N, m) true and estimated health (1 healthy).
    criteria
        Settling window, band, alarm level and persistence (:class:`EstimationCriteria`).

    Returns
    -------
    dict
        ``{"1": {...}, ..., "m": {...}}`` with, per motor (units in :data:`ESTIMATION_METRICS`):

        - ``rmse_after_settle``: RMSE of ``estimate - truth`` outside the ``settle`` seconds
          after each change of the motor's fault state (NaN if nothing is left): an onset, a
          recovery, or an abrupt change of level of a fault (a jump of the truth by more than
          ``jump``), which counts as an onset below;
        - ``max_error_after_settle``: the largest ``|estimate - truth|`` there;
        - ``settling_time_s``: the largest, over the motor's fault onsets, time from the onset
          after which the error stays within ``band`` until the fault state changes again, for
          at least ``hold`` seconds (NaN for a motor without a fault, or if it never settles);
        - ``detection_delay_s``: the largest, over the onsets, delay between the truth and the
          estimate first falling below ``alarm`` after the onset (0 if the estimate does so
          first; NaN without an onset or if the truth never falls below ``alarm``, or if the
          estimate never does);
        - ``false_alarm``: whether the estimate stays below ``alarm`` for at least
          ``persistence`` seconds while the motor is healthy (outside ``settle`` seconds after
          a recovery);
        - ``min_when_healthy``: the lowest estimate over those healthy samples (NaN if none).
    """
    c = criteria if criteria is not None else EstimationCriteria()
    t = np.asarray(t, dtype=float)
    truth = np.asarray(truth, dtype=float).reshape(t.size, -1)
    estimate = np.asarray(estimate, dtype=float).reshape(t.size, -1)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    out: dict[str, dict[str, Any]] = {}
    for j in range(truth.shape[1]):
        true_j, est_j = truth[:, j], estimate[:, j]
        faulty = true_j < 1.0 - 1e-9
        level_jump = (np.abs(np.diff(true_j)) > c.jump) & faulty[1:] & faulty[:-1]
        changes = np.flatnonzero((np.diff(faulty.astype(np.int8)) != 0) | level_jump) + 1
        settling = np.zeros(t.size, dtype=bool)
        for k in changes:
            settling |= (t >= t[k]) & (t < t[k] + c.settle)
        error = est_j - true_j
        kept = ~settling
        onsets = [int(k) for k in changes if faulty[k]]
        if faulty[0]:
            onsets.insert(0, 0)
        bounds = [*changes.tolist(), t.size]
        settle_times, delays = [], []
        for k in onsets:
            stop = next(b for b in bounds if b > k)
            outside = np.flatnonzero(np.abs(error[k:stop]) > c.band)
            settled_at = k if outside.size == 0 else k + outside[-1] + 1
            if settled_at >= stop or t[stop - 1] - t[settled_at] < c.hold - 0.5 * dt:
                settle_times.append(math.nan)  # not shown to stay within the band
            else:
                settle_times.append(float(t[settled_at] - t[k]))
            true_cross = np.flatnonzero(true_j[k:stop] < c.alarm)
            est_cross = np.flatnonzero(est_j[k:stop] < c.alarm)
            if true_cross.size == 0 or est_cross.size == 0:
                delays.append(math.nan)
            else:
                delays.append(max(0.0, float(t[k + est_cross[0]] - t[k + true_cross[0]])))
        healthy = ~faulty & kept
        low = healthy & (est_j < c.alarm)
        need = max(1, round(c.persistence / dt))
        false_alarm = any(stop - start >= need for start, stop in _runs(low))
        out[str(j + 1)] = {
            "rmse_after_settle": float(np.sqrt(np.mean(error[kept] ** 2))) if kept.any()
            else math.nan,
            "max_error_after_settle": float(np.max(np.abs(error[kept]))) if kept.any()
            else math.nan,
            "settling_time_s": _worst_time(settle_times),
            "detection_delay_s": _worst_time(delays),
            "false_alarm": bool(false_alarm),
            "min_when_healthy": float(np.min(est_j[healthy])) if healthy.any() else math.nan,
        }
    return out


def _worst_time(values: list[float]) -> float:
    """The largest of ``values``, NaN if there are none or any is NaN (never settled)."""
    if not values or any(math.isnan(v) for v in values):
        return math.nan
    return max(values)
