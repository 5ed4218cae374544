"""The loop of a run that nobody supervises: the supervised loop's own source, compiled without its call marks.

A supervised run (`orchestration.engine.supervisor`) stores the code of every FMU call just before making it
(``mark.value = code``: the compiled call tuples end with that code, `orchestration.engine.calls.CallTable`), so
that its supervisor can name the call its master died or hung in. Each store costs the master about 35 ns, one
percentage point of the master's share at the motor level: a run that is not supervised must not pay it. Its
loop is therefore the same source, compiled again (`without_marks`) with every trace of the mark channel taken
out of the syntax tree:

- a statement ``mark.value = ...`` or ``mark = ...``;
- the target ``code`` of a ``for`` loop's tuple (the call tuples have no code then);
- an argument or parameter ``mark``;
- a name in `RENAMES` becomes its plain twin (``_call_all`` -> ``_call_all_plain``).

The result keeps the source's file name and line numbers (a traceback points into the function as written),
and refuses a function that still mentions ``mark`` or ``code`` afterwards (an edit the rules above miss).
There is one loop to read and to change; `tests/test_supervised.py` checks that the two agree.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from collections.abc import Callable
from typing import Any

__all__ = ["RENAMES", "without_marks"]

RENAMES = {"_call_all": "_call_all_plain"}
"""Names the plain variant uses instead (functions compiled by `without_marks` themselves)."""


def _is_mark(node: ast.AST) -> bool:
    """``mark`` or ``mark.value``."""
    if isinstance(node, ast.Attribute):
        node = node.value
    return isinstance(node, ast.Name) and node.id == "mark"


class _Unmark(ast.NodeTransformer):
    def visit_Assign(self, node: ast.Assign) -> ast.AST | None:
        if len(node.targets) == 1 and _is_mark(node.targets[0]):
            return None
        return self.generic_visit(node)

    def visit_For(self, node: ast.For) -> ast.AST:
        if isinstance(node.target, ast.Tuple):
            node.target.elts = [e for e in node.target.elts if not (isinstance(e, ast.Name) and e.id == "code")]
        return self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> ast.AST:
        node.args = [a for a in node.args if not _is_mark(a)]
        return self.generic_visit(node)

    def visit_arguments(self, node: ast.arguments) -> ast.AST:
        node.args = [a for a in node.args if a.arg != "mark"]
        return node

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id in RENAMES:
            node.id = RENAMES[node.id]
        return node

    def generic_visit(self, node: ast.AST) -> ast.AST:
        node = super().generic_visit(node)
        for name in ("body", "orelse", "finalbody"):   # a block left empty by a removed statement
            block = getattr(node, name, None)
            if isinstance(block, list) and not block and name == "body":
                block.append(ast.Pass())
        return node


def without_marks(function: Callable[..., Any]) -> Callable[..., Any]:
    """`function` (a module-level function or a method: no closure, no ``super()``) compiled again without its
    call marks (module docstring), with the same globals, file name and line numbers.

    Raises
    ------
    ValueError
        If the compiled variant would still use ``mark`` or ``code``.
    """
    lines, first = inspect.getsourcelines(function)
    tree = ast.parse(textwrap.dedent("".join(lines)))
    ast.increment_lineno(tree, first - 1)
    tree = ast.fix_missing_locations(_Unmark().visit(tree))
    left = sorted({n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and n.id in ("mark", "code")})
    if left:
        raise ValueError(f"{function.__qualname__}: {', '.join(left)} still used without the call marks")
    namespace: dict[str, Any] = {}
    exec(compile(tree, inspect.getsourcefile(function) or "<unmarked>", "exec"), function.__globals__, namespace)
    plain = namespace[function.__name__]
    plain.__qualname__ = function.__qualname__ + "_plain"
    plain.__doc__ = function.__doc__
    return plain
