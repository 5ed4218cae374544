"""The rate check: before a run, a verdict on whether the chosen rates keep the co-simulation's loops stable.

One pipeline, one module a stage (docs/rate-check.md): `case`, `trajectory` and `linearization`, `maps`, `growth`,
`start`, `findings`, `decision`, `search`, `book`, `messages`, `rules`. Reading a cached verdict imports neither
python-control nor scipy.
"""
from __future__ import annotations

from . import rules
from .case import Actuation, Case, rates_text
from .decision import Status, Verdict, decide, judge, profile, verdict
from .findings import REGISTRY, Finding
from .messages import Level, Message, Mode, messages
from .search import slowest_rate

__all__ = ["rules", "Actuation", "Case", "rates_text", "Status", "Verdict", "decide", "judge", "profile", "verdict",
           "REGISTRY", "Finding", "Level", "Message", "Mode", "messages", "slowest_rate"]
