"""The thesis' scenario timelines: the pitch steps of Chapters 3 and 6, the Chapter 3 circle and
the Chapter 4 payload mission, built from the generic profiles of :mod:`models.references`. They
live here, with the studies that fly them, rather than in ``models``: the times are the thesis'
(or chosen here where it gives only a sequence), not properties of a vehicle model.
:data:`REFERENCES` names the ones a :class:`studies.scenario.Scenario` can ask for by name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType

from models.disturbances import PayloadEvent
from models.references import (
    Constant,
    PrefilteredSteps,
    Reference,
    Sum,
    circle_xy,
    pitch_prefilter_steps,
)

__all__ = [
    "CH3_CIRCLE_TIMELINE",
    "CH4_FLIGHT_TIMELINE",
    "CH4_MISSION_TIMELINE",
    "REFERENCES",
    "ch3_circle_reference",
    "ch3_pitch_reference",
    "ch4_flight_reference",
    "ch4_payload_mission",
    "ch4_payload_reference",
    "ch6_reference",
    "reference_named",
]


def ch3_pitch_reference(amplitude_deg: float = 5.0) -> Reference:
    """Pitch tracking of Sections 3.4.1 and 3.4.2 (faults at 14 s in those cases).

    ``theta_d`` is the pre-filter (3-41) output for the sequence of
    :func:`models.references.pitch_prefilter_steps` (steps at 5, 10, 15, 20 s; the thesis runs
    30 s). The vehicle "is in a hover mode"; as an attitude-only case the height reference is
    held at 0 and x, y, phi, psi are 0.
    """
    return Reference(theta=pitch_prefilter_steps(amplitude_deg))


def ch6_reference(lift_height: float = 0.5, amplitude_deg: float = 5.0) -> Reference:
    """Height and pitch commands of Section 6.4 (octorotor, faults at 14 s).

    z is lifted from 0 to ``lift_height`` through the pre-filter (3-41) from t = 0 (the thesis
    starts at z = 0 and lifts to 0.5 m, without a time); the pitch steps of (6-39) keep the
    thesis's absolute times 5, 10, 15, 20 s, by which the lift has settled (residual about
    3e-4 of the height at 5 s), so the 14 s faults fall where the thesis puts them: 4 s after
    the return to 0, 1 s before the -5 deg step. Suggested horizon: 30 s.
    """
    return Reference(z=PrefilteredSteps((0.0,), (lift_height,)),
                     theta=pitch_prefilter_steps(amplitude_deg))


#: Timeline of :func:`ch3_circle_reference`, s.
CH3_CIRCLE_TIMELINE: Mapping[str, float] = MappingProxyType(
    {
        "lift": 0.0,
        "approach": 10.0,
        "circle_start": 20.0,
        "full_speed": 30.0,
        "end": 100.0,
    }
)


def ch3_circle_reference(
    height: float = 0.7, diameter: float = 1.0, period: float = 20.0
) -> Reference:
    """3-D circle of Section 3.4.3 (50 % faults on motors 1 and 4 at 50 s and 70 s).

    Timeline (the thesis gives only the sequence; times are chosen here, see
    :data:`CH3_CIRCLE_TIMELINE`):

    - t = 0 s: z lifted from 0 to ``height`` (0.7 m) through the pre-filter (3-41);
    - t = 10 s: y moved from 0 to the tip of the circle, ``diameter / 2`` = 0.5 m, through the
      same pre-filter (x stays 0); the circle is centred at the origin and entered at its
      +y tip, polar angle pi/2;
    - t = 20 s: clockwise circle (seen from above), entry blend over the first quarter turn
      (until 30 s, see :class:`models.references.Circle`), then a full turn every ``period``
      = 20 s (0.157 m/s; centripetal acceleration 0.05 m/s^2, i.e. about 0.3 deg of tilt);
    - the faults at 50 s and 70 s therefore hit at full speed, 1 and 2 full turns after the
      blend; suggested horizon 100 s (3.5 turns).

    The y channel is ``approach step + circle_y - tip``: the approach step's residual at the
    circle start (10 s after it) is about 1e-7 m, and no switching is involved, so the
    reference and its derivatives are smooth.
    """
    timeline = CH3_CIRCLE_TIMELINE
    radius = 0.5 * diameter
    x, y = circle_xy(diameter=diameter, start=timeline["circle_start"], period=period)
    approach = PrefilteredSteps((timeline["approach"],), (radius,))
    return Reference(
        x=x,
        y=Sum((approach, y, Constant(-radius))),
        z=PrefilteredSteps((timeline["lift"],), (height,)),
    )


#: Timeline of :func:`ch4_payload_mission`, s.
CH4_MISSION_TIMELINE: Mapping[str, float] = MappingProxyType(
    {
        "lift": 0.0,
        "pickup": 10.0,
        "climb": 15.0,
        "trajectory_start": 21.0,
        "trajectory_end": 66.0,
        "drop": 70.0,
        "end": 80.0,
    }
)


def ch4_payload_mission(
    payload: float = 0.6,
    pickup_height: float = 0.8,
    cruise_height: float = 2.0,
    amplitude_deg: float = 5.0,
) -> tuple[Reference, list[PayloadEvent]]:
    """Payload transportation mission of Section 4.5 (fault on motor 1 at 50 s).

    The thesis gives the sequence (lift to 0.8 m, pick up 0.6 kg, lift to 2 m, follow "a set
    of pre-designed trajectory" during which motor 1 fails at 50 s, drop the payload at the
    end) and plots height and pitch. Timeline chosen here (:data:`CH4_MISSION_TIMELINE`):

    - t = 0 s: z lifted from 0 to ``pickup_height`` (0.8 m) through the pre-filter (3-41);
    - t = 10 s: payload of ``payload`` kg picked up (:class:`PayloadEvent`, +0.6 kg);
    - t = 15 s: z lifted from 0.8 m to ``cruise_height`` (2 m) through the pre-filter;
    - t = 21-66 s: trajectory phase, two back-to-back copies of the pitch sequence of
      (3-41) shifted by 16 s (theta* = +5, 0, -5, 0 deg at 21, 26, 31, 36 s and again at
      41, 46, 51, 56 s, then 0 for 10 s). The 50 s fault thus falls 4 s after a return to 0
      and 1 s before the -5 deg step, exactly where the 14 s faults of Chapters 3 and 6 fall
      in their sequence;
    - t = 70 s: payload dropped (-0.6 kg) while hovering at 2 m; suggested horizon 80 s.

    Returns
    -------
    reference : Reference
        z and theta commands (x, y, phi, psi are 0).
    events : list of PayloadEvent
        Pick-up and drop, for :class:`models.disturbances.ParameterSchedule`.
    """
    timeline = CH4_MISSION_TIMELINE
    z = PrefilteredSteps((timeline["lift"], timeline["climb"]), (pickup_height, cruise_height))
    theta = pitch_prefilter_steps(
        amplitude_deg, offset=timeline["trajectory_start"] - 5.0, repeats=2
    )
    events = [PayloadEvent(timeline["pickup"], payload), PayloadEvent(timeline["drop"], -payload)]
    return Reference(z=z, theta=theta), events


def ch4_payload_reference() -> Reference:
    """The z and theta commands of :func:`ch4_payload_mission` at its defaults (its payload
    events go in the scenario's ``payload``)."""
    return ch4_payload_mission()[0]


#: Timeline of :func:`ch4_flight_reference`, s.
CH4_FLIGHT_TIMELINE: Mapping[str, float] = MappingProxyType(
    {
        "first_step": 6.0,
        "fault_start": 25.0,
        "fault_end": 60.0,
        "last_step": 61.0,
        "end": 70.0,
    }
)


def ch4_flight_reference(amplitude_deg: float = 5.0) -> Reference:
    """Pitch tracking of the flight tests of Section 4.6 (Table 4.3: a loss on motor 1 from
    25 s to 60 s), flown here in simulation.

    The thesis plots pitch tracking (Figs. 4.13, 4.16) without giving the command. Chosen here
    (:data:`CH4_FLIGHT_TIMELINE`): three back-to-back copies of the pitch sequence of (3-41)
    shifted by 1 s, theta* = +5, 0, -5, 0 deg at 6, 11, 16, 21 s, again at 26 ... 41 s and at
    46 ... 61 s; hover otherwise (height, roll, yaw 0). The 25 s fault onset thus falls 4 s
    after a return to 0 and 1 s before a +5 deg step, as the 14 s faults of Chapters 3 and 6
    fall in their sequence; the fault ends 1 s before the last return to 0, and the test runs
    to 70 s, the window of the (4-48) RMSE.
    """
    return Reference(theta=pitch_prefilter_steps(
        amplitude_deg, offset=CH4_FLIGHT_TIMELINE["first_step"] - 5.0, repeats=3))


#: The references a scenario can name: the thesis timelines at their default parameters.
REFERENCES: Mapping[str, Callable[[], Reference]] = MappingProxyType({
    "ch3-pitch": ch3_pitch_reference,
    "ch3-circle": ch3_circle_reference,
    "ch6": ch6_reference,
    "ch4-payload": ch4_payload_reference,
    "ch4-flight": ch4_flight_reference,
})


def reference_named(name: str) -> Reference:
    """The reference :data:`REFERENCES` calls ``name``.

    Raises
    ------
    ValueError
        If ``name`` is not known, listing the known names.
    """
    try:
        return REFERENCES[name]()
    except KeyError:
        raise ValueError(f"unknown reference {name!r}; known: {', '.join(REFERENCES)}") from None
