"""Tests of the system description: TOML loading, validation and the integer-tick time grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orchestration.engine.errors import ConfigError
from orchestration.engine.system import (Connection, Instance, System, load_system, split_port, system_toml, tick_count,
                                  tick_time)

GOOD_TOML = """\
start_time = 0.5
stop_time = 2.5
output_interval = 0.01
scheme = "jacobi"

[instances.plant]
fmu = "fmus/Plant.fmu"
step = 0.001
[instances.plant.parameters]
m = 1.5
name = "robot"
enabled = true
n = 3

[instances.controller]
fmu = "/abs/Controller.fmu"
rate = 200.0

[[connections]]
source = "controller.y"
target = "plant.u"
"""


def write(tmp_path: Path, text: str, name: str = "system.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def make_system(**overrides) -> System:
    kwargs = dict(
        instances=(Instance("a", Path("a.fmu"), 0.001), Instance("b", Path("b.fmu"), 0.01)),
        connections=(Connection("a.y", "b.u"),),
        stop_time=1.0,
    )
    kwargs.update(overrides)
    return System(**kwargs)


def test_load_system_reads_every_field(tmp_path):
    system = load_system(write(tmp_path, GOOD_TOML))
    assert system.start_time == 0.5 and system.stop_time == 2.5
    assert system.output_interval == 0.01 and system.scheme == "jacobi"
    plant, controller = system.instances
    assert plant.name == "plant" and plant.fmu == tmp_path / "fmus" / "Plant.fmu"
    assert plant.step == 0.001
    assert dict(plant.parameters) == {"m": 1.5, "name": "robot", "enabled": True, "n": 3}
    assert controller.fmu == Path("/abs/Controller.fmu") and controller.step == pytest.approx(0.005, rel=1e-15)
    assert system.connections == (Connection("controller.y", "plant.u"),)
    grid = system.time_grid()
    assert grid.base_step == 0.001 and grid.n_ticks == 2000 and grid.output_every == 10
    assert grid.instance_ticks == (1, 5)


def test_toml_syntax_error_names_file_and_line(tmp_path):
    path = write(tmp_path, "start_time = 0.0\nstop_time = 1.0\n[instances.plant\nfmu = 'x.fmu'\n")
    with pytest.raises(ConfigError, match=r"system\.toml") as info:
        load_system(path)
    assert str(path) in str(info.value)
    assert "line 3" in str(info.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read system file"):
        load_system(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    ("instance_table", "match"),
    [
        ('fmu = "a.fmu"\nstep = 0.1\nrate = 10.0', "exactly one of step"),
        ('fmu = "a.fmu"', "exactly one of step"),
        ('step = 0.1', "needs fmu"),
        ('fmu = "a.fmu"\nstep = 0.1\nstpe = 3', r"unknown key\(s\) 'stpe'.*valid: fmu, step, rate, parameters"),
        ('fmu = "a.fmu"\nstep = -0.1', "must be > 0"),
        ('fmu = "a.fmu"\nrate = 0.0', "must be > 0"),
    ],
)
def test_bad_instance_tables(tmp_path, instance_table, match):
    path = write(tmp_path, f"stop_time = 1.0\n[instances.a]\n{instance_table}\n")
    with pytest.raises(ConfigError, match=match) as info:
        load_system(path)
    assert str(path) in str(info.value)


def test_unknown_top_level_key(tmp_path):
    path = write(tmp_path, 'stop_tme = 1.0\n[instances.a]\nfmu = "a.fmu"\nstep = 0.1\n')
    with pytest.raises(ConfigError, match="'stop_tme'.*valid: start_time, stop_time"):
        load_system(path)


def test_connection_needs_source_and_target(tmp_path):
    path = write(tmp_path, 'stop_time = 1.0\n[instances.a]\nfmu = "a.fmu"\nstep = 0.1\n[[connections]]\nsource = "a.y"\n')
    with pytest.raises(ConfigError, match="connection #1 needs both source and target"):
        load_system(path)


def test_unknown_instance_in_connection_lists_instances():
    with pytest.raises(ConfigError, match=r"unknown instance 'c' \(instances: a, b\)"):
        make_system(connections=(Connection("c.y", "b.u"),))
    with pytest.raises(ConfigError, match=r"connection target 'x.u': unknown instance 'x' \(instances: a, b\)"):
        make_system(connections=(Connection("a.y", "x.u"),))


def test_unknown_instance_in_outputs():
    with pytest.raises(ConfigError, match=r"output 'z.q': unknown instance 'z'"):
        make_system(outputs=("z.q",))


def test_duplicate_instance_names():
    with pytest.raises(ConfigError, match="duplicate instance names: a"):
        System(instances=(Instance("a", Path("a.fmu"), 0.1), Instance("a", Path("b.fmu"), 0.1)))


@pytest.mark.parametrize("step", [0.0, -1e-3, float("nan"), float("inf")])
def test_step_must_be_positive_and_finite(step):
    with pytest.raises(ConfigError, match="step of instance 'a'"):
        Instance("a", Path("a.fmu"), step)


@pytest.mark.parametrize("name", ["", "a.b", " a"])
def test_bad_instance_names(name):
    with pytest.raises(ConfigError, match="instance name"):
        Instance(name, Path("a.fmu"), 0.1)


def test_commensurate_steps_tick_at_their_greatest_common_divisor():
    instances = (Instance("fast", Path("a.fmu"), 0.001), Instance("slow", Path("b.fmu"), 0.0025))
    grid = System(instances=instances, stop_time=1.0, output_interval=0.01).time_grid()
    assert grid.base_step == 0.0005 and grid.instance_ticks == (2, 5)
    assert grid.n_ticks == 2000 and grid.output_every == 20


def test_steps_without_a_common_nanosecond_tick_are_refused_naming_them():
    instances = (Instance("fast", Path("a.fmu"), 0.001), Instance("odd", Path("b.fmu"), np.pi / 1000))
    with pytest.raises(ConfigError, match=r"step of instance 'fast' 0\.001, step of instance 'odd' 0\.00314.* "
                                          r"no common tick of at least 1e-09 s.*rates in whole Hz"):
        System(instances=instances, stop_time=1.0)


def test_output_interval_off_the_tick_names_valid_intervals():
    """300 Hz beside 700 Hz tick at 1/2100 s: 10 ms is 21 ticks; 1 ms is not a whole number of ticks."""
    instances = (Instance("a", Path("a.fmu"), 1 / 300), Instance("b", Path("b.fmu"), 1 / 700))
    assert System(instances=instances, stop_time=1.0, output_interval=0.01).time_grid().output_every == 21
    with pytest.raises(ConfigError, match=r"output_interval 0\.001 is incommensurate with the base step "
                                          r"0\.000476.* \(1/2100 s, the greatest common divisor of the steps\).* "
                                          r"e\.g\. 0\.0014285714285714286 \(3 ticks\) or 0\.01 \(21 ticks\)"):
        System(instances=instances, stop_time=1.0, output_interval=0.001)
    # the intervals the message names are accepted as typed
    for interval in (0.0014285714285714286, 0.01):
        System(instances=instances, stop_time=1.0, output_interval=interval).time_grid()


def test_explicit_base_step_must_divide_every_step():
    instances = (Instance("fast", Path("a.fmu"), 0.001), Instance("slow", Path("b.fmu"), 0.0025))
    with pytest.raises(ConfigError, match=r"step of instance 'slow' 0\.0025 is incommensurate with the base step 0\.001"):
        System(instances=instances, stop_time=1.0, base_step=0.001)
    assert System(instances=instances, stop_time=1.0, base_step=0.00025).time_grid().instance_ticks == (4, 10)


def test_explicit_base_step_larger_than_a_step_is_rejected():
    with pytest.raises(ConfigError, match="'a'.*incommensurate with the base step 0.01"):
        make_system(base_step=0.01)


def test_steps_within_relative_tolerance_are_accepted():
    # 0.1 / 0.001 is not exactly 100 in floating point; 3 * 0.1 is not exactly 0.3
    system = System(instances=(Instance("a", Path("a.fmu"), 0.001), Instance("b", Path("b.fmu"), 3 * 0.1)),
                    stop_time=0.3 * 7)
    assert system.time_grid().instance_ticks == (1, 300)
    assert system.time_grid().n_ticks == 2100


def test_span_and_output_interval_must_be_multiples_of_base_step():
    with pytest.raises(ConfigError, match=r"stop_time - start_time .* incommensurate with the base step 0\.001"):
        make_system(stop_time=1.0005)
    with pytest.raises(ConfigError, match=r"output_interval 0\.0015 is incommensurate with the base step 0\.001"):
        make_system(output_interval=0.0015)
    with pytest.raises(ConfigError, match="stop_time 0.0 must be greater than start_time 0.0"):
        make_system(stop_time=0.0)


def test_bad_scheme_and_bad_ports():
    with pytest.raises(ConfigError, match="scheme must be one of gauss_seidel, jacobi"):
        make_system(scheme="newton")
    with pytest.raises(ConfigError, match="not of the form 'instance.variable'"):
        Connection("a", "b.u")
    assert split_port("plant.body.x") == ("plant", "body.x")


def test_parameters_are_read_only():
    inst = Instance("a", Path("a.fmu"), 0.1, {"k": 1.0})
    with pytest.raises(TypeError):
        inst.parameters["k"] = 2.0  # type: ignore[index]
    with pytest.raises(ConfigError, match="parameter a.k must be a number, boolean or string"):
        Instance("a", Path("a.fmu"), 0.1, {"k": [1, 2]})


def test_tick_count():
    assert tick_count(0.3, 0.1, "x") == 3
    with pytest.raises(ConfigError, match="x 0.35 is incommensurate"):
        tick_count(0.35, 0.1, "x")


def test_tick_time_does_not_drift_over_ten_million_ticks():
    start, h, n = 0.25, 1e-4, 10**7
    k = np.arange(n + 1, dtype=np.int64)
    times = tick_time(start, h, k)
    np.testing.assert_array_equal(times, start + k.astype(np.float64) * h)
    assert times[-1] == start + n * h  # the scalar formula gives the same float
    assert tick_time(start, h, n) == times[-1]
    # the end point is within one rounding of the exact value; float accumulation is not
    assert abs(times[-1] - 1000.25) <= 2e-13
    accumulated = start
    for _ in range(10**6):
        accumulated += h
    assert abs(accumulated - 100.25) > 1e-10  # what the master avoids


def test_row_times_are_exact_and_end_at_stop_time():
    system = make_system(stop_time=1.0, output_interval=0.03)
    grid = system.time_grid()
    assert grid.n_rows == 35  # 0, 0.03, ..., 0.99, then 1.0
    times = grid.row_times()
    np.testing.assert_array_equal(times[:-1], 0.0 + np.arange(34) * 0.03)
    assert times[-1] == 1.0
    np.testing.assert_array_equal(grid.row_times(5), np.arange(5) * 0.03)


def test_system_toml_writes_what_load_system_reads(tmp_path):
    """Every field (types of parameters, a quoted key, outputs, base step) survives the round trip."""
    system = load_system(write(tmp_path, GOOD_TOML))
    system = System(instances=(*system.instances,
                               Instance("odd", tmp_path / "odd dir" / "Odd.fmu", 0.002, {"a.b": -1e-300, 's"q': "x\\y"})),
                    connections=system.connections, start_time=0.5, stop_time=2.5, output_interval=0.01,
                    base_step=0.001, scheme="jacobi", outputs=("plant.x", "odd.y"))
    again = load_system(write(tmp_path / "", system_toml(system), "again.toml"))
    assert again == system
    assert again.instance("plant").parameters == {"m": 1.5, "name": "robot", "enabled": True, "n": 3}
    assert isinstance(again.instance("plant").parameters["n"], int)
