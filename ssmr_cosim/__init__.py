"""ssmr-cosim from Python: run, analyze, compare and sweep the skid-steering robot's co-simulation.

>>> import ssmr_cosim
>>> r = ssmr_cosim.run("paper-tracking-2", level="kinematic", rates={"kinematic": 200})   # doctest: +SKIP
>>> r.frame.shape, r.verdict.status                                                        # doctest: +SKIP

The functions take what the command line takes, as Python values, and resolve it the same way
(`orchestration.runspec.resolve_run`), with the same errors: every refusal is a `ConfigError` whose one line
names what is wrong and what would be right. docs/api.md shows a notebook end to end.

=============  =====================================================================================
`run`          check the rates, co-simulate, return the frame, status and verdict (`RunResult`); with
               ``out=`` also the CSV, its JSON sidecar and the figures (``ssmr-cosim run``)
`resolve`      the resolved run (system, rates, parameters) without running it
`analyze`      margins, poles, the rate check over the whole run and the slowest stable rates, as a
               report with tables and figures (``ssmr-cosim analyze``; the ``[analysis]`` extra)
`compare`      one result against another per signal, tube or band (``ssmr-cosim compare``)
`sweep`        a study of many runs on Dask workers (``ssmr-cosim sweep``; the ``[sweep]`` extra)
=============  =====================================================================================
"""
from __future__ import annotations

from orchestration.engine.errors import ConfigError, CosimError, Interrupted, StepFailed

from .analyses import AnalysisResult, analyze
from .comparisons import ComparisonReport, compare
from .ratecheck import Message, Status, Verdict
from .runs import RunResult, resolve, results_path, run
from .studies import sweep

__all__ = ["run", "resolve", "results_path", "analyze", "compare", "sweep", "RunResult", "AnalysisResult",
           "ComparisonReport", "Verdict", "Status", "Message", "CosimError", "ConfigError", "StepFailed",
           "Interrupted"]
