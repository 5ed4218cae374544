"""Shared support for this project's pythonfmu wrappers (bundled into every FMU).

`ModelSlave` registers the FMI variables of a modelmath interface (`Var` records, re-exported
from modelmath.interfaces), validates parameters at initialization, rejects non-finite inputs
at the step where they arrive, and logs every failure through the FMU logger before reporting
it. The build step reads the same interface to write units, dependencies and initial
attributes into modelDescription.xml.
"""
from .slave import Var, ModelSlave, SOURCE_VERSION_FILE

__all__ = ["Var", "ModelSlave", "SOURCE_VERSION_FILE"]
