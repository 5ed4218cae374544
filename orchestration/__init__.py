"""Co-simulation orchestration: system, master, recording, comparison and CLI."""
from .compiled import activate as _activate_compiled_modelmath

_activate_compiled_modelmath()   # the compiled modelmath of exactly these sources, if built (compiled.py)
