"""Chapter 3 studies: nominal against adaptive sliding-mode control of the Qball-X4.

``ch3-case1``, ``ch3-case2``
    Hover with the pitch pre-filter steps (3-41); a 20 % (case 1) or 50 % (case 2) loss of
    effectiveness on motor 1 at 14 s.
``ch3-case3``
    The 3-D circle (1 m diameter at 0.7 m, ``models.references.ch3_circle_reference``) with 50 %
    losses on motor 1 at 50 s and on motor 4 at 70 s; x and y through the PD outer loop of
    ``controllers.smc.PositionLoop``.

Each scenario is flown on two plants, which differ only in motor bandwidth:

``lag15``
    The bandwidth of Table 3.1, 15 rad/s.
``lag100``
    100 rad/s, close to the lag-free design model (3-1).

With 15 rad/s motors the thesis' gains (k = Kc3/Phi = 120 1/s on roll and pitch) make the loop
inside the boundary layer unstable: it needs k < 27.3 1/s. NSMC then settles into a limit cycle
of about 1 degree at 24 rad/s, and ASMC's estimate drifts. The results report this rather than
retuning.

With one motor limited to 6 N, a 50 % loss on motor 1 makes hover unattainable (see
docs/theory.md), so in case 2 and case 3 both designs lose the vehicle. The claim checks say so.

ASMC's adaptation gain is 1e-4, not the unit gain of (3-31): with a gain of 1 the adaptation
oscillates at about 550 rad/s and diverges (controllers.smc, "Deviations").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers.smc import PositionLoop, asmc_law, nsmc_law
from models.faults import FaultSchedule, LossOfEffectiveness
from models.parameters import ActuatorParams
from models.references import ch3_circle_reference, ch3_pitch_reference
from models.results import SimulationResult
from models.vehicle import Vehicle, qball_x4

from .comparison import Claim, Design, Scenario, run_comparison
from .figures import plot_adaptive, plot_motor_commands, plot_sliding, plot_tracking
from .metrics import chattering, rmse

__all__ = ["run_ch3_case1", "run_ch3_case2", "run_ch3_case3"]

FAULT_TIME = 14.0
PLANTS = {"lag15": 15.0, "lag100": 100.0}
AXES = ("x", "y", "z", "phi", "theta", "psi")


def quadrotor(bandwidth: float) -> Vehicle:
    """The Qball-X4 with the given motor bandwidth."""
    return qball_x4(actuators=ActuatorParams(bandwidth=bandwidth))


def _pitch_scenarios(loss: float) -> list[Scenario]:
    return [
        Scenario(
            name=plant, vehicle=lambda bw=bw: quadrotor(bw), reference=ch3_pitch_reference,
            duration=30.0, quick_duration=18.0,
            faults=lambda m: FaultSchedule([LossOfEffectiveness(motor=1, loss=loss,
                                                                start=FAULT_TIME)], m),
            fault_time=FAULT_TIME, recovery_channel="theta", recovery_band=np.radians(0.5),
            channels=("theta",), description=f"{int(100 * loss)} % loss on motor 1 at 14 s, "
            f"motors {bw:g} rad/s",
        )
        for plant, bw in PLANTS.items()
    ]


def _circle_scenarios() -> list[Scenario]:
    return [
        Scenario(
            name=plant, vehicle=lambda bw=bw: quadrotor(bw), reference=ch3_circle_reference,
            duration=100.0, quick_duration=55.0,
            faults=lambda m: FaultSchedule([
                LossOfEffectiveness(motor=1, loss=0.5, start=50.0),
                LossOfEffectiveness(motor=4, loss=0.5, start=70.0)], m),
            fault_time=50.0, recovery_channel="z", recovery_band=0.05,
            channels=("x", "y", "z", "theta"),
            description=f"circle, 50 % on motors 1 (50 s) and 4 (70 s), motors {bw:g} rad/s",
        )
        for plant, bw in PLANTS.items()
    ]


def _designs(position_loop: PositionLoop | None = None) -> list[Design]:
    return [Design("NSMC", lambda v: nsmc_law(v, position_loop=position_loop)),
            Design("ASMC", lambda v: asmc_law(v, position_loop=position_loop))]


def _figures(scenario: Scenario, results: Mapping[str, SimulationResult],
             out: Path) -> list[Path]:
    title = scenario.description
    t_f = scenario.fault_time
    return [
        plot_tracking(results, scenario.channels, out / "tracking.png", title=title,
                      fault_time=t_f),
        plot_motor_commands(results, out / "motor_1.png", title=title, motors=(1,),
                            fault_time=t_f),
        plot_motor_commands(results, out / "motors_all.png", title=title, fault_time=t_f),
        plot_sliding(results, AXES, out / "sliding.png", title=title, fault_time=t_f,
                     layer_key="Phi"),
        plot_adaptive(results, "adaptive_parameter", ["B+ estimate (motor 1, theta)"],
                      out / "adaptive.png", title=title, fault_time=t_f),
    ]


def _extra_metrics(fault_time: float):
    def metrics(result: SimulationResult) -> dict[str, Any]:
        return {
            "rmse_theta_after_fault": rmse(result, "theta", t0=fault_time),
            "chattering_after_fault": chattering(result, t0=fault_time),
            "lost_control_at_s": result.metadata["lost_control_at"],
        }
    return metrics


def _row(rows: Sequence[Mapping[str, Any]], scenario: str, controller: str) -> Mapping[str, Any]:
    return next(r for r in rows if r["scenario"] == scenario and r["controller"] == controller)


def _asmc_claim(text_case: str) -> list[Claim]:
    def check(plant: str):
        def run(rows):
            n, a = _row(rows, plant, "NSMC"), _row(rows, plant, "ASMC")
            rmse_ok = a["rmse_theta_after_fault"] < n["rmse_theta_after_fault"]
            chat_ok = a["chattering_after_fault"] < n["chattering_after_fault"]
            lost = [f"{name} lost control at {r['lost_control_at_s']:.2f} s"
                    for name, r in (("NSMC", n), ("ASMC", a)) if r["lost_control_at_s"]]
            detail = (f"{plant}: pitch RMSE after the fault ASMC "
                      f"{np.degrees(a['rmse_theta_after_fault']):.3f} vs NSMC "
                      f"{np.degrees(n['rmse_theta_after_fault']):.3f} deg; chattering "
                      f"{a['chattering_after_fault']:.3g} vs {n['chattering_after_fault']:.3g}"
                      f" 1/s" + (f"; {', '.join(lost)}" if lost else ""))
            return rmse_ok and chat_ok and not lost, detail
        return run

    return [Claim(f"{text_case} ({plant}): after the fault ASMC has a lower pitch RMSE and less "
                  "chattering than NSMC", check(plant)) for plant in PLANTS]


def _case1_claims() -> list[Claim]:
    """Section 3.4.1: both designs compensate quickly; NSMC tracks better, with more effort."""
    def check(plant: str):
        def run(rows):
            n, a = _row(rows, plant, "NSMC"), _row(rows, plant, "ASMC")
            tracking = all(r["completed"] and np.degrees(r["rmse_theta_after_fault"]) < 1.0
                           for r in (n, a))
            nsmc_better = n["rmse_theta_after_fault"] < a["rmse_theta_after_fault"]
            detail = (f"{plant}: pitch RMSE after the fault NSMC "
                      f"{np.degrees(n['rmse_theta_after_fault']):.3f}, ASMC "
                      f"{np.degrees(a['rmse_theta_after_fault']):.3f} deg; completed "
                      f"{n['completed']}/{a['completed']}")
            return tracking and nsmc_better, detail
        return run

    return [Claim(f"case 1 ({plant}): both keep tracking (pitch RMSE < 1 deg) and NSMC has the "
                  "smaller error", check(plant)) for plant in PLANTS]


def run_ch3_case1(out_dir: Path, quick: bool = False) -> list[Path]:
    """``ch3-case1``: 20 % loss on motor 1 at 14 s."""
    return run_comparison("ch3-case1", _pitch_scenarios(0.2), _designs(), out_dir, quick=quick,
                          claims=_case1_claims(), figures=_figures,
                          extra_metrics=_extra_metrics(FAULT_TIME))


def run_ch3_case2(out_dir: Path, quick: bool = False) -> list[Path]:
    """``ch3-case2``: 50 % loss on motor 1 at 14 s."""
    return run_comparison("ch3-case2", _pitch_scenarios(0.5), _designs(), out_dir, quick=quick,
                          claims=_asmc_claim("case 2"), figures=_figures,
                          extra_metrics=_extra_metrics(FAULT_TIME))


def _case3_claims() -> list[Claim]:
    """Section 3.4.3: after the faults ASMC keeps the attitude loop and so the circle."""
    def check(plant: str):
        def run(rows):
            a = _row(rows, plant, "ASMC")
            n = _row(rows, plant, "NSMC")
            detail = f"{plant}: " + "; ".join(
                f"{name} " + (f"lost control at {r['lost_control_at_s']:.2f} s"
                              if r["lost_control_at_s"] else "completed")
                for name, r in (("ASMC", a), ("NSMC", n)))
            return bool(a["completed"]), detail
        return run

    return [Claim(f"case 3 ({plant}): ASMC keeps tracking the circle after the faults on "
                  "motors 1 and 4", check(plant)) for plant in PLANTS]


def run_ch3_case3(out_dir: Path, quick: bool = False) -> list[Path]:
    """``ch3-case3``: the circle with faults on motors 1 and 4."""
    return run_comparison("ch3-case3", _circle_scenarios(), _designs(PositionLoop()), out_dir,
                          quick=quick, claims=_case3_claims(), figures=_figures,
                          extra_metrics=_extra_metrics(50.0))
