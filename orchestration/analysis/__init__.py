"""`ssmr-cosim analyze`: the level's loops linearized at operating points, with python-control (docs/analysis.md).

Modules: `systems` (each component as a python-control system from the model math, the linear closed loop),
`operating` (operating points), `loops` (loop transfer functions, margins, bandwidth, poles, figures), `frozen`
(the sampled-data loop frozen at a point: discrete poles and loop responses, on the rate check's own maps),
`report` (the analysis of a case, its tables and markdown), `horizon_figure` (the rate check's figure), `cli` (the
command's handler). The rate check itself, whose verdict `analyze` reports, is `orchestration.check`.
"""
from __future__ import annotations

__all__ = ["systems", "operating", "loops", "frozen", "report", "horizon_figure", "cli"]
