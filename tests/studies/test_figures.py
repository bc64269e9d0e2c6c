"""Scenario figures (:mod:`studies.figures`)."""

from __future__ import annotations

import matplotlib.pyplot as plt
from doubles import NanController

from models.faults import FaultSchedule, LossOfEffectiveness
from models.trim import hover_trim
from models.vehicle import qball_x4
from simulation.flight import SimulationConfig
from simulation.simulator import simulate
from studies import figures


def test_motor_commands_carry_one_legend_that_names_each_motor_once(tmp_path, monkeypatch):
    # Issue 20: a legend per design's panel repeated the same motor colours and cost about a
    # second of drawing per figure of 16 designs; one legend beside the top panel says it all.
    quad = qball_x4()
    trim = hover_trim(quad)
    faults = FaultSchedule([LossOfEffectiveness(motor=1, loss=0.3, start=0.02)], 4)
    result = simulate(quad, NanController(trim.command), SimulationConfig(0.05),
                      initial_state=trim.state, faults=faults)
    drawn = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: drawn.append(fig) or path)
    figures.plot_motor_commands({"A": result, "B": result, "C": result}, tmp_path / "m.png",
                                title="t", motors=(1, 3))
    (fig,) = drawn
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert len(legends) == 1 and legends[0].axes is fig.axes[0]
    assert [text.get_text() for text in legends[0].get_texts()] == ["motor 1", "motor 3"]
    # Each panel draws the motors in the same colours, so one legend reads for all.
    colours = [[line.get_color() for line in ax.get_lines()[:2]] for ax in fig.axes]
    assert all(c == colours[0] for c in colours)
    plt.close(fig)


def test_a_scenario_figures_drawn_in_parts_are_the_figures_drawn_at_once(tmp_path):
    """The parts (tasks of a study, side by side) give the same files, byte for byte."""
    import hashlib

    import pytest

    from studies.ch6 import CASE2
    from studies.designs import parse_design
    from studies.figures import CH6_FIGURES
    from studies.runner import run_design

    flight = CASE2[0].variant(CASE2[0].name, duration=0.3, quick_duration=0.3)
    results = {label: run_design(flight, parse_design(label))
               for label in ("ASMCA/wpi", "NSMCA/wpi")}
    whole = CH6_FIGURES.draw(flight, results, tmp_path / "whole")
    parts = [path for part in range(CH6_FIGURES.parts())
             for path in CH6_FIGURES.draw_part(part, flight, results, tmp_path / "parts")]
    assert [p.name for p in parts] == [p.name for p in whole]
    for a, b in zip(whole, parts, strict=True):
        assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()
    with pytest.raises(ValueError, match=r"figure part 6 out of range 0\.\.5"):
        CH6_FIGURES.draw_part(6, flight, results, tmp_path)
