"""The bench's trivial pythonfmu FMU: inputs copied to outputs, an empty doStep (the FMI call floor).

Built by `orchestration.bench.steps.floor_fmu` into the FMU folder as ``BenchFloor.fmu``. Its step cost
(set inputs, get outputs, doStep) is what any pythonfmu FMU pays before doing any work: with one input and
one output (u0, y0) the floor of the bench's ratio; with as many inputs and outputs as an FMU of the SSMR
set has, the floor of that FMU's I/O (fmpy's and pythonfmu's per-value costs included).
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Real

SIZE = 32
"""Inputs u0.. and outputs y0.. (y_i = u_i): more than any SSMR FMU has."""


class BenchFloor(Fmi2Slave):
    """y_i = u_i, read and written through pythonfmu's own accessors; doStep does nothing."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range(SIZE):
            setattr(self, f"u{i}", 0.0)
            self.register_variable(Real(f"u{i}", causality=Fmi2Causality.input, description="[1] input"))
        for i in range(SIZE):
            self.register_variable(Real(f"y{i}", causality=Fmi2Causality.output, description="[1] the input",
                                        getter=lambda i=i: getattr(self, f"u{i}")))

    def do_step(self, current_time, step_size):
        return True
