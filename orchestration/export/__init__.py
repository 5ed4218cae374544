"""A system in other tools' formats: an SSP 1.0 package (`ssp.export_ssp`, for libcosim and Ecos) and one FMI
2.0 container FMU (`container.export_container`, for ``fmpy simulate``). Both read the system the engine runs
(`orchestration.engine.System`)."""

from __future__ import annotations

from .container import export_container
from .ssp import export_ssp

__all__ = ["export_ssp", "export_container"]
