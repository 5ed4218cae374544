"""Test FMU: fails on purpose at ``fail_time`` (discard, exception, NaN output, Ctrl-C) or at initialization."""

import os
import signal

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

NONE, DISCARD, RAISE, NAN, INTERRUPT = 0, 1, 2, 3, 4


class TfmuFailer(Fmi2Slave):
    """Output ``y`` is the time at the end of the last step, until ``mode`` makes it fail."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mode = NONE
        self.fail_time = 1.0e300
        self.min_level = 0.0
        self.y = 0.0
        self.register_variable(
            Integer("mode", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                    description="[1] 0 none, 1 discard, 2 raise, 3 NaN output, 4 send SIGINT once")
        )
        self.register_variable(
            Real("fail_time", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                 description="[s] first step start time at which to fail")
        )
        self.register_variable(
            Real("min_level", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                 description="[1] must be >= 0, checked at initialization")
        )
        self.register_variable(Real("y", causality=Fmi2Causality.output, description="[s] time"))

    def exit_initialization_mode(self):
        if self.min_level < 0.0:
            self.log(f"min_level must be >= 0, got {self.min_level}", Fmi2Status.error)
            raise ValueError(f"min_level must be >= 0, got {self.min_level}")

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_time - 1e-12:
            if self.mode == DISCARD:
                self.log(f"giving up at t={current_time}", Fmi2Status.error)  # a failure: not an end it asks for
                return False
            if self.mode == RAISE:
                raise RuntimeError(f"boom at t={current_time}")
            if self.mode == NAN:
                self.y = float("nan")
                return True
            if self.mode == INTERRUPT:
                self.mode = NONE
                os.kill(os.getpid(), signal.SIGINT)  # as if the user pressed Ctrl-C during this step
        self.y = current_time + step_size
        return True
