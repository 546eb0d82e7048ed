"""The exceptions of the master, each naming what a person needs to fix it."""
from __future__ import annotations

import math
from typing import Iterable, Optional

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")


class CosimError(Exception):
    """Base class of every error the orchestrator raises on purpose."""


class ScenarioError(CosimError):
    """A scenario file is wrong: names the file, the line where known, and the fix."""

    def __init__(self, message: str, path=None, line: Optional[int] = None):
        self.path, self.line, self.message = path, line, message
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line else f"{path}: "
        super().__init__(where + message)


class FMICallError(CosimError):
    """An FMI call returned an error status.

    Names the component, the FMI function, its status, the simulation time and
    the messages the FMU logged just before.
    """

    def __init__(self, component: str, call: str, status: int, time: Optional[float] = None,
                 log: Iterable[str] = ()):
        self.component, self.call, self.status, self.time = component, call, status, time
        self.log = list(log)
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else "illegal status"
        at = f" at t = {time:.6g} s" if time is not None and math.isfinite(time) else ""
        msg = f"{component}: {call} returned {label} ({status}){at}"
        if self.log:
            msg += "\n  FMU log: " + "\n  FMU log: ".join(self.log[-5:])
        super().__init__(msg)


class SignalError(CosimError):
    """A non-finite value appeared in the loop: names component, variable and time."""

    def __init__(self, component: str, variable: str, value: float, time: float):
        self.component, self.variable, self.value, self.time = component, variable, value, time
        at = f"at t = {time:.6g} s" if math.isfinite(time) else "(time unknown)"
        super().__init__(f"{component}.{variable} = {value} {at}; the run stopped there "
                         f"and the results recorded up to that time were kept")
