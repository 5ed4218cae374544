"""The value tables of one run and the rows recorded from them.

Every read output lands in a value table (one float64 table for Reals, one int32 table for Integers and
Booleans, which are both C ints in FMI 2.0); inputs are set from them. A recorded row is a copy of the tables
at an output point, into record buffers that live in the run's shared memory (`orchestration.engine.shared`:
they outlive the master's process, and the supervisor reads the rows completed from there);
`Recording.frame` turns the rows into the result's DataFrame (``time`` first).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from .layout import DTYPE, FRAME_DTYPE, STORAGE, Layout
from .shared import RunMemory, table_sizes

__all__ = ["Recording"]


class Recording:
    """Value tables (``tables[storage]``) and the preallocated rows (``records[storage]``) of one run.

    Parameters
    ----------
    layout : Layout
        The run's layout.
    memory : RunMemory, optional
        The shared memory holding the record buffers and the completed-row counter (default: a new one).
    """

    def __init__(self, layout: Layout, memory: RunMemory | None = None) -> None:
        self.layout = layout
        self.grid = layout.grid
        self.tables = {storage: np.zeros(size, DTYPE[storage]) for storage, size in table_sizes(layout).items()}
        self.memory = memory if memory is not None else RunMemory.for_layout(layout)
        self.records = self.memory.records
        self._completed = self.memory.rows
        self._pairs = self.pairs()
        self.rows = 0
        """Rows recorded so far."""
        self.end_time: float | None = None
        """The time of the last row when it is off the output grid (an FMU ended the run there)."""

    def pairs(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(record buffer, value table) of each non-empty table: ``record[r] = table`` records row r."""
        return [(self.records[s], table) for s, table in self.tables.items() if table.size]

    def snapshot(self) -> list[np.ndarray]:
        """Copies of the non-empty value tables (a row `record` can record later)."""
        return [table.copy() for _, table in self._pairs]

    def record(self, tables: list[np.ndarray] | None = None) -> None:
        """Record the next row: the value tables now, or a `snapshot` of them."""
        r = self.rows
        if tables is None:
            for rec, table in self._pairs:
                rec[r] = table
        else:
            for (rec, _), old in zip(self._pairs, tables):
                rec[r] = old
        self.rows = r + 1
        self._completed.value = r + 1

    def restore(self, row: int | None = None, tables: list[np.ndarray] | None = None) -> None:
        """Put back into the value tables recorded row `row`, else a `snapshot` `tables` (neither: unchanged)."""
        if row is not None:
            for rec, table in self._pairs:
                table[:] = rec[row]
        elif tables is not None:
            for (_, table), old in zip(self._pairs, tables):
                table[:] = old

    def first_non_finite(self) -> tuple[int, str, float] | None:
        """(instance, variable, value) of the first NaN or Inf in the Real table, None if all are finite."""
        table = self.tables["real"]
        bad = np.flatnonzero(~np.isfinite(table))
        if not bad.size:
            return None
        slot = int(bad[0])
        for (ii, name), (kind, s) in self.layout.slots.items():
            if kind == "real" and s == slot:
                return ii, name, float(table[slot])
        raise AssertionError("non-finite slot without owner")  # pragma: no cover

    def frame(self) -> pd.DataFrame:
        """The recorded rows as a DataFrame (``time`` first)."""
        r = self.rows
        times = self.grid.row_times(r)
        if self.end_time is not None and r:
            times = np.append(self.grid.row_times(r - 1), self.end_time)
        data: dict[str, Any] = {"time": times}
        for name, kind, slot in self.layout.columns:
            data[name] = self.records[STORAGE[kind]][:r, slot].astype(FRAME_DTYPE[kind])
        return pd.DataFrame(data)
