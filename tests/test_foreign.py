"""FMI semantics that FMUs from outside the project rely on (issue 21), with the project's own test FMUs.

Per-variable loops (two cross-wired feedthroughs whose instances form a cycle and whose variables do not), an
FMU that ends the simulation itself, `--set` of every type and every settable variable, stop time from the
DefaultExperiment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orchestration.errors import ConfigError
from orchestration.master import run_system
from orchestration.schedule import AlgebraicLoopError
from orchestration.system import Connection, Instance, System

pytestmark = pytest.mark.fmu

H = 0.1


def cross_system(fmu: Path, scheme: str, stop: float = 1.0) -> System:
    """``a.y1 -> b.u1``, ``b.y2 -> a.u2``: ``b.x' = a.u1 + k (b.x + b.u2)`` with a.u1 = 1, k = -1."""
    return System(
        instances=(Instance("a", fmu, H, {"u1": 1.0, "k": -1.0}), Instance("b", fmu, H, {"x0": 0.25})),
        connections=(Connection("a.y1", "b.u1"), Connection("b.y2", "a.u2")),
        stop_time=stop, scheme=scheme,
    )


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_a_cycle_of_instances_that_is_no_cycle_of_variables_runs(tfmu_foreign, scheme):
    result = run_system(cross_system(tfmu_foreign["cross"], scheme))
    assert result.success, result.message
    x, y1 = result.frame["b.y2"].to_numpy(), result.frame["a.y1"].to_numpy()  # b.u2 = 0: y2 = x
    assert y1[0] == 1.0 - x[0] == 0.75   # initial values resolved variable by variable, under both schemes
    if scheme == "gauss_seidel":          # no delay: a.y1 at t_k from b.y2 of t_k
        expected = [0.25]
        for _ in range(10):
            expected.append(expected[-1] + H * (1.0 + -1.0 * expected[-1]))
        np.testing.assert_array_equal(x, expected)
        np.testing.assert_array_equal(y1, 1.0 + -1.0 * x)
    else:                                 # one step of delay through the feedthrough a (read before set)
        np.testing.assert_array_equal(y1[1:], 1.0 + -1.0 * x[:-1])
        np.testing.assert_array_equal(x[1:], x[:-1] + H * y1[:-1])


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_a_cycle_of_variables_is_refused_naming_the_variables(tfmu_foreign, scheme):
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop between instances a, b: the variables "
                                                 r"a\.y1 -> b\.u1 -> b\.y2 -> a\.u2 -> a\.y1 form a cycle"):
        run_system(cross_system(tfmu_foreign["cross_loop"], scheme))
