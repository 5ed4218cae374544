"""Pure model math of the 4-wheel skid-steering mobile robot (Kozlowski & Pazderski, 2004).

Numpy/`math` only: no FMI, no files, no globals, no prints. Every function names the paper's
equation numbers it implements; departures from the paper are stated in the docstring and
collected in `docs/equations.md`. `interfaces` holds the FMU interfaces as data, `blocks` each
component's law as functions of (t, x, u, params) for the wrappers and the analysis.
"""
__all__ = [
    "params", "interfaces", "blocks", "kinematics", "friction", "dynamics", "drive", "transform",
    "kinematic_law", "dynamic_law", "motor_law", "reference", "integrate",
]
