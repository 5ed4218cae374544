"""Typed validation of scenario and system files, before anything runs.

A file is checked against a schema (`Spec` objects): every message names the file, the key path, what was
expected (type and range) and the value found, e.g. ``s.toml: rates.plant: expected a rate in Hz > 0, found
'fast'``; an unknown key names the nearest known one (`difflib`) and lists the valid keys. An empty file is an
error. `orchestration.scenarios.load_scenario` and `orchestration.engine.system.load_system` call `check_file`;
`orchestration.runspec.resolve_run` therefore validates every file of every command.
"""
from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError

__all__ = ["Spec", "Number", "Text", "Choice", "Numbers", "Table", "Tables", "Scalar",
           "check_file", "check_value", "nearest", "unknown_key_message"]


def nearest(name: str, known: Iterable[str]) -> str | None:
    """The known name closest to `name` (difflib), or None if none is close."""
    match = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return match[0] if match else None


def unknown_key_message(key: str, known: Iterable[str], what: str = "key") -> str:
    """``unknown key(s) 'stop_tme' (did you mean 'stop_time'?); valid: ...`` (`known` in its order)."""
    known = list(known)
    guess = nearest(key, known)
    hint = f" (did you mean {guess!r}?)" if guess else ""
    return f"unknown {what}(s) {key!r}{hint}; valid: {', '.join(known) or 'none'}"


def _found(value: Any) -> str:
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list):
        return f"an array {value!r}" if len(repr(value)) < 60 else "an array"
    return repr(value)


class Spec:
    """A value's expected type: `check` returns the value or raises ConfigError (``key: expected ...``)."""

    what = "a value"

    @property
    def expected(self) -> str:
        """What the value must be, for the message."""
        return self.what

    def check(self, value: Any, key: str) -> Any:
        raise NotImplementedError

    def fail(self, value: Any, key: str) -> ConfigError:
        return ConfigError(f"{key}: expected {self.expected}, found {_found(value)}")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Number(Spec):
    """A finite number; `positive` requires > 0; `unit` goes into the message."""

    positive: bool = False
    what: str = "a finite number"

    @property
    def expected(self) -> str:
        return self.what + (" > 0" if self.positive and ">" not in self.what else "")

    def check(self, value: Any, key: str) -> float:
        if not _is_number(value) or not math.isfinite(value) or (self.positive and value <= 0):
            raise self.fail(value, key)
        return float(value)


@dataclass(frozen=True)
class Text(Spec):
    """A string."""

    what = "a string"

    def check(self, value: Any, key: str) -> str:
        if not isinstance(value, str):
            raise self.fail(value, key)
        return value


@dataclass(frozen=True)
class Choice(Spec):
    """One of `choices` (strings); a near miss names the nearest."""

    choices: tuple[str, ...]

    @property
    def expected(self) -> str:
        return "one of " + ", ".join(repr(c) for c in self.choices)

    def check(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or value not in self.choices:
            guess = nearest(value, self.choices) if isinstance(value, str) else None
            raise ConfigError(f"{key}: expected {self.expected}, found {_found(value)}"
                              + (f" (did you mean {guess!r}?)" if guess else ""))
        return value


@dataclass(frozen=True)
class Numbers(Spec):
    """An array of `length` finite numbers, described as `what`."""

    length: int
    what: str

    @property
    def expected(self) -> str:
        return f"{self.length} finite numbers {self.what}"

    def check(self, value: Any, key: str) -> tuple[float, ...]:
        if (not isinstance(value, list) or len(value) != self.length
                or not all(_is_number(v) and math.isfinite(v) for v in value)):
            raise self.fail(value, key)
        return tuple(float(v) for v in value)


@dataclass(frozen=True)
class Scalar(Spec):
    """A parameter value: a number (finite), a boolean or a string."""

    what = "a finite number, a boolean or a string"

    def check(self, value: Any, key: str) -> Any:
        if isinstance(value, (bool, str)) or (_is_number(value) and math.isfinite(value)):
            return value
        raise self.fail(value, key)


@dataclass(frozen=True)
class Table(Spec):
    """A table with known keys (`fields`); `required` must be present; others are refused by name."""

    fields: Mapping[str, Spec]
    required: tuple[str, ...] = ()
    what: str = "a table"

    def check(self, value: Any, key: str) -> dict:
        if not isinstance(value, Mapping):
            raise self.fail(value, key)
        prefix = f"{key}." if key else ""
        for name in value:
            if name not in self.fields:
                raise ConfigError(f"{key or 'top level'}: {unknown_key_message(name, self.fields)}")
        for name in self.required:
            if name not in value:
                raise ConfigError(f"{key or 'top level'}: missing key {name!r} ({self.fields[name].expected})")
        return {name: self.fields[name].check(v, prefix + name) for name, v in value.items()}


@dataclass(frozen=True)
class Tables(Spec):
    """A table of free keys (e.g. instance names) whose values all have the spec `of`.

    `keys` (optional) lists the valid keys: another key is refused naming the nearest valid one.
    """

    of: Spec
    what: str = "a table"
    keys: tuple[str, ...] | None = None

    def check(self, value: Any, key: str) -> dict:
        if not isinstance(value, Mapping):
            raise self.fail(value, key)
        if self.keys is not None:
            for name in value:
                if name not in self.keys:
                    raise ConfigError(f"{key}: {unknown_key_message(name, self.keys, 'instance')}")
        return {name: self.of.check(v, f"{key}.{name}") for name, v in value.items()}


def check_value(spec: Spec, value: Any, key: str, source: str | Path) -> Any:
    """Check one value, the message starting with `source` (a file or a flag)."""
    try:
        return spec.check(value, key)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def check_file(path: Path, data: Mapping[str, Any], schema: Table, kind: str) -> dict:
    """Check the parsed TOML `data` of `path` against `schema`; an empty file is an error.

    Parameters
    ----------
    path : pathlib.Path
        The file (named in every message).
    data : mapping
        Its parsed content.
    schema : Table
        The top-level table's spec.
    kind : str
        ``"scenario"`` or ``"system"``, for the empty-file message.

    Returns
    -------
    dict
        The checked data (numbers as floats).

    Raises
    ------
    ConfigError
        Naming the file, the key path, the expected type or range and the value found.
    """
    if not data:
        raise ConfigError(f"{path}: the file is empty (or holds only comments); a {kind} file needs at least "
                          + ("stop_time and [parameters.<instance>] or a level" if kind == "scenario"
                             else "one [instances.<name>] table with fmu and step"))
    return check_value(schema, data, "", path)
