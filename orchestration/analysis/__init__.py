"""`ssmr-cosim analyze`: the level's loops linearized at operating points, with python-control (docs/analysis.md):
`systems`, `operating`, `loops`, `frozen`, `report`, `horizon_figure`, `cli`. The rate check is `orchestration.check`.
"""
from __future__ import annotations

__all__ = ["systems", "operating", "loops", "frozen", "report", "horizon_figure", "cli"]
