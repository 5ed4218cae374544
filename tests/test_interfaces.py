"""The interface data (modelmath.interfaces) is what the built FMUs and the analysis systems have.

Each model's variables are declared once, in modelmath.interfaces (parameters: on the params
records of modelmath.params); the wrappers register them, the build step writes units and
dependencies from them and the analysis reads names, starts and dependencies from them.
"""
from __future__ import annotations

import math
from dataclasses import fields

import fmpy
import pytest

from modelmath import blocks
from modelmath.interfaces import INTERFACES, parameter_vars
from modelmath.params import (KinematicGains, MotorGains, ParameterError, PlantParams, from_values)
from orchestration.analysis import systems

MODELS = sorted(INTERFACES)


def _start(var, text):
    """A modelDescription start string as the Var's start type."""
    return int(text) if var.kind == "Integer" else float(text)


@pytest.mark.fmu
@pytest.mark.parametrize("model", MODELS)
def test_built_fmu_has_the_interface(ssmr_fmu_dir, model):
    """Names (in order), causality, type, start, unit and output dependencies of the built FMU's
    modelDescription.xml equal the interface data."""
    iface = INTERFACES[model]
    md = fmpy.read_model_description(ssmr_fmu_dir / f"{model}.fmu")
    assert md.coSimulation.modelIdentifier == model
    assert [v.name for v in md.modelVariables] == [v.name for v in iface.variables]
    for mv, v in zip(md.modelVariables, iface.variables):
        assert (mv.causality, mv.type) == (v.causality, v.kind), v.name
        assert mv.description == f"[{v.unit}] {v.description}"
        if v.kind == "Real":
            assert mv.unit == v.unit, v.name
        for bound in ("min", "max"):
            declared = getattr(v, bound)
            assert getattr(mv, bound) == (None if declared is None else str(declared)), (v.name, bound)
        if v.causality == "output":
            assert mv.initial == "calculated" and mv.start is None
        else:
            assert _start(v, mv.start) == v.start, v.name
    deps = {o.variable.name: tuple(d.name for d in o.dependencies) for o in md.outputs}
    assert deps == {v.name: v.depends for v in iface.of("output")}


@pytest.mark.parametrize("model", MODELS)
def test_analysis_system_has_the_interface(model):
    """component_system: inputs and outputs (in order) and parameters with their starts are the interface's; the
    linearization has the same names."""
    iface = INTERFACES[model]
    sys_ = systems.component_system(model, "x")
    assert tuple(sys_.input_labels) == iface.input_names
    assert tuple(sys_.output_labels) == iface.output_names
    assert dict(sys_.params) == iface.parameter_starts
    blk = systems.block_of(model, {})
    x0 = blk.initial({**iface.parameter_starts}, 0.0)
    lin = systems.linear_component("x", model, blk, 0.0, x0, [iface.input_starts[n] for n in iface.input_names])
    assert tuple(lin.output_labels) == iface.output_names and tuple(lin.state_labels) == tuple(blk.states)
    assert tuple(lin.input_labels) == (iface.input_names or ("_pad",) if x0 else iface.input_names)


@pytest.mark.parametrize("model", MODELS)
def test_block_outputs_follow_the_interface_order(model):
    """Every output function returns the interface's outputs first (the wrapper assigns them in
    that order), at the default parameters and starts."""
    sys_ = systems.component_system(model, "x")
    x0 = systems.block_of(model, {}).initial(dict(INTERFACES[model].parameter_starts), 0.0)
    u0 = [INTERFACES[model].input_starts[n] for n in INTERFACES[model].input_names]
    y = sys_.output(0.0, x0, u0)
    assert len(y) == len(INTERFACES[model].output_names) and all(math.isfinite(v) for v in y)
    names = dict(zip(INTERFACES[model].output_names, y))
    if model == "KinematicController":     # z_d(0) = delta_d0 [cos phi, sin phi] (109)
        g = KinematicGains()
        assert names["z_d1"] == pytest.approx(g.delta_d0 * math.cos(g.phi))
        assert names["delta_d"] == pytest.approx(g.delta_d0)
    if model == "Drive":                    # zero current, zero torque; applied = clipped start
        assert names["tau_L"] == 0.0 and names["u_L_applied"] == INTERFACES[model].input_starts["u_L"]


def test_parameters_come_from_the_records():
    """Every field of a params record is a parameter of its FMU with the field's default (an
    encoded field as its Integer code); the motor carries its nominal drive flattened, no i_max."""
    plant = INTERFACES["Plant"].parameter_starts
    for f in fields(PlantParams):
        assert f.name in plant
    assert plant["model"] == 0 and plant["a"] == PlantParams().a
    motor = {v.name: v for v in parameter_vars(MotorGains)}
    assert "i_max" not in motor and motor["L_a"].description.startswith("nominal ")
    assert motor["discretization"].kind == "Integer" and motor["discretization"].start == 0


def test_records_are_built_by_field_name():
    """from_values: by name, defaults for the missing, codes decoded, bad codes and non-numbers
    named."""
    p = from_values(PlantParams, {"model": 1, "m": 2, "X0": 5.0})       # X0 is not a field: ignored
    assert p.model == "free_body" and p.m == 2.0 and isinstance(p.m, float) and p.a == PlantParams().a
    assert from_values(MotorGains, {"discretization": 1, "L_a": 1e-3}).drive.L_a == 1e-3
    with pytest.raises(ParameterError, match="parameter model = 7"):
        from_values(PlantParams, {"model": 7})
    with pytest.raises(ParameterError, match="friction_map = 1.5 .*integer"):
        from_values(PlantParams, {"friction_map": 1.5})
    with pytest.raises(ParameterError, match="parameter k1 = 'fast' .*a number"):
        from_values(KinematicGains, {"k1": "fast"})


def test_wrapper_registers_the_interface():
    """The wrapper classes take their variables, description and experiment from the interface."""
    from orchestration.fmus import build_module

    module = build_module()
    for model, iface in INTERFACES.items():
        cls = module._model_class(model)
        assert cls.INTERFACE is iface and cls.VARIABLES == iface.variables
        assert cls.DESCRIPTION == iface.description and cls.DEFAULT_EXPERIMENT == iface.default_experiment


@pytest.mark.parametrize("h, substeps", [(2e-3, 2), (1e-3, 1), (2.5e-3, 3), (1.234e-4, 1), (0.0127, 13)])
def test_kinematic_step_holds_w_and_f(h, substeps):
    """The wrapper's RK4 of psi with (w, f) held equals RK4 of the analysis' rhs with u held, bit for bit
    (kinematic_step reuses the second stage for the third, which is the same number)."""
    from modelmath.integrate import rk4, substeps_for

    assert substeps_for(h, 1e-3) == substeps
    k = KinematicGains(k1=1.3, alpha1=0.4)
    u = (0.1, 0.9, 0.2, 0.05, 0.3, 0.0, 0.0, 0.1, 0.2, 0.1, 0.0, 0.0)
    y = blocks.kinematic_outputs(0.5, [0.2], u, k)
    a = blocks.kinematic_step(0.5, [0.2], blocks.kinematic_held(y), h, k)
    b = rk4(blocks.kinematic_rhs, 0.5, [0.2], u, h, k, substeps)
    assert a == b and a != [0.2]
