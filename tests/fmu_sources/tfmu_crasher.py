"""Test FMU: takes its host process down, or never returns, inside doStep at ``crash_time``.

``mode``: 0 none, 1 a segmentation fault (reads address 0), 2 abort (SIGABRT), 3 ``os._exit(7)``, 4 a loop that
never ends (pure Python: signals reach the interpreter, nothing ever stops the loop), 5 a segmentation fault in
fmi2ExitInitializationMode. Output ``y`` is the time at the end of the last step; ``u`` is copied to ``u_seen``.
``touch``, if not empty, is a file created just before it happens (a test waits for it).
"""

import ctypes
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

NONE, SEGFAULT, ABORT, EXIT, LOOP, SEGFAULT_AT_INIT = range(6)


def _die(mode: int, touch: str) -> None:
    if touch:
        open(touch, "w").close()
    if mode in (SEGFAULT, SEGFAULT_AT_INIT):
        ctypes.string_at(0)
    elif mode == ABORT:
        os.abort()
    elif mode == EXIT:
        os._exit(7)
    elif mode == LOOP:
        n = 0
        while True:
            n += 1


class TfmuCrasher(Fmi2Slave):
    """A clock that crashes its host or hangs on request."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mode = NONE
        self.crash_time = 1.0e300
        self.u = 0.0
        self.y = 0.0
        self.u_seen = 0.0
        self.touch = ""
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                       description="[1] 0 none, 1 segfault, 2 abort, 3 _exit(7), 4 endless loop, "
                                                   "5 segfault at initialization"))
        self.register_variable(Real("crash_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed,
                                    description="[s] first step start time at which it happens"))
        self.register_variable(String("touch", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                      description="[1] a file to create just before it happens (empty: none)"))
        self.register_variable(Real("u", causality=Fmi2Causality.input, description="[1] any input"))
        self.register_variable(Real("y", causality=Fmi2Causality.output, description="[s] time"))
        self.register_variable(Real("u_seen", causality=Fmi2Causality.output, description="[1] u at the last step"))

    def exit_initialization_mode(self):
        if self.mode == SEGFAULT_AT_INIT:
            _die(SEGFAULT_AT_INIT, self.touch)

    def do_step(self, current_time, step_size):
        if self.mode not in (NONE, SEGFAULT_AT_INIT) and current_time >= self.crash_time - 1e-12:
            _die(self.mode, self.touch)
        self.y = current_time + step_size
        self.u_seen = self.u
        return True
