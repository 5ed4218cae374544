"""Where the FMU sources are: components/ of a checkout or the installed ``ssmr_components``, and its
build-time modules (build.py, native.py) loaded from their files.

The lowest layer of the orchestration that knows of the FMU sources: `orchestration.fmus` (building and
checking FMUs) and `orchestration.compiled` (this process's model math) both look the sources up here, and
this module imports neither.
"""
from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path
from types import ModuleType

__all__ = ["PROJECT_ROOT", "SOURCE_CHECKOUT", "COMPONENTS_DIR", "component_module", "build_module"]

PROJECT_ROOT = Path(__file__).resolve().parents[1]
"""The folder holding the `orchestration` package: the checkout root, or site-packages when installed."""
SOURCE_CHECKOUT = (PROJECT_ROOT / "pyproject.toml").is_file() and (PROJECT_ROOT / "components" / "build.py").is_file()
"""True when running from a source checkout (plain or editable install), False for an installed wheel."""
COMPONENTS_DIR = PROJECT_ROOT / ("components" if SOURCE_CHECKOUT else "ssmr_components")
"""The FMU wrapper scripts and build.py: components/ of the checkout, or the installed ssmr_components."""


@lru_cache(maxsize=None)
def component_module(file: str) -> ModuleType | None:
    """`COMPONENTS_DIR`/`file` (``build.py``, ``native.py``) as the module ``ssmr_components_<stem>``, or None
    when the FMU sources are not installed. Loaded from its file: components/ is not a package in a checkout."""
    path = COMPONENTS_DIR / file
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location(f"ssmr_components_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build_module() -> ModuleType | None:
    """build.py of `COMPONENTS_DIR` as a module, or None when the FMU sources are not installed."""
    return component_module("build.py")
