"""Test FMU: a variable of every FMI 2.0 type, a state with a start value, and a DefaultExperiment.

``mode`` and ``e_in`` are built as Integer and declared Enumeration (items slow = 1, fast = 2) by the tests'
patch of modelDescription.xml (pythonfmu has no Enumeration); at run time they are fmi2Integer values."""

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

FIXED = Fmi2Variability.fixed
DISCRETE = Fmi2Variability.discrete


class TfmuTypes(Fmi2Slave):
    """``x' = gain``; the outputs echo the String lengths, the Enumerations and the Booleans."""

    default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.3, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gain = 1.0
        self.label = "none"
        self.mode = 1
        self.flag = False
        self.s_in = ""
        self.e_in = 1
        self.b_in = False
        self.x = 0.5
        self.register_variable(Real("gain", causality=Fmi2Causality.parameter, variability=FIXED,
                                    description="[1] slope of x"))
        self.register_variable(String("label", causality=Fmi2Causality.parameter, variability=FIXED,
                                      description="[1] a text"))
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter, variability=FIXED,
                                       description="[1] an Enumeration (slow, fast)"))
        self.register_variable(Boolean("flag", causality=Fmi2Causality.parameter, variability=FIXED,
                                       description="[1] a Boolean parameter"))
        self.register_variable(String("s_in", causality=Fmi2Causality.input, variability=DISCRETE,
                                      description="[1] a String input"))
        self.register_variable(Integer("e_in", causality=Fmi2Causality.input, variability=DISCRETE,
                                       description="[1] an Enumeration input (slow, fast)"))
        self.register_variable(Boolean("b_in", causality=Fmi2Causality.input, variability=DISCRETE,
                                       description="[1] a Boolean input"))
        self.register_variable(Real("x", causality=Fmi2Causality.local, initial="exact",
                                    description="[1] state with a start value"))
        self.register_variable(Real("x_out", causality=Fmi2Causality.output, description="[1] x",
                                    getter=lambda: self.x))
        self.register_variable(Integer("label_len", causality=Fmi2Causality.output, variability=DISCRETE,
                                       description="[1] len(label)", getter=lambda: len(self.label)))
        self.register_variable(Integer("s_len", causality=Fmi2Causality.output, variability=DISCRETE,
                                       description="[1] len(s_in)", getter=lambda: len(self.s_in)))
        self.register_variable(Integer("mode_out", causality=Fmi2Causality.output, variability=DISCRETE,
                                       description="[1] mode", getter=lambda: self.mode))
        self.register_variable(Integer("e_out", causality=Fmi2Causality.output, variability=DISCRETE,
                                       description="[1] e_in", getter=lambda: self.e_in))
        self.register_variable(Boolean("b_out", causality=Fmi2Causality.output, variability=DISCRETE,
                                       description="[1] flag or b_in", getter=lambda: self.flag or self.b_in))

    def do_step(self, current_time, step_size):
        self.x += step_size * self.gain
        return True
