"""Chapter 6 studies: adaptive sliding-mode control allocation on the coaxial octorotor.

Scenarios (Section 6.4): lift to 0.5 m, then the pitch pre-filter steps (6-39); faults at 14 s.

``ch6-case1``
    Motor 1 loses effectiveness: a ramp from 0 to 100 % over 10 s (the thesis says only that
    the loss "changes from 0 to 100 %"), and a sweep of abrupt steps of 0, 25, 50, 75, 100 %.
``ch6-case2``
    Motor 1 fails and motor 5 loses 40 %. The virtual-control error of (6-14) that ASMCA exists
    to absorb must occur, and with the default octorotor a pseudo-inverse meets the demand
    without saturating. So the error comes from one of two mechanisms:
    (a) ``info``: imperfect fault information. The allocator is told of motor 1's failure but
    not of motor 5's loss, so ``B diag(l_c) u`` falls short of the demand (the default, which
    shows the error on pitch of Figs 6.6-6.9);
    (b) ``limits``: full information, but the commands are capped at 0.55. Hover stays
    attainable (``allocation.moment_envelope``: pitch moments -1.32 to +0.05 N m at the hover
    thrust), but the weighted pseudo-inverse asks 0.59 of motors 7 and 8 to hover, so it
    saturates. A cap of 0.6 leaves too little error to show anything (virtual_error_rms 0.94
    and the three designs alike); 0.5 makes hover unattainable.
``ch6-allocators``
    ASMCA fed by each allocator on case 1 (ramp) and on both case-2 mechanisms, the generated
    C allocators (``allocation.CompiledAllocator``, rpi and wls) included.

Plant: the nonlinear model with motors of bandwidth 100 rad/s. The thesis' model (6-1), (6-4) has
no actuator dynamics. With Table 3.1's 15 rad/s lag, the thesis' gains (k_c/Phi = 100 on roll and
pitch) make the loop inside the boundary layer unstable (characteristic polynomial
s^4 + w s^3 + w(k2+b)s^2 + w(k1+b k2)s + w b k1, unstable for w < 18.2 rad/s). See
docs/theory.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers.lqr import lqrca_law
from controllers.smc_allocation import asmca_law, nsmca_law
from models.fault_information import PartialInformation, PerfectInformation
from models.faults import Failure, FaultSchedule, LossOfEffectiveness
from models.parameters import ActuatorParams
from models.references import ch6_reference
from models.results import SimulationResult
from models.vehicle import Vehicle, coaxial_octorotor_vehicle

from .comparison import Claim, Design, Scenario, run_comparison
from .figures import plot_adaptive, plot_motor_commands, plot_sliding, plot_tracking, plot_virtual
from .metrics import rmse

__all__ = ["run_ch6_allocators", "run_ch6_case1", "run_ch6_case2"]

FAULT_TIME = 14.0
DURATION = 30.0
QUICK_DURATION = 18.0
MOTOR_BANDWIDTH = 100.0
RAMP_TIME = 10.0
CAPPED_U_MAX = 0.55
CHANNEL_LABELS = ("height", "roll", "pitch", "yaw")


def octorotor(u_max: float = 1.0) -> Vehicle:
    """The Chapter 6 plant: coaxial octorotor with fast (100 rad/s) motors."""
    return coaxial_octorotor_vehicle(actuators=ActuatorParams(bandwidth=MOTOR_BANDWIDTH,
                                                              u_max=u_max))


def _designs(allocator: str = "wpi") -> list[Design]:
    # (6-13) is the weighted pseudo-inverse: the thesis' allocator.
    return [Design("ASMCA", asmca_law, allocator), Design("NSMCA", nsmca_law, allocator),
            Design("LQRCA", lqrca_law, allocator)]


def _scenario(name: str, faults, *, information=None, u_max: float = 1.0,
              description: str = "") -> Scenario:
    return Scenario(
        name=name, vehicle=lambda: octorotor(u_max), reference=ch6_reference,
        duration=DURATION, quick_duration=QUICK_DURATION, faults=faults,
        information=information if information is not None else PerfectInformation(),
        fault_time=FAULT_TIME, recovery_channel="theta", recovery_band=np.radians(0.1),
        channels=("z", "theta"), motors=(1, 5), description=description,
    )


def case1_scenarios() -> list[Scenario]:
    """Case 1: the ramp and the sweep of step levels on motor 1."""
    ramp = _scenario("ramp", lambda m: FaultSchedule([LossOfEffectiveness(
        motor=1, loss=1.0, start=FAULT_TIME, profile="ramp", ramp_time=RAMP_TIME)], m))
    steps = [_scenario(f"step-{int(100 * level)}", lambda m, level=level: FaultSchedule(
        [LossOfEffectiveness(motor=1, loss=level, start=FAULT_TIME)] if level else [], m))
        for level in (0.0, 0.25, 0.5, 0.75, 1.0)]
    return [ramp, *steps]


def _case2_faults(m: int) -> FaultSchedule:
    return FaultSchedule([Failure(motor=1, start=FAULT_TIME),
                          LossOfEffectiveness(motor=5, loss=0.4, start=FAULT_TIME)], m)


def case2_scenarios() -> list[Scenario]:
    """Case 2 by both mechanisms of the virtual-control error."""
    return [
        _scenario("info", _case2_faults, information=PartialInformation(motors=(1,)),
                  description="allocator told of motor 1's failure only"),
        _scenario("limits", _case2_faults, u_max=CAPPED_U_MAX,
                  description=f"full information, commands capped at {CAPPED_U_MAX}"),
    ]


def _figures(scenario: Scenario, results: Mapping[str, SimulationResult],
             out: Path) -> list[Path]:
    title = f"{scenario.name}: {scenario.description or 'Chapter 6'}"
    t_f = scenario.fault_time
    return [
        plot_tracking(results, scenario.channels, out / "tracking.png", title=title,
                      fault_time=t_f),
        plot_motor_commands(results, out / "motors_1_5.png", title=title,
                            motors=scenario.motors, fault_time=t_f),
        plot_motor_commands(results, out / "motors_all.png", title=title, fault_time=t_f),
        plot_sliding(results, CHANNEL_LABELS, out / "sliding.png", title=title,
                     fault_time=t_f),
        plot_adaptive(results, "upsilon", [f"upsilon {c}" for c in CHANNEL_LABELS],
                      out / "adaptive.png", title=title, fault_time=t_f),
        plot_virtual(results, out / "virtual.png", title=title, fault_time=t_f),
    ]


def _rows(rows: Sequence[Mapping[str, Any]], scenario: str) -> dict[str, Mapping[str, Any]]:
    return {r["controller"]: r for r in rows if r["scenario"] == scenario}


def _case1_claims() -> list[Claim]:
    def near_fault_free(rows):
        base = _rows(rows, "step-0")
        worst = []
        for scenario in ("ramp", "step-25", "step-50", "step-75", "step-100"):
            for name, row in _rows(rows, scenario).items():
                worst.append((np.degrees(row["rmse_theta"]) - np.degrees(
                    base[name]["rmse_theta"]), scenario, name))
        delta, scenario, name = max(worst)
        return delta < 0.05, (f"largest pitch-RMSE increase over fault-free {delta:.4f} deg "
                              f"({name}, {scenario}); threshold 0.05 deg")

    def virtual_error_small(rows):
        worst = max(r["virtual_error_rms"] for r in rows)
        return worst < 0.1, f"largest virtual_error_rms {worst:.4f} (N, N m); threshold 0.1"

    return [Claim("all three designs keep the RMSE near its fault-free value", near_fault_free),
            Claim("virtual_error_rms is near 0", virtual_error_small)]


def _case2_claims() -> list[Claim]:
    def asmca_best(scenario):
        def check(rows):
            r = _rows(rows, scenario)
            a, n, q = (np.degrees(r[k]["rmse_theta_after_fault"]) for k in
                       ("ASMCA", "NSMCA", "LQRCA"))
            return a < n and a < q, (f"{scenario}: pitch RMSE after the fault ASMCA {a:.4f}, "
                                     f"NSMCA {n:.4f}, LQRCA {q:.4f} deg")
        return check

    def motor5_rises(rows):
        rises = [r["motor5_rise"] for r in rows]
        return min(rises) > 0.0, f"motor 5 command rise after the fault: min {min(rises):.3f}"

    return [Claim("ASMCA has a lower pitch RMSE than NSMCA and LQRCA (mechanism a: information)",
                  asmca_best("info")),
            Claim("ASMCA has a lower pitch RMSE than NSMCA and LQRCA (mechanism b: limits)",
                  asmca_best("limits")),
            Claim("motor 5's command rises after motor 1 fails", motor5_rises)]


def _extra_metrics(result: SimulationResult) -> dict[str, float]:
    """Columns beyond the common ones: post-fault pitch RMSE and motor 5's rise."""
    before = (result.t >= FAULT_TIME - 2.0) & (result.t < FAULT_TIME)
    late = result.t >= FAULT_TIME + 2.0
    rise = float(np.mean(result.command[late, 4]) - np.mean(result.command[before, 4])) \
        if late.any() and before.any() else float("nan")
    return {"rmse_theta_after_fault": rmse(result, "theta", t0=FAULT_TIME),
            "motor5_rise": rise}


def run_ch6_case1(out_dir: Path, quick: bool = False) -> list[Path]:
    """``ch6-case1``: single-motor fault, ramp and step sweep."""
    return run_comparison("ch6-case1", case1_scenarios(), _designs(), out_dir, quick=quick,
                          claims=_case1_claims(), figures=_figures,
                          extra_metrics=_extra_metrics)


def run_ch6_case2(out_dir: Path, quick: bool = False) -> list[Path]:
    """``ch6-case2``: motor 1 failed, motor 5 at 60 %, by both mechanisms."""
    return run_comparison("ch6-case2", case2_scenarios(), _designs(), out_dir, quick=quick,
                          claims=_case2_claims(), figures=_figures,
                          extra_metrics=_extra_metrics)


def allocator_designs() -> list[Design]:
    """ASMCA fed by each allocator (the compiled C one when code generation is available)."""
    designs = [Design("ASMCA", asmca_law, method) for method in ("wpi", "rpi", "wls")]
    designs.append(Design("ASMCA", asmca_law, "qp", {"solver": "osqp"}))
    designs.append(Design("ASMCA", asmca_law, "seqdesat"))
    designs += [Design("ASMCA", asmca_law, "compiled", {"method": method})
                for method in ("rpi", "wls")]
    return designs


def run_ch6_allocators(out_dir: Path, quick: bool = False) -> list[Path]:
    """``ch6-allocators``: ASMCA with every allocator on case 1 (ramp) and case 2 (a), (b)."""
    scenarios = [case1_scenarios()[0], *case2_scenarios()]
    return run_comparison("ch6-allocators", scenarios, allocator_designs(), out_dir,
                          quick=quick, figures=_figures, extra_metrics=_extra_metrics)
