"""The optional extras of the distribution (pyproject.toml) and the one-line refusal of a command without one."""
from __future__ import annotations

import importlib.util

from orchestration.engine.errors import ConfigError

__all__ = ["EXTRAS", "MissingExtra", "missing_extra", "require_extra"]

EXTRAS = {"analysis": ("control", "scipy", "threadpoolctl"), "sweep": ("distributed", "control", "scipy")}
"""The optional extras of pyproject.toml, by the modules a command needs from each."""


class MissingExtra(ConfigError):
    """A command needs an optional extra that is not installed."""


def missing_extra(extra: str) -> str | None:
    """The first module of `extra` (`EXTRAS`) that is not installed, or None."""
    return next((m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None), None)


def require_extra(extra: str, command: str) -> None:
    """Refuse `command` in one line naming the extra when a module of `extra` is missing.

    Raises
    ------
    MissingExtra
        A `ConfigError` (exit code 2): ``ssmr-cosim <command> needs the [<extra>] extra ...``.
    """
    module = missing_extra(extra)
    if module is not None:
        raise MissingExtra(f"ssmr-cosim {command} needs the [{extra}] extra ({module} is not installed): "
                           f"pip install 'ssmr-cosim[{extra}]'")
