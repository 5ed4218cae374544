"""The coupling schedule: which outputs are read, which inputs set and which instances stepped, in which order.

This module is the one description of the master's ordering. `orchestration.engine.master` compiles it into ctypes
calls; `orchestration.check.maps` compiles the same plan into matrices, so the rate verdicts
describe the master that runs. It is pure: no FMI, no fmpy, no numpy.

Time is an integer tick counter ``k``. Instance ``i`` makes one communication step every ``ticks[i]`` ticks
and is *due* at tick ``k`` when ``k % ticks[i] == 0``. A tick's plan depends only on which instances are due;
it has two parts:

- ``sample``: the operations that bring the value table to ``t_k`` (the master records a row after them);
- ``advance``: the operations that step the due instances from ``t_k``.

Gauss-Seidel (default), per tick:

1. every due instance's outputs are read (``Read``), except those of feedthrough instances nobody reads before
   their own evaluation in step 2 (``read_early``) and those read right after their previous step;
2. the due instances with direct feedthrough, in topological order of the feedthrough graph, get their inputs
   (``Set``) and their outputs are read again (``Read``): no extra delay through a feedthrough instance;
3. (``advance``) the due instances step (``Step``): first those with feedthrough, then the others (those with
   steps longer than one tick first), in instance order. Each gets its inputs just before its step, except a
   feedthrough instance whose inputs of step 2 are still current (``set_late`` False). An instance without
   feedthrough whose step is one tick has its outputs read right after its step, so the instances stepped
   after it in the same tick see its newest outputs.

Jacobi (classic, as libcosim's fixed-step algorithm), per tick: ``Read`` of every due instance, then ``Set`` of
every due instance from that table (``sample``), then ``Step`` of every due instance in instance order
(``advance``). A feedthrough instance's outputs read at ``t_k`` come from its inputs of the previous tick: one
step of delay per feedthrough connection. Before the first step (`Schedule.initial`) every instance is read,
and for Jacobi the initial values are then resolved through the feedthrough graph in topological order.

At stop time (`Schedule.final`) the value table is brought to the stop time as in ``sample`` with every
instance due (nothing steps any more).

The container scheme (``"container"``) is the coupling of the container FMU of `orchestration.export.container` (fmpy's
container binary): as Gauss-Seidel, except that no instance is read right after its step, so an instance
without feedthrough never sees another one's post-step outputs in the same tick (both step with each other's
outputs of ``t_k``, as in Jacobi), while the feedthrough instances are evaluated at ``t_k`` from the newest
outputs.

Loops are judged per variable. The feedthrough graph of the instances (an edge where a connection enters an
input that some output of the target depends on) orders the evaluations when it is acyclic. When it has a
cycle, the graph of the variables decides: a connection joins an output to an input, and an instance joins
each input to the outputs that declare a direct dependency on it (FMI 2.0 ``<ModelStructure><Outputs>``; an
output without ``dependencies`` depends on every input). Only a cycle there is an algebraic loop
(`AlgebraicLoopError`, naming the variables on it); otherwise the feedthrough instances are evaluated
variable by variable in topological order of that graph (`Schedule.sequence`: ``Set``/``Read`` of named
variables), then read whole.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Mapping, NamedTuple, Sequence, Union

from .errors import ConfigError

__all__ = ["SCHEMES", "Read", "Set", "Step", "Op", "TickPlan", "Schedule", "build_schedule",
           "AlgebraicLoopError", "Dependencies", "feedthrough_graph", "strongly_connected", "topological_order"]

SCHEMES = ("gauss_seidel", "jacobi", "container")
"""The coupling schemes the master implements (``container``: the container FMU's, `orchestration.export.container`)."""


class Read(NamedTuple):
    """Read the connected or recorded outputs of instance ``instance`` into the value table (``variables``:
    only these outputs; None: every one)."""

    instance: int
    variables: tuple[str, ...] | None = None


class Set(NamedTuple):
    """Set the connected inputs of instance ``instance`` from the value table (``variables``: only these
    inputs; None: every one)."""

    instance: int
    variables: tuple[str, ...] | None = None


class Step(NamedTuple):
    """One communication step of instance ``instance`` over ``ticks`` base ticks."""

    instance: int
    ticks: int


Op = Union[Read, Set, Step]


class TickPlan(NamedTuple):
    """The operations of one tick: ``sample`` (value table at ``t_k``), then ``advance`` (steps from ``t_k``)."""

    sample: tuple[Op, ...]
    advance: tuple[Op, ...]

    @property
    def ops(self) -> tuple[Op, ...]:
        """`sample` then `advance`: the tick in one sequence."""
        return self.sample + self.advance


class AlgebraicLoopError(ConfigError):
    """The direct-feedthrough graph has a cycle; the master cannot order the evaluations of its instances."""


def _split(port: str, names: Sequence[str], what: str) -> tuple[int, str]:
    instance, dot, variable = port.partition(".")
    if not dot or not variable:
        raise ConfigError(f"{what} {port!r} must be 'instance.variable'")
    if instance not in names:
        raise ConfigError(f"{what} {port!r}: unknown instance {instance!r} (instances: {', '.join(names)})")
    return list(names).index(instance), variable


def strongly_connected(n: int, edges: dict[int, set[int]]) -> list[list[int]]:
    """Strongly connected components of a graph on ``0 .. n-1`` (Tarjan's algorithm), in discovery order.

    Parameters
    ----------
    n : int
        Number of vertices.
    edges : dict of int to set of int
        Successors of each vertex (missing key: none).

    Returns
    -------
    list of list of int
        The components, each sorted.
    """
    index: dict[int, int] = {}
    low: dict[int, int] = {}
    stack: list[int] = []
    on_stack: set[int] = set()
    components: list[list[int]] = []

    def visit(v: int) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            components.append(sorted(component))

    for v in range(n):
        if v not in index:
            visit(v)
    return components


def topological_order(n: int, edges: dict[int, set[int]]) -> list[int]:
    """Kahn's algorithm on an acyclic graph on ``0 .. n-1``, ties broken by vertex number."""
    indegree = [0] * n
    for targets in edges.values():
        for w in targets:
            indegree[w] += 1
    ready = sorted(v for v in range(n) if indegree[v] == 0)
    order = []
    while ready:
        v = ready.pop(0)
        order.append(v)
        for w in sorted(edges.get(v, ())):
            indegree[w] -= 1
            if indegree[w] == 0:
                ready.append(w)
                ready.sort()
    return order


Dependencies = Union[frozenset, Mapping]
"""Per instance, its direct feedthrough: a mapping of each output to the inputs it depends on directly, or
(coarser) a frozenset of inputs on which every output is taken to depend."""


def _inputs_of(dependencies: Dependencies) -> frozenset[str]:
    if isinstance(dependencies, Mapping):
        return frozenset().union(*dependencies.values()) if dependencies else frozenset()
    return frozenset(dependencies)


def _depends(dependencies: Dependencies, output: str, input_: str) -> bool:
    if isinstance(dependencies, Mapping):
        return input_ in dependencies.get(output, ())
    return input_ in dependencies


def _cycle(start: tuple, edges: dict[tuple, list[tuple]], members: set[tuple]) -> list[tuple]:
    """A cycle through `start` inside the strongly connected set `members` (depth-first, first found)."""
    path, seen = [start], {start}

    def visit(v: tuple) -> bool:
        for w in edges.get(v, ()):
            if w == start:
                return True
            if w in members and w not in seen:
                seen.add(w)
                path.append(w)
                if visit(w):
                    return True
                path.pop()
        return False

    visit(start)
    return path


def _plan(
    names: Sequence[str], dependencies: Sequence[Dependencies], connections: Sequence[tuple[str, str]]
) -> tuple[list[bool], list[int], list[bool], list[bool], tuple[Op, ...]]:
    """`feedthrough_graph`'s result and the variable-level `Schedule.sequence` (empty unless needed)."""
    n = len(names)
    if len(dependencies) != n:
        raise ConfigError(f"feedthrough inputs are given for {len(dependencies)} instances, expected {n}")
    conns = [(*_split(s, names, "connection source"), *_split(t, names, "connection target"))
             for s, t in connections]
    ft_inputs = [_inputs_of(d) for d in dependencies]
    edges: dict[int, set[int]] = {}
    feedthrough = [False] * n
    for si, _, ti, tv in conns:
        if tv in ft_inputs[ti]:
            edges.setdefault(si, set()).add(ti)
            feedthrough[ti] = True
    cyclic = [c for c in strongly_connected(n, edges) if len(c) > 1 or c[0] in edges.get(c[0], ())]
    if not cyclic:
        position = {ii: p for p, ii in enumerate(topological_order(n, edges))}
        order = sorted((ii for ii in range(n) if feedthrough[ii]), key=position.__getitem__)
        read_early = [True] * n
        set_late = [True] * n
        for ii in order:
            read_early[ii] = any(
                si == ii and feedthrough[ti] and position[ti] <= position[ii] for si, _, ti, _ in conns
            )
            set_late[ii] = any(
                ti == ii and feedthrough[si] and position[si] >= position[ii] for si, _, ti, _ in conns
            )
        return feedthrough, order, read_early, set_late, ()
    # the instances form a cycle: the variables decide (nodes ("o"|"i", instance, variable))
    outputs_of: dict[int, list[str]] = {}
    for si, sv, _, _ in conns:
        if sv not in outputs_of.setdefault(si, []):
            outputs_of[si].append(sv)
    var_edges: dict[tuple, list[tuple]] = {}
    nodes: list[tuple] = []
    for si, sv, ti, tv in conns:
        for node in (("o", si, sv), ("i", ti, tv)):
            if node not in var_edges:
                var_edges[node] = []
                nodes.append(node)
        var_edges[("o", si, sv)].append(("i", ti, tv))
    for node in list(nodes):
        if node[0] == "i":
            ti, tv = node[1], node[2]
            var_edges[node] = [("o", ti, y) for y in outputs_of.get(ti, ()) if _depends(dependencies[ti], y, tv)]
    nodes.sort(key=lambda v: (v[1], v[0] == "i", v[2]))
    number = {v: j for j, v in enumerate(nodes)}
    numbered = {number[v]: {number[w] for w in ws} for v, ws in var_edges.items()}
    for component in strongly_connected(len(nodes), numbered):
        if len(component) > 1 or component[0] in numbered.get(component[0], ()):
            members = {nodes[j] for j in component}
            loop = _cycle(nodes[component[0]], var_edges, members)
            text = " -> ".join(f"{names[v[1]]}.{v[2]}" for v in loop + [loop[0]])
            involved = sorted({v[1] for v in loop})
            raise AlgebraicLoopError(
                f"algebraic loop between instances {', '.join(names[i] for i in involved)}: the variables "
                f"{text} form a cycle of connections and direct dependencies (an output's <Dependencies> on an "
                "input); break it with an output that does not depend directly on that input"
            )
    sequence: list[Op] = []
    for j in topological_order(len(nodes), numbered):
        kind, ii, var = nodes[j]
        if not feedthrough[ii]:
            continue  # read in the sample's first part, set just before its step
        op_type = Set if kind == "i" else Read
        if sequence and type(sequence[-1]) is op_type and sequence[-1].instance == ii:
            sequence[-1] = op_type(ii, sequence[-1].variables + (var,))
        else:
            sequence.append(op_type(ii, (var,)))
    order = list(dict.fromkeys(op.instance for op in sequence))
    order += [ii for ii in range(n) if feedthrough[ii] and ii not in order]
    sequence += [Read(ii) for ii in order]  # every read output, from the inputs of t_k
    return feedthrough, order, [True] * n, [True] * n, tuple(sequence)


def feedthrough_graph(
    names: Sequence[str], feedthrough_inputs: Sequence[Dependencies], connections: Sequence[tuple[str, str]]
) -> tuple[list[bool], list[int], list[bool], list[bool]]:
    """Feedthrough flags, topological order of the feedthrough instances, and the Gauss-Seidel shortcuts.

    An instance has feedthrough if one of its connected inputs reaches an output directly. ``read_early[i]`` is
    False when its first read of a tick is useless (nothing reads it before its evaluation in topological
    order); ``set_late[i]`` is False when its inputs of that evaluation are still current at its step (every
    source was updated before it). When the instances form a cycle whose variables do not, ``order`` is the
    order of first evaluation in the variable-level sequence (`build_schedule`), and every flag is True.

    Parameters
    ----------
    names : sequence of str
        Instance names, in instance order.
    feedthrough_inputs : sequence of (frozenset of str or mapping of str to frozenset of str)
        Per instance, each output's direct dependencies (output -> inputs), or the inputs some output depends
        on directly (every output then counts as depending on all of them).
    connections : sequence of (str, str)
        ``(source, target)`` as ``"instance.output"``, ``"instance.input"``.

    Returns
    -------
    feedthrough, order, read_early, set_late : list
        Per-instance flags and the feedthrough instances in topological order.

    Raises
    ------
    AlgebraicLoopError
        If the variables form a cycle of direct feedthrough (the message names its instances and variables).
    """
    return _plan(names, feedthrough_inputs, connections)[:4]


@dataclass(frozen=True)
class Schedule:
    """The master's coupling schedule of one system (build it with `build_schedule`).

    Attributes
    ----------
    names : tuple of str
        Instance names; operations refer to instances by their position here.
    ticks : tuple of int
        Base ticks per communication step of each instance.
    scheme : str
        ``"gauss_seidel"`` or ``"jacobi"``.
    feedthrough, order, read_early, set_late
        As returned by `feedthrough_graph`.
    """

    names: tuple[str, ...]
    ticks: tuple[int, ...]
    scheme: str
    feedthrough: tuple[bool, ...]
    order: tuple[int, ...]
    read_early: tuple[bool, ...]
    set_late: tuple[bool, ...]
    sequence: tuple[Op, ...] = ()
    """When the instances form a feedthrough cycle whose variables do not: the evaluation of the feedthrough
    instances variable by variable (``Set``/``Read`` of named variables, then a whole ``Read`` of each), used in
    place of ``Set``/``Read`` of each instance in `order`; empty otherwise."""
    _plans: dict[tuple[bool, ...], TickPlan] = field(default_factory=dict, compare=False, repr=False)

    @property
    def period(self) -> int:
        """Ticks after which the pattern of due instances repeats (lcm of `ticks`)."""
        return math.lcm(*self.ticks)

    def due(self, k: int) -> tuple[bool, ...]:
        """Which instances are due at tick `k`."""
        return tuple(k % nt == 0 for nt in self.ticks)

    def read_after_step(self, ii: int) -> bool:
        """Gauss-Seidel reads instance `ii` right after its step (no feedthrough, one-tick step)."""
        return self.scheme == "gauss_seidel" and not self.feedthrough[ii] and self.ticks[ii] == 1

    def evaluation(self, due: Sequence[bool]) -> list[Op]:
        """The feedthrough instances due, evaluated in order: ``Set`` then ``Read`` of each (per instance, or
        per variable from `sequence`)."""
        if self.sequence:
            return [op for op in self.sequence if due[op.instance]]
        ops: list[Op] = []
        for ii in self.order:
            if due[ii]:
                ops += [Set(ii), Read(ii)]
        return ops

    def _sample(self, due: tuple[bool, ...], stepping: bool) -> list[Op]:
        n = len(self.names)
        ops: list[Op] = []
        if self.scheme == "jacobi":  # every output at t_k, then every input from that table
            ops += [Read(ii) for ii in range(n) if due[ii]]
            ops += [Set(ii) for ii in range(n) if due[ii]]
            return ops
        for ii in range(n):
            if due[ii] and (not self.feedthrough[ii] or self.read_early[ii]) and not (
                    stepping and self.read_after_step(ii)):
                ops.append(Read(ii))
        return ops + self.evaluation(due)

    def _advance(self, due: tuple[bool, ...]) -> list[Op]:
        n = len(self.names)
        if self.scheme == "jacobi":
            return [Step(ii, self.ticks[ii]) for ii in range(n) if due[ii]]
        ops: list[Op] = []
        # feedthrough first, then longer steps, then one-tick steps, each group in instance order
        for ii in sorted(range(n), key=lambda ii: (not self.feedthrough[ii], self.read_after_step(ii))):
            if due[ii]:
                if not self.feedthrough[ii] or self.set_late[ii]:
                    ops.append(Set(ii))
                ops.append(Step(ii, self.ticks[ii]))
                if self.read_after_step(ii):
                    ops.append(Read(ii))
        return ops

    def tick(self, due: Sequence[bool]) -> TickPlan:
        """The plan of a tick at which the instances flagged in `due` are due (cached per pattern)."""
        key = tuple(bool(d) for d in due)
        if len(key) != len(self.names):
            raise ValueError(f"due has {len(key)} flags, expected one per instance ({len(self.names)})")
        plan = self._plans.get(key)
        if plan is None:
            plan = TickPlan(tuple(self._sample(key, True)), tuple(self._advance(key)))
            self._plans[key] = plan
        return plan

    def at(self, k: int) -> TickPlan:
        """The plan of tick `k`."""
        return self.tick(self.due(k))

    @property
    def initial(self) -> tuple[Op, ...]:
        """Before the first tick: read every instance; Jacobi then resolves the feedthrough graph."""
        ops: list[Op] = [Read(ii) for ii in range(len(self.names))]
        if self.scheme == "jacobi":
            # initial values made consistent (as libcosim's initialization does) before Jacobi's first step
            ops += self.evaluation((True,) * len(self.names))
        return tuple(ops)

    @property
    def final(self) -> tuple[Op, ...]:
        """At stop time: the value table brought to the stop time with every instance due, nothing stepped."""
        return tuple(self._sample((True,) * len(self.names), False))

    def describe(self, ops: Sequence[Op]) -> list[str]:
        """Operations as text, e.g. ``["read plant", "set ctrl", "step ctrl 2"]`` (tests, debugging)."""
        text = []
        for op in ops:
            word = type(op).__name__.lower()
            extra = f" {op.ticks}" if isinstance(op, Step) else (
                f" {','.join(op.variables)}" if getattr(op, "variables", None) else "")
            text.append(f"{word} {self.names[op.instance]}{extra}")
        return text


def build_schedule(
    names: Sequence[str],
    ticks: Sequence[int],
    feedthrough_inputs: Sequence[frozenset[str]],
    connections: Sequence[tuple[str, str]],
    scheme: str = "gauss_seidel",
) -> Schedule:
    """The coupling schedule of a system.

    Parameters
    ----------
    names : sequence of str
        Instance names, in instance order (the order breaks ties of the schedule).
    ticks : sequence of int
        Per instance, its communication step as a whole number (>= 1) of base ticks.
    feedthrough_inputs : sequence of (mapping of str to frozenset of str, or frozenset of str)
        Per instance, each output's direct dependencies on inputs (FMI ``ModelStructure`` dependencies), or the
        inputs some output depends on directly (then every output counts as depending on all of them).
    connections : sequence of (str, str)
        ``(source, target)`` pairs, ``"instance.output"`` to ``"instance.input"``.
    scheme : {"gauss_seidel", "jacobi", "container"}
        Coupling scheme.

    Returns
    -------
    Schedule

    Raises
    ------
    ConfigError
        If a tick count is not a positive integer, the scheme is unknown or a connection names an unknown instance.
    AlgebraicLoopError
        If the variables form a cycle of direct feedthrough (a cycle of instances alone is no loop).
    """
    names = tuple(names)
    if len(set(names)) != len(names):
        raise ConfigError(f"instance names must be unique, got {', '.join(names)}")
    if scheme not in SCHEMES:
        raise ConfigError(f"scheme must be one of {', '.join(SCHEMES)}, got {scheme!r}")
    if len(ticks) != len(names):
        raise ConfigError(f"{len(ticks)} tick counts for {len(names)} instances; give one per instance")
    for name, nt in zip(names, ticks):
        if isinstance(nt, bool) or not isinstance(nt, numbers.Integral) or nt < 1:
            raise ConfigError(f"instance {name!r}: ticks per step must be a positive integer, got {nt!r}")
    ticks = tuple(int(nt) for nt in ticks)
    feedthrough, order, read_early, set_late, sequence = _plan(names, feedthrough_inputs, connections)
    return Schedule(names, ticks, scheme, tuple(feedthrough), tuple(order), tuple(read_early),
                    tuple(set_late), sequence)
