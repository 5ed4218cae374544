"""Test FMU: counts its doSteps and remembers the step size, time and input of the last one."""

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

DISCRETE = Fmi2Variability.discrete


class TfmuCounter(Fmi2Slave):
    """Count doStep calls; ``u_seen`` is the input ``u`` at the start of the last step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.n_in = 0
        self.b_in = False
        self.count = 0
        self.last_step = 0.0
        self.last_time = -1.0
        self.u_seen = 0.0
        self.odd = False
        self.n_seen = 0
        self.register_variable(Real("u", causality=Fmi2Causality.input, description="[1] sampled input"))
        self.register_variable(Integer("n_in", causality=Fmi2Causality.input, variability=DISCRETE, description="[1] integer input"))
        self.register_variable(Boolean("b_in", causality=Fmi2Causality.input, variability=DISCRETE, description="[1] boolean input"))
        self.register_variable(Integer("count", causality=Fmi2Causality.output, variability=DISCRETE, description="[1] doSteps so far"))
        self.register_variable(Real("last_step", causality=Fmi2Causality.output, description="[s] last step size"))
        self.register_variable(Real("last_time", causality=Fmi2Causality.output, description="[s] last step start"))
        self.register_variable(Real("u_seen", causality=Fmi2Causality.output, description="[1] u at last step"))
        self.register_variable(Boolean("odd", causality=Fmi2Causality.output, variability=DISCRETE, description="[1] count is odd"))
        self.register_variable(Integer("n_seen", causality=Fmi2Causality.output, variability=DISCRETE, description="[1] n_in at last step"))

    def do_step(self, current_time, step_size):
        self.count += 1
        self.last_step = step_size
        self.last_time = current_time
        self.u_seen = self.u
        self.n_seen = self.n_in + (1 if self.b_in else 0)
        self.odd = self.count % 2 == 1
        return True
