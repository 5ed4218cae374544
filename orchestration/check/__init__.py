"""The rate check: before a run, a verdict on whether the chosen rates keep the co-simulation's loops stable.

One pipeline, one module a stage (docs/rate-check.md):

- `case`: what is judged (`Case`: the resolved run typed);
- `trajectory`: the continuous closed loop's trajectory and the instances linearized along it (`linearization`:
  the one linearizer of the model math);
- `maps`: the master's Read / Set / Step compiled into linear maps, their powers and products;
- `growth`: what sampling adds to the growth of a perturbation along the run, composed at the master's events;
- `start`: the co-simulated start at the levels with an actuation limit;
- `findings`: the registry of findings; `decision`: the one `decide`, the `Verdict`, `judge` and `verdict`;
- `search`: the slowest rates the check calls stable;
- `book`: the cache, keyed by the case, the rules and every source a verdict depends on;
- `messages`: what `ssmr-cosim run` prints; `rules`: every threshold, in one table.

Reading a cached verdict imports neither python-control nor scipy.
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
