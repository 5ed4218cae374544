"""The bench's trivial pythonfmu FMU: one input, one output, an empty doStep (the FMI call floor).

Built by `orchestration.bench.steps.floor_fmu` into the FMU folder as ``BenchFloor.fmu``. Its step cost
(set the input, get the output, doStep) is what any pythonfmu FMU pays before doing any work.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class BenchFloor(Fmi2Slave):
    """y = u, read and written through pythonfmu's own accessors; doStep does nothing."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, description="[1] input"))
        self.register_variable(Real("y", causality=Fmi2Causality.output, description="[1] the input",
                                    getter=lambda: self.u))

    def do_step(self, current_time, step_size):
        return True
