"""The FMU instances of one run: extract, instantiate, set up, parameterize, initialize, terminate, free.

FMU libraries are never unloaded (fmpy's freeInstance would dlclose them): an FMU's library may not survive it
(pythonfmu 0.7's did not, PythonFMU issue #228), and a supervised run's process ends with its libraries anyway.
Instances are freed with fmi2FreeInstance only. Each archive is extracted once per process
(`orchestration.engine.unzip.extracted`; `extract_all` in the supervising process, so that each run's process
finds the folders ready): later runs in one process instantiate the library already loaded, and a rebuilt
archive gets a folder (and a library) of its own.

Every FMI call made here stores its code first (`orchestration.engine.calls.call_code`) where a supervisor reads
it (`Instances.mark`).
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from .calls import call_code
from .fmulog import STATUS_LABELS, FmuLog
from .interrupts import CallFailed, UserInterrupt
from .layout import Layout
from .system import System
from .unzip import extracted

__all__ = ["KEEP_LOADED", "Instances", "extract_all", "forget_stale_slave_module"]

logger = logging.getLogger("orchestration.engine.master")

KEEP_LOADED = True
"""FMU libraries stay loaded for good (see the module docstring)."""
_FMI_KIND = {"real": "Real", "int": "Integer", "bool": "Boolean", "str": "String"}
_LEAKED_CALLBACKS: list[Any] = []
"""Logger callbacks of instances that could not be freed (see `Instances.teardown`)."""


class Instances:
    """The fmpy `FMU2Slave` objects of one run and the lifecycle state of each.

    Parameters
    ----------
    system : System
        The system (instance names, FMU files, time grid).
    layout : Layout
        Its validated layout (models, start values).
    log : FmuLog
        Receives the instances' log messages.
    mark : ctypes.c_int64, optional
        Where the code of each FMI call goes just before it is made (`shared.RunMemory.call`).
    """

    def __init__(self, system: System, layout: Layout, log: FmuLog, mark: Any = None) -> None:
        self.system = system
        self.layout = layout
        self.grid = layout.grid
        self.log = log
        self.names = layout.names
        n = len(self.names)
        self.slaves: list[FMU2Slave | None] = [None] * n
        self.state = ["new"] * n
        """Per instance: new, instantiated, initialized, discard, error, fatal."""
        self.stop: list[Any] = [False]
        """The run's stop flag (`interrupts.stop_flag`), checked between set-up calls."""
        self.mark = mark if mark is not None else ctypes.c_int64(0)

    def _check_stop(self) -> None:
        if self.stop[0]:
            raise UserInterrupt(self.grid.start_time)

    def _call(self, ii: int, what: str, call: str, function: Callable[..., Any], *args: Any) -> Any:
        """Call a (non-hot-loop) fmpy method (the FMI function `call`), translating its failures to CallFailed;
        check the stop flag."""
        self._check_stop()
        self.mark.value = call_code(ii, call)
        try:
            return function(*args)
        except FMICallException as exc:
            label = STATUS_LABELS[exc.status] if 0 <= exc.status < len(STATUS_LABELS) else exc.status
            raise CallFailed(ii, f"{what} returned {label}", exc.status, self.grid.start_time) from exc

    def setup(self) -> None:
        """Extract each distinct FMU (once per process), instantiate, set up, parameterize and initialize
        every instance."""
        layout, log = self.layout, self.log
        unzipped: dict[Path, str] = {}
        for ii, (inst, model) in enumerate(zip(self.system.instances, layout.models)):
            self._check_stop()
            key = model.path.resolve()
            if key not in unzipped:
                unzipped[key] = extracted(model.path)
                forget_stale_slave_module(unzipped[key])
            log.mark = log.seq
            self.mark.value = call_code(ii, "loading the FMU binary")
            try:
                slave = FMU2Slave(
                    guid=model.md.guid,
                    unzipDirectory=unzipped[key],
                    modelIdentifier=model.md.coSimulation.modelIdentifier,
                    instanceName=inst.name,
                )
            except Exception as exc:  # fmpy raises plain Exception when the binary cannot be loaded
                raise CallFailed(ii, f"cannot load the FMU binary ({exc})", 3, self.grid.start_time) from exc
            self.mark.value = call_code(ii, "fmi2Instantiate")
            try:
                slave.instantiate(visible=False, callbacks=log.callbacks_for(ii), loggingOn=True)
            except Exception as exc:  # fmpy raises plain Exception when fmi2Instantiate returns NULL
                slave.freeLibrary()
                raise CallFailed(ii, "fmi2Instantiate failed", 3, self.grid.start_time) from exc
            self.slaves[ii] = slave
            self.state[ii] = "instantiated"
        self._check_stop()
        setters = {"real": "setReal", "int": "setInteger", "bool": "setBoolean", "str": "setString"}
        for ii, slave in enumerate(self.slaves):
            log.mark = log.seq
            self._call(ii, "setupExperiment", "fmi2SetupExperiment", slave.setupExperiment, None,
                       self.grid.start_time, self.grid.stop_time)
            model = layout.models[ii]
            for kind, name, value in layout.parameters[ii]:
                vr = model.variables[name].valueReference
                self._call(ii, f"setting parameter {name} = {value!r}", f"fmi2Set{_FMI_KIND[kind]}",
                           getattr(slave, setters[kind]), [vr], [value])
        for ii, slave in enumerate(self.slaves):
            log.mark = log.seq
            self._call(ii, "enterInitializationMode", "fmi2EnterInitializationMode", slave.enterInitializationMode)
        for ii, slave in enumerate(self.slaves):
            log.mark = log.seq
            self._call(ii, "exitInitializationMode", "fmi2ExitInitializationMode", slave.exitInitializationMode)
            self.state[ii] = "initialized"
        self._check_stop()

    def teardown(self) -> None:
        """Terminate every healthy instance and free the instantiated ones (the extracted files stay for the
        next run of the same archives, `orchestration.engine.unzip`).

        An instance that returned fmi2Fatal is not freed (FMI 2.0 forbids any further call to it) and its
        library stays loaded. This also avoids a pythonfmu 0.7 bug: after a Python exception it has already
        released its Python objects, and fmi2FreeInstance releases them a second time, which corrupts the
        interpreter (a segmentation fault at a later garbage collection).
        """
        leaked = False
        for ii, slave in enumerate(self.slaves):
            if slave is None:
                continue
            if self.state[ii] in ("initialized", "discard"):
                self.mark.value = call_code(ii, "fmi2Terminate")
                try:
                    slave.terminate()
                except Exception as exc:
                    logger.warning("instance %s: fmi2Terminate failed: %s", self.names[ii], exc)
            if self.state[ii] == "fatal":
                logger.debug("instance %s returned fmi2Fatal: not freed", self.names[ii])
                leaked = True
            else:
                self.mark.value = call_code(ii, "fmi2FreeInstance")
                try:
                    slave.fmi2FreeInstance(slave.component)  # not freeInstance(): see KEEP_LOADED
                except Exception as exc:
                    logger.warning("instance %s: fmi2FreeInstance failed: %s", self.names[ii], exc)
            self.slaves[ii] = None
        if leaked:  # the unfreed instance keeps pointers to our logger callbacks: keep them alive for good
            _LEAKED_CALLBACKS.extend(self.log.callbacks)
        self.log.callbacks.clear()
        self.log.release()


def extract_all(system: System) -> None:
    """Extract every FMU archive of `system` into this process's folders (`unzip.extracted`)."""
    for inst in system.instances:
        extracted(inst.fmu)


def forget_stale_slave_module(unzip_dir: str) -> None:
    """Drop a PythonFMU FMU's script module from `sys.modules` if it was imported from another folder.

    pythonfmu's fmi2Instantiate imports the script named in ``resources/slavemodule.txt`` with
    ``PyImport_ImportModule``, which returns whatever `sys.modules` holds under that name: without this, a
    rebuilt FMU (extracted into a new folder) would instantiate the class of the first build loaded in this
    process. A module imported from this folder is kept (the same archive: nothing to re-import).
    """
    try:
        with open(os.path.join(unzip_dir, "resources", "slavemodule.txt"), encoding="utf-8") as fh:
            name = fh.readline().strip()
    except OSError:
        return          # not a PythonFMU FMU
    module = sys.modules.get(name)
    origin = getattr(module, "__file__", None) or ""
    if module is not None and not os.path.abspath(origin).startswith(os.path.join(os.path.abspath(unzip_dir), "")):
        del sys.modules[name]
