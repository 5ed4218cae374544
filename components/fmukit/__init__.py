"""Shared support for this project's pythonfmu wrappers (bundled into every FMU).

`ModelSlave` registers the FMI variables of a modelmath interface (`Var` records, re-exported
from modelmath.interfaces), validates parameters at initialization, rejects non-finite inputs
at the step where they arrive, and logs every failure through the FMU logger before reporting
it. The build step reads the same interface to write units, dependencies and initial
attributes into modelDescription.xml.
"""
from .native import import_modelmath

import_modelmath()   # compiled modules where they load, else the .py files (fmukit.native)

from .slave import Var, ModelSlave, SOURCE_VERSION_FILE  # noqa: E402

__all__ = ["Var", "ModelSlave", "SOURCE_VERSION_FILE"]
