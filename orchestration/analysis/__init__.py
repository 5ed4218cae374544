"""Linearized-loop analysis of the SSMR co-simulation with python-control (issue 4)."""
