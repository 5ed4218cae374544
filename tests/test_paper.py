"""Section 4 of the paper as the acceptance test: the four shipped scenarios at the motor level.

What is claimed (results/paper/paper_table.md, produced by `ssmr-cosim paper`):
- paper-regulation-2, paper-tracking-1, paper-tracking-2 are within every bound of the paper;
- paper-regulation-1 meets the Y~ and theta~ bounds, not the X~ < 1 mm bound: the errors end on
  the oscillator circle ||z|| = eps1 = 0.01 (z1 = theta~, z2 ~ X~), and the final phase of z_d puts
  most of the residual into X~ (paper_analysis.md). Asserted: the residual is that circle.
"""
from __future__ import annotations

import math

import pytest

from orchestration.paper import measure

pytestmark = [pytest.mark.fmu, pytest.mark.slow]


def _run(name, scenario_run, level="motor"):
    sc, result = scenario_run(name, level)
    assert result.success, result.message
    return sc, result, measure(result.frame, sc.paper, name, level, sc.stop_time)


@pytest.mark.parametrize("name", ["paper-regulation-2", "paper-tracking-1", "paper-tracking-2"])
def test_within_the_papers_bounds(scenario_run, name):
    _, _, check = _run(name, scenario_run)
    assert check.completed
    for key, ok in check.passed.items():
        assert ok, f"{name}: max |{key}| = {check.measured[key]:.4g} >= paper bound {check.bounds[key]:.4g}"


def test_regulation_1_residual_is_the_oscillator_circle(scenario_run):
    sc, result, check = _run("paper-regulation-1", scenario_run)
    assert check.passed["Y_err"] and check.passed["theta_err"]
    eps1 = 0.01
    assert check.z_norm_final == pytest.approx(eps1, rel=0.05)
    assert check.measured["X_err"] <= 1.15 * eps1     # X~ carries at most the circle's radius
    late = result.frame[result.frame["time"] > sc.paper["settling_time"]]
    radius = (late["kinematic.z1"] ** 2 + late["kinematic.z2"] ** 2) ** 0.5
    assert radius.max() < 1.2 * eps1 and radius.min() > 0.8 * eps1
