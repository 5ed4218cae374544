"""Tests of the coupling schedule (orchestration.engine.schedule) and of its two compilers, without FMUs.

The plans are derived by hand from the rules in the schedule's module docstring. The master compiles a plan
into ctypes calls (`orchestration.engine.calls.CallTable`, given stand-in calls here); the sampled-data analysis
composes the same plan into matrices (`orchestration.check.maps`, `orchestration.analysis.frozen.lift`).
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from orchestration.engine.calls import Call, CallTable, StepCall
from orchestration.engine.errors import ConfigError
from orchestration.engine.schedule import AlgebraicLoopError, Read, Set, Step, build_schedule


def plant_and_controller(scheme="gauss_seidel", ticks=(1, 1)):
    """An integrator plant and a gain controller with direct feedthrough, closed in a loop."""
    return build_schedule(("plant", "ctrl"), ticks, [frozenset(), frozenset({"u"})],
                          [("plant.x", "ctrl.u"), ("ctrl.y", "plant.u")], scheme)


def drive_and_plant(names=("drive", "plant"), ticks=(1, 1)):
    """A drive and a plant, neither with feedthrough."""
    return build_schedule(names, ticks, [frozenset(), frozenset()],
                          [("drive.tau", "plant.tau"), ("plant.w", "drive.w")])


# ----------------------------------------------------------------------------------------------------------------
# Gauss-Seidel


def test_feedthrough_controller_is_evaluated_before_the_plant_steps():
    s = plant_and_controller()
    assert s.feedthrough == (False, True) and s.order == (1,)
    assert (s.read_early, s.set_late) == ((True, False), (True, False))
    plan = s.tick((True, True))
    # the plant was read right after its previous step; the controller is evaluated from it at t_k
    assert s.describe(plan.sample) == ["set ctrl", "read ctrl"]
    assert s.describe(plan.advance) == ["step ctrl 1", "set plant", "step plant 1", "read plant"]
    assert plan.ops == plan.sample + plan.advance
    assert plan.sample == (Set(1), Read(1))
    assert s.describe(s.initial) == ["read plant", "read ctrl"]
    assert s.describe(s.final) == ["read plant", "set ctrl", "read ctrl"]


@pytest.mark.parametrize("names", [("drive", "plant"), ("plant", "drive")])
def test_instances_without_feedthrough_step_in_instance_order_and_are_read_after_their_step(names):
    s = drive_and_plant(names)
    first, second = names
    plan = s.tick((True, True))
    assert plan.sample == ()
    assert s.describe(plan.advance) == [f"set {first}", f"step {first} 1", f"read {first}",
                                        f"set {second}", f"step {second} 1", f"read {second}"]
    assert s.describe(s.final) == [f"read {first}", f"read {second}"]


def test_slow_instance_at_twice_the_tick_steps_first_and_is_read_before_the_tick():
    s = drive_and_plant(ticks=(1, 2))
    assert s.period == 2 and [s.due(k) for k in range(3)] == [(True, True), (True, False), (True, True)]
    both = s.at(0)
    assert s.describe(both.sample) == ["read plant"]  # its step is longer than a tick: read at t_k
    assert s.describe(both.advance) == ["set plant", "step plant 2", "set drive", "step drive 1", "read drive"]
    fast = s.at(1)
    assert fast.sample == () and fast.advance == (Set(0), Step(0, 1), Read(0))
    assert s.at(3) is fast  # plans are cached per pattern of due instances


def test_slow_feedthrough_controller_at_three_ticks():
    s = build_schedule(("ctrl", "plant"), (3, 1), [frozenset({"x"}), frozenset()],
                       [("plant.x", "ctrl.x"), ("ctrl.u", "plant.u")])
    assert s.period == 3
    assert s.describe(s.at(0).ops) == ["set ctrl", "read ctrl", "step ctrl 3",
                                       "set plant", "step plant 1", "read plant"]
    for k in (1, 2, 4):
        assert s.describe(s.at(k).ops) == ["set plant", "step plant 1", "read plant"]


def test_feedthrough_chain_with_a_backward_connection_reads_early_and_sets_late():
    # c1 -> c2 through feedthrough; c2 -> c1 into an input without feedthrough (no algebraic loop). c1 is
    # evaluated first, from c2's previous output (c2 read early), and set again before its step (set late).
    s = build_schedule(("plant", "c1", "c2"), (1, 1, 1), [frozenset(), frozenset({"x"}), frozenset({"y"})],
                       [("plant.x", "c1.x"), ("c1.u", "c2.y"), ("c2.w", "c1.v"), ("c2.z", "plant.f")])
    assert s.order == (1, 2)
    assert s.read_early == (True, False, True) and s.set_late == (True, True, False)
    plan = s.tick((True,) * 3)
    assert s.describe(plan.sample) == ["read c2", "set c1", "read c1", "set c2", "read c2"]
    assert s.describe(plan.advance) == ["set c1", "step c1 1", "step c2 1", "set plant", "step plant 1",
                                        "read plant"]


# ----------------------------------------------------------------------------------------------------------------
# Jacobi


def test_jacobi_reads_every_due_output_then_sets_every_due_input_then_steps():
    s = plant_and_controller("jacobi")
    plan = s.tick((True, True))
    assert s.describe(plan.sample) == ["read plant", "read ctrl", "set plant", "set ctrl"]
    assert s.describe(plan.advance) == ["step plant 1", "step ctrl 1"]
    # initial values resolved through the feedthrough graph before the first step
    assert s.describe(s.initial) == ["read plant", "read ctrl", "set ctrl", "read ctrl"]
    assert s.describe(s.final) == ["read plant", "read ctrl", "set plant", "set ctrl"]


def test_jacobi_multirate_touches_only_the_due_instances():
    s = plant_and_controller("jacobi", ticks=(1, 2))
    assert s.describe(s.at(1).ops) == ["read plant", "set plant", "step plant 1"]
    assert s.describe(s.at(2).advance) == ["step plant 1", "step ctrl 2"]


# ----------------------------------------------------------------------------------------------------------------
# Errors


def test_algebraic_loop_names_its_instances_and_connections():
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop between instances a, b: .*a\.y -> b\.u.*b\.y -> a\.u"):
        build_schedule(("a", "b", "c"), (1, 1, 1), [frozenset({"u"}), frozenset({"u"}), frozenset()],
                       [("a.y", "b.u"), ("b.y", "a.u"), ("a.y", "c.u")])
    with pytest.raises(ConfigError, match="algebraic loop between instances a"):  # a self-loop, a ConfigError
        build_schedule(("a",), (1,), [frozenset({"u"})], [("a.y", "a.u")])


def test_a_loop_through_an_input_without_feedthrough_is_no_algebraic_loop():
    s = build_schedule(("a", "b"), (1, 1), [frozenset({"u"}), frozenset()], [("a.y", "b.u"), ("b.y", "a.u")])
    assert s.feedthrough == (True, False)


@pytest.mark.parametrize("ticks, scheme, conns, match", [
    ((0, 1), "gauss_seidel", [], "instance 'a': ticks per step must be a positive integer, got 0"),
    ((1.5, 1), "gauss_seidel", [], "ticks per step must be a positive integer, got 1.5"),
    ((1,), "gauss_seidel", [], "1 tick counts for 2 instances"),
    ((1, 1), "seidel", [], "scheme must be one of gauss_seidel, jacobi, container, got 'seidel'"),
    ((1, 1), "jacobi", [("a.y", "z.u")], r"connection target 'z.u': unknown instance 'z' \(instances: a, b\)"),
    ((1, 1), "jacobi", [("a", "b.u")], "connection source 'a' must be 'instance.variable'"),
])
def test_bad_input_names_what_is_wrong(ticks, scheme, conns, match):
    with pytest.raises(ConfigError, match=match):
        build_schedule(("a", "b"), ticks, [frozenset(), frozenset()], conns, scheme)


def test_due_pattern_of_the_wrong_length():
    with pytest.raises(ValueError, match="due has 1 flags, expected one per instance"):
        plant_and_controller().tick((True,))


# ----------------------------------------------------------------------------------------------------------------
# The master's compilation of the plan


def stand_in_calls(n: int, base_step: float) -> CallTable:
    """A CallTable whose calls are strings naming what they do (no FMU)."""
    reads = [(Call(f"get {i}", None, None, None, None, None, i),) for i in range(n)]
    sets = [(Call(f"set real {i}", None, None, None, None, None, i),
             Call(f"set int {i}", None, None, None, None, None, i)) for i in range(n)]
    steps = [(f"step {i}", None) for i in range(n)]
    return CallTable(reads, sets, steps, base_step)


def flatten(phase_a, phase_b) -> list[str]:
    """The master's call sequence of a compiled tick, in the order its loop makes the calls."""
    calls = [Call(*c).fn for c in phase_a]
    for entry in phase_b:
        step = StepCall(*entry)
        calls += [Call(*c).fn for c in step.sets] + [f"{step.fn} over {step.size.value:g}"]
        calls += [Call(*c).fn for c in step.post]
    return calls


def expected_calls(ops, base_step) -> list[str]:
    calls = []
    for op in ops:
        if isinstance(op, Read):
            calls.append(f"get {op.instance}")
        elif isinstance(op, Set):
            calls += [f"set real {op.instance}", f"set int {op.instance}"]
        else:
            calls.append(f"step {op.instance} over {op.ticks * base_step:g}")
    return calls


@pytest.mark.parametrize("schedule", [
    plant_and_controller(), plant_and_controller("jacobi", ticks=(2, 1)), drive_and_plant(ticks=(1, 3)),
    build_schedule(("plant", "c1", "c2"), (1, 2, 1), [frozenset(), frozenset({"x"}), frozenset({"y"})],
                   [("plant.x", "c1.x"), ("c1.u", "c2.y"), ("c2.w", "c1.v"), ("c2.z", "plant.f")]),
], ids=["controller", "jacobi-multirate", "drive-slow-plant", "chain-multirate"])
def test_master_compiles_the_plan_into_calls_in_plan_order(schedule):
    h = 1e-3
    calls = stand_in_calls(len(schedule.names), h)
    for k in range(schedule.period):
        plan = schedule.at(k)
        phase_a, phase_b = calls.compile_tick(plan)
        assert all(type(c) is tuple for c in phase_a) and all(type(s) is tuple for s in phase_b)  # fast unpacking
        assert flatten(phase_a, phase_b) == expected_calls(plan.ops, h)
        assert [StepCall(*s).ticks for s in phase_b] == [op.ticks for op in plan.advance if isinstance(op, Step)]
    assert flatten(calls.compile_ops(schedule.initial), ()) == expected_calls(schedule.initial, h)


def test_a_step_cannot_be_compiled_as_a_read_or_set():
    calls = stand_in_calls(1, 1e-3)
    with pytest.raises(ValueError, match="only Read and Set"):
        calls.compile_ops([Step(0, 1)])
    with pytest.raises(ValueError, match="sets must precede a Step"):
        calls.compile_advance([Set(0)])


# ----------------------------------------------------------------------------------------------------------------
# The analysis composes the same schedule


def integrator_and_gain(k: float, h: float, order=("plant", "ctrl")):
    """The loop of tests/test_master.py::feedback_loop (x' = u, u = k x) as parts and their maps held over h for
    `frozen.lift_parts`: the plant x' = u, y = x (Ad = 1, Bd = h), the gain y = k u (direct feedthrough)."""
    from orchestration.check.linearization import Part
    parts = {"plant": Part("plant", "P", 1, (0,), (0,), frozenset(), ("u",), ("x",)),
             "ctrl": Part("ctrl", "G", 0, (0,), (0,), frozenset({"u"}), ("u",), ("y",))}
    one = np.ones((1, 1, 1))
    mats = {"plant": (one, h * one, one, 0 * one),
            "ctrl": (np.zeros((1, 0, 0)), np.zeros((1, 0, 1)), np.zeros((1, 1, 0)), k * one)}
    return [parts[n] for n in order], (("plant.x", "ctrl.u"), ("ctrl.y", "plant.u")), mats


@pytest.mark.parametrize("scheme, poly", [
    ("gauss_seidel", [1, -(1 + -3.0 * 0.01)]),   # x_{j+1} = (1 + k h) x_j
    ("jacobi", [1, -1, 3.0 * 0.01]),             # x_{j+1} = x_j + k h x_{j-1}
])
def test_lift_follows_the_recurrences_the_master_is_tested_for(scheme, poly):
    """tests/test_master.py checks that the master runs these recurrences on FMUs; the lifted map of the
    same loop has their roots as poles, and it was composed from the schedule the master compiles."""
    from orchestration.analysis import frozen

    parts, pairs, mats = integrator_and_gain(-3.0, 0.01)
    lifted = frozen.lift_parts(parts, pairs, mats, [1, 1], 0.01, scheme)
    assert_allclose(np.sort_complex(lifted.poles()), np.sort_complex(np.roots(poly)), atol=1e-12)
    assert lifted.schedule == plant_and_controller(scheme)
    assert lifted.schedule.describe(lifted.schedule.at(0).ops) == plant_and_controller(scheme).describe(
        plant_and_controller(scheme).at(0).ops)


def test_lift_reports_an_algebraic_loop():
    from orchestration.analysis import frozen
    from orchestration.check.linearization import Part

    part = Part("a", "G", 0, (0,), (0,), frozenset({"u"}), ("u",), ("y",))
    mats = {"a": (np.zeros((1, 0, 0)), np.zeros((1, 0, 1)), np.zeros((1, 1, 0)), 2.0 * np.ones((1, 1, 1)))}
    with pytest.raises(ValueError, match="algebraic loop between instances a"):
        frozen.lift_parts([part], (("a.y", "a.u"),), mats, [1], 0.01)
