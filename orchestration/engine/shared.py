"""The memory a run shares with the process that supervises it: the recorded rows and where the master is.

`RunMemory` is one anonymous shared memory mapping (``mmap``, ``MAP_SHARED``), made before the master's process
is forked (`orchestration.engine.supervisor`), sized for the run: a small header, then the record buffers of
`orchestration.engine.recording.Recording` (``rows x columns`` per value table, as ``np.empty`` held them
before). Whatever the master wrote there outlives its process: when it dies in an FMU call, the supervisor
reads the rows completed and what the master was doing.

The header, each field written by the master alone:

- `rows`: the rows completed (written after each row's values, so every row below it is whole);
- `call`: the code of the FMU call in progress, or of the last one made (`orchestration.engine.calls.call_code`;
  `orchestration.engine.calls.IDLE` while the master works between calls outside its loop);
- `time`: the simulated time of the current tick, which is also doStep's currentCommunicationPoint (the
  master passes this very ``c_double``);
- `loop_started`: `time.perf_counter` when the stepping loop started (0 before; the clock is the system's
  monotonic clock, the same in every process).

Stores are plain ctypes stores, the same cost as into a private buffer; x86-64 keeps them in order, and the
supervisor reads them only while the master is stuck or after it ended.
"""

from __future__ import annotations

import ctypes
import mmap

import numpy as np

from .layout import DTYPE, STORAGE, Layout

__all__ = ["RunMemory", "table_sizes"]

_HEADER = 64
"""Bytes before the first record buffer (the header's fields, then padding to a cache line)."""


def table_sizes(layout: Layout) -> dict[str, int]:
    """Entries of each value table (storage -> size) of `layout`."""
    return {storage: sum(1 for kind, _ in layout.slots.values() if STORAGE[kind] == storage) for storage in DTYPE}


class RunMemory:
    """The shared memory of one run: header fields (ctypes objects) and record buffers (numpy views).

    Parameters
    ----------
    n_rows : int
        Rows the run can record.
    sizes : dict of str to int
        Columns of each record buffer, by storage (`table_sizes`).
    start_time : float
        The initial `time`.
    """

    def __init__(self, n_rows: int, sizes: dict[str, int], start_time: float = 0.0) -> None:
        offsets, at = {}, _HEADER
        for storage, dtype in DTYPE.items():
            itemsize = np.dtype(dtype).itemsize
            at = -(-at // itemsize) * itemsize
            offsets[storage] = at
            at += n_rows * sizes[storage] * itemsize
        self._map = mmap.mmap(-1, max(at, mmap.PAGESIZE))   # anonymous and shared: inherited by a fork
        self.rows = ctypes.c_int64.from_buffer(self._map, 0)
        self.call = ctypes.c_int64.from_buffer(self._map, 8)
        self.time = ctypes.c_double.from_buffer(self._map, 16)
        self.loop_started = ctypes.c_double.from_buffer(self._map, 24)
        self.time.value = start_time
        self.records = {storage: np.ndarray((n_rows, sizes[storage]), dtype, buffer=self._map,
                                            offset=offsets[storage]) for storage, dtype in DTYPE.items()}

    @classmethod
    def for_layout(cls, layout: Layout) -> RunMemory:
        """The memory of a run of `layout`: `layout.grid.n_rows` rows of its value tables."""
        return cls(layout.grid.n_rows, table_sizes(layout), layout.grid.start_time)

    def close(self) -> None:
        """Unmap the memory (once nothing else views it; else it goes when the last view does)."""
        for name in ("rows", "call", "time", "loop_started", "records"):
            self.__dict__.pop(name, None)
        try:
            self._map.close()
        except BufferError:   # a view is still alive (a caller keeps a record buffer): unmapped with it
            pass
