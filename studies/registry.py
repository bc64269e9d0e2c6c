"""The named studies that ``rotorftc study`` and :func:`studies.run` know."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from .ch3 import run_ch3_case1, run_ch3_case2, run_ch3_case3
from .ch6 import run_ch6_allocators, run_ch6_case1, run_ch6_case2
from .open_loop import run_open_loop_faults

__all__ = ["STUDIES", "Study", "get_study"]


@dataclass(frozen=True)
class Study:
    """A reproducible study: a name, what it shows, and the function that runs it.

    ``runner(out_dir, quick)`` writes its results into ``out_dir`` and returns the paths of the
    files it wrote; ``quick`` shortens it for tests.
    """

    name: str
    description: str
    runner: Callable[[Path, bool], list[Path]]


STUDIES: Mapping[str, Study] = MappingProxyType({
    study.name: study
    for study in (
        Study(
            "open-loop-faults",
            "Qball-X4 and coaxial octorotor held at hover trim with no feedback, with and "
            "without a 50 % loss on motor 1: what an uncompensated fault does to the plant.",
            run_open_loop_faults,
        ),
        Study("ch3-case1", "Qball-X4, 20 % loss on motor 1 at 14 s, pitch pre-filter steps "
              "(3-41): NSMC against ASMC, motors at 15 and 100 rad/s.", run_ch3_case1),
        Study("ch3-case2", "Qball-X4, 50 % loss on motor 1 at 14 s (hover unattainable with "
              "6 N motors): NSMC against ASMC.", run_ch3_case2),
        Study("ch3-case3", "Qball-X4 3-D circle, 50 % losses on motor 1 at 50 s and motor 4 "
              "at 70 s: NSMC against ASMC with a PD position loop.", run_ch3_case3),
        Study("ch6-case1", "Octorotor, motor 1 loses 0-100 % at 14 s (ramp and step sweep): "
              "ASMCA against NSMCA and LQRCA with the weighted pseudo-inverse (6-13).",
              run_ch6_case1),
        Study("ch6-case2", "Octorotor, motor 1 fails and motor 5 loses 40 % at 14 s, with the "
              "virtual-control error from (a) incomplete fault information and (b) binding "
              "limits: ASMCA against NSMCA and LQRCA.", run_ch6_case2),
        Study("ch6-allocators", "ASMCA fed by each allocator (wpi, rpi, wls, OSQP QP, "
              "sequential desaturation) on ch6 case 1 (ramp) and case 2 (a), (b).",
              run_ch6_allocators),
    )
})


def get_study(name: str) -> Study:
    """The study called ``name``; ValueError listing the known ones otherwise."""
    try:
        return STUDIES[name]
    except KeyError:
        raise ValueError(f"unknown study {name!r}; known: {', '.join(STUDIES)}") from None
