"""Test FMU: ends the simulation itself (doStep returns False: fmi2Discard, then fmi2Terminated is true).

``y`` is the time at the end of the last step. At the step that starts at ``end_time`` it logs why (status
ok) and asks the master to stop; with ``as_error`` true it logs the same with status error (a failure)."""

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class TfmuEnder(Fmi2Slave):
    """A counter that reaches its end."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.end_time = 1.0e300
        self.as_error = False
        self.y = 0.0
        self.register_variable(Real("end_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed, description="[s] step start that ends it"))
        self.register_variable(Boolean("as_error", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, description="[1] log the end as an error"))
        self.register_variable(Real("y", causality=Fmi2Causality.output, description="[s] time"))

    def do_step(self, current_time, step_size):
        if current_time >= self.end_time - 1e-12:
            self.log(f"reached the end at t={current_time}", Fmi2Status.error if self.as_error else Fmi2Status.ok)
            return False
        self.y = current_time + step_size
        return True
