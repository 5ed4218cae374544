"""Test FMU: exact forward integrator ``x += u * h`` (no direct feedthrough)."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class TfmuIntegrator(Fmi2Slave):
    """Integrate the input: ``x(t + h) = x(t) + u(t) * h``; the output is the state."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.x0 = 1.0
        self.x = 1.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, description="[1] rate"))
        self.register_variable(
            Real("x0", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                 description="[1] initial state")
        )
        self.register_variable(Real("x", causality=Fmi2Causality.output, description="[1] state"))

    def exit_initialization_mode(self):
        self.x = self.x0

    def do_step(self, current_time, step_size):
        self.x = self.x + self.u * step_size
        return True
