"""Test FMU: static gain ``y = k * u`` with direct feedthrough (computed in the getter)."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class TfmuGain(Fmi2Slave):
    """Static gain whose output is computed from the current input when it is read."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.k = 1.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, description="[1] input"))
        self.register_variable(
            Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable,
                 description="[1] gain")
        )
        self.register_variable(
            Real("y", causality=Fmi2Causality.output, description="[1] k * u", getter=lambda: self.k * self.u)
        )

    def do_step(self, current_time, step_size):
        return True
