"""Test FMU: two outputs with different direct feedthrough, ``y1 = u1 + k * u2`` and ``y2 = x + u2``.

``y2`` does not depend on ``u1``, so two instances wired ``a.y1 -> b.u1`` and ``b.y2 -> a.u2`` form a cycle of
instances but not of variables. The state integrates ``u1`` (``x' = u1``); in Initialization Mode the outputs are computed from the
parameters and inputs set so far (``x = x0``), as FMI 2.0 asks of ``initial="calculated"`` outputs."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class TfmuCross(Fmi2Slave):
    """Feedthrough on two paths (the dependencies are declared by the tests' patch of modelDescription.xml)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u1 = 0.0
        self.u2 = 0.0
        self.k = 1.0
        self.x0 = 0.0
        self.x = 0.0
        self._started = False
        self.register_variable(Real("u1", causality=Fmi2Causality.input, description="[1] input 1"))
        self.register_variable(Real("u2", causality=Fmi2Causality.input, description="[1] input 2"))
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                    description="[1] gain on u2 in y1"))
        self.register_variable(Real("x0", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                    description="[1] initial state"))
        self.register_variable(Real("y1", causality=Fmi2Causality.output, description="[1] u1 + k * u2",
                                    getter=lambda: self.u1 + self.k * self.u2))
        self.register_variable(Real("y2", causality=Fmi2Causality.output, description="[1] x + u2",
                                    getter=lambda: self._state() + self.u2))

    def _state(self):
        return self.x if self._started else self.x0   # in Initialization Mode, from the parameter set so far

    def exit_initialization_mode(self):
        self.x = self.x0
        self._started = True

    def do_step(self, current_time, step_size):
        self.x += step_size * self.u1
        return True
