"""Components behind one small protocol, so a master never knows what it steps.

A component exposes named Real and Integer inputs and outputs and five
operations: ``setup`` (parameters, start time; after it the outputs hold their
initial values), ``set_inputs``, ``step(t, h)``, ``get_outputs`` and
``safe_stop``.  Values travel through preallocated ctypes arrays
(``u_real``, ``u_int``, ``y_real``, ``y_int``) that the master reads and writes
in place, so a step allocates nothing.

:class:`FMUComponent` is an FMI 2.0 Co-Simulation FMU loaded with fmpy and
called through its raw ctypes functions (one ``fmi2SetReal``/``fmi2GetReal``
per value type per step, value references batched).  The hardware-in-the-loop
master provides other implementations of the same protocol.
"""
from __future__ import annotations

import atexit
import ctypes
import itertools
import shutil
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Dict, List, Mapping, Sequence, Tuple

from .errors import FMICallError
from .modelinfo import ModelInfo


class Component(ABC):
    """The protocol of everything a master can step."""

    name: str
    info: ModelInfo

    def bind(self, real_inputs: Sequence[str], int_inputs: Sequence[str],
             real_outputs: Sequence[str], int_outputs: Sequence[str]) -> None:
        """Fix which variables travel each step and allocate their arrays."""
        self.real_inputs, self.int_inputs = list(real_inputs), list(int_inputs)
        self.real_outputs, self.int_outputs = list(real_outputs), list(int_outputs)
        self.u_real = (ctypes.c_double * max(1, len(real_inputs)))()
        self.u_int = (ctypes.c_int * max(1, len(int_inputs)))()
        self.y_real = (ctypes.c_double * max(1, len(real_outputs)))()
        self.y_int = (ctypes.c_int * max(1, len(int_outputs)))()

    @abstractmethod
    def setup(self, parameters: Mapping[str, object], start_time: float, stop_time: float) -> None:
        """Apply parameters, initialise, and fill the outputs with their initial values."""

    @abstractmethod
    def set_inputs(self) -> None:
        """Hand ``u_real``/``u_int`` to the component."""

    @abstractmethod
    def step(self, t: float, h: float) -> None:
        """Advance from t to t + h."""

    @abstractmethod
    def get_outputs(self) -> None:
        """Fill ``y_real``/``y_int``."""

    def exchange_step(self, t: float, h: float) -> None:
        """``set_inputs``, ``step(t, h)``, ``get_outputs``: one macro step as the master makes it.
        A component may replace this with a faster equivalent (:class:`FMUComponent` does)."""
        self.set_inputs()
        self.step(t, h)
        self.get_outputs()

    @abstractmethod
    def safe_stop(self) -> None:
        """Stop and release everything; must never raise and may be called twice."""


# FMI 2.0 status codes
_OK, _WARNING = 0, 1

# One extraction per FMU file (and modification time) per process, removed at exit.  Libraries
# are never unloaded: pythonfmu-style binaries embed an interpreter state that does not survive
# dlclose/dlopen, and sweeps instantiate the same FMU thousands of times.
_EXTRACTED: Dict[Tuple[str, float], str] = {}


def _extract(path: Path) -> str:
    from fmpy import extract

    key = (str(path.resolve()), path.stat().st_mtime)
    d = _EXTRACTED.get(key)
    if d is None or not Path(d).is_dir():
        d = extract(str(path))
        _EXTRACTED[key] = d
    return d


# FMU log messages, routed by the componentEnvironment pointer each instance is given: fmpy's
# variadic-formatting proxy keeps one Python logger per process, so one dispatcher serves all.
_LOG_SINKS: Dict[int, List[str]] = {}
_ENV_IDS = itertools.count(1)
_LOGGER = None


def _logger_callback():
    global _LOGGER
    if _LOGGER is None:
        from fmpy.fmi2 import fmi2CallbackLoggerTYPE

        def logger(env, instance, status, category, message):
            sink = _LOG_SINKS.get(env or 0)
            if sink is None:
                return
            text = message.decode("utf-8", "replace") if message else ""
            sink.append(f"[{(category or b'').decode()}] {text}")
            del sink[:-50]

        _LOGGER = fmi2CallbackLoggerTYPE(logger)
    return _LOGGER


@atexit.register
def _cleanup_extracted() -> None:
    for d in _EXTRACTED.values():
        shutil.rmtree(d, ignore_errors=True)


class FMUComponent(Component):
    """An FMI 2.0 Co-Simulation FMU, through fmpy and its raw ctypes functions."""

    def __init__(self, name: str, fmu_path: Path, info: ModelInfo, logging_on: bool = False):
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, \
            fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
        from fmpy.fmi1 import calloc, free

        self.name, self.path, self.info = name, Path(fmu_path), info
        self.log: List[str] = []
        self.time = None
        self._unzipdir = _extract(Path(fmu_path))
        self._fmu = FMU2Slave(guid=info.guid, unzipDirectory=self._unzipdir,
                              modelIdentifier=info.model_identifier, instanceName=name)

        self._env = next(_ENV_IDS)
        _LOG_SINKS[self._env] = self.log
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _logger_callback()
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        callbacks.componentEnvironment = self._env
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(callbacks))  # formats the variadic arguments in C
        except Exception:  # pragma: no cover - older fmpy
            pass
        self._callbacks = callbacks
        try:
            self._fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)
        except Exception as exc:
            raise FMICallError(name, "fmi2Instantiate", 3, None, self.log or [str(exc)]) from None
        self._c = self._fmu.component
        f = self._fmu._functions
        self._doStep = f["fmi2DoStep"]
        self._getReal, self._setReal = f["fmi2GetReal"], f["fmi2SetReal"]
        self._getInteger, self._setInteger = f["fmi2GetInteger"], f["fmi2SetInteger"]
        self._alive = True

    # -------------------------------------------------------------- helpers
    def _check(self, call: str, status: int) -> None:
        if status > _WARNING:
            raise FMICallError(self.name, call, status, self.time, self.log)

    def bind(self, real_inputs, int_inputs, real_outputs, int_outputs) -> None:
        super().bind(real_inputs, int_inputs, real_outputs, int_outputs)
        vr = self.info.value_reference

        def vrs(names):
            arr = (ctypes.c_uint * max(1, len(names)))()
            for i, n in enumerate(names):
                arr[i] = vr(n)
            return arr

        self._vr_u_real, self._vr_u_int = vrs(real_inputs), vrs(int_inputs)
        self._vr_y_real, self._vr_y_int = vrs(real_outputs), vrs(int_outputs)
        self._n = tuple(ctypes.c_size_t(len(x)) for x in (real_inputs, int_inputs, real_outputs, int_outputs))
        cls = type(self)
        if (cls.set_inputs, cls.step, cls.get_outputs) == (FMUComponent.set_inputs, FMUComponent.step,
                                                            FMUComponent.get_outputs):
            self.exchange_step = self._exchange_step_function()

    def _exchange_step_function(self):
        """``set_inputs`` + ``step`` + ``get_outputs`` as one closure: the same FMI calls with the same
        arguments in the same order, without three method calls and their look-ups, and through
        function objects of the same library without ``argtypes`` (every argument is already the ctypes
        object the C function takes, so ctypes passes it as it is instead of converting it per call)."""
        lib = ctypes.CDLL(self._fmu.dll._name, handle=self._fmu.dll._handle)  # no second dlopen

        def raw(name):
            f = getattr(lib, name)
            f.restype = ctypes.c_int
            return f

        c, check, double = ctypes.c_void_p(self._c), self._check, ctypes.c_double
        do_step = raw("fmi2DoStep")
        nur, nui, nyr, nyi = self._n
        # (C function, its arguments, its name for an error): only the transfers that move a value
        sets = [(raw(name), (c, vr, n, buf), name) for name, vr, n, buf in (
            ("fmi2SetReal", self._vr_u_real, nur, self.u_real), ("fmi2SetInteger", self._vr_u_int, nui, self.u_int))
            if n.value]
        gets = [(raw(name), (c, vr, n, buf), name) for name, vr, n, buf in (
            ("fmi2GetReal", self._vr_y_real, nyr, self.y_real), ("fmi2GetInteger", self._vr_y_int, nyi, self.y_int))
            if n.value]

        def exchange_step(t: float, h: float) -> None:
            for fn, args, name in sets:
                st = fn(*args)
                if st:
                    check(name, st)
            self.time = t
            st = do_step(c, double(t), double(h), 1)
            if st:
                check("fmi2DoStep", st)
            for fn, args, name in gets:
                st = fn(*args)
                if st:
                    check(name, st)

        return exchange_step

    def _call(self, call: str, fn, *args):
        """A set-up call through fmpy (which raises on error status) turned into FMICallError."""
        try:
            status = fn(*args)
        except Exception as exc:
            raise FMICallError(self.name, getattr(exc, "function", call), getattr(exc, "status", 3),
                               self.time, self.log or [str(exc)]) from None
        if isinstance(status, int):
            self._check(call, status)

    def setup(self, parameters, start_time, stop_time) -> None:
        fmu = self._fmu
        self.time = start_time
        var = self.info.variables
        self._call("fmi2SetupExperiment", lambda: fmu.setupExperiment(startTime=start_time, stopTime=stop_time))
        # parameters and input start values go in before initialisation
        self._call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        for kind, setter, conv in (("Real", fmu.setReal, float), ("Integer", fmu.setInteger, int),
                                   ("Enumeration", fmu.setInteger, int), ("Boolean", fmu.setBoolean, bool)):
            items = [(n, v) for n, v in parameters.items() if var[n].type == kind]
            if items:
                self._call(f"fmi2Set{'Integer' if kind == 'Enumeration' else kind}", setter,
                           [var[n].value_reference for n, _ in items], [conv(v) for _, v in items])
        self._call("fmi2ExitInitializationMode", fmu.exitInitializationMode)
        self.get_outputs()

    def set_inputs(self) -> None:
        n = self._n
        if n[0].value:
            st = self._setReal(self._c, self._vr_u_real, n[0], self.u_real)
            if st:
                self._check("fmi2SetReal", st)
        if n[1].value:
            st = self._setInteger(self._c, self._vr_u_int, n[1], self.u_int)
            if st:
                self._check("fmi2SetInteger", st)

    def step(self, t: float, h: float) -> None:
        self.time = t
        st = self._doStep(self._c, t, h, 1)
        if st:
            self._check("fmi2DoStep", st)

    def get_outputs(self) -> None:
        n = self._n
        if n[2].value:
            st = self._getReal(self._c, self._vr_y_real, n[2], self.y_real)
            if st:
                self._check("fmi2GetReal", st)
        if n[3].value:
            st = self._getInteger(self._c, self._vr_y_int, n[3], self.y_int)
            if st:
                self._check("fmi2GetInteger", st)

    def safe_stop(self) -> None:
        if not getattr(self, "_alive", False):
            return
        self._alive = False
        _LOG_SINKS.pop(self._env, None)
        try:
            self._fmu.terminate()
        except Exception:
            pass
        try:
            self._fmu.fmi2FreeInstance(self._c)  # the library stays loaded (see _EXTRACTED)
        except Exception:
            pass

