"""Study ``open-loop-faults``: what an uncompensated actuator fault does to a trimmed vehicle.

Each vehicle is trimmed at hover and held at the trim command with no feedback, once healthy and
once with a 50 % loss of effectiveness on motor 1 from 1 s. The healthy run must stay at the trim
to round-off; the faulty one shows how fast the plant departs, which is the time scale any
fault-tolerant scheme has to beat. It flies no controller, so it is a :class:`Study` with its own
runner rather than a comparison of designs.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from tqdm import tqdm

from controllers.open_loop import OpenLoop
from models.faults import FaultSchedule
from models.trim import hover_trim
from models.vehicle import Vehicle, coaxial_octorotor_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.results import SimulationResult

from .execution import Executor
from .output import pyplot, save_figure, write_table
from .runner import fly
from .study import Study

__all__ = ["OPEN_LOOP_FAULTS", "run_open_loop_faults"]

FAULT_TIME = 1.0
HOVER_HEIGHT = 1.0
FAULT = f"loe:motor=1,loss=0.5,start={FAULT_TIME:g}"


def _run(vehicle: Vehicle, faulty: bool, duration: float, engine: str) -> SimulationResult:
    trim = hover_trim(vehicle, position=(0.0, 0.0, HOVER_HEIGHT))
    faults = FaultSchedule.from_text((FAULT,) if faulty else (), vehicle.n_motors)
    return fly(
        vehicle, OpenLoop(trim.command), None, SimulationConfig(duration=duration),
        initial_state=trim.state, faults=faults,
        metadata={"study": "open-loop-faults", "fault": "motor 1: 50 % loss" if faulty else
                  "none"}, engine=engine,
    )


def _metrics(vehicle: Vehicle, fault: str, result: SimulationResult) -> dict:
    trim = hover_trim(vehicle, position=(0.0, 0.0, HOVER_HEIGHT))
    tilt = np.degrees(np.max(np.abs(result.state[:, 6:8])))
    return {
        "vehicle": vehicle.name,
        "fault": fault,
        "completed": result.metadata["completed"],
        "lost_control_at_s": result.metadata["lost_control_at"],
        "max_tilt_deg": float(tilt),
        "max_state_deviation": float(np.max(np.abs(result.state[:, :12] - trim.state[:12]))),
        "final_z_m": float(result.rigid("z")[-1]),
    }


def run_open_loop_faults(study: Study, out_dir: Path, quick: bool = False, *,
                         readings: Mapping[str, str] | None = None,
                         executor: Executor | None = None,
                         engine: str = "fused") -> list[Path]:
    """Run the study into ``out_dir/<study.name>``; return the files written.

    Its four open-loop flights take a fraction of a second each and fly in this process
    (``executor`` is accepted as every runner's, and not used).
    """
    out = Path(out_dir) / study.name
    duration = 2.0 if quick else 5.0
    vehicles = (qball_x4(), coaxial_octorotor_vehicle())
    rows, written = [], []
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    cases = [(v, faulty) for v in vehicles for faulty in (False, True)]
    for vehicle, faulty in tqdm(cases, desc=study.name, unit="run"):
        label = "motor 1: 50 % loss" if faulty else "none"
        result = _run(vehicle, faulty, duration, engine)
        rows.append(_metrics(vehicle, label, result))
        written += list(result.save(out / f"{vehicle.name}-{'fault' if faulty else 'healthy'}"))
        axes[0].plot(result.t, np.degrees(result.rigid("theta")), label=f"{vehicle.name}, {label}")
        axes[1].plot(result.t, result.rigid("z"), label=f"{vehicle.name}, {label}")
    for ax in axes:
        ax.axvline(FAULT_TIME, color="k", lw=0.8, ls=":")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("pitch theta (deg)")
    axes[1].set_ylabel("height z (m)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Open-loop hover trim, fault on motor 1 at 1 s (no compensation)")
    fig.tight_layout()
    written.append(save_figure(fig, out / "open_loop_faults.png"))
    plt.close(fig)
    written += write_table(rows, out, "metrics")
    return written


OPEN_LOOP_FAULTS = Study(
    "open-loop-faults", "Qball-X4 and coaxial octorotor held at hover trim with no feedback, "
    "with and without a 50 % loss on motor 1: what an uncompensated fault does to the plant.",
    runner=run_open_loop_faults,
)
