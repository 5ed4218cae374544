"""Tests of the co-simulation master with small pythonfmu FMUs whose answers are known exactly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from orchestration.engine.errors import ConfigError, StepFailed
from orchestration.engine.master import CosimResult, run_system
from orchestration.results import read_result, write_result
from orchestration.engine.system import Connection, Instance, System, tick_time

pytestmark = pytest.mark.fmu


def inst(name: str, fmu: Path, step: float, **parameters) -> Instance:
    return Instance(name=name, fmu=fmu, step=step, parameters=parameters)


def conn(source: str, target: str) -> Connection:
    return Connection(source=source, target=target)


def run(instances, connections=(), **kwargs) -> CosimResult:
    return run_system(System(instances=tuple(instances), connections=tuple(connections), **kwargs))


def feedback_loop(tfmu, h: float, k: float, x0: float, scheme: str, stop: float) -> CosimResult:
    """Integrator x' = u closed by the gain u = k x, both at step h."""
    return run(
        [inst("plant", tfmu["integrator"], h, x0=x0), inst("ctrl", tfmu["gain"], h, k=k)],
        [conn("plant.x", "ctrl.u"), conn("ctrl.y", "plant.u")],
        stop_time=stop,
        scheme=scheme,
    )


# ----------------------------------------------------------------------------------------------------------------
# Coupling schemes


@pytest.mark.parametrize("h", [0.01, 0.004])
def test_gauss_seidel_sampled_loop_has_no_extra_delay(tfmu, h):
    k, x0, n = -3.0, 1.5, 100
    result = feedback_loop(tfmu, h, k, x0, "gauss_seidel", stop=n * h)
    assert result.success, result.message
    x = [x0]
    for _ in range(n):
        x.append(x[-1] + (k * x[-1]) * h)  # x_{j+1} = (1 + k h) x_j, in the FMU's own operation order
    x = np.array(x)
    np.testing.assert_allclose(result.frame["plant.x"], x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.frame["ctrl.y"], k * x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.frame["plant.x"], x0 * (1 + k * h) ** np.arange(n + 1), rtol=1e-12)
    assert result.steps == {"plant": n, "ctrl": n}
    assert list(result.frame.columns) == ["time", "plant.x", "ctrl.y"]


def test_jacobi_delays_every_connection_by_one_tick(tfmu):
    # Classic Jacobi (libcosim's fixed-step algorithm): at tick j every output is read, then every input is
    # set from that table, then all step. The gain's output read at tick j comes from the input it got at
    # tick j-1: ctrl.y(j) = k * x_{j-1}, and the plant steps with it: x_{j+1} = x_j + h k x_{j-1}, one step of
    # delay against Gauss-Seidel. Before the first step the initial values are made consistent through the
    # feedthrough graph, so ctrl.y(0) = k x_0.
    k, x0, h, n = -3.0, 1.5, 0.01, 100
    result = feedback_loop(tfmu, h, k, x0, "jacobi", stop=n * h)
    assert result.success, result.message
    x = {0: x0}
    y = {0: k * x0}
    for j in range(n):
        x[j + 1] = x[j] + y[j] * h
        y[j + 1] = k * x[j]
    np.testing.assert_allclose(result.frame["plant.x"], [x[j] for j in range(n + 1)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.frame["ctrl.y"], [y[j] for j in range(n + 1)], rtol=0, atol=1e-12)
    for j in range(1, n):
        assert x[j + 1] == pytest.approx(x[j] + k * h * x[j - 1], rel=1e-14)


def test_slow_instance_holds_its_inputs_and_outputs_between_its_steps(tfmu):
    # ramp (base step) -> slow counter (10 base steps) -> acc integrator (base step)
    h, n, m = 0.001, 100, 10
    result = run(
        [
            inst("ramp", tfmu["integrator"], h, x0=0.0, u=1.0),
            inst("slow", tfmu["counter"], m * h),
            inst("acc", tfmu["integrator"], h, x0=0.0),
        ],
        [conn("ramp.x", "slow.u"), conn("slow.u_seen", "acc.u")],
        stop_time=n * h,
        outputs=("ramp.x", "slow.u_seen", "slow.count", "slow.last_time", "slow.last_step", "acc.x"),
    )
    assert result.success, result.message
    ramp = [0.0]
    for _ in range(n):
        ramp.append(ramp[-1] + 1.0 * h)
    ticks = np.arange(n + 1)
    last_due = m * (ticks // m)  # the slow instance's outputs are those read at its last step start
    u_seen = np.array([ramp[j - m] if j >= m else 0.0 for j in last_due])
    acc = [0.0]
    for j in range(n):
        acc.append(acc[-1] + u_seen[j] * h)  # acc sees the held slow output at every base step
    frame = result.frame
    np.testing.assert_array_equal(frame["ramp.x"], ramp)
    np.testing.assert_array_equal(frame["slow.u_seen"], u_seen)
    np.testing.assert_array_equal(frame["slow.count"], ticks // m)
    np.testing.assert_array_equal(
        frame["slow.last_time"], np.where(ticks >= m, tick_time(0.0, h, last_due - m), -1.0)
    )
    np.testing.assert_array_equal(frame["slow.last_step"], np.where(ticks >= m, m * h, 0.0))
    np.testing.assert_allclose(frame["acc.x"], acc, rtol=0, atol=1e-15)
    assert result.steps == {"ramp": n, "slow": n // m, "acc": n}


def test_80_hz_beside_1_khz_steps_every_25_ticks_of_half_a_millisecond(tfmu):
    """Steps 12.5 ms and 1 ms tick at their greatest common divisor, 0.5 ms: 25 and 2 ticks per step."""
    result = run([inst("ctrl", tfmu["counter"], 1 / 80), inst("plant", tfmu["integrator"], 1 / 1000, x0=0.0, u=1.0)],
                 [conn("plant.x", "ctrl.u")], stop_time=0.1, outputs=("ctrl.count", "ctrl.last_time",
                                                                      "ctrl.last_step", "ctrl.u_seen", "plant.x"))
    assert result.success, result.message
    assert result.base_step == 0.0005 and result.steps == {"ctrl": 8, "plant": 100}
    frame = result.frame
    k = np.arange(201)
    np.testing.assert_array_equal(frame["time"], tick_time(0.0, 0.0005, k))
    count = frame["ctrl.count"].to_numpy()
    changes = k[1:][np.diff(count) != 0]
    np.testing.assert_array_equal(changes, 25 * np.arange(1, 9))        # its outputs change every 25 ticks
    np.testing.assert_array_equal(count, np.minimum(k // 25, 8))
    started = np.unique(frame["ctrl.last_time"].to_numpy()[25:])
    np.testing.assert_array_equal(started, tick_time(0.0, 0.0005, 25 * np.arange(8)))
    assert set(frame["ctrl.last_step"].iloc[25:]) == {0.0125}
    # it samples the 1 kHz ramp x = t, held between the plant's steps: at 12.5 ms it sees x(12 ms)
    np.testing.assert_allclose(np.unique(frame["ctrl.u_seen"].iloc[25:]), 0.001 * np.floor(12.5 * np.arange(8)),
                               atol=1e-12)


def test_last_step_of_a_slow_instance_ends_at_stop_time(tfmu):
    h = 0.001
    result = run([inst("fast", tfmu["counter"], h), inst("slow", tfmu["counter"], 10 * h)], stop_time=25 * h)
    assert result.success, result.message
    assert result.steps == {"fast": 25, "slow": 3}
    final = result.frame.iloc[-1]
    assert final["time"] == 25 * h
    assert final["slow.count"] == 3 and final["slow.last_step"] == (25 - 20) * h
    assert final["slow.last_time"] == tick_time(0.0, h, 20)
    assert final["fast.count"] == 25 and final["fast.last_step"] == h


def test_time_column_is_exact_over_a_long_run(tfmu):
    h, n, every = 1e-4, 20_000, 10
    result = run([inst("c", tfmu["counter"], h)], start_time=0.5, stop_time=0.5 + n * h, output_interval=every * h,
                 outputs=("c.count", "c.last_time"))
    assert result.success, result.message
    rows = np.arange(n // every + 1)
    np.testing.assert_array_equal(result.frame["time"].to_numpy(), 0.5 + rows * (every * h))
    np.testing.assert_array_equal(result.frame["c.count"], every * rows)
    # the FMU saw the integer-tick communication points t_k = start + k h
    np.testing.assert_array_equal(result.frame["c.last_time"].iloc[1:], tick_time(0.5, h, every * rows[1:] - 1))
    assert result.steps == {"c": n}


def test_long_schedule_period_is_not_tabulated(tfmu):
    # lcm(257, 263) = 67591 ticks exceeds the tabulated period: the due set is computed tick by tick
    h = 0.001
    result = run([inst("a", tfmu["counter"], 257 * h), inst("b", tfmu["counter"], 263 * h)], base_step=h,
                 stop_time=600 * h, output_interval=100 * h)
    assert result.success, result.message
    assert result.steps == {"a": 3, "b": 3}
    final = result.frame.iloc[-1]
    assert final["a.last_time"] == tick_time(0.0, h, 514) and final["a.last_step"] == (600 - 514) * h
    assert final["b.last_time"] == tick_time(0.0, h, 526) and final["b.last_step"] == (600 - 526) * h
    # a slow instance's outputs are read when it is next due (257, 514) and at stop time
    np.testing.assert_array_equal(result.frame["a.count"], [0, 0, 0, 1, 1, 1, 3])


def test_integer_and_boolean_connections(tfmu):
    n = 20
    result = run(
        [inst("c1", tfmu["counter"], 0.01), inst("c2", tfmu["counter"], 0.01)],
        [conn("c1.count", "c2.n_in"), conn("c1.odd", "c2.b_in")],
        stop_time=n * 0.01,
        outputs=("c1.count", "c1.odd", "c2.n_seen"),
    )
    assert result.success, result.message
    k = np.arange(n + 1)
    frame = result.frame
    assert frame["c1.count"].dtype == np.int64 and frame["c1.odd"].dtype == bool
    np.testing.assert_array_equal(frame["c1.odd"], k % 2 == 1)
    # sequential Gauss-Seidel: c1 (one-tick step, no feedthrough) steps first and c2 sees its newest outputs
    np.testing.assert_array_equal(frame["c2.n_seen"], np.where(k >= 1, k + k % 2, 0))


def test_runs_are_identical(tfmu):
    first = feedback_loop(tfmu, 0.01, -2.0, 1.0, "gauss_seidel", stop=0.5)
    second = feedback_loop(tfmu, 0.01, -2.0, 1.0, "gauss_seidel", stop=0.5)
    assert first.frame.equals(second.frame)


def test_two_instances_of_one_fmu_do_not_share_state(tfmu):
    h, n = 0.01, 50
    result = run([inst("a", tfmu["integrator"], h, x0=0.0, u=1.0), inst("b", tfmu["integrator"], h, x0=10.0, u=-2.0)],
                 stop_time=n * h)
    assert result.success, result.message
    a, b = [0.0], [10.0]
    for _ in range(n):
        a.append(a[-1] + 1.0 * h)
        b.append(b[-1] + -2.0 * h)
    np.testing.assert_array_equal(result.frame["a.x"], a)
    np.testing.assert_array_equal(result.frame["b.x"], b)


def test_result_statistics_and_metadata(tfmu):
    result = feedback_loop(tfmu, 0.001, -1.0, 1.0, "gauss_seidel", stop=0.2)
    assert result.success and result.status == "ok" and result.message == "" and result.error is None
    assert 0.0 < result.fmu_seconds <= result.wall_seconds
    assert 0.0 <= result.overhead < 1.0 and result.setup_seconds > 0.0
    assert result.base_step == 0.001
    assert set(result.fmus) == {"plant", "ctrl"} and result.fmus["plant"]["guid"]
    assert result.check() is result


def test_fmu_timing_is_optional_and_changes_no_value(tfmu):
    """``timing=False`` skips the clock around every FMU call: the same frame and steps, no FMU seconds."""
    system = System(instances=(Instance("plant", tfmu["integrator"], 0.001, {"x0": 1.0}),
                               Instance("ctrl", tfmu["gain"], 0.002, {"k": -1.0})),
                    connections=(Connection("plant.x", "ctrl.u"), Connection("ctrl.y", "plant.u")),
                    stop_time=0.2, output_interval=0.01)
    timed, untimed = run_system(system), run_system(system, timing=False)
    assert timed.success and untimed.success and timed.steps == untimed.steps
    assert timed.frame.equals(untimed.frame)
    assert timed.fmu_seconds > 0.0 and np.isnan(untimed.fmu_seconds) and np.isnan(untimed.overhead)
    assert untimed.wall_seconds > 0.0


def test_progress_bar_runs(tfmu, capsys):
    result = run_system(
        System(instances=(inst("c", tfmu["counter"], 0.001),), stop_time=0.5), progress=True
    )
    assert result.success


# ----------------------------------------------------------------------------------------------------------------
# Validation


def test_unknown_variable_lists_valid_names(tfmu):
    with pytest.raises(ConfigError, match=r"'plant\.xx': instance 'plant' has no variable 'xx' \(outputs: x\)"):
        feedback_loop_with(tfmu, [conn("plant.xx", "ctrl.u")])
    with pytest.raises(ConfigError, match=r"'ctrl\.v': instance 'ctrl' has no variable 'v' \(inputs: u\)"):
        feedback_loop_with(tfmu, [conn("plant.x", "ctrl.v")])


def test_connection_direction_is_checked(tfmu):
    with pytest.raises(ConfigError, match=r"connection source 'plant\.u' is not an output.*outputs of 'plant': x"):
        feedback_loop_with(tfmu, [conn("plant.u", "ctrl.u")])
    with pytest.raises(ConfigError, match=r"connection target 'ctrl\.y' is not an input.*inputs of 'ctrl': u"):
        feedback_loop_with(tfmu, [conn("plant.x", "ctrl.y")])


def feedback_loop_with(tfmu, connections, **plant_parameters) -> CosimResult:
    return run([inst("plant", tfmu["integrator"], 0.01, **plant_parameters), inst("ctrl", tfmu["gain"], 0.01)],
               connections, stop_time=0.1)


def test_unknown_parameter_lists_parameter_names(tfmu):
    with pytest.raises(ConfigError, match=r"unknown parameter plant\.m \(parameters of 'plant': u, x0\)"):
        feedback_loop_with(tfmu, [], m=1.0)
    with pytest.raises(ConfigError, match=r"parameter plant\.x0 is of type Real, got 'one'"):
        feedback_loop_with(tfmu, [], x0="one")
    with pytest.raises(ConfigError, match=r"parameter plant\.x: causality output, it cannot be set before "
                                          r"initialization: it has no start value \(settable: u, x0\)"):
        feedback_loop_with(tfmu, [], x=1.0)  # an output without start value cannot be set: said why


def test_type_mismatch(tfmu):
    with pytest.raises(ConfigError, match=r"c\.count -> plant\.u joins mismatched types Integer and Real"):
        run([inst("c", tfmu["counter"], 0.01), inst("plant", tfmu["integrator"], 0.01)], [conn("c.count", "plant.u")])


def test_unit_mismatch(tfmu, patch_fmu_xml, tmp_path):
    metres = patch_fmu_xml(tfmu["integrator"], tmp_path / "m" / "I.fmu", {"x": ()}, units={"x": "m", "u": "m/s"})
    radians = patch_fmu_xml(tfmu["gain"], tmp_path / "rad" / "G.fmu", {"y": ("u",)}, units={"u": "rad", "y": "m/s"})
    instances = [inst("plant", metres, 0.01), inst("ctrl", radians, 0.01)]
    with pytest.raises(ConfigError, match=r"plant\.x -> ctrl\.u joins mismatched units 'm' and 'rad'"):
        run(instances, [conn("plant.x", "ctrl.u")])
    # equal units, or a unit on one side only, are accepted
    result = run(instances, [conn("ctrl.y", "plant.u")], stop_time=0.02)
    assert result.success, result.message
    result = run([inst("plant", metres, 0.01), inst("ctrl", tfmu["gain"], 0.01)], [conn("plant.x", "ctrl.u")],
                 stop_time=0.02)
    assert result.success, result.message


def test_input_connected_twice(tfmu):
    with pytest.raises(ConfigError, match=r"input ctrl\.u is connected twice: from plant\.x and other\.x"):
        run([inst("plant", tfmu["integrator"], 0.01), inst("other", tfmu["integrator"], 0.01),
             inst("ctrl", tfmu["gain"], 0.01)],
            [conn("plant.x", "ctrl.u"), conn("other.x", "ctrl.u")])


def test_algebraic_loop_names_its_instances(tfmu):
    with pytest.raises(ConfigError, match=r"algebraic loop between instances g1, g2.*g1\.y -> g2\.u.*g2\.y -> g1\.u"):
        run([inst("plant", tfmu["integrator"], 0.01), inst("g1", tfmu["gain"], 0.01), inst("g2", tfmu["gain"], 0.01)],
            [conn("g1.y", "g2.u"), conn("g2.y", "g1.u"), conn("g2.y", "plant.u")])


def test_missing_dependencies_mean_feedthrough_from_all_inputs(tfmu, tfmu_raw_gain):
    # pythonfmu writes no `dependencies`: FMI 2.0 then says the output may depend on every input
    with pytest.raises(ConfigError, match="algebraic loop between instances g"):
        run([inst("g", tfmu_raw_gain, 0.01)], [conn("g.y", "g.u")])
    # ... which still gives a delay-free chain in Gauss-Seidel order: plant -> g1 -> g2 -> back to plant
    h, k = 0.01, -0.5
    result = run(
        [inst("plant", tfmu["integrator"], h), inst("g2", tfmu_raw_gain, h, k=2.0), inst("g1", tfmu_raw_gain, h, k=k)],
        [conn("plant.x", "g1.u"), conn("g1.y", "g2.u"), conn("g2.y", "plant.u")],
        stop_time=10 * h,
    )
    assert result.success, result.message
    x = [1.0]
    for _ in range(10):
        x.append(x[-1] + 2.0 * (k * x[-1]) * h)
    np.testing.assert_allclose(result.frame["plant.x"], x, rtol=0, atol=1e-14)


def test_missing_fmu_file(tmp_path):
    with pytest.raises(ConfigError, match="instance 'a': FMU file .*nope.fmu does not exist"):
        run([inst("a", tmp_path / "nope.fmu", 0.1)])


def test_unknown_output_to_record(tfmu):
    with pytest.raises(ConfigError, match=r"output 'c\.zz': instance 'c' has no variable 'zz' \(outputs: count, "):
        run([inst("c", tfmu["counter"], 0.1)], outputs=("c.zz",))


def test_selected_outputs_only(tfmu):
    result = run([inst("c", tfmu["counter"], 0.1), inst("i", tfmu["integrator"], 0.1)], stop_time=0.3,
                 outputs=("i.x", "c.u_seen", "c.count"))
    assert list(result.frame.columns) == ["time", "c.count", "c.u_seen", "i.x"]


# ----------------------------------------------------------------------------------------------------------------
# Failures


def failing_run(tfmu, mode: int, h: float = 0.01, stop: float = 0.1, on_message=None) -> CosimResult:
    system = System(
        instances=(inst("plant", tfmu["integrator"], h, u=1.0, x0=0.0),
                   inst("f", tfmu["failer"], h, mode=mode, fail_time=0.05)),
        stop_time=stop,
    )
    return run_system(system, on_message=on_message)


def test_discard_stops_the_run_and_keeps_the_rows(tfmu):
    received = []
    result = failing_run(tfmu, 1, on_message=lambda *m: received.append(m))
    assert not result.success and result.status == "discard"
    assert result.message.startswith("instance f at t=0.05: doStep(t=0.05, h=0.01) returned discard")
    assert "giving up at t=0.05" in result.message
    assert received == [("f", "error", "giving up at t=0.05")] and result.messages == received
    np.testing.assert_array_equal(result.frame["time"], np.arange(6) * 0.01)  # rows up to the failing tick
    np.testing.assert_array_equal(result.frame["f.y"], [0.0, 0.01, 0.02, 0.03, 0.04, 0.05])
    assert result.steps == {"plant": 6, "f": 5}
    with pytest.raises(StepFailed, match="instance f at t=0.05") as info:
        result.check()
    assert (info.value.instance, info.value.time, info.value.status) == ("f", 0.05, "discard")


def test_exception_in_an_fmu_is_fatal(tfmu):
    result = failing_run(tfmu, 2)
    assert not result.success and result.status == "fatal"
    assert result.message.startswith("instance f at t=0.05: doStep(t=0.05, h=0.01) returned fatal")
    assert "boom at t=0.05" in result.message and "\n" not in result.message
    assert len(result.frame) == 6


def test_nan_output_stops_the_run(tfmu):
    result = failing_run(tfmu, 3)
    assert not result.success and result.status == "nan"
    assert result.message == "instance f at t=0.06: output y is nan"
    assert len(result.frame) == 6 and np.isfinite(result.frame["f.y"]).all()  # the NaN row is not recorded


def test_parameter_rejected_at_initialization_reaches_the_user(tfmu):
    result = run([inst("plant", tfmu["integrator"], 0.01), inst("f", tfmu["failer"], 0.01, min_level=-1.0)])
    assert not result.success and result.status in ("error", "fatal")
    assert result.message.startswith(f"instance f at t=0: exitInitializationMode returned {result.status}")
    assert "min_level must be >= 0, got -1.0" in result.message
    assert len(result.frame) == 0 and list(result.frame.columns) == ["time", "plant.x", "f.y"]
    assert ("f", "error", "min_level must be >= 0, got -1.0") in result.messages


def test_ctrl_c_stops_the_run_cleanly(tfmu):
    result = failing_run(tfmu, 4, h=0.001, stop=1.0)  # the FMU sends SIGINT to this process at t = 0.05
    assert not result.success and result.status == "interrupted"
    assert result.message.startswith("interrupted by the user at t=")
    assert 50 < len(result.frame) < 1001
    # the run after it is unaffected
    assert feedback_loop(tfmu, 0.01, -1.0, 1.0, "gauss_seidel", stop=0.05).success


def test_partial_result_is_written_with_its_status(tfmu, tmp_path):
    result = failing_run(tfmu, 1)
    csv_path, json_path = write_result(result, tmp_path / "out" / "run.csv", {"scenario": "failing", "seed": 1})
    assert json_path == tmp_path / "out" / "run.json"
    frame = read_result(csv_path)
    pd.testing.assert_frame_equal(frame, result.frame)
    info = json.loads(json_path.read_text())
    assert info["scenario"] == "failing" and info["status"] == "discard" and info["success"] is False
    assert info["message"] == result.message and info["rows"] == 6
    assert info["steps"] == {"plant": 6, "f": 5}
    assert info["messages"] == [["f", "error", "giving up at t=0.05"]]
    assert set(info["versions"]) >= {"numpy", "pandas", "fmpy", "pythonfmu"} and info["versions"]["fmpy"]
    assert info["fmus"]["f"]["guid"] == result.fmus["f"]["guid"] and "version" in info["fmus"]["f"]
    assert sorted(p.name for p in csv_path.parent.iterdir()) == ["run.csv", "run.json"]  # no temporary left


def test_results_round_trip_exactly_and_replace_old_files(tfmu, tmp_path):
    result = feedback_loop(tfmu, 0.001, -3.3, 1.0 / 3.0, "gauss_seidel", stop=0.05)
    path = tmp_path / "run.csv"
    path.write_text("old,content\n")
    write_result(result, path, {})
    frame = read_result(path)
    assert frame.equals(result.frame)
    assert path.read_text().splitlines()[0] == "time,plant.x,ctrl.y"


def test_a_long_hyperperiod_skips_the_idle_ticks_bit_for_bit(ssmr_fmu_dir, monkeypatch):
    """79 Hz beside 1 kHz ticks at 1/79000 s and repeats every 79000 ticks: the loop visits only the ticks where
    an instance is due or a row is recorded (`master._busy_ticks`). The result equals the tick-by-tick loop's
    (forced here with the plan table of a short hyperperiod turned off) bit for bit."""
    from orchestration.engine import master as M
    from orchestration.scenarios import build_system, load_scenario
    system, _ = build_system(load_scenario("paper-tracking-2"), level="kinematic", rates={"kinematic": 79.0},
                             stop_time=2.0, output_interval=0.01, fmu_dir=ssmr_fmu_dir)
    fast = M.run_system(system)
    calls = []
    real = M._busy_ticks
    monkeypatch.setattr(M, "_busy_ticks", lambda a, b, *rest: calls.append((a, b)) or list(range(a, b)))
    slow = M.run_system(system)
    assert calls and fast.success and slow.success and fast.steps == slow.steps
    assert fast.frame.equals(slow.frame)
    assert real(0, 200, (79, 1000), 790) == [0, 79, 158]
    assert real(9_954, 10_000, (79, 1000), 790) == [9_954]
