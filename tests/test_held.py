"""Held sets (`orchestration.engine.held`): a set whose sources were not read since it was last made is left out
of the plan, and the run is the same bit for bit."""

from __future__ import annotations

import pytest

from orchestration.engine import held as H
from orchestration.engine import master as M
from orchestration.engine.schedule import Set, build_schedule
from orchestration.engine.system import Connection, Instance, System

CONNECTIONS = [(0, "x", 1, "u"), (1, "y", 0, "u")]


def slow_controller(scheme: str, ticks=(1, 5)):
    """plant (no feedthrough) -> ctrl (feedthrough, slower) -> plant."""
    return build_schedule(("plant", "ctrl"), ticks, [frozenset(), frozenset({"u"})],
                          [("plant.x", "ctrl.u"), ("ctrl.y", "plant.u")], scheme)


def sets(plan) -> list[int]:
    return [op.instance for op in plan.ops if isinstance(op, Set)]


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_the_fast_instance_is_set_once_per_step_of_its_only_source(scheme):
    schedule = slow_controller(scheme)
    first, later = H.held_plans(schedule, CONNECTIONS)
    assert [sorted(sets(p)) for p in later] == [[0, 1], [], [], [], []]
    assert sorted(sets(first[0])) == [0, 1] and [sets(p) for p in first[1:]] == [[], [], [], []]
    for full, kept in zip((schedule.at(k) for k in range(5)), later):  # only sets are left out, order kept
        assert [op for op in full.ops if not isinstance(op, Set)] == [op for op in kept.ops if not isinstance(op, Set)]


def test_no_set_is_left_out_where_a_source_is_read_every_tick():
    schedule = slow_controller("gauss_seidel", ticks=(1, 1))
    first, later = H.held_plans(schedule, CONNECTIONS)
    assert [sets(p) for p in first + later] == [sets(schedule.at(0))] * 2


def test_the_first_set_of_every_input_is_made():
    # the initial plan reads every instance, so every input is stale before tick 0
    schedule = slow_controller("gauss_seidel", ticks=(5, 5))
    first, _ = H.held_plans(schedule, CONNECTIONS)
    assert sorted(sets(first[0])) == [0, 1]


def test_a_long_hyperperiod_makes_every_set(monkeypatch):
    monkeypatch.setattr(H, "HELD_MAX_PERIOD", 4)
    assert H.held_plans(slow_controller("gauss_seidel"), CONNECTIONS) is None


@pytest.mark.fmu
@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_runs_with_and_without_held_sets_are_identical(tfmu, monkeypatch, scheme):
    # ramp (1 tick) -> slow counter (10 ticks) -> acc integrator (1 tick): acc's set is held 9 ticks in 10
    h = 0.001
    system = System(
        instances=(Instance("ramp", tfmu["integrator"], h, {"x0": 0.0, "u": 1.0}),
                   Instance("slow", tfmu["counter"], 10 * h, {}),
                   Instance("acc", tfmu["integrator"], h, {"x0": 0.0}),
                   Instance("ctrl", tfmu["gain"], 3 * h, {"k": -2.0})),
        connections=(Connection("ramp.x", "slow.u"), Connection("slow.u_seen", "acc.u"),
                     Connection("acc.x", "ctrl.u")),
        stop_time=0.1, scheme=scheme)
    held = M.run_system(system)
    made = []
    monkeypatch.setattr(M, "held_plans", lambda *a: made.append(1) and None)
    every = M.run_system(system)
    assert made and held.success and every.success and held.steps == every.steps
    assert held.frame.equals(every.frame)
    for name in held.frame.columns:
        assert held.frame[name].to_numpy().tobytes() == every.frame[name].to_numpy().tobytes(), name


@pytest.mark.fmu
@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_consecutive_sets_gather_once_and_change_no_value(tfmu, tfmu_foreign, monkeypatch, scheme):
    # c1 and c2 take p1.x and p3.x, which are not next to each other in the value table: each set gathers;
    # under Jacobi both sets follow every read, so their gathers are one copy (`CallTable._one_gather`)
    from orchestration.engine.calls import CallTable
    h = 0.01
    system = System(
        instances=(Instance("p1", tfmu["integrator"], h, {"x0": 0.5}),
                   Instance("c1", tfmu_foreign["cross"], h, {"k": -1.0}),
                   Instance("p3", tfmu["integrator"], h, {"x0": -0.25}),
                   Instance("c2", tfmu_foreign["cross"], h, {"k": 0.5})),
        connections=(Connection("p1.x", "c1.u1"), Connection("p3.x", "c1.u2"), Connection("p1.x", "c2.u2"),
                     Connection("p3.x", "c2.u1"), Connection("c1.y1", "p1.u"), Connection("c2.y1", "p3.u")),
        stop_time=0.5, scheme=scheme)
    gathers = []
    real = CallTable.compile_tick
    monkeypatch.setattr(CallTable, "compile_tick", lambda self, plan: gathers.append(
        sum(c[5] is not None for c in real(self, plan)[0])) or real(self, plan))
    once = M.run_system(system)
    monkeypatch.setattr(CallTable, "_one_gather", lambda self, calls, sets: None)
    each = M.run_system(system)
    assert once.success and each.success
    # Gauss-Seidel reads c1 between the two sets (c2 is evaluated after it): two gathers either way
    assert gathers[0] == (1 if scheme == "jacobi" else 2) and gathers[-1] == 2
    for name in once.frame.columns:
        assert once.frame[name].to_numpy().tobytes() == each.frame[name].to_numpy().tobytes(), name
