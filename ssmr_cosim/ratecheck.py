"""The rate check as a run meets it: the messages before the run, and the verdict the result carries.

This is the one module of the API that calls the rate check (`pre_check`, `verdict_of`); `route` is the one
place that turns the check's texts into typed messages.
"""
from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from orchestration.runspec import ResolvedRun
from orchestration.scenarios import LEVELS, load_level

from .extras import missing_extra

__all__ = ["Status", "Verdict", "Message", "CHECK_ENV", "check_mode", "pre_check", "route", "verdict_of", "not_checked"]


class Status(enum.StrEnum):
    """What the rate check says of a run's rates."""

    STABLE = "stable"
    UNSTABLE = "unstable"
    NOT_CHECKED = "not checked"


@dataclass(frozen=True)
class Verdict:
    """The rate check's verdict on a run's rates over the whole run.

    Attributes
    ----------
    status : Status
    findings : tuple of str
        The kinds of the findings that make it unstable (``growth``, ``damping``, ``start``, ``trajectory``).
    message : str
        One line: the rates, the coupling and why (or why the run was not checked).
    detail : object, optional
        The check's own record of the verdict, when there is one.
    """

    status: Status
    findings: tuple[str, ...] = ()
    message: str = ""
    detail: Any = None


@dataclass(frozen=True)
class Message:
    """A line a run says before or after it steps: ``kind`` is ``"warning"``, ``"note"`` or ``"info"``."""

    kind: str
    text: str

    def __str__(self) -> str:
        return self.text if self.kind == "info" else f"{self.kind}: {self.text}"


Say = Callable[[Message], None]


def not_checked(why: str) -> Verdict:
    """A verdict of `Status.NOT_CHECKED` saying why."""
    return Verdict(Status.NOT_CHECKED, (), why)


CHECK_ENV = "SSMR_COSIM_HORIZON"
"""Environment variable: when the rate check runs (`orchestration.check.Mode`): ``on`` (default) computes a verdict
that is not cached, ``cached`` gives only a cached one, ``off`` none."""


def check_mode() -> str:
    """CHECK_ENV's value (default ``on``; case and spaces ignored).

    Raises
    ------
    ConfigError
        For another value, naming the variable and the values it takes.
    """
    import os
    from orchestration.engine.errors import ConfigError
    raw = os.environ.get(CHECK_ENV, "on")
    mode = raw.strip().lower()
    if mode not in ("on", "cached", "off"):
        raise ConfigError(f"{CHECK_ENV}={raw!r}: expected one of on, cached, off (on: compute the rate check when not "
                          "cached; cached: only a cached verdict; off: no rate check)")
    return mode


def route(resolved: ResolvedRun, message: Any) -> Message:
    """The check's message (`orchestration.check.Message`) as the API's: a note as it is, a warning named by the
    run (under ``--quiet`` a warning of ``ssmr-cosim paper`` must still say which run it is for)."""
    from orchestration.check import Level
    if message.level is Level.NOTE:
        return Message("note", message.text)
    return Message("warning", f"{resolved.name} at level {resolved.level}: {message.text}")


def _adapt(record: Any) -> Verdict:
    """The check's verdict (`orchestration.check.Verdict`) as the API's `Verdict`."""
    status = Status.STABLE if record.stable else Status.UNSTABLE
    return Verdict(status, tuple(record.kinds), record.summary(), record)


def verdict_of(resolved: ResolvedRun) -> Verdict:
    """The whole-run verdict at the run's rates and coupling if the check has given it (read from its cache;
    nothing is computed here)."""
    from orchestration.check import Case
    from orchestration.check.book import book_of
    from orchestration.check.decision import known_verdict
    try:
        case = Case.from_run(resolved)
        book = book_of(case, True)
        known = known_verdict(book, book.key(case.rates, case.scheme))
    except Exception as exc:      # the check must never stop a run: the verdict says why there is none
        return not_checked(f"the verdict could not be read ({type(exc).__name__}: {exc})")
    if known is None:
        return not_checked("the whole run is not checked at these parameters and rates")
    return _adapt(known)


def pre_check(resolved: ResolvedRun, say: Say) -> Verdict:
    """Check a resolved run's rates before it runs: `say` each message as it comes (a note on a first-time
    computation before it), return the verdict.

    It runs for scenarios and for system files whose FMU models are those of a level topology (the check
    models closed loops of the project's FMUs only); with ``SSMR_COSIM_HORIZON=off`` it says so in one note and
    the verdict is `Status.NOT_CHECKED`.
    """
    span = float(resolved.system.stop_time) - float(resolved.system.start_time)
    for inst in resolved.system.instances:   # what the rate check cannot call unstable: no feedback at all
        if inst.step > span:
            say(Message("warning", f"{resolved.name} at level {resolved.level}: {inst.name} steps every "
                        f"{inst.step:.4g} s ({1.0 / inst.step:.4g} Hz), longer than the run ({span:g} s): it steps "
                        f"only at the start and holds its outputs for the whole run; give it a rate above "
                        f"{1.0 / span:.4g} Hz"))
    if resolved.scenario is None:
        models = sorted(resolved.info.get("models", {}).get(i.name, "?") for i in resolved.system.instances)
        if all(models != sorted(m for m, _, _ in load_level(lv).instances.values()) for lv in LEVELS):
            why = (f"no stability pre-check: the FMU models ({', '.join(models)}) are not those of a level "
                   f"({', '.join(LEVELS)})")
            say(Message("note", why))
            return not_checked(why)
    module = missing_extra("analysis")
    if module is not None:   # the engine runs without the analysis stack; only its rate check needs it
        why = (f"no rate check: it needs the [analysis] extra ({module} is not installed): "
               "pip install 'ssmr-cosim[analysis]'")
        say(Message("note", why))
        return not_checked(why)
    from orchestration.check import Case, messages
    mode = check_mode()
    found = None
    for message in messages(Case.from_run(resolved), mode):
        say(route(resolved, message))
        found = message.verdict if message.verdict is not None else found
    if found is not None:
        return _adapt(found)
    if mode == "off":
        return not_checked(f"{CHECK_ENV}=off: these rates are not judged")
    return verdict_of(resolved)
