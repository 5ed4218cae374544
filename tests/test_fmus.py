"""The seven SSMR FMUs as built: standard conformance, standalone runs, isolation, errors."""
from __future__ import annotations

import math

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

from orchestration.fmus import MODELS, build_module, ensure_fmus, fmu_stamp
from orchestration.engine.errors import ConfigError

pytestmark = pytest.mark.fmu


@pytest.mark.parametrize("model", MODELS)
def test_validates_and_simulates_standalone(ssmr_fmu_dir, model):
    """fmpy validate reports nothing; fmpy.simulate_fmu runs the default experiment; no NaN."""
    path = ssmr_fmu_dir / f"{model}.fmu"
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(path)
    assert md.defaultExperiment is not None and md.coSimulation.canHandleVariableCommunicationStepSize
    result = fmpy.simulate_fmu(str(path))
    names = [n for n in result.dtype.names if n != "time"]
    assert len(result) > 10 and names
    for n in names:
        assert np.all(np.isfinite(result[n])), n


@pytest.mark.parametrize("model", MODELS)
def test_units_dependencies_and_version_read_back(ssmr_fmu_dir, model):
    """Units, descriptions and declared output dependencies are what the interface data says."""
    from modelmath.interfaces import INTERFACES

    path = ssmr_fmu_dir / f"{model}.fmu"
    md = fmpy.read_model_description(path)
    module = build_module()
    spec = {v.name: v for v in INTERFACES[model].variables}
    assert md.version == fmu_stamp(path) == module.source_version()
    for v in md.modelVariables:
        s = spec[v.name]
        assert v.description and v.description.startswith(f"[{s.unit}]")
        if v.type == "Real":
            assert v.unit == s.unit
    for out in md.outputs:
        assert sorted(d.name for d in out.dependencies) == sorted(spec[out.variable.name].depends)
    if model in ("Plant", "Drive", "KinematicPlant", "Reference"):
        assert all(not o.dependencies for o in md.outputs)


def _instance(path, name, params=None, start=0.0):
    md = fmpy.read_model_description(path)
    unzip = fmpy.extract(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    messages = []
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, \
        fmi2CallbackFreeMemoryTYPE, calloc, free

    def log(env, inst, status, category, message):
        messages.append((status, message.decode()))
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(log)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    s.instantiate(callbacks=cb, loggingOn=True)
    s._keep = cb
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s.setupExperiment(startTime=start)
    for k, v in (params or {}).items():
        if isinstance(v, int):
            s.setInteger([vr[k]], [v])
        else:
            s.setReal([vr[k]], [float(v)])
    return s, vr, messages


def _simulate_plant(path, model, h, T, tau, x_icr0=-0.015, name="p", h_max=5e-4):
    s, vr, _ = _instance(path, name, {"model": model, "x_icr0": x_icr0, "friction_map": 1, "h_max": h_max})
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.setReal([vr["tau_L"], vr["tau_R"]], list(tau))
    outs = ["X", "Y", "theta", "v_x", "v_y", "omega", "x_icr"]
    n = int(round(T / h))
    for k in range(n):
        s.doStep(k * h, h)
    y = dict(zip(outs, s.getReal([vr[o] for o in outs])))
    s.terminate()
    s.fmi2FreeInstance(s.component)
    return y


@pytest.mark.parametrize("model", [0, 1])
def test_plant_result_independent_of_communication_step(ssmr_fmu_dir, model):
    """Held torque (a turn at roughly constant speed), 2 s, communication steps 1 ms and 0.1 ms.

    With the same internal step (h_max = 0.1 ms) the results agree to round-off (1e-9): the
    communication step does not enter. With the default h_max = 0.5 ms they agree within 2e-3
    (pose in m/rad, velocities in m/s, rad/s): that is the ROS2 error of a 0.5 ms step, measured
    at 7.8e-4 (constrained) and 1.3e-4 (free body) against a Radau reference at rtol 1e-11."""
    path = ssmr_fmu_dir / "Plant.fmu"
    tau = (-0.065, 0.095)
    keys = ("X", "Y", "theta", "v_x", "omega")
    a = _simulate_plant(path, model, 1e-3, 2.0, tau, name="a", h_max=1e-4)
    b = _simulate_plant(path, model, 1e-4, 2.0, tau, name="b", h_max=1e-4)
    assert abs(a["theta"]) > 1.0 and math.hypot(a["X"], a["Y"]) > 0.05   # it really moved and turned
    for key in keys:
        assert a[key] == pytest.approx(b[key], abs=1e-9)
    c = _simulate_plant(path, model, 1e-3, 2.0, tau, name="c")
    for key in keys:
        assert c[key] == pytest.approx(b[key], abs=2e-3)


def test_constrained_keeps_icr_and_free_body_puts_it_by_friction(ssmr_fmu_dir):
    """Constrained: v_y + x_icr0 omega = 0 exactly. Free body with a = b and uniform friction:
    turning on the spot (tau_L = -tau_R), the lateral forces of front and rear balance only with
    the ICR at the COM, x_icr = 0, not at x_icr0."""
    path = ssmr_fmu_dir / "Plant.fmu"
    c = _simulate_plant(path, 0, 1e-3, 1.0, (0.04, 0.09), x_icr0=-0.02, name="c")
    assert c["v_y"] + (-0.02) * c["omega"] == pytest.approx(0.0, abs=1e-15)
    assert c["x_icr"] == -0.02
    s, vr, _ = _instance(path, "f", {"model": 1, "friction_map": 0, "x_icr0": -0.02})
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.setReal([vr["tau_L"], vr["tau_R"]], [-0.2, 0.2])
    for k in range(2000):
        s.doStep(k * 1e-3, 1e-3)
    omega, x_icr = s.getReal([vr["omega"], vr["x_icr"]])
    s.terminate()
    s.fmi2FreeInstance(s.component)
    assert abs(omega) > 0.5
    assert x_icr == pytest.approx(0.0, abs=1e-4)


# per model: a parameter to give the second instance a different behaviour, and inputs to drive both
_TWIN = {
    "Plant": ("X0", 0.3, {"tau_L": 0.05, "tau_R": 0.09}),
    "KinematicPlant": ("theta0", 1.0, {"v": 0.2, "omega": 0.5}),
    "Drive": ("R_a", 5.0, {"u_L": 6.0, "u_R": -3.0}),
    "Reference": ("kind", 2, {}),
    "KinematicController": ("k1", 2.0, {"Y": 1.0, "v_x": 0.1}),
    "DynamicController": ("k3", 9.0, {"u_d1": 0.1, "u_d2": 0.05}),
    "MotorController": ("k4", 7.0, {"tau_d_L": 0.1, "tau_d_R": -0.1, "i_L": 0.2}),
}


def _run_twin(path, name, params, inputs, n=200, h=1e-3, other=None):
    """Step `name` n times (interleaved with `other`'s steps if given) and return its outputs."""
    md = fmpy.read_model_description(path)
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    a, vr, _ = _instance(path, name, params)
    a.enterInitializationMode()
    a.exitInitializationMode()
    a.setReal([vr[k] for k in inputs], list(inputs.values()))
    for k in range(n):
        a.doStep(k * h, h)
        if other is not None:
            other(k, h)
    y = a.getReal(outs)
    a.terminate()
    a.fmi2FreeInstance(a.component)
    return y


@pytest.mark.parametrize("model", MODELS)
def test_two_instances_do_not_share_state(ssmr_fmu_dir, model):
    """Two instances of each FMU in one process: stepping a second, differently parameterised
    instance in between does not change the first one's outputs (bit for bit)."""
    path = ssmr_fmu_dir / f"{model}.fmu"
    param, value, inputs = _TWIN[model]
    alone = _run_twin(path, "alone", {}, inputs)
    b, vr, _ = _instance(path, "b", {param: value})
    b.enterInitializationMode()
    b.exitInitializationMode()
    b.setReal([vr[k] for k in inputs], [2 * v for v in inputs.values()])
    with_b = _run_twin(path, "a", {}, inputs, other=lambda k, h: b.doStep(k * h, h))
    md = fmpy.read_model_description(path)
    y_b = b.getReal([v.valueReference for v in md.modelVariables if v.causality == "output"])
    b.terminate()
    b.fmi2FreeInstance(b.component)
    assert with_b == alone
    assert y_b != alone          # the second instance really did something else


@pytest.mark.parametrize("model,param,value,needle", [
    ("KinematicController", "x0", 0.05, "x0"),
    ("Plant", "m", -1.0, "parameter m"),
    ("Plant", "I", 0.0, "parameter I"),
    ("KinematicController", "eps1", 0.0, "parameter eps1"),
    ("Drive", "L_a", -1e-3, "parameter L_a"),
    ("Plant", "x_icr0", -0.05, "(-a, b)"),
    ("Plant", "Y0", float("nan"), "parameter Y0"),        # FMU-only parameters (initial states,
    ("Plant", "h_max", float("inf"), "parameter h_max"),  # integrator bound) name themselves too
    ("KinematicPlant", "theta0", float("-inf"), "parameter theta0"),
    ("MotorController", "step_hint", float("nan"), "parameter step_hint"),
])
def test_invalid_parameter_rejected_at_initialization(ssmr_fmu_dir, model, param, value, needle):
    """An invalid parameter is logged with status error at exitInitializationMode, naming it and
    its allowed range, and the first doStep returns fmi2Discard; the instance can be freed and
    the process goes on (see fmukit.slave.ModelSlave.exit_initialization_mode for why not Fatal)."""
    s, vr, messages = _instance(ssmr_fmu_dir / f"{model}.fmu", "bad", {param: value})
    s.enterInitializationMode()
    s.exitInitializationMode()
    errors = [m for status, m in messages if status == 3]
    assert errors and needle in errors[0] and "allowed" in errors[0] and "initialization rejected" in errors[0]
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, 1e-3)
    assert info.value.status == 2
    s.terminate()
    s.fmi2FreeInstance(s.component)


def test_nan_input_rejected_at_its_step_and_process_survives(ssmr_fmu_dir):
    """A NaN input: doStep returns fmi2Discard with a message naming the input; the process goes on."""
    s, vr, messages = _instance(ssmr_fmu_dir / "Drive.fmu", "d")
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 1e-4)
    s.setReal([vr["u_L"]], [float("nan")])
    with pytest.raises(FMICallException) as info:
        s.doStep(1e-4, 1e-4)
    assert info.value.status == 2
    assert any("input u_L" in m and "not finite" in m for _, m in messages)
    s.terminate()
    s.fmi2FreeInstance(s.component)
    # another instance works afterwards
    t, vr2, _ = _instance(ssmr_fmu_dir / "Drive.fmu", "d2")
    t.enterInitializationMode()
    t.exitInitializationMode()
    t.doStep(0.0, 1e-4)
    assert t.getReal([vr2["i_L"]])[0] > 0
    t.terminate()
    t.fmi2FreeInstance(t.component)


def test_stale_fmus_are_refused_without_build(ssmr_fmu_dir, tmp_path):
    """A folder whose FMUs carry another source stamp is refused (and named) when building is off."""
    import shutil
    import zipfile
    stale = tmp_path / "stale"
    stale.mkdir()
    for m in MODELS:
        shutil.copy(ssmr_fmu_dir / f"{m}.fmu", stale / f"{m}.fmu")
    src = stale / "Plant.fmu"
    tmp = stale / "x.zip"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(tmp, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename.endswith("ssmr_source_version.txt"):
                data = b"0.0.0+000000000000\n"
            zout.writestr(item, data)
    tmp.replace(src)
    with pytest.raises(ConfigError, match="Plant"):
        ensure_fmus(MODELS, stale, build=False)
    assert ensure_fmus(["Drive"], stale, build=False)["Drive"].exists()


def test_building_after_loading_fmus_still_gives_binaries(ssmr_fmu_dir, tmp_path):
    """A process that has run pythonfmu FMUs imports `pythonfmu` from an FMU's resources/ (no binaries):
    build_fmus builds in a fresh interpreter, so the FMUs it writes have their binaries."""
    import zipfile

    from orchestration.fmus import build_fmus
    _simulate_plant(ssmr_fmu_dir / "Plant.fmu", 0, 1e-3, 0.01, (0.0, 0.0), name="before_build")
    paths = build_fmus(tmp_path / "fresh")
    assert len(paths) == len(MODELS)
    for p in paths:
        with zipfile.ZipFile(p) as z:
            assert any(n.startswith("binaries/linux64/") for n in z.namelist()), p
