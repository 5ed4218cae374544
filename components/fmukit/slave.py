"""Base class of the SSMR FMU wrappers: registers the variables of a modelmath interface."""
from __future__ import annotations

import math
from typing import Any, Callable

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from modelmath.interfaces import Interface, Var
from modelmath.params import ParameterError

__all__ = ["Var", "ModelSlave", "SOURCE_VERSION_FILE"]

SOURCE_VERSION_FILE = "ssmr_source_version.txt"
"""File in the FMU resources holding the source version stamp written by the build step."""


def _accessors(inputs: tuple[str, ...], outputs: tuple[str, ...]) -> tuple[Callable, Callable]:
    """`inputs` and `set_outputs` for these names, generated once per class as
    ``return (self.a, self.b, ...)`` and ``self.x, self.y, ... = values[:n]``: on the wrapper hot
    path, plain attribute code is several times faster than getattr/setattr loops or attrgetter."""
    for name in inputs + outputs:
        if not name.isidentifier():
            raise ValueError(f"variable name {name!r} is not a Python identifier")
    get = "".join(f"self.{name}, " for name in inputs)
    put = "".join(f"self.{name}, " for name in outputs)
    code = (f"def inputs(self):\n    return ({get})\n"
            f"def set_outputs(self, values):\n    {put or '_'} = values[:{len(outputs)}]\n")
    namespace: dict = {}
    exec(code, namespace)
    namespace["inputs"].__doc__ = "The current inputs, in interface order."
    namespace["set_outputs"].__doc__ = ("Assign the outputs from `values` in interface order (values "
                                        "beyond them are ignored).")
    return namespace["inputs"], namespace["set_outputs"]


_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}


class ModelSlave(Fmi2Slave):
    """Common behaviour of the SSMR FMUs; subclasses set INTERFACE and define the hooks.

    `INTERFACE` (a modelmath.interfaces.Interface) gives the variables (`VARIABLES`), the
    description and the default experiment. Helpers for the hooks: `inputs()` (the inputs as a
    tuple in interface order), `set_outputs(values)` (assign the outputs in interface order;
    extra trailing values are ignored), `parameter_values()` and `params()` (the validated
    params record, built by field name).

    Hooks: `initialize()` (read parameters, may raise modelmath.params.ParameterError),
    `evaluate()` (compute outputs from inputs and state at the current time; called lazily
    when an output is read after an input changed), and `advance(t, h)` (integrate the state
    over [t, t + h] with inputs held).
    """

    INTERFACE: Interface | None = None
    EVALUATE_BEFORE_STEP = True
    """Whether `advance` needs what `evaluate` computes from the inputs set since the last evaluation.
    False for a wrapper whose `advance` reads its inputs itself: doStep then skips that evaluation (the
    outputs are computed when next read, from the same state and inputs: the same numbers)."""
    VARIABLES: tuple[Var, ...] = ()
    DESCRIPTION = ""
    DEFAULT_EXPERIMENT = (0.0, 10.0, 0.001)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.INTERFACE is not None:
            cls.VARIABLES = cls.INTERFACE.variables
            cls.DESCRIPTION = cls.INTERFACE.description
            cls.DEFAULT_EXPERIMENT = cls.INTERFACE.default_experiment
            cls.inputs, cls.set_outputs = _accessors(cls.INTERFACE.input_names, cls.INTERFACE.output_names)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = self.DESCRIPTION
        self.author = "ssmr-cosim"
        self.default_experiment = DefaultExperiment(start_time=self.DEFAULT_EXPERIMENT[0],
                                                    stop_time=self.DEFAULT_EXPERIMENT[1],
                                                    step_size=self.DEFAULT_EXPERIMENT[2])
        self._time = 0.0
        self._dirty = True
        self._failed: str | None = None
        self._initialized = False
        self._in_init = False
        self._inputs = tuple(v.name for v in self.VARIABLES if v.causality == "input")
        self._outputs = tuple(v.name for v in self.VARIABLES if v.causality == "output")
        self._parameters = tuple(v.name for v in self.VARIABLES if v.causality == "parameter")
        for v in self.VARIABLES:
            setattr(self, v.name, v.start)
            self.register_variable(self._make(v))
        # fast paths for get_real/set_real: value reference -> attribute name, per type
        self._real_names = {vr: var.name for vr, var in self.vars.items() if isinstance(var, Real)}
        accessors = type(self).__dict__.get("_REAL_ACCESSORS")
        if accessors is None:   # per class: value references follow registration order, the same for all
            accessors = ({}, {})
            type.__setattr__(type(self), "_REAL_ACCESSORS", accessors)
        self._real_getters, self._real_setters = accessors
        self._int_names = {vr: var.name for vr, var in self.vars.items() if isinstance(var, Integer)}

    # -- helpers for the hooks --------------------------------------------------------------
    def inputs(self) -> tuple:
        """The current inputs, in interface order (generated per subclass by `_accessors`)."""
        return tuple(getattr(self, name) for name in self._inputs)

    def set_outputs(self, values) -> None:
        """Assign the outputs from `values` in interface order (values beyond them are ignored;
        generated per subclass by `_accessors`)."""
        for name, value in zip(self._outputs, values):
            setattr(self, name, value)

    def parameter_values(self) -> dict[str, Any]:
        """Parameter name -> current value."""
        return {name: getattr(self, name) for name in self._parameters}

    def params(self):
        """The interface's params record from the current parameter values, validated
        (raises modelmath.params.ParameterError)."""
        return self.INTERFACE.params(self.parameter_values())

    # -- variable registration -------------------------------------------------------------
    def _make(self, v: Var):
        cls = Real if v.kind == "Real" else Integer
        kwargs = dict(causality=_CAUSALITY[v.causality], description=f"[{v.unit}] {v.description}")
        if v.causality == "parameter":
            kwargs.update(variability=Fmi2Variability.fixed, start=v.start, initial=Fmi2Initial.exact)
        elif v.causality == "input":
            kwargs.update(variability=Fmi2Variability.continuous if v.kind == "Real"
                          else Fmi2Variability.discrete, start=v.start)
            kwargs["setter"] = self._input_setter(v.name)
        else:
            kwargs.update(variability=Fmi2Variability.continuous if v.kind == "Real"
                          else Fmi2Variability.discrete)
            kwargs["getter"] = self._output_getter(v.name)
        return cls(v.name, **kwargs)

    def _input_setter(self, name: str) -> Callable:
        def setter(value):
            setattr(self, name, value)
            self._dirty = True
        return setter

    def _output_getter(self, name: str) -> Callable:
        def getter():
            if self._dirty:
                self._evaluate_guarded()
            return getattr(self, name)
        return getter

    def get_real(self, vrs):
        """fmi2GetReal: outputs are (re)computed once if an input changed since the last evaluation.

        Values are returned as stored (Python or numpy floats, or ints for Real parameters given
        as ints): pythonfmu's C side converts each list item with PyFloat_AsDouble, so no float()
        per value on this hot path. The list is built by code generated once per distinct
        value-reference sequence (`_real_accessor`): an importer asks for the same few sets every step."""
        if self._dirty:
            self._evaluate_guarded()
        try:
            return self._real_getters[tuple(vrs)](self)
        except KeyError:
            return self._real_accessor(vrs, "get")(self)

    def set_real(self, vrs, values):
        """fmi2SetReal: store the values; outputs are recomputed at the next read or step."""
        try:
            setter = self._real_setters[tuple(vrs)]
        except KeyError:
            setter = self._real_accessor(vrs, "set")
        setter(self, values)
        self._dirty = True

    def _real_accessor(self, vrs, what: str) -> Callable:
        """Generate, cache (per class) and return ``get(self) -> [self.a, ...]`` or
        ``set(self, values)`` assigning ``self.a, ... = values`` for these value references."""
        key = tuple(vrs)
        names = []
        for vr in key:
            if vr not in self._real_names:
                raise TypeError(f"variable with valueReference={vr} is not of type Real")
            names.append(self._real_names[vr])
        attrs = "".join(f"self.{name}, " for name in names)
        if what == "get":
            code = f"def get(self):\n    return [{attrs}]\n"
        else:
            code = f"def set(self, values):\n    {attrs or '_'} = values\n" if names else \
                "def set(self, values):\n    pass\n"
        namespace: dict = {}
        exec(code, namespace)
        table = self._real_getters if what == "get" else self._real_setters
        table[key] = namespace[what]
        return namespace[what]

    def get_integer(self, vrs):
        """fmi2GetInteger."""
        names = self._int_names
        try:
            return [int(getattr(self, names[vr])) for vr in vrs]
        except KeyError as exc:
            raise TypeError(f"variable with valueReference={exc.args[0]} is not of type Integer") from None

    def set_integer(self, vrs, values):
        """fmi2SetInteger."""
        names = self._int_names
        try:
            for vr, value in zip(vrs, values):
                setattr(self, names[vr], value)
        except KeyError as exc:
            raise TypeError(f"variable with valueReference={exc.args[0]} is not of type Integer") from None
        self._dirty = True

    # -- lifecycle ---------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._time = float(start_time)

    def exit_initialization_mode(self):
        """Validate parameters and set the initial state.

        A rejected parameter is logged with status error here, and every doStep then returns
        fmi2Discard with the same message. It is not raised: pythonfmu 0.7 turns any exception
        of this callback into fmi2Fatal, after which fmi2FreeInstance releases Python objects a
        second time and corrupts the importing interpreter (a crash at a later garbage collection).
        """
        try:
            self._check_real_parameters()
            self.initialize()
        except Exception as exc:
            self._failed = f"{self.instance_name}: initialization rejected: {exc}"
            self.log(self._failed, Fmi2Status.error)
        self._initialized = True
        self._dirty = True

    def _check_real_parameters(self) -> None:
        """Reject a non-finite Real parameter (NaN, +-inf) by name, the FMU-only ones (initial
        states, h_max, step_hint) included; the records' own `validate` checks their domains."""
        for v in self.VARIABLES:
            if v.causality == "parameter" and v.kind == "Real":
                value = getattr(self, v.name)
                if not math.isfinite(value):
                    raise ParameterError(v.name, value, "a finite number")

    def do_step(self, current_time, step_size):
        if self._failed:
            self.log(self._failed, Fmi2Status.error)
            return False
        # inputs unchanged since an evaluation (not dirty) were checked by it (`_evaluate_guarded`)
        bad = None if not self._dirty or math.isfinite(sum(self.inputs())) else self._bad_input()
        if bad:
            self._failed = (f"{self.instance_name}: input {bad} = {getattr(self, bad)!r} at "
                            f"t = {current_time:.9g} s is not finite; inputs must be finite numbers")
            self.log(self._failed, Fmi2Status.error)
            return False
        if not (step_size > 0.0 and math.isfinite(step_size)):
            self.log(f"{self.instance_name}: communication step {step_size!r} must be > 0", Fmi2Status.error)
            return False
        try:
            if self._dirty and self.EVALUATE_BEFORE_STEP:
                self.evaluate()
            t, h = float(current_time), float(step_size)
            self.advance(t, h)
            self._time = t + h
            self._dirty = True
        except Exception as exc:  # keep the process alive: discard, with the cause logged
            self._failed = f"{self.instance_name}: step at t = {current_time:.9g} s failed: {exc!r}"
            self.log(self._failed, Fmi2Status.error)
            return False
        return True

    def _bad_input(self) -> str | None:
        """Name of the first non-finite input, or None (one sum first: cheap when all are fine)."""
        if math.isfinite(sum(self.inputs())):
            return None
        for name in self._inputs:
            if not math.isfinite(getattr(self, name)):
                return name
        return None

    def enter_initialization_mode(self):
        self._in_init = True

    def _evaluate_guarded(self) -> None:
        if self._initialized and not self._failed:
            # a non-finite input: not evaluated, rejected at the next doStep, which names it (the sum is
            # not finite also when finite inputs overflow it: then _bad_input finds none)
            if math.isfinite(sum(self.inputs())) or not self._bad_input():
                try:
                    self.evaluate()
                    self._dirty = False
                except Exception as exc:
                    self._failed = f"{self.instance_name}: output evaluation at t = {self._time:.9g} s failed: {exc!r}"
            return
        if not self._initialized and self._in_init and not self._failed:
            try:  # FMI 2.0: outputs in Initialization Mode follow the parameters and inputs set so far
                self.initialize()
                self.evaluate()
            except Exception:
                pass  # a rejected parameter is logged by exit_initialization_mode

    # -- hooks ------------------------------------------------------------------------------
    def initialize(self) -> None:
        """Read and validate parameters; set the initial state."""

    def evaluate(self) -> None:
        """Compute outputs from the current inputs and state."""

    def advance(self, t: float, h: float) -> None:
        """Integrate the state over [t, t + h] with the inputs held."""
