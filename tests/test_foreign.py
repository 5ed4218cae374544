"""FMI semantics that FMUs from outside the project rely on, with the project's own test FMUs.

Per-variable loops (two cross-wired feedthroughs whose instances form a cycle and whose variables do not), an
FMU that ends the simulation itself, `--set` of every type and every settable variable, stop time from the
DefaultExperiment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orchestration.engine.errors import ConfigError
from orchestration.engine.master import run_system
from orchestration.engine.schedule import AlgebraicLoopError
from orchestration.engine.system import Connection, Instance, System

pytestmark = pytest.mark.fmu

H = 0.1


def cross_system(fmu: Path, scheme: str, stop: float = 1.0) -> System:
    """``a.y1 -> b.u1``, ``b.y2 -> a.u2``: ``b.x' = a.u1 + k (b.x + b.u2)`` with a.u1 = 1, k = -1."""
    return System(
        instances=(Instance("a", fmu, H, {"u1": 1.0, "k": -1.0}), Instance("b", fmu, H, {"x0": 0.25})),
        connections=(Connection("a.y1", "b.u1"), Connection("b.y2", "a.u2")),
        stop_time=stop, scheme=scheme,
    )


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_a_cycle_of_instances_that_is_no_cycle_of_variables_runs(tfmu_foreign, scheme):
    result = run_system(cross_system(tfmu_foreign["cross"], scheme))
    assert result.success, result.message
    x, y1 = result.frame["b.y2"].to_numpy(), result.frame["a.y1"].to_numpy()  # b.u2 = 0: y2 = x
    assert y1[0] == 1.0 - x[0] == 0.75   # initial values resolved variable by variable, under both schemes
    if scheme == "gauss_seidel":          # no delay: a.y1 at t_k from b.y2 of t_k
        expected = [0.25]
        for _ in range(10):
            expected.append(expected[-1] + H * (1.0 + -1.0 * expected[-1]))
        np.testing.assert_array_equal(x, expected)
        np.testing.assert_array_equal(y1, 1.0 + -1.0 * x)
    else:                                 # one step of delay through the feedthrough a (read before set)
        np.testing.assert_array_equal(y1[1:], 1.0 + -1.0 * x[:-1])
        np.testing.assert_array_equal(x[1:], x[:-1] + H * y1[:-1])


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_a_cycle_of_variables_is_refused_naming_the_variables(tfmu_foreign, scheme):
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop between instances a, b: the variables "
                                                 r"a\.y1 -> b\.u1 -> b\.y2 -> a\.u2 -> a\.y1 form a cycle"):
        run_system(cross_system(tfmu_foreign["cross_loop"], scheme))


# ----------------------------------------------------------------------------------------------------------------
# An FMU that ends the simulation itself


def ender_system(tfmu, tfmu_foreign, output_interval=None, **ender) -> System:
    return System(instances=(Instance("plant", tfmu["integrator"], 0.01, {"u": 1.0, "x0": 0.0}),
                             Instance("e", tfmu_foreign["ender"], 0.01, {"end_time": 0.05, **ender})),
                  stop_time=0.1, output_interval=output_interval)


def test_an_fmu_that_ends_the_simulation_ends_the_run_as_a_success(tfmu, tfmu_foreign):
    result = run_system(ender_system(tfmu, tfmu_foreign))
    assert result.success and result.status == "ended_by_fmu" and result.error is None
    assert result.message == ("instance e ended the simulation at t=0.05 (doStep returned discard and "
                              "fmi2Terminated is true): reached the end at t=0.05")
    np.testing.assert_array_equal(result.frame["time"], np.arange(6) * 0.01)   # the row at t = 0.05 kept
    np.testing.assert_array_equal(result.frame["e.y"], np.arange(6) * 0.01)
    assert result.check() is result


def test_the_row_at_the_end_is_kept_off_the_output_grid(tfmu, tfmu_foreign):
    """Rows every 0.02 s; the FMU ends at 0.05: the last row is at 0.05, with the values of that time (the
    integrator, stepped before the ender in the tick and read after its step, is not at 0.06)."""
    result = run_system(ender_system(tfmu, tfmu_foreign, output_interval=0.02))
    assert result.status == "ended_by_fmu"
    np.testing.assert_allclose(result.frame["time"], [0.0, 0.02, 0.04, 0.05], rtol=0, atol=1e-15)
    np.testing.assert_allclose(result.frame["plant.x"], [0.0, 0.02, 0.04, 0.05], rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.frame["e.y"], [0.0, 0.02, 0.04, 0.05], rtol=0, atol=1e-15)


@pytest.mark.parametrize("step, interval", [(0.2, 0.2), (0.4, 0.4), (1.0, 1.0), (0.2, 0.6)])
def test_the_stair_ends_at_9_s_with_counter_10(tfmu_stair, step, interval):
    """The Stair FMU (tests/fmu_sources/tfmu_stair.c, as the Reference FMUs' Stair): counter = 1 at t = 0, one
    more at every whole second, and when it reaches 10, at t = 9 s, the FMU ends the simulation: doStep returns
    fmi2Discard, fmi2Terminated is true and fmi2LastSuccessfulTime is 9. Run to 10 s, the rows are those of the
    output grid before 9 s, each with counter floor(t) + 1, then one last row at t = 9.0 exactly with counter 10,
    read after the discard at the time the FMU says it got to (FMI 2.0 section 4.2.3): on the output grid
    (interval 0.2, 1, 0.6) or off it (0.4: 8.8, then 9.0, not 9.2); the run is a success, status ended_by_fmu.
    Before the master asked fmi2GetRealStatus, the last row was the one at the start of the discarded step
    (8.8, counter 9; with 1 s steps t = 8)."""
    import math

    system = System(instances=(Instance("s", tfmu_stair, step),), stop_time=10.0, output_interval=interval)
    result = run_system(system)
    assert result.success and result.status == "ended_by_fmu", result.message
    assert "instance s ended the simulation at t=9 " in result.message
    before = [k * interval for k in range(round(9.0 / interval + 0.5)) if k * interval < 9.0 - 1e-9]
    expected_time = [*before, 9.0]
    np.testing.assert_allclose(result.frame["time"], expected_time, rtol=0, atol=1e-12)
    assert result.frame["time"].iloc[-1] == 9.0
    assert list(result.frame["s.counter"]) == [math.floor(t + 1e-9) + 1 for t in expected_time]
    assert result.frame["s.counter"].iloc[-1] == 10
    np.testing.assert_allclose(result.frame["s.t"], expected_time, rtol=0, atol=1e-12)   # its internal time
    if interval == step:   # the same rows as fmpy.simulate_fmu with that step (times to 1e-12: fmpy sums them)
        import fmpy
        theirs = fmpy.simulate_fmu(str(tfmu_stair), stop_time=10.0, output_interval=step)
        np.testing.assert_allclose(result.frame["time"], theirs["time"], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(result.frame["s.counter"], theirs["counter"])


def test_the_last_row_holds_the_other_instances_at_the_tick(tfmu, tfmu_stair):
    """Beside the counter, an integrator stepped (and read) before it in the tick of 8.8: the row at 9 s has
    the integrator's value of 8.8, as the row at 8.8 (held between its steps), not its value after its step."""
    system = System(instances=(Instance("plant", tfmu["integrator"], 0.4, {"u": 1.0, "x0": 0.0}),
                               Instance("s", tfmu_stair, 0.4)), stop_time=10.0, output_interval=0.4)
    frame = run_system(system).frame
    assert list(frame["time"].iloc[-2:]) == [pytest.approx(8.8), 9.0] and list(frame["s.counter"].iloc[-2:]) == [9, 10]
    assert frame["plant.x"].iloc[-1] == frame["plant.x"].iloc[-2] == pytest.approx(8.8)


def test_a_discard_with_an_error_logged_stays_a_failure(tfmu, tfmu_foreign):
    result = run_system(ender_system(tfmu, tfmu_foreign, as_error=True))
    assert not result.success and result.status == "discard"
    assert result.message.startswith("instance e at t=0.05: doStep(t=0.05, h=0.01) returned discard")


def test_a_discard_without_terminated_stays_a_failure(tfmu, tfmu_foreign, monkeypatch):
    """fmi2GetBooleanStatus(fmi2Terminated) false (pythonfmu always pairs a discard with true: answered here)."""
    from orchestration.engine import master

    monkeypatch.setattr(master._Runner, "terminated", lambda self, ii: False if self.log.names[ii] == "e" else True)
    result = run_system(ender_system(tfmu, tfmu_foreign))
    assert not result.success and result.status == "discard" and len(result.frame) == 6


def test_cli_ended_by_fmu_exits_0_with_a_note_and_the_sidecar_status(tfmu, tfmu_foreign, tmp_path, capsys):
    from orchestration.cli import main
    from orchestration.engine.system import system_toml

    path = tmp_path / "ender.toml"
    path.write_text(system_toml(ender_system(tfmu, tfmu_foreign)))
    assert main(["run", str(path), "--out", str(tmp_path / "r.csv"), "--no-plot"]) == 0
    err = capsys.readouterr().err
    assert "note: instance e ended the simulation at t=0.05" in err and "6 rows up to then are kept" in err
    side = json.loads((tmp_path / "r.json").read_text())
    assert side["status"] == "ended_by_fmu" and side["success"] is True and side["rows"] == 6


# ----------------------------------------------------------------------------------------------------------------
# --set: every variable a master may set before initialization, typed by the model description


def types_file(tfmu_foreign, tmp_path: Path, stop_time: str = "stop_time = 0.2\n") -> Path:
    path = tmp_path / "types.toml"
    path.write_text(f'{stop_time}[instances.ft]\nfmu = "{tfmu_foreign["types"]}"\nstep = 0.1\n')
    return path


def run_cli(args: list[str], capsys) -> tuple[int, str]:
    from orchestration.cli import main
    code = main(args)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("assignment, column, expected", [
    ("ft.x=2", "ft.x_out", 2.0),                 # a local state with a start value (initial exact)
    ("ft.s_in=123", "ft.s_len", 3),              # a String input: the text as it is, not a number
    ("ft.s_in=0123", "ft.s_len", 4),
    ("ft.label=hello world", "ft.label_len", 11),
    ("ft.mode=fast", "ft.mode_out", 2),          # an Enumeration by item name ...
    ("ft.e_in=2", "ft.e_out", 2),                # ... or by its integer
    ("ft.flag=1", "ft.b_out", True),             # a Boolean as 1/0 ...
    ("ft.b_in=true", "ft.b_out", True),          # ... or true/false
])
def test_set_takes_every_settable_variable_typed_by_the_model(tfmu_foreign, tmp_path, capsys, assignment, column,
                                                              expected):
    out = tmp_path / "r.csv"
    code, err = run_cli(["run", str(types_file(tfmu_foreign, tmp_path)), "--set", assignment, "--out", str(out),
                         "--no-plot", "--quiet"], capsys)
    assert code == 0, err
    side = json.loads(out.with_suffix(".json").read_text())
    frame = __import__("pandas").read_csv(out)
    assert frame.loc[0, column] == expected
    inst, _, rest = assignment.partition(".")
    name, _, text = rest.partition("=")
    assert side["parameters"]["ft"][name] == (text if name in ("s_in", "label") else expected)


@pytest.mark.parametrize("assignment, message", [
    ("ft.x_out=1", r"--set ft\.x_out=1: ft\.x_out has causality output and cannot be set before initialization: "
                   r"it has no start value"),
    ("ft.mode=medium", r"--set ft\.mode=medium: ft\.mode is an Enumeration \(Speed\): got 'medium'; give one of its "
                       r"items slow \(1\), fast \(2\) or its integer"),
    ("ft.mode=3", r"ft\.mode is an Enumeration \(Speed\): 3 is none of its items slow \(1\), fast \(2\)"),
    ("ft.flag=yes", r"--set ft\.flag=yes: ft\.flag is of type Boolean, got 'yes'; give true, false, 1 or 0"),
    ("ft.gain=abc", r"ft\.gain is of type Real, got 'abc'; give a number"),
    ("ft.nosuch=1", r"has no variable 'nosuch'; variables it can be given: .*b_in"),
])
def test_set_refusals_name_the_variable_its_causality_and_why(tfmu_foreign, tmp_path, capsys, assignment, message):
    import re
    code, err = run_cli(["run", str(types_file(tfmu_foreign, tmp_path)), "--set", assignment,
                         "--out", str(tmp_path / "r.csv"), "--no-plot"], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and re.search(message, lines[0]), err


# ----------------------------------------------------------------------------------------------------------------
# stop_time from the FMUs' DefaultExperiment


def test_stop_time_comes_from_the_default_experiment_when_the_file_has_none(tfmu_foreign, tmp_path, capsys):
    from orchestration.runspec import RunOptions, resolve_run

    path = types_file(tfmu_foreign, tmp_path, stop_time="")
    assert resolve_run(path, RunOptions()).system.stop_time == 0.3          # DefaultExperiment stopTime="0.3"
    assert resolve_run(path, RunOptions(stop_time=0.5)).system.stop_time == 0.5
    code, err = run_cli(["run", str(path), "--out", str(tmp_path / "r.csv"), "--no-plot"], capsys)
    assert code == 0 and "stop 0.3 s" in err
    assert len(__import__("pandas").read_csv(tmp_path / "r.csv")) == 4


def test_default_experiments_that_disagree_are_refused_naming_them(tfmu, tfmu_foreign, tmp_path, capsys,
                                                                   patch_fmu_xml):
    import zipfile
    other = tmp_path / "TypesLong.fmu"
    with zipfile.ZipFile(tfmu_foreign["types"]) as zin, zipfile.ZipFile(other, "w") as zout:
        for name in zin.namelist():
            data = zin.read(name)
            if name == "modelDescription.xml":
                data = data.replace(b'stopTime="0.3"', b'stopTime="2.0"')
            zout.writestr(name, data)
    path = tmp_path / "two.toml"
    path.write_text(f'[instances.a]\nfmu = "{tfmu_foreign["types"]}"\nstep = 0.1\n'
                    f'[instances.b]\nfmu = "{other}"\nstep = 0.1\n'
                    f'[instances.c]\nfmu = "{tfmu["integrator"]}"\nstep = 0.1\n')
    code, err = run_cli(["run", str(path), "--out", str(tmp_path / "r.csv"), "--no-plot"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert ("no stop_time in the file, and the FMUs' DefaultExperiment stop times differ (a 0.3 s, b 2 s); set "
            "stop_time in the file or give --stop-time") in err
    assert run_cli(["run", str(path), "--stop-time", "0.2", "--out", str(tmp_path / "r.csv"), "--no-plot"],
                   capsys)[0] == 0


# ----------------------------------------------------------------------------------------------------------------
# SSP export of every FMI 2.0 type and of unconnected inputs


def test_ssp_export_of_every_type_and_unconnected_inputs(tfmu_foreign, tmp_path):
    import zipfile

    import fmpy
    from fmpy.ssp.ssd import read_ssd
    from lxml import etree

    from orchestration.export.ssp import export_ssp

    fmu = tfmu_foreign["types"]
    system = System(instances=(Instance("ft", fmu, 0.1, {"gain": 2.0, "label": "123", "mode": "fast", "flag": 1,
                                                         "e_in": 2, "b_in": True, "s_in": "text"}),
                               Instance("g", fmu, 0.1)), stop_time=0.3)   # every input of g unconnected
    out = export_ssp(system, tmp_path / "types.ssp")
    out = getattr(out, "path", out)
    with zipfile.ZipFile(out) as zf:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
    schema_dir = Path(fmpy.__file__).parent / "ssp" / "schema"
    schema = etree.XMLSchema(etree.parse(str(schema_dir / "SystemStructureDescription.xsd")))
    assert schema.validate(etree.ElementTree(root)), schema.error_log
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    ssv = etree.XMLSchema(etree.parse(str(schema_dir / "SystemStructureParameterValues.xsd")))
    for pset in root.iterfind(".//ssv:ParameterSet", ns):
        assert ssv.validate(etree.ElementTree(pset)), ssv.error_log
    g = root.find(".//ssd:Component[@name='g']", ns)
    types = {c.get("name"): (c.get("kind"), etree.QName(c[0]).localname, c[0].get("name"))
             for c in g.iterfind("ssd:Connectors/ssd:Connector", ns)}
    assert types["s_in"] == ("input", "String", None) and types["e_in"] == ("input", "Enumeration", "Speed")
    assert types["b_in"] == ("input", "Boolean", None) and types["x_out"] == ("output", "Real", None)
    assert types["e_out"] == ("output", "Integer", None)
    items = [(i.get("name"), i.get("value")) for i in root.iterfind("ssd:Enumerations/ssc:Enumeration[@name='Speed']/ssc:Item", ns)]
    assert items == [("slow", "1"), ("fast", "2")]
    values = {p.get("name"): (etree.QName(p[0]).localname, p[0].get("value"))
              for p in root.iterfind(".//ssd:Component[@name='ft']//ssv:Parameter", ns)}
    assert values == {"gain": ("Real", "2.0"), "label": ("String", "123"), "mode": ("Enumeration", "fast"),
                      "flag": ("Boolean", "true"), "e_in": ("Enumeration", "fast"), "b_in": ("Boolean", "true"),
                      "s_in": ("String", "text")}
    read_ssd(str(out), validate=True)


def test_cli_scheme_container_runs_the_named_scheme(tfmu_foreign, tmp_path, capsys):
    from orchestration.engine.system import system_toml

    path = tmp_path / "cross.toml"
    path.write_text(system_toml(cross_system(tfmu_foreign["cross"], "gauss_seidel")))
    frames = {}
    for scheme in ("container", "gauss_seidel"):
        out = tmp_path / f"{scheme}.csv"
        code, err = run_cli(["run", str(path), "--scheme", scheme, "--out", str(out), "--no-plot"], capsys)
        assert code == 0, err
        assert json.loads(out.with_suffix(".json").read_text())["scheme"] == scheme
        frames[scheme] = __import__("pandas").read_csv(out)
    library = run_system(cross_system(tfmu_foreign["cross"], "container")).frame
    np.testing.assert_array_equal(frames["container"].to_numpy(), library.to_numpy())
    code, err = run_cli(["run", str(path), "--scheme", "container", "--jacobi", "--no-plot"], capsys)
    assert code == 2 and "--jacobi and --scheme container name two couplings" in err
